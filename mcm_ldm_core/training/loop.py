"""The training loop shared by the three stages: optimiser and schedule, progress bar, periodic validation, best
weights, atomic checkpoints, exact resume, the step log and ``run.json``.

A run folder is a model folder (``config.toml``, ``stats.npz``, ``<stage>.safetensors``) plus training state::

    <stage>.ckpt.pt      trainable modules + optimiser + scheduler + step + RNG states + elapsed time + best so far
                         (+ the weight average)
    <stage>.log.jsonl    one line per step {"step", "loss", "lr", "elapsed_s", ...} and per validation
                         {"step", "val_loss", <figures>, "elapsed_s"}
    run.json             per stage: config, git commit, data fingerprint, seed, device, wall time, steps,
                         best validation loss and that validation's figures

``<stage>.safetensors`` always holds the weights of the best validation loss so far. ``max_minutes`` and
``max_steps`` count the whole stage across resumes. The learning rate warms up linearly over ``warmup_steps``,
then stays constant (runs are time-limited, so the total step count, which a cosine schedule needs, is unknown).
With ``ema_decay > 0`` an exponential moving average of the exported module's weights is kept (and checkpointed);
validation and ``<stage>.safetensors`` use the average. It may be switched on when resuming a run.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
import random
import subprocess
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import save_file
from torch import nn
from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn

from ..config import ModelConfig, TrainConfig, _build
from ..evaluation.config import EvalConfig
from ..files import write_atomically
from ..model_files import CONFIG_FILE, STATS_FILE, TRAINING_RUN_FILE
from ..motion import Normalizer
from ..progress import progress_bar
from . import TrainingError
from .distributed import Ranks, check_stage

RunConfig = ModelConfig | EvalConfig  # the model's stages train with a ModelConfig, the evaluation stages an EvalConfig
GRAD_CLIP_NORM = 1.0  # global gradient-norm clip of every stage
# Training settings a resumed run may change: its length, and switching on a weight average (it starts from the
# resumed weights).
RESUMABLE_CHANGES = ("max_minutes", "max_steps", "ema_decay")
RUN_FILE = TRAINING_RUN_FILE


# ---------------------------------------------------------------------------------------------------------------
# Files
# ---------------------------------------------------------------------------------------------------------------


def save_weights(module: nn.Module, path: Path) -> None:
    """The module's state dict as safetensors (CPU, contiguous), atomically."""
    tensors = {k: v.detach().cpu().contiguous() for k, v in module.state_dict().items()}
    write_atomically(path, lambda tmp: save_file(tensors, str(tmp)))


def git_commit() -> str | None:
    """``git rev-parse HEAD`` of the checkout this package runs from, or None."""
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).resolve().parent,
                             capture_output=True, text=True, timeout=10, check=True)  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None


def data_fingerprint(dataset_dir: Path) -> str:
    """SHA-256 of the data set's index.json."""
    return hashlib.sha256((Path(dataset_dir) / "index.json").read_bytes()).hexdigest()


@dataclass
class RunFolder:
    """A run folder ``runs/NAME``: a model folder plus each stage's checkpoint, log and ``run.json``."""

    path: Path

    def weights(self, stage: str) -> Path:
        return self.path / f"{stage}.safetensors"

    def checkpoint(self, stage: str) -> Path:
        return self.path / f"{stage}.ckpt.pt"

    def log(self, stage: str) -> Path:
        return self.path / f"{stage}.log.jsonl"

    def prepare(self, cfg: RunConfig, normalizer: Normalizer) -> None:
        """Create the folder with ``config.toml`` and ``stats.npz``, or check that an existing one matches."""
        self.path.mkdir(parents=True, exist_ok=True)
        config_path, stats_path = self.path / CONFIG_FILE, self.path / STATS_FILE
        if config_path.exists():
            import tomllib

            existing = _build(type(cfg), tomllib.loads(config_path.read_text()), str(config_path))
            if _config_dict(existing) != _config_dict(cfg):
                raise TrainingError(f"{config_path} holds another configuration ({existing.name!r}) than this run "
                                    f"({cfg.name!r}); use another --out")  # fmt: skip
        else:
            write_atomically(config_path, lambda tmp: tmp.write_text(cfg.to_toml()))
        if stats_path.exists():
            existing_stats = Normalizer.load(stats_path)
            if not (np.array_equal(existing_stats.mean, normalizer.mean)
                    and np.array_equal(existing_stats.std, normalizer.std)):  # fmt: skip
                raise TrainingError(f"{stats_path} comes from another data set than --data; use another --out")
        else:
            write_atomically(stats_path, normalizer.save)

    def update_run(self, stage: str, entry: dict[str, Any]) -> None:
        """Replace this stage's entry of ``run.json`` (other stages are kept)."""
        path = self.path / RUN_FILE
        run = json.loads(path.read_text()) if path.exists() else {}
        run[stage] = entry
        write_atomically(path, lambda tmp: tmp.write_text(json.dumps(run, indent=1) + "\n"))


# ---------------------------------------------------------------------------------------------------------------
# Stages
# ---------------------------------------------------------------------------------------------------------------


@dataclass
class Validation:
    """One validation: the loss that selects the best weights, and figures for the log and run.json."""

    loss: float
    figures: dict[str, float] = field(default_factory=dict)


class Stage(ABC):
    """One training stage: what it optimises, its training loss and its validation."""

    name: str
    device: torch.device
    batch_size: int
    rows: slice = slice(None)  # this process's rows of each batch (training on several processes: `distributed`)

    @property
    @abstractmethod
    def trainable(self) -> nn.Module:
        """The modules whose parameters the optimiser updates (all of them are checkpointed)."""

    @property
    @abstractmethod
    def exported(self) -> nn.Module:
        """The module saved as ``<stage>.safetensors`` (part of ``trainable``)."""

    @abstractmethod
    def loss(self, rng: np.random.Generator, generator: torch.Generator) -> tuple[torch.Tensor, dict[str, float]]:
        """The training loss of one batch drawn from ``rng`` (numpy: windows) and ``generator`` (torch, on the
        stage's device: noise); plus named loss components for the log. The whole batch is drawn, the loss is that
        of its rows ``rows``: every process draws the same batch and takes its own share."""

    @abstractmethod
    def validate(self) -> Validation:
        """Deterministic validation (fixed windows and seeds), in eval mode and without gradients."""

    def finish(self, run: RunFolder) -> dict[str, Any]:
        """Called after training with the best weights loaded into ``exported``; extra run.json fields."""
        return {}


# ---------------------------------------------------------------------------------------------------------------
# The loop
# ---------------------------------------------------------------------------------------------------------------


@dataclass
class RunInfo:
    """What run.json records about a stage besides the loop's own figures."""

    config: RunConfig
    seed: int
    dataset_dir: Path
    clips: int  # training clips used
    validation_split: str  # "val", or "train" when there are no validation clips


def warmup_then_constant(warmup_steps: int) -> Callable[[int], float]:
    """LR multiplier: linear from 1/warmup to 1 over the first ``warmup_steps`` steps, then 1."""
    return lambda step: min(1.0, (step + 1) / max(1, warmup_steps))


def seed_everything(seed: int) -> None:
    """Seed python ``random``, numpy's legacy global generator and torch (CPU and CUDA)."""
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def _rng_states(rng: np.random.Generator, generator: torch.Generator) -> dict[str, Any]:
    states: dict[str, Any] = {
        "numpy": json.dumps(rng.bit_generator.state),  # 128-bit ints: JSON keeps them exact
        "python": random.getstate(),
        "torch": torch.get_rng_state(),
        "generator": generator.get_state(),
    }
    if torch.cuda.is_available():
        states["cuda"] = torch.cuda.get_rng_state_all()
    return states


def _restore_rng_states(states: dict[str, Any], rng: np.random.Generator, generator: torch.Generator) -> None:
    rng.bit_generator.state = json.loads(states["numpy"])
    random.setstate(states["python"])
    torch.set_rng_state(states["torch"])
    generator.set_state(states["generator"])
    if "cuda" in states and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(states["cuda"])


@contextmanager
def _weights_of(module: nn.Module, average: AveragedModel | None) -> Iterator[None]:
    """Run the block with ``average``'s weights in ``module`` (when there is an average), then put its own back."""
    if average is None:
        yield
        return
    own = {k: v.detach().clone() for k, v in module.state_dict().items()}
    module.load_state_dict(average.module.state_dict())
    try:
        yield
    finally:
        module.load_state_dict(own)


def _config_dict(cfg: RunConfig) -> dict[str, Any]:
    """The config without the settings of its ``train_*`` tables that may change on resume."""
    data = cfg.to_dict()
    for stage in [key for key in data if key.startswith("train_")]:
        data[stage] = {k: v for k, v in data[stage].items() if k not in RESUMABLE_CHANGES}
    return data


def train_stage(
    stage: Stage,
    train_cfg: TrainConfig,
    run: RunFolder,
    info: RunInfo,
    *,
    resume: bool = False,
    progress: bool = True,
    log: Callable[[str], None] = print,
    ranks: Ranks | None = None,
) -> dict[str, Any]:
    """Train ``stage`` until ``train_cfg.max_steps`` steps or ``train_cfg.max_minutes`` (whole stage, across
    resumes); returns the stage's run.json entry (an empty dict on ranks other than 0). ``ranks``: this process
    among several (`distributed`): it computes its share of each batch, rank 0 alone validates and writes."""
    name, device = stage.name, stage.device
    ranks = ranks or Ranks()
    check_stage(name, ranks)
    stage.rows = ranks.rows(stage.batch_size)
    if not ranks.main:
        progress, log = False, lambda *_: None
    ckpt_path, log_path = run.checkpoint(name), run.log(name)
    fingerprint = data_fingerprint(info.dataset_dir)
    params = [p for p in stage.trainable.parameters() if p.requires_grad]
    optimizer = torch.optim.AdamW(params, lr=train_cfg.lr, weight_decay=train_cfg.weight_decay)
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, warmup_then_constant(train_cfg.warmup_steps))
    rng = np.random.default_rng(info.seed)
    generator = torch.Generator(device=device)
    generator.manual_seed(info.seed)
    seed_everything(info.seed)

    step, elapsed_before = 0, 0.0
    best: dict[str, Any] = {"val_loss": math.inf, "step": None, "figures": {}}
    average_state = None
    if resume:
        if not ckpt_path.exists():
            raise TrainingError(f"nothing to resume: no {ckpt_path.name} in {run.path}")
        ckpt = torch.load(ckpt_path, map_location="cpu", weights_only=False)  # RNG states stay CPU tensors
        # Rebuilt through the config class: keys added since the checkpoint was written take their defaults.
        if _config_dict(_build(type(info.config), ckpt["config"], str(ckpt_path))) != _config_dict(info.config):
            raise TrainingError(f"{ckpt_path} was trained with another configuration than this run's; "
                                f"resume with the same --config (or use another --out)")  # fmt: skip
        if ckpt["data_fingerprint"] != fingerprint or ckpt["clips"] != info.clips:
            raise TrainingError(f"{ckpt_path} was trained on another data set than --data (or without/with --tiny)")
        stage.trainable.load_state_dict(ckpt["trainable"])
        optimizer.load_state_dict(ckpt["optimizer"])
        scheduler.load_state_dict(ckpt["scheduler"])
        _restore_rng_states(ckpt["rng"], rng, generator)
        average_state = ckpt.get("average")  # None when the average is switched on with this resume
        step, elapsed_before, best, info.seed = ckpt["step"], ckpt["elapsed_s"], ckpt["best"], ckpt["seed"]
        _truncate_log(log_path, step)
        log(f"{name}: resuming at step {step} ({elapsed_before / 60:.1f} min done)")
    elif ckpt_path.exists():
        raise TrainingError(f"{run.path} already has a {name} checkpoint; pass --resume to continue it, "
                            f"or use another --out")  # fmt: skip
    else:
        if ranks.main:
            log_path.unlink(missing_ok=True)
    ranks.same_weights(stage.trainable)

    average = None
    if train_cfg.ema_decay > 0:
        ema = get_ema_multi_avg_fn(train_cfg.ema_decay)
        average = AveragedModel(stage.exported, multi_avg_fn=ema, use_buffers=True)
        if average_state is not None:
            average.load_state_dict(average_state)

    def elapsed() -> float:
        return elapsed_before + time.monotonic() - started

    def save_checkpoint() -> None:
        if not ranks.main:
            return
        ckpt = {
            "stage": name,
            "config": _config_dict(info.config),
            "data_fingerprint": fingerprint,
            "clips": info.clips,
            "seed": info.seed,
            "step": step,
            "elapsed_s": elapsed(),
            "best": best,
            "trainable": stage.trainable.state_dict(),
            "optimizer": optimizer.state_dict(),
            "scheduler": scheduler.state_dict(),
            "rng": _rng_states(rng, generator),
            "average": average.state_dict() if average is not None else None,
        }
        buffer = io.BytesIO()
        torch.save(ckpt, buffer)
        write_atomically(ckpt_path, lambda tmp: tmp.write_bytes(buffer.getvalue()))

    def validate() -> Validation | None:
        if not ranks.main:
            return None
        stage.trainable.eval()
        with torch.no_grad(), _weights_of(stage.exported, average):
            result = stage.validate()
            if result.loss < best["val_loss"]:
                best.update(val_loss=result.loss, step=step, figures=result.figures)
                save_weights(stage.exported, run.weights(name))
        stage.trainable.train()
        record = {"step": step, "val_loss": result.loss, **result.figures, "elapsed_s": round(elapsed(), 2)}
        log_file.write(json.dumps(record) + "\n")
        log_file.flush()
        return result

    started = time.monotonic()
    max_seconds = train_cfg.max_minutes * 60.0
    if step >= train_cfg.max_steps or elapsed() >= max_seconds:
        log(f"{name}: already at its limit (step {step}, {elapsed_before / 60:.1f} min); "
            f"raise --max-steps or --max-minutes to continue")  # fmt: skip
    stage.trainable.train()
    last_checkpoint = time.monotonic()
    last_validated = step if resume else -1
    val_text = ""
    log_target = log_path if ranks.main else Path(os.devnull)
    # On a non-terminal the stage's own closing line (steps, minutes, best validation) says it all: no bar line.
    with open(log_target, "a") as log_file, progress_bar(desc=name, initial=step, unit="step", disable=not progress,
                                                          summary=False, dynamic_ncols=True) as bar:  # fmt: skip
        while not ranks.agree(step >= train_cfg.max_steps or elapsed() >= max_seconds, device):
            loss, parts = stage.loss(rng, generator)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            ranks.average_gradients(params)
            torch.nn.utils.clip_grad_norm_(params, GRAD_CLIP_NORM)
            optimizer.step()
            if average is not None:
                average.update_parameters(stage.exported)
            lr = optimizer.param_groups[0]["lr"]
            scheduler.step()
            step += 1
            value = float(loss.detach())
            if not math.isfinite(value):
                raise TrainingError(f"{name}: the loss became {value} at step {step}; lower the learning rate")
            line = {"step": step, "loss": value, "lr": lr, **parts, "elapsed_s": round(elapsed(), 2)}
            log_file.write(json.dumps(line) + "\n")
            if step % train_cfg.val_every_steps == 0:
                result = validate()
                last_validated = step
                val_text = f"{result.loss:.4f}" if result is not None else ""
            if time.monotonic() - last_checkpoint >= train_cfg.checkpoint_minutes * 60.0:
                save_checkpoint()
                last_checkpoint = time.monotonic()
            bar.update(1)
            bar.set_postfix(loss=f"{value:.4f}", val=val_text or "-", min=f"{elapsed() / 60:.1f}", refresh=False)
        if last_validated != step:
            validate()
        save_checkpoint()
    if not ranks.main:
        return {}

    # The best weights go into the exported module for finish() (e.g. the style presets).
    from safetensors.torch import load_file

    stage.exported.load_state_dict(load_file(str(run.weights(name)), device=str(device)))
    stage.trainable.eval()
    with torch.no_grad():
        extra = stage.finish(run)
    wall_s = elapsed()
    entry = {
        "config": info.config.to_dict(),
        "git_commit": git_commit(),
        "data_fingerprint": fingerprint,
        "clips": info.clips,
        "validation_split": info.validation_split,
        "seed": info.seed,
        "device": str(device),
        "wall_time_s": round(wall_s, 1),
        "steps": step,
        "steps_per_s": round(step / wall_s, 3) if wall_s > 0 else None,
        "best_val_loss": best["val_loss"],
        "best_step": best["step"],
        "validation": best["figures"],
        **extra,
    }
    run.update_run(name, entry)
    log(f"{name}: {step} steps in {wall_s / 60:.1f} min, best val loss {best['val_loss']:.4f} at step "
        f"{best['step']} -> {run.weights(name)}")  # fmt: skip
    return entry


def _truncate_log(path: Path, step: int) -> None:
    """Drop log lines written after the checkpoint's step (a run stopped between checkpoints)."""
    if not path.exists():
        return
    kept = [line for line in path.read_text().splitlines() if line and json.loads(line)["step"] <= step]
    write_atomically(path, lambda tmp: tmp.write_text("".join(line + "\n" for line in kept)))
