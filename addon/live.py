"""Live sliders: after a transfer, a new guidance, edit strength or detail (`LIVE_OPTIONS`) re-runs only the
denoising from the cached conditions (a new detail only the decoding: the session keeps the last latents) and
replaces the keys of the result action in place. Slider moves are debounced with a timer (UI); `apply` does it at
once (headless and tests, where timers never fire).

Live updates at another guidance or strength than the transfer's sample at most `LIVE_STEPS` DDIM steps (the
shipped model's default, 10, is below it), which keeps an update of a 10 s clip under a second on two cores whatever
the panel's step count; run Transfer Style again for a larger one.

Only names and numpy arrays are kept between calls (no Blender structs, which undo or a file load would free).
"""

from __future__ import annotations

import time
from collections.abc import Callable

import bpy

from . import job as transfer_job

DEBOUNCE_S = 0.25
LIVE_STEPS = 20
LIVE_OPTIONS = ("guidance", "strength", "detail")  # the sampling options the live sliders change

_last: dict[str, tuple[transfer_job.Job, str]] = {}  # scene name -> (the job, its result action's name)
_timers: dict[str, Callable[[], None]] = {}  # scene name -> its pending debounce timer


def remember(scene_name: str, job: transfer_job.Job, action_name: str) -> None:
    """Keep the last transfer of a scene for live updates."""
    _last[scene_name] = (job, action_name)


def forget() -> None:
    for timer in _timers.values():
        if bpy.app.timers.is_registered(timer):
            bpy.app.timers.unregister(timer)
    _timers.clear()
    _last.clear()


def has_result(scene_name: str) -> bool:
    entry = _last.get(scene_name)
    return entry is not None and entry[1] in bpy.data.actions


def apply(scene_name: str, guidance: float, strength: float, detail: float) -> float:
    """Re-run the scene's last transfer with ``guidance``, ``strength`` and ``detail`` and rewrite its result
    action; returns the seconds taken.

    Raises `TransferError` when there is nothing to update (no transfer yet, or its action was deleted) or for
    values the model refuses.
    """
    begin = time.perf_counter()
    if not has_result(scene_name):
        raise transfer_job.TransferError("no transfer to update yet: run Transfer Style first")
    job, action_name = _last[scene_name]
    requested = job.request.options
    # At the transfer's own guidance and strength, its own steps: a detail move then only decodes its latents again.
    as_requested = (guidance, strength) == (requested.guidance, requested.strength)
    steps = requested.steps if as_requested else min(requested.steps, LIVE_STEPS)
    options = requested.replace(guidance=guidance, strength=strength, detail=detail, steps=steps)
    result = transfer_job.rerun(job, options)
    transfer_job.update_result(job, result, bpy.data.actions[action_name])
    return time.perf_counter() - begin


def _fire(scene_name: str) -> None:
    _timers.pop(scene_name, None)
    scene = bpy.data.scenes.get(scene_name)
    if scene is None or not has_result(scene_name):
        return
    settings = scene.mcm_ldm
    try:
        values = {name: getattr(settings, name) for name in LIVE_OPTIONS}
        seconds = apply(scene_name, **values)
        settings.status = live_status(seconds, **values)
    except transfer_job.TransferError as error:
        settings.status = str(error)
    for window in bpy.context.window_manager.windows:
        for area in window.screen.areas:
            area.tag_redraw()


def live_status(seconds: float, guidance: float, strength: float, detail: float) -> str:
    """The panel's status line after a live update."""
    return f"guidance {guidance:.2f}, strength {strength:.2f}, detail {detail:.2f}: updated in {seconds:.2f} s"


def schedule(scene_name: str) -> None:
    """Update the scene's last transfer once the sliders have not moved for `DEBOUNCE_S` (UI only)."""
    if not has_result(scene_name):
        return
    previous = _timers.pop(scene_name, None)
    if previous is not None and bpy.app.timers.is_registered(previous):
        bpy.app.timers.unregister(previous)

    def fire() -> None:
        _fire(scene_name)

    _timers[scene_name] = fire
    bpy.app.timers.register(fire, first_interval=DEBOUNCE_S)
