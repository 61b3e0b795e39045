"""The model and its backend, loaded once per (model folder, backend, threads) and shared by every transfer."""

from __future__ import annotations

import threading
from pathlib import Path

from mcm_ldm_core.config import ModelConfig
from mcm_ldm_core.model_files import ModelFolder, ModelNotFoundError
from mcm_ldm_core.options import SamplingOptions
from mcm_ldm_core.pipeline import StyleTransferSession
from mcm_ldm_core.runtime import Backend, load_backend

# The add-on's backend choices (properties.BACKEND_ITEMS) -> (SamplingOptions.backend, SamplingOptions.precision).
BACKEND_CHOICES = {
    "auto": ("auto", "float32"),
    "onnx": ("onnx", "float32"),
    "onnx_int8": ("onnx", "int8"),
    "torch": ("torch", "float32"),
}

_lock = threading.Lock()
_loaded: dict[tuple[str, str, str, int | None], tuple[ModelFolder, Backend]] = {}
_presets: dict[str, list[str]] = {}  # model folder -> its style preset names


def bundled_config() -> ModelConfig:
    """The shipped model's configuration (the configuration's own defaults when no model is bundled)."""
    try:
        return ModelFolder.load(None).config
    except (ModelNotFoundError, ValueError):
        return ModelConfig()


def bundled_defaults() -> SamplingOptions:
    """The shipped model's default options (what the properties are registered with)."""
    return SamplingOptions.defaults(bundled_config())


def backend_choice(options: SamplingOptions) -> str:
    """The key of `BACKEND_CHOICES` that ``options`` name."""
    return next(k for k, v in BACKEND_CHOICES.items() if v == (options.backend, options.precision))


def model_and_backend(model_dir: str, options: SamplingOptions) -> tuple[ModelFolder, Backend]:
    """The model folder (``""``: the shipped one) and a backend for it, as ``options`` ask (checked first).

    Raises `ModelNotFoundError` for a missing or broken model, `OptionsError` for options the model refuses,
    `BackendError` when the backend cannot run here.
    """
    key = (model_dir, options.backend, options.precision, options.threads)
    with _lock:
        if key not in _loaded:
            folder = ModelFolder.load(Path(model_dir) if model_dir else None)
            options.validate(folder.config)
            _loaded[key] = (folder, load_backend(folder, backend=options.backend, device=options.device,
                                                 threads=options.threads, precision=options.precision))  # fmt: skip
        folder, backend = _loaded[key]
    options.validate(folder.config)
    return folder, backend


def new_session(model_dir: str, options: SamplingOptions) -> StyleTransferSession:
    """A fresh session (its own cached conditions) on the shared model and backend, with ``options``."""
    folder, runtime = model_and_backend(model_dir, options)
    return StyleTransferSession(folder, runtime, options=options)


_warm_ups: dict[tuple[str, str, str, int | None], threading.Thread] = {}  # what is warmed up (or warming)


def warm_up_in_background(model_dir: str, options: SamplingOptions) -> threading.Thread | None:
    """Load the model and backend ``options`` name, and run one short transfer (2 steps), in a daemon thread, once per
    (model folder, backend, precision, threads): so the first Transfer Style pays neither for loading nor for
    first-call set-up. Not for the torch backend (importing torch takes seconds); ``auto`` never imports torch
    without an NVIDIA driver. Returns the thread (None when there is nothing to warm). Errors are left for the
    transfer itself to report."""
    if options.backend == "torch":
        return None
    key = (model_dir, options.backend, options.precision, options.threads)
    with _lock:
        if key in _warm_ups:
            return _warm_ups[key]
        thread = threading.Thread(target=_warm_up, args=(model_dir, options), name="mcm_ldm warm-up", daemon=True)
        _warm_ups[key] = thread
    thread.start()
    return thread


# The warm-up transfer's content length: as long as a typical action (four windows), so that onnxruntime has sized
# its buffers before the first click (measured, 300-frame action: the first click 0.07 s slower than the next ones
# on average instead of 0.13 s after a one-second warm-up, which took 0.04 s in its thread against 0.12 s).
WARM_UP_SECONDS = 10.0
WARM_UP_STEPS = 2


def _warm_up(model_dir: str, options: SamplingOptions) -> None:
    from mcm_ldm_core.demo_clip import demo_walk

    try:
        session = new_session(model_dir, options.replace(steps=WARM_UP_STEPS, strength=1.0))
        clip = demo_walk(duration_s=WARM_UP_SECONDS)
        session.prepare(clip, clip)  # a clip as the style, not a preset: every graph's session is created
        session.run()
    except Exception:  # noqa: BLE001 - a warm-up that fails leaves the error to the transfer that needs it
        return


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
        _warm_ups.clear()
