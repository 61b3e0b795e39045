"""Configuration of the evaluation networks (classifiers and the AdaIN baseline), read from ``configs/eval.toml``.

An evaluation run folder (``runs/eval-v1/``) and the packaged ``mcm_ldm_core/models/eval/`` hold this
configuration as ``config.toml``, beside the data set's ``stats.npz``, ``classifier.safetensors`` and
``baseline.safetensors``.
"""

from __future__ import annotations

import tomllib
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from ..config import CONFIG_DIR, ConfigError, TrainConfig, _build, _to_toml, check_skeleton_name

EVAL_CONFIG_NAME = "eval"


@dataclass
class ClassifierConfig:
    """A temporal conv net over windows of joint-position features -> class logits (content or style).

    ``part``: the data set part whose clips train and validate it (its labels are the classes; 0: all parts).
    """

    channels: int = 96
    layers: int = 4  # conv layers; all but the first halve the time axis
    kernel: int = 5
    embed_dim: int = 64  # the penultimate layer: the embedding FMD is computed on
    dropout: float = 0.2
    part: int = 2


@dataclass
class BaselineConfig:
    """The 1D-conv + AdaIN baseline (Aberman et al. 2020): content encoder, style encoder, AdaIN decoder and a
    multi-head (one head per style) discriminator, all temporal conv nets over normalised features."""

    channels: int = 128
    style_dim: int = 128
    downsample_layers: int = 2  # each halves the time axis (content code: window / 4 frames)
    kernel: int = 5
    adversarial_weight: float = 0.1
    cycle_weight: float = 1.0
    triplet_weight: float = 0.3
    triplet_margin: float = 0.2


@dataclass
class EvalConfig:
    name: str = EVAL_CONFIG_NAME
    window: int = 64  # frames of every window (feature rows at 20 fps), as the shipped model
    skeleton: str = "legacy"  # the data set's retargeting convention (config.ModelConfig.skeleton)
    classifier: ClassifierConfig = field(default_factory=ClassifierConfig)
    baseline: BaselineConfig = field(default_factory=BaselineConfig)
    train_classifier: TrainConfig = field(default_factory=TrainConfig)
    train_baseline: TrainConfig = field(default_factory=TrainConfig)

    def __post_init__(self) -> None:
        check_skeleton_name(self.skeleton)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def to_toml(self) -> str:
        return _to_toml(self.to_dict())


def eval_config_from_dict(data: dict[str, Any], where: str = "config") -> EvalConfig:
    return _build(EvalConfig, data, where)


def load_eval_config(name_or_path: str | Path = EVAL_CONFIG_NAME) -> EvalConfig:
    """The named evaluation configuration (``eval``) or a TOML file."""
    path = Path(name_or_path)
    if not path.suffix:
        path = CONFIG_DIR / f"{name_or_path}.toml"
    if not path.exists():
        raise ConfigError(f"no evaluation configuration {name_or_path!r} (named: {EVAL_CONFIG_NAME}; or a .toml file)")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as error:
        raise ConfigError(f"{path}: {error}") from None
    return eval_config_from_dict(data, str(path))
