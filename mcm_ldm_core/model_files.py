"""Model folders: where the shipped model lives, what a model folder holds, and the error when it is absent.

A *model folder* (the shipped ``mcm_ldm_core/models/default/``, or a training run folder ``runs/NAME/``) holds:

===========================  ===============================================================================
``config.toml``              the full :class:`~mcm_ldm_core.config.ModelConfig`
``stats.npz``                the data set's feature :class:`~mcm_ldm_core.motion.Normalizer` (``mean``, ``std``)
``vae.safetensors``          MotionVAE weights
``style.safetensors``        StyleEncoder weights
``ldm.safetensors``          MCMLDM weights
``style_presets.npz``        optional: style name -> mean unit style embedding ``(E,)`` over the training set
===========================  ===============================================================================
"""

from __future__ import annotations

import tomllib
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .config import ConfigError, ModelConfig, model_config_from_dict
from .files import write_atomically
from .motion import Normalizer

MODELS_DIR = Path(__file__).resolve().parent / "models"
DEFAULT_MODEL_DIR = MODELS_DIR / "default"

CONFIG_FILE = "config.toml"
STATS_FILE = "stats.npz"
VAE_WEIGHTS_FILE = "vae.safetensors"
STYLE_WEIGHTS_FILE = "style.safetensors"
LDM_WEIGHTS_FILE = "ldm.safetensors"
STYLE_PRESETS_FILE = "style_presets.npz"


class ModelNotFoundError(FileNotFoundError):
    """No trained model at the expected place, or one of its files is missing or unreadable (the message names it)."""


def find_default_model() -> Path:
    """The folder of the model that ships with the package; raises `ModelNotFoundError` when none does."""
    if not (DEFAULT_MODEL_DIR / CONFIG_FILE).exists():
        raise ModelNotFoundError(
            "no trained model is bundled with this installation yet "
            f"(expected {DEFAULT_MODEL_DIR}/{CONFIG_FILE}); train one with `mcm-ldm train` once it is available"
        )
    return DEFAULT_MODEL_DIR


@dataclass
class ModelFolder:
    """A model's configuration, feature normaliser and style presets, and where its weights are.

    ``path`` is None for a model assembled in memory (tests, fake backends): it has no weight files.
    ``style_presets``: name -> unit style embedding ``(E,)`` float32, ``E = config.style.embed_dim``.
    """

    path: Path | None
    config: ModelConfig
    normalizer: Normalizer
    style_presets: dict[str, np.ndarray] = field(default_factory=dict)

    @classmethod
    def load(cls, path: str | Path | None = None) -> ModelFolder:
        """Read the folder ``path`` (default: the shipped model); `ModelNotFoundError` names a missing/broken file.

        Weight files are not opened here (a backend does that, see :meth:`weight_path`).
        """
        folder = Path(path) if path is not None else find_default_model()
        if not folder.is_dir():
            raise ModelNotFoundError(f"{folder}: no such model folder")
        config = _read_config(folder / CONFIG_FILE)
        normalizer = _read_normalizer(folder / STATS_FILE)
        presets_path = folder / STYLE_PRESETS_FILE
        presets = load_style_presets(presets_path, config.style.embed_dim) if presets_path.exists() else {}
        return cls(path=folder, config=config, normalizer=normalizer, style_presets=presets)

    def weight_path(self, file_name: str) -> Path:
        """The path of one weight file of this folder (e.g. ``VAE_WEIGHTS_FILE``); `ModelNotFoundError` if absent."""
        if self.path is None:
            raise ModelNotFoundError(f"this model was assembled in memory and has no {file_name}")
        path = self.path / file_name
        if not path.is_file():
            raise ModelNotFoundError(f"{path}: model weights missing")
        return path


def _read_config(path: Path) -> ModelConfig:
    if not path.is_file():
        raise ModelNotFoundError(f"{path}: model configuration missing")
    try:
        return model_config_from_dict(tomllib.loads(path.read_text(encoding="utf-8")), str(path))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as error:
        raise ModelNotFoundError(f"{path}: unreadable model configuration ({error})") from None
    except (ConfigError, TypeError) as error:
        raise ModelNotFoundError(f"{path}: bad model configuration ({error})") from None


def _read_normalizer(path: Path) -> Normalizer:
    if not path.is_file():
        raise ModelNotFoundError(f"{path}: feature statistics missing")
    try:
        return Normalizer.load(path)
    except (OSError, ValueError, zipfile.BadZipFile) as error:
        raise ModelNotFoundError(f"{path}: unreadable feature statistics ({error})") from None


def save_style_presets(path: str | Path, presets: Mapping[str, np.ndarray]) -> None:
    """Write style presets (name -> embedding ``(E,)``) to ``path`` (``.npz``), each renormalised to unit length."""
    arrays = {}
    for name, embedding in presets.items():
        vector = np.asarray(embedding, dtype=np.float32).reshape(-1)
        arrays[name] = vector / max(float(np.linalg.norm(vector)), np.finfo(np.float32).tiny)
    np.savez(path, **arrays)


def load_style_presets(path: str | Path, embed_dim: int) -> dict[str, np.ndarray]:
    """Read the presets written by :func:`save_style_presets`; `ModelNotFoundError` when broken or of another size."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            presets = {name: np.asarray(data[name], dtype=np.float32) for name in sorted(data.files)}
    except (OSError, ValueError, zipfile.BadZipFile) as error:
        raise ModelNotFoundError(f"{path}: unreadable style presets ({error})") from None
    for name, vector in presets.items():
        if vector.shape != (embed_dim,) or not np.all(np.isfinite(vector)):
            raise ModelNotFoundError(
                f"{path}: style preset {name!r} must be {embed_dim} finite numbers, got shape {vector.shape}"
            )
    return presets


WEIGHT_FILES = (VAE_WEIGHTS_FILE, STYLE_WEIGHTS_FILE, LDM_WEIGHTS_FILE)
MODEL_FOLDER_FILES = (CONFIG_FILE, STATS_FILE, *WEIGHT_FILES, STYLE_PRESETS_FILE)


def pack_model_folder(source: str | Path, target: str | Path, *, half: bool = True) -> list[Path]:
    """Copy the model files of a run folder ``source`` into the model folder ``target`` (nothing else: no
    checkpoints or logs); with ``half`` the weights are stored as float16 (backends load them as float32).

    Returns the files written. Needs every file of a model folder in ``source``.
    """
    from safetensors.numpy import load_file, save_file  # numpy only: no torch needed

    source, target = Path(source), Path(target)
    missing = [name for name in MODEL_FOLDER_FILES if not (source / name).is_file()]
    if missing:
        raise ModelNotFoundError(f"{source}: not a complete model folder (missing {', '.join(missing)})")
    ModelFolder.load(source)  # refuse broken configuration, statistics or presets before writing anything
    target.mkdir(parents=True, exist_ok=True)
    written = []
    for name in MODEL_FOLDER_FILES:
        out = target / name
        if name in WEIGHT_FILES:
            tensors = load_file(str(source / name))
            if half:
                tensors = {k: v.astype(np.float16) if v.dtype == np.float32 else v for k, v in tensors.items()}
            write_atomically(out, lambda tmp, tensors=tensors: save_file(tensors, str(tmp)))
        else:
            write_atomically(out, lambda tmp, name=name: tmp.write_bytes((source / name).read_bytes()))
        written.append(out)
    return written
