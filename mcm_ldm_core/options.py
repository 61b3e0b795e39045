"""How one transfer samples: `SamplingOptions`, with its defaults and ranges taken from the model's configuration.

This module is the one place where the sampling settings are defined, defaulted and checked. The command line, the
add-on (its properties, operator and request), the Blender batch command, the evaluator and the bench all build a
`SamplingOptions` and hand it to the `~mcm_ldm_core.pipeline.StyleTransferSession`.

- ``guidance``: the classifier-free guidance scale (style strength); 1 is the conditional prediction alone.
- ``steps``: DDIM steps of the full schedule.
- ``strength``: the edit strength S in (0, 1] (SDEdit, diffusers' img2img ``strength``): S = 1 starts from pure
  noise; S < 1 runs the last ``round(S * steps)`` steps from the content's own latent noised to that step, so a low
  strength keeps more of the content's timing and poses.
- ``start``: how the first step's latent is made. ``noise``: from noise as ``strength`` says (SDEdit).
  ``inversion``: the content's own latent taken up to that step by DDIM inversion conditioned on the content's own
  style, then sampled down with the target style: the content's timing and poses are kept far more closely (its own
  style given as the style, a clip comes back as itself), for twice the network calls per step; unfamiliar motion
  (other studios') then takes less of the style.
- ``detail``: the share D in [0, 1] of the content's own detail that the VAE does not reproduce (the content's
  features minus their reconstruction, `StyleTransferSession.reconstruct`, but for the trajectory's dims) added
  back to the result: 0 is the decoded motion alone; 1 hands a clip styled with its own style back as itself, and
  keeps the content's small motions and off-model poses (other studios' rigs) in a transfer. It suits results that
  keep the content's timing, as the edit starts do. The difference is computed once per content and cached.
- ``seed``, ``trajectory`` (``keep``: the content's exact root path; ``model``: the model's root motion on the
  content's route, its slow drift removed; ``free``: the model's root path as generated), ``foot_lock``.
- ``backend``, ``device``, ``precision``, ``threads``: where the networks run (used when a session opens).

Defaults: ``guidance``, ``steps``, ``strength``, ``start`` and ``detail`` are the model's (``[diffusion]`` of its
``config.toml``). Ranges (`sampling_ranges`): guidance 0 to the model's limit (a guidance-distilled student: the
range it was distilled on; otherwise `GUIDANCE_LIMITS`), steps 1 to the model's training steps, strength above 0 up
to 1, detail 0 to 1, threads 1 to the number of CPUs. `GUIDANCE_LIMITS` and `STEPS_LIMITS` are the widest any model
allows (the ranges Blender's properties are registered with, before a model is loaded).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, fields, replace
from typing import Any

from .config import ModelConfig

GUIDANCE_LIMITS = (0.0, 20.0)
STEPS_LIMITS = (1, 1000)
STRENGTH_LIMITS = (0.0, 1.0)  # the lower bound is excluded: S = 0 would run no step
DETAIL_LIMITS = (0.0, 1.0)
TRAJECTORIES = ("keep", "model", "free")
STARTS = ("noise", "inversion")
BACKENDS = ("auto", "onnx", "torch")
DEVICES = ("auto", "cpu", "cuda")
PRECISIONS = ("float32", "int8")  # int8: the ONNX backend's quantized sampling graphs


class OptionsError(ValueError):
    """A sampling option outside what the model (or this machine) allows; the message is one line."""


@dataclass(frozen=True)
class SamplingRanges:
    """The closed ranges a model accepts (strength: above the lower bound, up to the upper)."""

    guidance: tuple[float, float]
    steps: tuple[int, int]
    strength: tuple[float, float]
    detail: tuple[float, float]
    threads: tuple[int, int]


def sampling_ranges(config: ModelConfig) -> SamplingRanges:
    """The ranges of ``config``'s model on this machine."""
    guidance_max = config.distill.guidance_max if config.denoiser.guidance_input else GUIDANCE_LIMITS[1]
    return SamplingRanges(
        guidance=(GUIDANCE_LIMITS[0], float(guidance_max)),
        steps=(STEPS_LIMITS[0], int(config.diffusion.train_steps)),
        strength=STRENGTH_LIMITS,
        detail=DETAIL_LIMITS,
        threads=(1, os.cpu_count() or 1),
    )


def check_threads(threads: int | None) -> None:
    """`OptionsError` unless ``threads`` is None (the runtime's choice) or 1 to the number of CPUs."""
    if threads is None:
        return
    low, high = 1, os.cpu_count() or 1
    if isinstance(threads, bool) or not isinstance(threads, int) or not low <= threads <= high:
        raise OptionsError(f"threads must be {low} to {high} (this machine's CPUs), got {threads}")


def steps_to_run(steps: int, strength: float) -> int:
    """How many DDIM steps an edit of ``strength`` runs out of a ``steps``-step schedule: round(S * steps)."""
    return int(round(strength * steps))


@dataclass(frozen=True)
class SamplingOptions:
    """Every setting of one transfer (see the module docstring). Build one with `defaults`."""

    guidance: float
    steps: int
    strength: float
    start: str = "noise"
    detail: float = 0.0
    seed: int = 0
    trajectory: str = "keep"
    foot_lock: bool = True
    backend: str = "auto"
    device: str = "auto"
    precision: str = "float32"
    threads: int | None = None

    @classmethod
    def defaults(cls, config: ModelConfig, **overrides: Any) -> SamplingOptions:
        """The model's defaults; ``overrides`` whose value is None keep the default (unset command-line flags)."""
        diffusion = config.diffusion
        options = cls(guidance=float(diffusion.guidance), steps=int(diffusion.sample_steps),
                      strength=float(diffusion.strength), start=str(diffusion.start),
                      detail=float(diffusion.detail))  # fmt: skip
        return options.replace(**overrides)

    def replace(self, **changes: Any) -> SamplingOptions:
        """A copy with ``changes``; None values are ignored; unknown names are an `OptionsError`."""
        known = {f.name for f in fields(self)}
        unknown = sorted(set(changes) - known)
        if unknown:
            raise OptionsError(f"unknown sampling option(s): {', '.join(unknown)}")
        return replace(self, **{name: value for name, value in changes.items() if value is not None})

    def validate(self, config: ModelConfig) -> SamplingOptions:
        """``self`` when every option is one ``config``'s model accepts here, else `OptionsError` (one line)."""
        ranges = sampling_ranges(config)
        low, high = ranges.guidance
        if not _is_number(self.guidance) or not low <= self.guidance <= high:
            limit = "the range it was distilled on" if config.denoiser.guidance_input else "the allowed range"
            raise OptionsError(f"guidance must be {low:g} to {high:g} for this model ({limit}), got {self.guidance}")
        low_steps, high_steps = ranges.steps
        if isinstance(self.steps, bool) or not isinstance(self.steps, int) or not low_steps <= self.steps <= high_steps:
            raise OptionsError(f"steps must be {low_steps} to {high_steps} for this model, got {self.steps}")
        low, high = ranges.strength
        if not _is_number(self.strength) or not low < self.strength <= high:
            raise OptionsError(f"strength must be above {low:g} and at most {high:g}, got {self.strength}")
        if steps_to_run(self.steps, self.strength) < 1:
            raise OptionsError(
                f"strength {self.strength:g} of {self.steps} steps runs no step; raise the strength or the steps "
                f"(round(strength x steps) must be at least 1)"
            )
        low, high = ranges.detail
        if not _is_number(self.detail) or not low <= self.detail <= high:
            raise OptionsError(f"detail must be {low:g} to {high:g}, got {self.detail}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise OptionsError(f"seed must be a whole number of at least 0, got {self.seed}")
        choices = (("start", self.start, STARTS), ("trajectory", self.trajectory, TRAJECTORIES),
                   ("backend", self.backend, BACKENDS),
                   ("device", self.device, DEVICES), ("precision", self.precision, PRECISIONS))  # fmt: skip
        for name, value, allowed in choices:
            if value not in allowed:
                raise OptionsError(f"{name} must be one of {', '.join(allowed)}, got {value!r}")
        if not isinstance(self.foot_lock, bool):
            raise OptionsError(f"foot_lock must be true or false, got {self.foot_lock!r}")
        check_threads(self.threads)
        return self


def _is_number(value: object) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and value == value  # not NaN
