"""The stage registry: every stage by name, built by `build_stage` (the ``mcm-ldm train`` sub-command's entry into
the stage modules, which never import this one)."""

from __future__ import annotations

from typing import Any

import torch

from ..motion import Normalizer
from ..windows import ClipWindows
from .distill import DistillStage
from .eval_stages import BaselineStage, ClassifierStage
from .loop import RunFolder, Stage
from .stages import LDMStage, StyleStage, VAEStage

STAGES = ("vae", "style", "ldm", "distill")  # distill (.distill): a one-pass student of a trained model
EVAL_STAGES = ("classifier", "baseline")  # the evaluation networks (.eval_stages), trained with an EvalConfig


def build_stage(name: str, cfg: Any, train: ClipWindows, val: ClipWindows, normalizer: Normalizer,
                run: RunFolder, device: torch.device) -> Stage:  # fmt: skip
    """The named stage on ``device``, its modules freshly initialised (the loop loads checkpoints); ``cfg`` is a
    ModelConfig, or an EvalConfig for the :data:`EVAL_STAGES`."""
    if name in EVAL_STAGES:
        return (ClassifierStage if name == "classifier" else BaselineStage)(cfg, train, val, device)
    if name == "vae":
        return VAEStage(cfg, train, val, normalizer, device)
    if name == "style":
        return StyleStage(cfg, train, val, device)
    if name == "ldm":
        return LDMStage(cfg, train, val, run, device)
    if name == "distill":
        return DistillStage(cfg, train, val, normalizer, device)
    raise ValueError(f"unknown stage {name!r}; known: {', '.join(STAGES + EVAL_STAGES)}")
