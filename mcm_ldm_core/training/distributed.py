"""Training on several processes (``torchrun --nproc_per_node N -m mcm_ldm_core train STAGE ...``).

Every rank draws the same *global* batch (the same seed, so the same windows, noise and timesteps) and computes the
loss of its own share of its rows (`Ranks.rows`); the gradients are averaged over the ranks before each optimiser
step, so N ranks take exactly the steps one process takes on the global batch (within float rounding), and a
checkpoint resumes on any number of ranks. (Dropout masks are drawn by each process: with dropout the steps are
equal in distribution, not bit for bit.) Rank 0 alone validates, logs, checkpoints, saves the best weights and
decides when to stop (its clock counts for the time limit). NCCL on GPUs (one per rank, by ``LOCAL_RANK``), gloo on
CPUs. The style stage (a contrastive loss that couples the rows of a batch) and the AdaIN baseline (a GAN) train
in one process only.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist

from . import TrainingError

ROW_SHARDED_STAGES = ("vae", "ldm", "distill", "classifier")  # losses that are means over independent rows


@dataclass(frozen=True)
class Ranks:
    """This process's place among the training processes: ``rank`` of ``world``."""

    rank: int = 0
    world: int = 1

    @property
    def main(self) -> bool:
        return self.rank == 0

    def rows(self, batch_size: int) -> slice:
        """This rank's rows of a global batch: equal contiguous shares (disjoint, together the whole batch)."""
        if batch_size % self.world:
            raise TrainingError(f"the batch size {batch_size} does not divide among {self.world} processes: use a "
                                f"number of processes that divides it")  # fmt: skip
        share = batch_size // self.world
        return slice(self.rank * share, (self.rank + 1) * share)

    def average_gradients(self, params: list[torch.nn.Parameter]) -> None:
        """Replace every gradient by its mean over the ranks (one flat all-reduce)."""
        if self.world == 1:
            return
        grads = [p.grad if p.grad is not None else torch.zeros_like(p) for p in params]
        flat = torch.cat([g.reshape(-1) for g in grads])
        dist.all_reduce(flat)
        flat /= self.world
        offset = 0
        for p, g in zip(params, grads):
            p.grad = flat[offset : offset + g.numel()].view_as(g).clone()
            offset += g.numel()

    def agree(self, stop: bool, device: torch.device) -> bool:
        """Rank 0's ``stop`` decision, on every rank."""
        if self.world == 1:
            return stop
        flag = torch.tensor([1.0 if stop else 0.0], device=device)
        dist.broadcast(flag, src=0)
        return bool(flag.item())

    def same_weights(self, module: torch.nn.Module) -> None:
        """Rank 0's weights on every rank (they start equal from the seed; this makes sure)."""
        if self.world == 1:
            return
        for tensor in list(module.parameters()) + list(module.buffers()):
            dist.broadcast(tensor.data, src=0)


def from_environment(device: torch.device) -> tuple[Ranks, torch.device]:
    """The ranks torchrun describes (``RANK``, ``WORLD_SIZE``, ``LOCAL_RANK``), the process group started (NCCL on
    CUDA, gloo on CPU), and this rank's device; one process without them."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world == 1:
        return Ranks(), device
    rank = int(os.environ["RANK"])
    if device.type == "cuda":
        device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
        torch.cuda.set_device(device)
    if not dist.is_initialized():
        dist.init_process_group(backend="nccl" if device.type == "cuda" else "gloo")
    return Ranks(rank, world), device


def check_stage(stage: str, ranks: Ranks) -> None:
    if ranks.world > 1 and stage not in ROW_SHARDED_STAGES:
        raise TrainingError(f"the {stage} stage trains in one process (its loss couples the rows of a batch); "
                            f"run it without torchrun")  # fmt: skip
