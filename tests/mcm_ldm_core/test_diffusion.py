"""The numpy sampler: DDIM pinned against diffusers' DDIMScheduler, misuse errors, guidance, the edit strength, and
DDIM inversion."""

from __future__ import annotations

import numpy as np
import pytest

from mcm_ldm_core.diffusion import (
    DDIMScheduler,
    add_noise,
    ddim_invert,
    ddim_sample,
    guided,
    scaled_linear_alphas_cumprod,
)

ALPHAS = scaled_linear_alphas_cumprod(1000, 0.00085, 0.012)
RNG = np.random.default_rng(11)


def _diffusers_scheduler(steps: int):
    diffusers = pytest.importorskip("diffusers")
    scheduler = diffusers.DDIMScheduler(
        num_train_timesteps=1000, beta_start=0.00085, beta_end=0.012, beta_schedule="scaled_linear",
        clip_sample=False, set_alpha_to_one=True, steps_offset=0, timestep_spacing="leading",
        prediction_type="epsilon",
    )  # fmt: skip
    scheduler.set_timesteps(steps)
    return scheduler


@pytest.mark.parametrize("steps", [1, 10, 20, 50, 1000])
def test_timesteps_and_steps_match_diffusers(steps: int) -> None:
    torch = pytest.importorskip("torch")
    reference = _diffusers_scheduler(steps)
    np.testing.assert_allclose(reference.alphas_cumprod.numpy(), ALPHAS, rtol=1e-5)
    ours = DDIMScheduler(ALPHAS)
    ours.set_timesteps(steps)
    np.testing.assert_array_equal(ours.timesteps, reference.timesteps.numpy())
    z, eps = RNG.normal(size=(2, 5, 3)), RNG.normal(size=(2, 5, 3))
    for t in ours.timesteps:
        expected = reference.step(torch.tensor(eps), int(t), torch.tensor(z), eta=0.0).prev_sample.numpy()
        np.testing.assert_allclose(ours.step(eps, int(t), z), expected, atol=1e-5)


def test_misuse_is_refused() -> None:
    scheduler = DDIMScheduler(ALPHAS)
    with pytest.raises(ValueError, match="set_timesteps"):
        scheduler.step(np.zeros(3), 0, np.zeros(3))
    for steps in (0, 1001):
        with pytest.raises(ValueError, match="1..1000"):
            scheduler.set_timesteps(steps)
    noise = np.zeros((1, 2, 2))
    with pytest.raises(ValueError, match="strength"):
        ddim_sample(lambda z, t: z, noise, ALPHAS, 10, strength=0.0, z_init=noise)
    with pytest.raises(ValueError, match="strength"):
        ddim_sample(lambda z, t: z, noise, ALPHAS, 10, strength=1.5, z_init=noise)
    with pytest.raises(ValueError, match="z_init"):
        ddim_sample(lambda z, t: z, noise, ALPHAS, 10, strength=0.5)


def test_guided_combines_the_two_predictions() -> None:
    cond, uncond = RNG.normal(size=(2, 4)), RNG.normal(size=(2, 4))
    for scale in (0.0, 1.0, 2.5):
        eps = guided(lambda z, t: (cond, uncond), scale)(np.zeros((2, 4)), 0)
        np.testing.assert_allclose(eps, scale * cond + (1.0 - scale) * uncond)


def _exact_eps_fn(z0: np.ndarray, calls: list[int]):
    """A perfect denoiser for the single clean sample ``z0``: the noise that z_t carries."""

    def eps_fn(z_t: np.ndarray, t: int) -> np.ndarray:
        calls.append(t)
        a = ALPHAS[t]
        return (z_t - np.sqrt(a) * z0) / np.sqrt(1.0 - a)

    return eps_fn


@pytest.mark.parametrize("strength", [1.0, 0.8, 0.5, 0.1])
def test_strength_runs_the_last_steps_from_the_noised_start(strength: float) -> None:
    z0, noise = RNG.normal(size=(3, 4, 2)), RNG.normal(size=(3, 4, 2))
    calls: list[int] = []
    seen: list[np.ndarray] = []

    def eps_fn(z_t: np.ndarray, t: int) -> np.ndarray:
        seen.append(z_t)
        return _exact_eps_fn(z0, calls)(z_t, t)

    progress: list[tuple[int, int]] = []
    out = ddim_sample(eps_fn, noise, ALPHAS, 50, callback=lambda i, n: progress.append((i, n)), strength=strength,
                      z_init=z0)  # fmt: skip
    run = round(strength * 50)
    full = DDIMScheduler(ALPHAS)
    full.set_timesteps(50)
    assert calls == list(full.timesteps[50 - run :])  # the last round(S * steps) steps of the 50-step schedule
    assert progress[-1] == (run, run)
    start = noise if strength == 1.0 else add_noise(z0, noise, np.full(3, calls[0]), ALPHAS)
    np.testing.assert_array_equal(seen[0], start)
    np.testing.assert_allclose(out, z0, atol=1e-9)  # DDIM with the true noise lands on the clean sample


def test_strength_one_ignores_the_start_latent() -> None:
    noise = RNG.normal(size=(2, 3, 2))
    eps_fn = _exact_eps_fn(np.zeros((2, 3, 2)), [])
    plain = ddim_sample(eps_fn, noise, ALPHAS, 20)
    with_init = ddim_sample(eps_fn, noise, ALPHAS, 20, strength=1.0, z_init=RNG.normal(size=(2, 3, 2)))
    np.testing.assert_array_equal(plain, with_init)


def _gaussian_eps_fn(data_std: float):
    """The exact noise prediction for data drawn from N(0, data_std^2): E[noise | z_t] (a prior the path matters
    for, unlike one clean sample)."""

    def eps_fn(z_t: np.ndarray, t: int) -> np.ndarray:
        a = ALPHAS[t]
        return np.sqrt(1.0 - a) * z_t / (a * data_std**2 + 1.0 - a)

    return eps_fn


@pytest.mark.parametrize("strength", [1.0, 0.7])
def test_inversion_then_sampling_gives_the_clean_latent_back(strength: float) -> None:
    """DDIM inversion runs the sampled steps in reverse (noisiest last, one call per step), so sampling down from its
    result with the same prediction returns the start up to a discretisation error that vanishes with the steps;
    noising the start instead (SDEdit) does not return it."""
    z0, noise = 0.5 * RNG.normal(size=(3, 4, 2)), RNG.normal(size=(3, 4, 2))
    eps_fn = _gaussian_eps_fn(0.5)
    calls: list[int] = []

    def counted(z_t: np.ndarray, t: int) -> np.ndarray:
        calls.append(t)
        return eps_fn(z_t, t)

    progress: list[tuple[int, int]] = []
    out = ddim_sample(eps_fn, noise, ALPHAS, 50, callback=lambda i, n: progress.append((i, n)), strength=strength,
                      z_init=z0, invert_eps_fn=counted)  # fmt: skip
    run = round(strength * 50)
    full = DDIMScheduler(ALPHAS)
    full.set_timesteps(50)
    # Up the sampled steps' timesteps, least noisy first, each predicted at the level below (the clean latent's at
    # the least noisy one).
    upwards = list(full.timesteps[50 - run :][::-1])
    assert calls == [upwards[0], *upwards[:-1]]
    assert progress == [(i, 2 * run) for i in range(1, 2 * run + 1)]  # inversion and sampling: one count
    scale = np.abs(z0).mean()
    errors = [np.abs(out - z0).mean()]
    for steps in (200, 1000):
        back = ddim_sample(eps_fn, noise, ALPHAS, steps, strength=strength, z_init=z0, invert_eps_fn=eps_fn)
        errors.append(np.abs(back - z0).mean())
    assert errors[0] > errors[1] > errors[2] and errors[2] < 0.01 * scale, errors
    noised = ddim_sample(eps_fn, noise, ALPHAS, 1000, strength=strength, z_init=z0)
    assert np.abs(noised - z0).mean() > 0.2 * scale
    top = ddim_invert(eps_fn, z0, ALPHAS, 50, strength=strength)  # the noise the start needs: data-independent
    assert abs(top.std() - 1.0) < 0.5


def test_inversion_needs_the_clean_latent() -> None:
    eps_fn = _gaussian_eps_fn(0.5)
    with pytest.raises(ValueError, match="needs z_init"):
        ddim_sample(eps_fn, RNG.normal(size=(2, 3, 2)), ALPHAS, 20, invert_eps_fn=eps_fn)
