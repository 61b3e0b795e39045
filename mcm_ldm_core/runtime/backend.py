"""The `Backend` protocol (the five network calls the transfer pipeline needs, numpy in and numpy out) and
`load_backend`, which picks torch or onnxruntime for a model folder.

Shapes: B = batch, W = ``config.window`` feature rows, N = ``config.latent_tokens``, L = ``config.vae.latent_dim``,
E = ``config.style.embed_dim``, D = the trajectory embedding width (backend-specific). Features are *normalised*
263-dim rows; every array is float32 except the timesteps (int64). A backend holds no random state: all noise is
drawn by the caller in numpy, so the same seed gives the same result on every backend.
"""

from __future__ import annotations

import ctypes.util
import sys
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from ..model_files import ModelFolder
from ..options import BACKENDS, DEVICES, PRECISIONS, OptionsError, check_threads


class BackendError(RuntimeError):
    """A backend cannot run here (its runtime is not installed, or the requested device is unavailable)."""


@runtime_checkable
class Backend(Protocol):
    name: str
    threads: int | None  # CPU threads the backend computes with (None on a GPU)
    precision: str  # "float32", or "int8" (the ONNX backend's quantized sampling graphs)

    def encode_motion(self, feats: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """VAE encoder: features (B, W, 263) -> mu, logvar (B, N, L)."""
        ...

    def decode_latent(self, z: np.ndarray) -> np.ndarray:
        """VAE decoder: latent (B, N, L) -> features (B, W, 263)."""
        ...

    def embed_style(self, feats: np.ndarray) -> np.ndarray:
        """Style encoder: features (B, W, 263) -> unit style embeddings (B, E)."""
        ...

    def encode_trajectory(self, trajectory: np.ndarray) -> np.ndarray:
        """Trajectory encoder: root dims 0..2 (B, W, 3) -> trajectory embeddings (B, D)."""
        ...

    def predict_noise(
        self,
        z_t: np.ndarray,
        t: np.ndarray,
        z_content: np.ndarray,
        style: np.ndarray,
        trajectory_emb: np.ndarray,
        guidance: np.ndarray | None = None,
        *,
        shared_halves: bool = False,
    ) -> np.ndarray:
        """Denoiser: z_t (B, N, L), t (B,) int64, z_content (B, N, L), style (B, E), trajectory_emb (B, D) -> eps.

        ``guidance`` (B,) float32: the guidance scales w, given exactly when the model has
        ``denoiser.guidance_input`` (a guidance-distilled student; eps is then the guided noise); a ValueError
        when given to a model without it or left out for one with it. ``shared_halves``: the caller's promise that
        the batch is two halves (the conditional and the null-style rows of classifier-free guidance) with the
        same z_content, t and trajectory_emb, so a backend may compute what depends on those once."""
        ...


def check_guidance_argument(guidance_input: bool, guidance: np.ndarray | None) -> None:
    """The ValueError of `Backend.predict_noise` when ``guidance`` is given to the wrong kind of model."""
    if guidance_input and guidance is None:
        raise ValueError("this model takes the guidance scale as an input (guidance_input): pass guidance")
    if not guidance_input and guidance is not None:
        raise ValueError("this model has no guidance input: combine its conditional and null-style predictions")


def cuda_driver_present() -> bool:
    """Whether an NVIDIA driver is installed (so a CUDA GPU can be there), found without importing torch: the
    kernel driver on Linux, ``nvcuda.dll`` on Windows; never on macOS."""
    if sys.platform == "darwin":
        return False
    if sys.platform.startswith("linux"):
        return Path("/proc/driver/nvidia/version").exists() or any(Path("/dev").glob("nvidia[0-9]*"))
    if sys.platform == "win32":
        return ctypes.util.find_library("nvcuda") is not None
    return True  # another platform: let torch say


def _torch_sees_cuda() -> bool:
    """Whether torch imports here and sees a CUDA GPU (False without torch, and without importing torch when no
    NVIDIA driver is installed: importing torch costs seconds)."""
    if not cuda_driver_present():
        return False
    try:
        import torch
    except (ImportError, OSError):  # OSError: a torch build whose CUDA libraries are missing
        return False
    return bool(torch.cuda.is_available())


def load_backend(model: ModelFolder | str | Path | None = None, backend: str = "auto", device: str = "auto",
                 threads: int | None = None, precision: str = "float32") -> Backend:  # fmt: skip
    """The backend for ``model`` (a `ModelFolder`, a model folder path, or None for the shipped model).

    ``backend``: ``"onnx"`` (onnxruntime, CPU only), ``"torch"``, or ``"auto"``: torch on CUDA when torch imports
    and sees a GPU, else ONNX on the CPU when the model folder has ONNX graphs, else torch on the CPU.
    ``device``: ``"auto"``, ``"cpu"`` or ``"cuda"`` (``"cuda"`` means torch). ``threads``: CPU threads (onnxruntime
    intra-op threads, or torch's thread count); None keeps the runtime's default. ``precision``: ``"float32"``, or
    ``"int8"``, which only the ONNX backend runs (``"auto"`` then means ONNX).
    Raises `ModelNotFoundError` for a missing or broken model, `BackendError` when it cannot run here.
    """
    if backend not in BACKENDS:
        raise BackendError(f"unknown backend {backend!r} (use {', '.join(BACKENDS)})")
    if device not in DEVICES:
        raise BackendError(f"unknown device {device!r} (use {', '.join(DEVICES)})")
    try:
        check_threads(threads)
    except OptionsError as error:
        raise BackendError(str(error)) from None
    if precision not in PRECISIONS:
        raise BackendError(f"unknown precision {precision!r} (use {', '.join(PRECISIONS)})")
    folder = model if isinstance(model, ModelFolder) else ModelFolder.load(model)
    if backend == "onnx" and device == "cuda":
        raise BackendError("the ONNX backend runs on the CPU only; use --backend torch for --device cuda")
    if precision == "int8":
        if backend == "torch" or device == "cuda":
            raise BackendError("int8 runs on the ONNX backend (CPU) only; use --precision float32 with torch or cuda")
        backend = "onnx"
    if backend == "auto":
        from .onnx_backend import has_onnx_files

        if device != "cpu" and _torch_sees_cuda():
            backend, device = "torch", "cuda"
        elif device == "cuda":
            raise BackendError("--device cuda was asked for, but torch is not installed or sees no CUDA GPU here")
        elif has_onnx_files(folder):
            backend = "onnx"
        else:
            backend, device = "torch", "cpu"
    if backend == "onnx":
        from .onnx_backend import OnnxBackend

        return OnnxBackend(folder, threads=threads, precision=precision)
    try:
        from .torch_backend import TorchBackend
    except BackendError as error:
        hint = "" if backend == "torch" else " (and this model folder has no ONNX graphs: run `mcm-ldm export onnx`)"
        raise BackendError(f"{error}{hint}") from None
    return TorchBackend(folder, device=device, threads=threads)
