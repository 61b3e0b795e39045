"""The `Backend` protocol (the five network calls the transfer pipeline needs, numpy in and numpy out), shared by
its implementations (:mod:`.onnx_backend`, :mod:`.torch_backend`); :mod:`.loading` picks one for a model folder.

Shapes: B = batch, W = ``config.window`` feature rows, N = ``config.latent_tokens``, L = ``config.vae.latent_dim``,
E = ``config.style.embed_dim``, D = the trajectory embedding width (backend-specific). Features are *normalised*
263-dim rows; every array is float32 except the timesteps (int64). A backend holds no random state: all noise is
drawn by the caller in numpy, so the same seed gives the same result on every backend.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np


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
