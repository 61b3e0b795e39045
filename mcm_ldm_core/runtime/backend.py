"""The `Backend` protocol: the five network calls the transfer pipeline needs, numpy in and numpy out.

Shapes: B = batch, W = ``config.window`` feature rows, N = ``config.latent_tokens``, L = ``config.vae.latent_dim``,
E = ``config.style.embed_dim``, D = the trajectory embedding width (backend-specific). Features are *normalised*
263-dim rows; every array is float32 except the timesteps (int64). A backend holds no random state: all noise is
drawn by the caller in numpy, so the same seed gives the same result on every backend.
"""

from __future__ import annotations

from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from ..model_files import ModelFolder

DEVICES = ("auto", "cpu", "cuda")


class BackendError(RuntimeError):
    """A backend cannot run here (its runtime is not installed, or the requested device is unavailable)."""


@runtime_checkable
class Backend(Protocol):
    name: str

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
        self, z_t: np.ndarray, t: np.ndarray, z_content: np.ndarray, style: np.ndarray, trajectory_emb: np.ndarray
    ) -> np.ndarray:
        """Denoiser: z_t (B, N, L), t (B,) int64, z_content (B, N, L), style (B, E), trajectory_emb (B, D) -> eps."""
        ...


def load_backend(model: ModelFolder | str | Path | None = None, device: str = "auto") -> Backend:
    """The backend for ``model`` (a `ModelFolder`, a model folder path, or None for the shipped model).

    ``device``: ``"auto"`` (CUDA when available, else CPU), ``"cpu"`` or ``"cuda"``. Only the torch backend exists
    for now. Raises `ModelNotFoundError` for a missing or broken model, `BackendError` when it cannot run here.
    """
    if device not in DEVICES:
        raise BackendError(f"unknown device {device!r} (use {', '.join(DEVICES)})")
    folder = model if isinstance(model, ModelFolder) else ModelFolder.load(model)
    from .torch_backend import TorchBackend

    return TorchBackend(folder, device=device)
