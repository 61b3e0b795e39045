"""Model and training configurations: dataclasses, read from and written to TOML.

The named configurations live in ``mcm_ldm_core/configs/<name>.toml`` (``default``: the model we ship, trainable on
a 2-core CPU; ``paper``: the published sizes; ``tiny``: a toy for tests). Every checkpoint and exported model
stores its full configuration, so inference never needs these files or the data set.
"""

from __future__ import annotations

import tomllib
from dataclasses import asdict, dataclass, field, fields, is_dataclass
from pathlib import Path
from typing import Any, TypeVar

CONFIG_DIR = Path(__file__).resolve().parent / "configs"

T = TypeVar("T")


class ConfigError(ValueError):
    """A configuration file is missing, malformed, or names unknown keys."""


@dataclass
class VAEConfig:
    """Motion VAE: features (B, T, 263) -> latent tokens (B, N, latent_dim) -> features.

    ``downsample`` is the temporal stride of the convolutional front end (1: one token per frame). With
    ``latent_tokens > 0`` the latent is that many learned query tokens (MLD/paper); with 0 it is one token per
    downsampled frame (``window // downsample`` tokens), which keeps time aligned.
    """

    feature_dim: int = 263
    d_model: int = 256
    heads: int = 4
    ff_dim: int = 1024
    encoder_layers: int = 9
    decoder_layers: int = 9
    latent_dim: int = 256
    latent_tokens: int = 7
    downsample: int = 1
    dropout: float = 0.1


@dataclass
class StyleEncoderConfig:
    """Style extractor (MotionCLIP-like): features (B, T, 263) -> unit style embedding (B, embed_dim)."""

    feature_dim: int = 263
    d_model: int = 512
    heads: int = 8
    ff_dim: int = 1024
    layers: int = 9
    embed_dim: int = 512
    downsample: int = 1
    dropout: float = 0.1


@dataclass
class DenoiserConfig:
    """Content encoder (StyleRemover), trajectory encoder and the multi-condition DiT denoiser."""

    d_model: int = 256
    heads: int = 4
    mlp_ratio: float = 4.0
    blocks: int = 9
    content_layers: int = 2  # StyleRemover transformer layers
    content_tokens: int = 6  # latent tokens -> this many content tokens
    trajectory_layers: int = 2
    dropout: float = 0.1
    # Ablation switches (both true in every shipped model):
    style_remover: bool = True  # false: content tokens from the raw content latent (no InstanceNorm, no transformer)
    trajectory_condition: bool = True  # false: no trajectory encoder; the MLP branches see the timestep only
    # true (a guidance-distilled student): the denoiser takes the guidance scale w as an input and predicts the
    # guided noise in one pass; sampling then makes one call per step instead of the two halves of CFG.
    guidance_input: bool = False


@dataclass
class DiffusionConfig:
    train_steps: int = 1000
    beta_start: float = 0.00085
    beta_end: float = 0.012
    sample_steps: int = 50  # the default DDIM steps of a transfer (mcm_ldm_core.options)
    guidance: float = 2.5  # the default guidance scale of a transfer
    strength: float = 1.0  # the default edit strength of a transfer (1: from pure noise)
    start: str = "noise"  # how a transfer reaches its first step (mcm_ldm_core.options.STARTS)
    detail: float = 0.0  # the default share of the content's detail the VAE misses that a transfer puts back
    style_dropout: float = 0.25  # probability of the null (zero) style in training


SELF_TARGETS = ("teacher", "data")  # distill.self_target


@dataclass
class DistillConfig:
    """Guidance distillation (Meng et al. 2023, stage 1): a student with ``guidance_input`` learns the teacher's
    guided noise w * eps(cond) + (1 - w) * eps(uncond) for w drawn in [0, ``guidance_max``].

    The teacher is a model folder (``"default"``: the shipped model) with the same VAE, style encoder, window and
    diffusion; its VAE and style encoder are used frozen. The student's blocks start as copies of the teacher
    blocks ``teacher_blocks`` (in order), its content-encoder layers as copies of ``teacher_content_layers``; the
    rest of the student (timestep embedder, trajectory encoder, projections, final layer) copies the teacher where
    shapes match. The trajectory encoder stays frozen.

    ``self_target``: what the self-reconstruction rows (content, style and target one clip's window) learn.
    ``"teacher"``: the teacher's guided noise, as the paired rows. ``"data"``: the noise that made z_t, at every w,
    as in the teacher's own training: a clip styled with its own style comes back as itself at any guidance,
    instead of the teacher's errors on it amplified by w.
    """

    teacher: str = "default"
    teacher_blocks: list[int] = field(default_factory=list)
    teacher_content_layers: list[int] = field(default_factory=list)
    guidance_max: float = 6.0
    self_target: str = "teacher"

    def __post_init__(self) -> None:
        if self.self_target not in SELF_TARGETS:
            raise ConfigError(f"distill.self_target must be one of {', '.join(SELF_TARGETS)}, got {self.self_target!r}")


@dataclass
class TrainConfig:
    """One training stage's optimisation settings."""

    batch_size: int = 128
    lr: float = 1e-4
    weight_decay: float = 0.0
    max_minutes: float = 60.0
    max_steps: int = 1_000_000
    val_every_steps: int = 500
    checkpoint_minutes: float = 5.0
    warmup_steps: int = 200
    # > 0: an exponential moving average of the weights (this decay per step) is what is validated and exported.
    ema_decay: float = 0.0


@dataclass
class ModelConfig:
    """Everything that defines a model, plus the training settings of each stage."""

    name: str = "default"
    window: int = 196  # training clip length in frames at 20 fps (feature rows)
    # How rigs are put onto SMPL-22 for this model (retarget.canonical.SKELETONS): "canonical" (rotations relative
    # to each rig's rest pose, onto SMPL-22's canonical rest skeleton), or "legacy" (each rig's bone directions;
    # the models trained before the canonical skeleton, whose config.toml has no such key).
    skeleton: str = "legacy"
    vae: VAEConfig = field(default_factory=VAEConfig)
    style: StyleEncoderConfig = field(default_factory=StyleEncoderConfig)
    denoiser: DenoiserConfig = field(default_factory=DenoiserConfig)
    diffusion: DiffusionConfig = field(default_factory=DiffusionConfig)
    train_vae: TrainConfig = field(default_factory=TrainConfig)
    train_style: TrainConfig = field(default_factory=TrainConfig)
    train_ldm: TrainConfig = field(default_factory=TrainConfig)
    distill: DistillConfig = field(default_factory=DistillConfig)
    train_distill: TrainConfig = field(default_factory=TrainConfig)
    paired_fraction: float = 0.5  # share of LDM batches paired through the labels (DESIGN.md §4)

    def __post_init__(self) -> None:
        check_skeleton_name(self.skeleton)

    @property
    def latent_tokens(self) -> int:
        """Number of latent tokens for a window of ``window`` frames."""
        if self.vae.latent_tokens > 0:
            return self.vae.latent_tokens
        return self.window // self.vae.downsample

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def to_toml(self) -> str:
        return _to_toml(self.to_dict())


def check_skeleton_name(skeleton: str) -> None:
    """`ConfigError` unless ``skeleton`` names a retargeting convention (``retarget.canonical.SKELETONS``)."""
    from retarget.canonical import SKELETONS

    if skeleton not in SKELETONS:
        raise ConfigError(f"skeleton must be one of {', '.join(SKELETONS)}, got {skeleton!r}")


def _build(cls: type[T], data: dict[str, Any], where: str) -> T:
    """A dataclass from a dict, recursively; unknown keys are an error (no silent typos)."""
    known = {f.name: f for f in fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - set(known))
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {', '.join(unknown)}; known: {', '.join(known)}")
    kwargs = {}
    for name, value in data.items():
        default = known[name].default_factory() if callable(known[name].default_factory) else None  # type: ignore[misc]
        if is_dataclass(default):
            if not isinstance(value, dict):
                raise ConfigError(f"{where}: [{name}] must be a table")
            kwargs[name] = _build(type(default), value, f"{where}.{name}")
        else:
            kwargs[name] = value
    return cls(**kwargs)


def model_config_from_dict(data: dict[str, Any], where: str = "config") -> ModelConfig:
    return _build(ModelConfig, data, where)


def load_config(name_or_path: str | Path) -> ModelConfig:
    """A named configuration (``default``, ``paper``, ``tiny``) or a TOML file."""
    path = Path(name_or_path)
    if not path.suffix:
        path = CONFIG_DIR / f"{name_or_path}.toml"
    if not path.exists():
        names = ", ".join(sorted(p.stem for p in CONFIG_DIR.glob("*.toml")))
        raise ConfigError(f"no configuration {name_or_path!r} (named ones: {names}; or give a .toml file)")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as error:
        raise ConfigError(f"{path}: {error}") from None
    return model_config_from_dict(data, str(path))


def _to_toml(data: dict[str, Any]) -> str:
    """A flat-or-one-level-nested dict as TOML (all our configs need)."""
    lines = [f"{k} = {_toml_value(v)}" for k, v in data.items() if not isinstance(v, dict)]
    for key, table in data.items():
        if isinstance(table, dict):
            lines += ["", f"[{key}]"] + [f"{k} = {_toml_value(v)}" for k, v in table.items()]
    return "\n".join(lines) + "\n"


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise ConfigError(f"cannot write {value!r} to TOML")
