"""Model folders: where the shipped model lives, what a model folder holds, and the error when it is absent.

A *model folder* (the shipped ``mcm_ldm_core/models/default/``, or a training run folder ``runs/NAME/``) holds:

===========================  ===============================================================================
``config.toml``              the full :class:`~mcm_ldm_core.config.ModelConfig`
``stats.npz``                the data set's feature :class:`~mcm_ldm_core.motion.Normalizer` (``mean``, ``std``)
``vae.safetensors``          MotionVAE weights
``style.safetensors``        StyleEncoder weights
``ldm.safetensors``          MCMLDM weights
``style_presets.npz``        optional: style name -> mean unit style embedding ``(E,)`` over the training set
``*.onnx``                   optional: the ONNX graphs (``mcm-ldm export onnx``)
``MANIFEST.json``            written by the export: size and sha256 of every other file (see below)
``MODEL_CARD.md``            optional documentation, not in the manifest
===========================  ===============================================================================

*Integrity*: ``mcm-ldm export model`` and ``mcm-ldm export onnx`` write ``MANIFEST.json`` (:func:`write_manifest`)
after every change to the folder: ``{"format": 1, "files": {name: {"size": bytes, "sha256": hex}}, "files_sha256":
...}`` for every file of the folder except the manifest itself, ``MODEL_CARD.md`` and hidden files (the
documentation can be edited without re-exporting, and no backend reads it). :meth:`ModelFolder.load` checks it
(:func:`verify_model_folder`): every listed file must exist with its size (checked on every load) and its sha256
(computed once per file per process, cached by resolved path, size and mtime). A missing, resized or altered file
-- or a damaged manifest -- is a `ModelIntegrityError` that names the file and how to restore it. A file the
manifest does not list gets one `UnverifiedModelWarning` per folder per process (it is not checked, e.g. notes
someone put there, or a graph written by hand); so does a folder without a manifest (one exported before
manifests existed, or a training run folder ``runs/NAME/``), which still loads. The shipped folders
(``models/default``, ``models/eval``) must have theirs.
"""

from __future__ import annotations

import hashlib
import json
import os
import tomllib
import warnings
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
MANIFEST_FILE = "MANIFEST.json"
MODEL_CARD_FILE = "MODEL_CARD.md"
MANIFEST_FORMAT = 1
#: Files of a model folder that the manifest does not list.
UNLISTED_FILES = (MANIFEST_FILE, MODEL_CARD_FILE)


class ModelNotFoundError(FileNotFoundError):
    """No trained model at the expected place, or one of its files is missing or unreadable (the message names it)."""


class ModelIntegrityError(ModelNotFoundError):
    """A model file differs from the folder's manifest (missing, resized, altered), or the manifest is damaged."""


TRAINING_RUN_FILE = "run.json"  # marks a training run folder (training.loop.RUN_FILE), which has no manifest


class UnverifiedModelWarning(UserWarning):
    """A model folder without a manifest, or with files its manifest does not list: those files are not checked."""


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
    def load(cls, path: str | Path | None = None, *, verify: bool = True, warn_unverified: bool = True) -> ModelFolder:
        """Read the folder ``path`` (default: the shipped model); `ModelNotFoundError` names a missing/broken file.

        Every file is first checked against the folder's manifest (:func:`verify_model_folder`; a mismatch is a
        `ModelIntegrityError`). ``warn_unverified=False`` silences the `UnverifiedModelWarning` (a folder without a
        manifest, unlisted files: for an export, which rewrites the manifest); ``verify=False`` skips the check
        (the source of ``export model``: a training run folder, which training rewrites without a manifest).
        Weight files are not opened here (a backend does that, see :meth:`weight_path`).
        """
        folder = Path(path) if path is not None else find_default_model()
        if not folder.is_dir():
            raise ModelNotFoundError(f"{folder}: no such model folder")
        if verify:
            verify_model_folder(folder, warn=warn_unverified)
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
    # Refuse broken configuration, statistics or presets before writing anything. A run folder's manifest (if it
    # was once an export target) is not checked: training rewrites its files without one.
    ModelFolder.load(source, verify=False)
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
    written.append(write_manifest(target))
    return written


# ----------------------------------------------------------------------------------------------------------------
# Manifest: the size and sha256 of every file of a model folder, written by the export, checked on load

_HASH_CACHE: dict[tuple[str, int, int], str] = {}  # (resolved path, size, mtime_ns) -> sha256 hex
_WARNED: set[tuple[str, str]] = set()  # (resolved folder, what) already warned about in this process


def _hash_file(path: Path) -> str:
    """The sha256 of a file's bytes (hex); uncached, see `file_sha256`."""
    with path.open("rb") as file:
        return hashlib.file_digest(file, "sha256").hexdigest()


def file_sha256(path: str | Path, stat: os.stat_result | None = None) -> str:
    """The sha256 (hex) of ``path``, computed once per process per (resolved path, size, mtime_ns)."""
    path = Path(path)
    stat = stat if stat is not None else path.stat()
    key = (str(path.resolve()), stat.st_size, stat.st_mtime_ns)
    digest = _HASH_CACHE.get(key)
    if digest is None:
        digest = _HASH_CACHE[key] = _hash_file(path)
    return digest


def _files_digest(files: Mapping[str, object]) -> str:
    """The manifest's own check: sha256 of its file table in canonical JSON."""
    return hashlib.sha256(json.dumps(files, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def _folder_files(folder: Path) -> list[str]:
    """The names of the files a manifest of ``folder`` lists: regular, not hidden, not in `UNLISTED_FILES`."""
    return sorted(
        entry.name
        for entry in os.scandir(folder)
        if entry.is_file(follow_symlinks=True) and not entry.name.startswith(".") and entry.name not in UNLISTED_FILES
    )


def write_manifest(folder: str | Path) -> Path:
    """Write ``folder/MANIFEST.json`` (atomically) for the files now in ``folder``; returns its path.

    Call it after any change to a model folder's files (the exports do).
    """
    folder = Path(folder)
    files = {}
    for name in _folder_files(folder):
        stat = (folder / name).stat()
        files[name] = {"size": stat.st_size, "sha256": file_sha256(folder / name, stat)}
    text = json.dumps({"format": MANIFEST_FORMAT, "files": files, "files_sha256": _files_digest(files)}, indent=2)
    path = folder / MANIFEST_FILE
    write_atomically(path, lambda tmp: tmp.write_text(text + "\n", encoding="utf-8"))
    return path


def _is_shipped(folder: Path) -> bool:
    return folder.resolve().parent == MODELS_DIR.resolve()


def _restore_hint(folder: Path, name: str) -> str:
    if _is_shipped(folder):
        return "reinstall the package (pip install --force-reinstall mcm-ldm, or reinstall the Blender extension)"
    if name.endswith(".onnx"):
        return f"re-export the graphs with `mcm-ldm export onnx --model {folder}`"
    return (
        f"re-export the model with `mcm-ldm export model --run RUN --out {folder}` "
        f"(and `mcm-ldm export onnx --model {folder}` if it had ONNX graphs)"
    )


def _warn_once(folder: Path, what: str, message: str) -> None:
    key = (str(folder.resolve()), what)
    if key not in _WARNED:
        _WARNED.add(key)
        warnings.warn(message, UnverifiedModelWarning, stacklevel=4)


def _read_manifest(folder: Path) -> dict[str, dict[str, object]]:
    path = folder / MANIFEST_FILE

    def damaged(reason: str) -> ModelIntegrityError:
        return ModelIntegrityError(f"{path}: damaged manifest ({reason}); {_restore_hint(folder, MANIFEST_FILE)}")

    try:
        manifest = json.loads(path.read_bytes().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as error:
        raise damaged(" ".join(str(error).split())[:120]) from None
    except OSError as error:
        raise ModelNotFoundError(f"{path}: unreadable manifest ({error.strerror or error})") from None
    if not isinstance(manifest, dict) or manifest.get("format") != MANIFEST_FORMAT:
        raise damaged(f'expected a JSON object with "format": {MANIFEST_FORMAT}')
    files = manifest.get("files")
    if not isinstance(files, dict) or manifest.get("files_sha256") != _files_digest(files):
        raise damaged("its checksum does not match its file table")
    for name, entry in files.items():
        ok_name = isinstance(name, str) and name not in ("", ".", "..") and "/" not in name and "\\" not in name
        ok_entry = isinstance(entry, dict) and type(entry.get("size")) is int and isinstance(entry.get("sha256"), str)
        if not (ok_name and ok_entry):
            raise damaged(f"bad entry {str(name)[:60]!r}")
    return files


def verify_model_folder(folder: str | Path, *, warn: bool = True) -> bool:
    """Check the files of ``folder`` against its ``MANIFEST.json``; True when it has one (and all match).

    Sizes are compared on every call, contents (sha256) once per file per process (`file_sha256`). Raises
    `ModelIntegrityError` naming the first missing, resized or altered file (or the damaged manifest) and how to
    restore it. Without a manifest: False and (with ``warn``) one `UnverifiedModelWarning` per folder per
    process -- except for the shipped folders, whose manifest missing is an error. Files the manifest does not
    list (other than ``MODEL_CARD.md`` and hidden files) get one warning per folder per process (with ``warn``).
    """
    folder = Path(folder)
    if not (folder / MANIFEST_FILE).is_file():
        if _is_shipped(folder):
            raise ModelIntegrityError(
                f"{folder / MANIFEST_FILE}: missing, so the shipped model cannot be checked; "
                f"{_restore_hint(folder, MANIFEST_FILE)}"
            )
        if warn and not (folder / TRAINING_RUN_FILE).is_file():  # a training run changes as it trains: not checked
            _warn_once(
                folder,
                "no manifest",
                f"{folder}: no {MANIFEST_FILE} (a model folder exported before manifests existed, or a training "
                f"run), so its files are not checked for damage; `mcm-ldm export model` writes one",
            )
        return False
    files = _read_manifest(folder)
    for name, entry in sorted(files.items()):
        path = folder / name
        try:
            stat = path.stat()
        except FileNotFoundError:
            raise ModelIntegrityError(
                f"{path}: missing (listed in {MANIFEST_FILE}); {_restore_hint(folder, name)}"
            ) from None
        except OSError as error:
            raise ModelNotFoundError(f"{path}: unreadable ({error.strerror or error})") from None
        if stat.st_size != entry["size"]:
            raise ModelIntegrityError(
                f"{path}: damaged ({stat.st_size} bytes, {MANIFEST_FILE} says {entry['size']}: truncated or "
                f"replaced); {_restore_hint(folder, name)}"
            )
    for name, entry in sorted(files.items()):
        path = folder / name
        try:
            digest = file_sha256(path)
        except OSError as error:
            raise ModelNotFoundError(f"{path}: unreadable ({error.strerror or error})") from None
        if digest != entry["sha256"]:
            raise ModelIntegrityError(
                f"{path}: damaged (its sha256 differs from {MANIFEST_FILE}: the file was altered after the "
                f"export); {_restore_hint(folder, name)}"
            )
    unlisted = sorted(set(_folder_files(folder)) - set(files))
    if unlisted and warn:
        _warn_once(
            folder,
            "unlisted " + ",".join(unlisted),
            f"{folder}: {', '.join(unlisted)} not in {MANIFEST_FILE}, so not checked for damage "
            f"(re-export to include them, or remove them)",
        )
    return True
