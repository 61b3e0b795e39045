"""The ``distill`` stage: guidance distillation of a trained LDM into a smaller one-pass student.

Meng et al. 2023 ("On Distillation of Guided Diffusion Models"), stage 1: the student takes the guidance scale w as
an input (``denoiser.guidance_input``) and learns the teacher's guided noise

    eps_w = w * eps(z_t, c, t, s) + (1 - w) * eps(z_t, c, t, 0)

in one network pass, so sampling needs one call per step instead of the two halves of classifier-free guidance.
The batches and the noise process are the ``ldm`` stage's (paired and self-reconstruction windows, z_t from the
target's latent at a uniform step); w is drawn uniformly in [0, ``distill.guidance_max``], except that a
``GUIDANCE_ONE_SHARE`` of the rows get w = 1 (the conditional prediction alone) and a ``GUIDANCE_ZERO_SHARE`` w = 0
(the unconditional one). The teacher's VAE and style encoder are used frozen; the student's trajectory encoder is
the teacher's, frozen (one trajectory embedding serves both). With ``distill.self_target = "data"`` the
self-reconstruction rows learn the noise that made z_t instead (`DistillConfig`). Validation: the same loss on
fixed batches (fixed windows, steps, noise and w), also per w range. At the end the run folder becomes a complete
model folder: the best student as ``ldm.safetensors`` beside copies of the teacher's VAE, style encoder and style
presets.
"""

from __future__ import annotations

import re
import shutil
from typing import Any

import numpy as np
import torch
from torch import Tensor

from ..config import ModelConfig
from ..diffusion import scaled_linear_alphas_cumprod
from ..files import write_atomically
from ..model_files import (
    LDM_WEIGHTS_FILE,
    STYLE_PRESETS_FILE,
    STYLE_WEIGHTS_FILE,
    VAE_WEIGHTS_FILE,
    ModelFolder,
    ModelNotFoundError,
)
from ..motion import Normalizer
from ..networks import MCMLDM, MotionVAE, StyleEncoder
from ..windows import ClipWindows
from . import TrainingError
from .loop import RunFolder, save_weights
from .stages import LDMStage
from .tensors import frozen

GUIDANCE_ONE_SHARE = 0.1  # rows trained at w = 1 (the conditional prediction)
GUIDANCE_ZERO_SHARE = 0.05  # rows trained at w = 0 (the unconditional prediction)
HIGH_GUIDANCE = 4.0  # validation reports the loss of rows with w >= this separately
_BLOCK_KEY = re.compile(r"^denoiser\.blocks\.(\d+)\.")
_CONTENT_LAYER_KEY = re.compile(r"^content_encoder\.transformer\.layers\.(\d+)\.")


def load_teacher(cfg: ModelConfig) -> ModelFolder:
    """The teacher's model folder (``distill.teacher``: ``"default"`` or a path); a TrainingError unless its VAE,
    style encoder, window, latent and diffusion schedule are the student's."""
    name = cfg.distill.teacher
    try:
        teacher = ModelFolder.load(None if name == "default" else name)
    except ModelNotFoundError as error:
        raise TrainingError(f"distill: the teacher model: {error}") from None
    t_cfg = teacher.config
    same = {
        "window": t_cfg.window == cfg.window,
        "vae": t_cfg.vae == cfg.vae,
        "style": t_cfg.style == cfg.style,
        "diffusion schedule": (t_cfg.diffusion.train_steps, t_cfg.diffusion.beta_start, t_cfg.diffusion.beta_end)
        == (cfg.diffusion.train_steps, cfg.diffusion.beta_start, cfg.diffusion.beta_end),
        "denoiser width": t_cfg.denoiser.d_model == cfg.denoiser.d_model,
    }
    differ = [what for what, ok in same.items() if not ok]
    if differ:
        raise TrainingError(f"distill: the teacher {teacher.path} differs from this configuration in its "
                            f"{', '.join(differ)}")  # fmt: skip
    if t_cfg.denoiser.guidance_input:
        raise TrainingError(f"distill: the teacher {teacher.path} is itself a guidance-input model")
    return teacher


def _layer_map(chosen: list[int], student_count: int, teacher_count: int, what: str) -> list[int]:
    """Teacher layer index of each student layer: ``chosen`` ([] = the first ``student_count``)."""
    mapping = chosen or list(range(student_count))
    if len(mapping) != student_count or any(not 0 <= i < teacher_count for i in mapping):
        raise TrainingError(f"distill: {what} {mapping} must name {student_count} of the teacher's {teacher_count} "
                            f"(0-based)")  # fmt: skip
    return mapping


def initialise_student(student: MCMLDM, teacher: MCMLDM, cfg: ModelConfig, teacher_cfg: ModelConfig) -> list[str]:
    """Copy the teacher's weights into the student where names (after the block/layer choice) and shapes match;
    returns the student keys left at their own initialisation."""
    blocks = _layer_map(cfg.distill.teacher_blocks, cfg.denoiser.blocks, teacher_cfg.denoiser.blocks, "teacher_blocks")
    layers = _layer_map(cfg.distill.teacher_content_layers, cfg.denoiser.content_layers,
                        teacher_cfg.denoiser.content_layers, "teacher_content_layers")  # fmt: skip
    source = teacher.state_dict()
    state = student.state_dict()
    kept = []
    for key in state:
        teacher_key = _BLOCK_KEY.sub(lambda m: f"denoiser.blocks.{blocks[int(m.group(1))]}.", key)
        teacher_key = _CONTENT_LAYER_KEY.sub(
            lambda m: f"content_encoder.transformer.layers.{layers[int(m.group(1))]}.", teacher_key
        )
        if teacher_key in source and source[teacher_key].shape == state[key].shape:
            state[key] = source[teacher_key].clone()
        else:
            kept.append(key)
    student.load_state_dict(state)
    return kept


def sample_guidance(batch: int, guidance_max: float, generator: torch.Generator, device: torch.device) -> Tensor:
    """Guidance scales (B,): uniform in [0, guidance_max], with the anchor shares at exactly 1 and 0."""
    w = torch.rand(batch, generator=generator, device=device) * guidance_max
    anchor = torch.rand(batch, generator=generator, device=device)
    w = torch.where(anchor < GUIDANCE_ONE_SHARE, torch.ones_like(w), w)
    return torch.where((anchor >= GUIDANCE_ONE_SHARE) & (anchor < GUIDANCE_ONE_SHARE + GUIDANCE_ZERO_SHARE),
                       torch.zeros_like(w), w)  # fmt: skip


class DistillStage(LDMStage):
    name = "distill"

    def __init__(self, cfg: ModelConfig, train: ClipWindows, val: ClipWindows, normalizer: Normalizer,
                 device: torch.device):  # fmt: skip
        if not cfg.denoiser.guidance_input:
            raise TrainingError("distill: the student's configuration needs guidance_input = true in [denoiser]")
        self.teacher_folder = load_teacher(cfg)
        stats = self.teacher_folder.normalizer
        if not (np.allclose(stats.mean, normalizer.mean) and np.allclose(stats.std, normalizer.std)):
            raise TrainingError(
                f"distill: the data set's statistics differ from the teacher's "
                f"({self.teacher_folder.path}); use the data set the teacher was trained on"
            )
        self.cfg, self.train, self.device = cfg, train, device
        self.batch_size = cfg.train_distill.batch_size
        folder, t_cfg = self.teacher_folder, self.teacher_folder.config
        self.vae = frozen(MotionVAE(cfg.vae, window=cfg.window), folder.weight_path(VAE_WEIGHTS_FILE), device)
        self.style_encoder = frozen(StyleEncoder(cfg.style, window=cfg.window),
                                     folder.weight_path(STYLE_WEIGHTS_FILE), device)  # fmt: skip
        self.teacher = frozen(MCMLDM(t_cfg), folder.weight_path(LDM_WEIGHTS_FILE), device)
        self.model = MCMLDM(cfg).to(device)
        self.fresh_keys = initialise_student(self.model, self.teacher, cfg, t_cfg)
        if self.model.trajectory_encoder is not None:
            for p in self.model.trajectory_encoder.parameters():
                p.requires_grad_(False)
        d = cfg.diffusion
        alphas = scaled_linear_alphas_cumprod(d.train_steps, d.beta_start, d.beta_end)
        self.alphas_cumprod = torch.tensor(alphas, dtype=torch.float32, device=device)
        self.val_batches = self._validation_batches(val)

    def _inputs(self, content: np.ndarray, style: np.ndarray, target: np.ndarray, generator: torch.Generator
                ) -> dict[str, Tensor]:  # fmt: skip
        """The ``ldm`` stage's inputs plus w (B,), the trajectory embedding and the teacher's guided noise."""
        batch = super()._inputs(content, style, target, generator)
        w = sample_guidance(len(batch["z_t"]), self.cfg.distill.guidance_max, generator, self.device)
        with torch.no_grad():
            trajectory_emb = self.teacher.encode_trajectory(batch["trajectory"])  # (B, D)
            t_emb = self.teacher.t_embedder(batch["t"])
            content_tokens = self.teacher.content_encoder(batch["z_content"], t_emb)

            def doubled(x: Tensor) -> Tensor:
                return torch.cat([x, x])

            eps = self.teacher.denoiser(doubled(batch["z_t"]), doubled(content_tokens), doubled(t_emb),
                                        torch.cat([batch["style"], torch.zeros_like(batch["style"])]),
                                        doubled(trajectory_emb))  # fmt: skip
            cond, uncond = eps.chunk(2)
            guided = w[:, None, None] * cond + (1.0 - w[:, None, None]) * uncond  # (B, N, L)
        return {**batch, "guidance": w, "trajectory_emb": trajectory_emb, "guided": guided}

    def _row_losses(self, batch: dict[str, Tensor], paired: Tensor) -> Tensor:
        """Each row's MSE to its target: the teacher's guided noise, or for self-reconstruction rows with
        ``distill.self_target = "data"`` the noise that made z_t."""
        eps = self.model.predict_noise(batch["z_t"], batch["t"], batch["z_content"], batch["style"],
                                       batch["trajectory_emb"], batch["guidance"])  # fmt: skip
        target = batch["guided"]
        if self.cfg.distill.self_target == "data":
            target = torch.where(paired[:, None, None], target, batch["noise"])
        return (eps - target).pow(2).mean(dim=(1, 2))  # (B,)

    def _losses(self, batch: dict[str, Tensor], paired: Tensor) -> tuple[Tensor, dict[str, float]]:
        per_row = self._row_losses(batch, paired)
        rows, w = per_row.detach(), batch["guidance"]
        masks = (("paired", paired), ("self", ~paired), ("w1", w == 1.0), ("w_high", w >= HIGH_GUIDANCE))
        return per_row.mean(), {f"{kind}_loss": float(rows[mask].mean()) for kind, mask in masks if mask.any()}

    def finish(self, run: RunFolder) -> dict[str, Any]:
        """Make the run folder a model folder: the best student as ldm.safetensors, the teacher's other files."""
        save_weights(self.model, run.weights("ldm"))
        assert self.teacher_folder.path is not None
        for name in (VAE_WEIGHTS_FILE, STYLE_WEIGHTS_FILE, STYLE_PRESETS_FILE):
            source = self.teacher_folder.path / name
            if source.is_file():
                write_atomically(run.path / name, lambda tmp, source=source: shutil.copyfile(source, tmp))
        return {"teacher": str(self.teacher_folder.path), "fresh_keys": self.fresh_keys}
