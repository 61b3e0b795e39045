"""The model and its backend, loaded once per (model folder, backend, threads) and shared by every transfer."""

from __future__ import annotations

import threading
from pathlib import Path

from mcm_ldm_core.model_files import ModelFolder
from mcm_ldm_core.pipeline import StyleTransferSession
from mcm_ldm_core.runtime import Backend, load_backend

# The add-on's backend choices (properties.BACKEND_ITEMS) -> (load_backend's backend, precision).
BACKEND_CHOICES = {
    "auto": ("auto", "float32"),
    "onnx": ("onnx", "float32"),
    "onnx_int8": ("onnx", "int8"),
    "torch": ("torch", "float32"),
}

_lock = threading.Lock()
_loaded: dict[tuple[str, str, int | None], tuple[ModelFolder, Backend]] = {}
_presets: dict[str, list[str]] = {}  # model folder -> its style preset names


def model_and_backend(model_dir: str, backend: str, threads: int | None) -> tuple[ModelFolder, Backend]:
    """The model folder (``""``: the shipped one) and a backend for it (a key of `BACKEND_CHOICES`).

    Raises `ModelNotFoundError` for a missing or broken model, `BackendError` when the backend cannot run here.
    """
    key = (model_dir, backend, threads)
    with _lock:
        if key not in _loaded:
            folder = ModelFolder.load(Path(model_dir) if model_dir else None)
            name, precision = BACKEND_CHOICES[backend]
            _loaded[key] = (folder, load_backend(folder, backend=name, device="auto", threads=threads,
                                                 precision=precision))  # fmt: skip
        return _loaded[key]


def new_session(model_dir: str, backend: str, threads: int | None) -> StyleTransferSession:
    """A fresh session (its own cached conditions) on the shared model and backend."""
    folder, runtime = model_and_backend(model_dir, backend, threads)
    return StyleTransferSession(folder, runtime)


def preset_names(model_dir: str = "") -> list[str]:
    """The style presets of a model folder (read once; no backend loaded); empty when the model is unreadable."""
    with _lock:
        if model_dir not in _presets:
            try:
                _presets[model_dir] = sorted(ModelFolder.load(Path(model_dir) if model_dir else None).style_presets)
            except (OSError, ValueError):
                return []
        return _presets[model_dir]


def forget() -> None:
    """Drop the loaded models (on unregister, or when the preferences change)."""
    with _lock:
        _loaded.clear()
        _presets.clear()
