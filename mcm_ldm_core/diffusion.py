"""The noise process in numpy: DDPM's scaled-linear schedule, a DDIM sampler and its inversion, and classifier-free
guidance.

Notation (code name -> paper symbol):
- ``alphas_cumprod[t]`` -> alpha_bar_t, the signal fraction at training step t (0-based, 0 = least noise)
- ``eps`` -> epsilon_theta(z_t, t), the predicted noise
- ``z0`` -> the predicted clean latent f_theta(z_t, t)

The sampler only needs a callable ``eps_fn(z_t, t) -> eps``; the networks live behind it (torch or onnxruntime),
so the same seed gives the same noise and the same result on every backend.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .options import steps_to_run

EpsFn = Callable[[np.ndarray, int], np.ndarray]


def scaled_linear_alphas_cumprod(train_steps: int = 1000, beta_start: float = 0.00085,
                                 beta_end: float = 0.012) -> np.ndarray:  # fmt: skip
    """alpha_bar_t for t = 0..train_steps-1 of the scaled-linear schedule (betas linear in sqrt space)."""
    betas = np.linspace(beta_start**0.5, beta_end**0.5, train_steps, dtype=np.float64) ** 2
    return np.cumprod(1.0 - betas)


def add_noise(z0: np.ndarray, noise: np.ndarray, t: np.ndarray, alphas_cumprod: np.ndarray) -> np.ndarray:
    """z_t = sqrt(alpha_bar_t) z0 + sqrt(1 - alpha_bar_t) noise, with ``t`` (B,) per batch row."""
    a = alphas_cumprod[t].reshape((-1,) + (1,) * (z0.ndim - 1))
    return np.sqrt(a) * z0 + np.sqrt(1.0 - a) * noise


@dataclass
class DDIMScheduler:
    """Deterministic DDIM (eta = 0) over a subset of the training steps (the diffusers contract)."""

    alphas_cumprod: np.ndarray
    timesteps: np.ndarray | None = None

    def set_timesteps(self, num_steps: int) -> None:
        """Evenly spaced steps from most to least noisy ("leading" spacing, as in Stable Diffusion / MLD)."""
        train_steps = len(self.alphas_cumprod)
        if not 1 <= num_steps <= train_steps:
            raise ValueError(f"number of sampling steps must be in 1..{train_steps}, got {num_steps}")
        stride = train_steps // num_steps
        self.timesteps = (np.arange(num_steps) * stride)[::-1].astype(np.int64)

    def step(self, eps: np.ndarray, t: int, z_t: np.ndarray) -> np.ndarray:
        """z_{t_prev} from z_t and the predicted noise (returns the previous sample)."""
        if self.timesteps is None:
            raise ValueError("call set_timesteps() before step()")
        # 1. the previous step value (one stride down; below 0 means the clean sample)
        stride = len(self.alphas_cumprod) // len(self.timesteps)
        t_prev = t - stride
        alpha_t = self.alphas_cumprod[t]
        alpha_prev = self.alphas_cumprod[t_prev] if t_prev >= 0 else 1.0
        # 2. the predicted clean sample
        z0 = (z_t - np.sqrt(1.0 - alpha_t) * eps) / np.sqrt(alpha_t)
        # 3. the direction pointing to z_t, and the previous sample
        return np.sqrt(alpha_prev) * z0 + np.sqrt(1.0 - alpha_prev) * eps


def guided(eps_cond_uncond: Callable[[np.ndarray, int], tuple[np.ndarray, np.ndarray]], guidance: float) -> EpsFn:
    """Classifier-free guidance: eps = lambda * eps(z, c, t, s) + (1 - lambda) * eps(z, c, t, 0).

    ``eps_cond_uncond`` returns both predictions (one batched network call).
    """

    def eps_fn(z_t: np.ndarray, t: int) -> np.ndarray:
        cond, uncond = eps_cond_uncond(z_t, t)
        return guidance * cond + (1.0 - guidance) * uncond

    return eps_fn


def _run_timesteps(num_steps: int, strength: float, alphas_cumprod: np.ndarray) -> tuple[DDIMScheduler, np.ndarray]:
    """The scheduler of ``num_steps`` steps and the timesteps an edit of ``strength`` runs (most noisy first)."""
    scheduler = DDIMScheduler(alphas_cumprod)
    scheduler.set_timesteps(num_steps)
    assert scheduler.timesteps is not None
    run = steps_to_run(num_steps, strength)
    if not 0.0 < strength <= 1.0 or run < 1:
        raise ValueError(f"strength must be in (0, 1] and run at least one of {num_steps} steps, got {strength}")
    return scheduler, scheduler.timesteps[num_steps - run :]


def ddim_invert(
    eps_fn: EpsFn,
    z0: np.ndarray,
    alphas_cumprod: np.ndarray,
    num_steps: int,
    callback: Callable[[int, int], None] | None = None,
    *,
    strength: float = 1.0,
) -> np.ndarray:
    """DDIM inversion: the clean latent ``z0`` taken up the timesteps an edit of ``strength`` runs, each step the
    DDIM step in reverse (the noise predicted at the level below), to the first (noisiest) of them; one ``eps_fn``
    call per timestep, ``callback(step_index, steps)`` after each. The DDIM steps down from there with the same
    ``eps_fn`` give ``z0`` back up to the discretisation error."""
    _, timesteps = _run_timesteps(num_steps, strength, alphas_cumprod)
    z = z0.astype(np.float64)
    below = None  # the level z is at: None is the clean latent
    for i, t in enumerate(timesteps[::-1]):
        alpha_below = alphas_cumprod[below] if below is not None else 1.0
        eps = eps_fn(z, int(t if below is None else below))
        z0_predicted = (z - np.sqrt(1.0 - alpha_below) * eps) / np.sqrt(alpha_below)
        z = np.sqrt(alphas_cumprod[t]) * z0_predicted + np.sqrt(1.0 - alphas_cumprod[t]) * eps
        below = int(t)
        if callback is not None:
            callback(i + 1, len(timesteps))
    return z


def ddim_sample(
    eps_fn: EpsFn,
    noise: np.ndarray,
    alphas_cumprod: np.ndarray,
    num_steps: int,
    callback: Callable[[int, int], None] | None = None,
    *,
    strength: float = 1.0,
    z_init: np.ndarray | None = None,
    invert_eps_fn: EpsFn | None = None,
) -> np.ndarray:
    """Run DDIM to a clean latent; ``callback(step_index, steps)`` after each network call.

    ``strength`` 1: from ``noise`` (the initial z_T) through all ``num_steps`` steps. ``strength`` S < 1 (SDEdit,
    diffusers' img2img ``strength``): only the last round(S * num_steps) steps of that schedule run, from ``z_init``
    (a clean latent of the same shape) noised with ``noise`` to the first of them. With ``invert_eps_fn`` (at any
    strength) the first step's latent is ``z_init`` taken there by `ddim_invert` with that prediction instead of
    noised: twice the network calls, and the result keeps what the inversion's condition shares with the sampling's
    (``noise`` is not used).
    """
    scheduler, timesteps = _run_timesteps(num_steps, strength, alphas_cumprod)
    calls = len(timesteps) * (2 if invert_eps_fn is not None else 1)
    if (strength < 1.0 or invert_eps_fn is not None) and (z_init is None or z_init.shape != noise.shape):
        raise ValueError("an edit (strength below 1, or an inversion) needs z_init, a clean latent shaped as the noise")
    if invert_eps_fn is not None:
        progress = None if callback is None else (lambda done, _: callback(done, calls))
        z = ddim_invert(invert_eps_fn, z_init, alphas_cumprod, num_steps, progress, strength=strength)
    elif strength == 1.0:
        z = noise
    else:
        z = add_noise(z_init, noise, np.full(len(noise), timesteps[0]), alphas_cumprod)
    done = calls - len(timesteps)
    for i, t in enumerate(timesteps):
        z = scheduler.step(eps_fn(z, int(t)), int(t), z)
        if callback is not None:
            callback(done + i + 1, calls)
    return z
