"""The style-transfer pipeline: content + style motion -> stylized features, joints and foot contacts.

Inputs are SMPL-22 joints ``(T, 22, 3)`` in metres at 20 fps or HumanML3D features ``(T-1, 263)`` (told apart by
shape). Joints are turned into canonical features (:func:`~mcm_ldm_core.motion.features_from_joints`: first frame at
the origin facing +Z, floor at 0); the output joints are put back into the content's own world placement.

Any content length: the features are cut into windows of ``config.window`` rows overlapping by
``WINDOW_OVERLAP`` (a clip shorter than one window is padded by repeating its last row, then cropped). All windows
are denoised together (one ``predict_noise`` call per step for every window and both halves of classifier-free
guidance, or one half for a guidance-distilled model, which predicts the guided noise itself: `guided_eps_fn`),
decoded, and blended in feature space with linear cross-fades whose weights sum to one, so the blend is continuous;
the blend is then lightly smoothed over time (``DECODE_SMOOTHING_FRAMES``). The global root path is recovered by
integrating the blended root velocities over the whole clip (``joints_from_features`` on the full sequence), so
there are no seams in the trajectory either. The recovered joints get SMPL-22's exact bone lengths
(:func:`with_skeleton_lengths`) before foot lock, so that pinned feet stay pinned on any rig.

Trajectory ``"keep"`` copies the content's root yaw velocity, root x/z velocity (dims 0..2, exactly the
trajectory condition) and the root's local x/z velocity (dims 193, 195) into the output features before the joints
are recovered: the output's root path and heading are the content's exactly (up to float32), while the root height
and the whole body around the root stay the model's (plus ``detail`` times what the VAE misses of the content's,
`StyleTransferSession._detail`). ``"model"`` keeps the model's own root dims, and then moves
the recovered joints along the content's route (`~mcm_ldm_core.route.follow_route`: the path's slow drift from
the content's removed, its sway and heading kept); ``"free"`` leaves the model's root path as decoded, drift and all.

Conditions are cached in a `StyleTransferSession`: the VAE encoding and trajectory embedding of the content and the
style embedding are computed once; ``run(options)`` only samples, denoises and decodes. Every setting of a run is a
`~mcm_ldm_core.options.SamplingOptions` (defaults and ranges from the model's configuration). With an edit
strength below 1 (SDEdit), sampling starts from the content's own latent (the VAE encoding of its windows, root
dims included, cached too) noised to the step the edit starts at; with ``start = "inversion"`` that latent is taken
there by DDIM inversion conditioned on the content's own style embedding (cached too) instead.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Union

import numpy as np

from retarget import smpl22

from .diffusion import EpsFn, ddim_sample, guided, scaled_linear_alphas_cumprod
from .footlock import lock_feet
from .model_files import ModelFolder
from .options import SamplingOptions
from .motion import (
    FEATURE_DIM,
    FOOT_CONTACTS,
    FPS,
    LOCAL_VELOCITIES,
    ROOT_LINEAR_VELOCITY,
    Placement,
    ROOT_YAW_VELOCITY,
    features_from_joints,
    gaussian_smooth,
    joints_from_features,
    root_from_features,
)
from .runtime import Backend, load_backend
from .route import follow_route
from .treadmill import treadmill_travel

MIN_CONTENT_FRAMES = 10  # 0.5 s at 20 fps: the shortest content clip accepted (joints; features: one row fewer)
WINDOW_OVERLAP = 0.25  # share of a window overlapping its neighbour when a clip is cut into windows
CONTACT_PROBABILITY = 0.5  # a decoded contact dim above this counts as a contact
# Gaussian smoothing of the decoded features over time (standard deviation in frames at 20 fps). The VAE decodes
# one latent token per 4 frames; on sampled latents the step between two tokens can show as a one-frame jump of a
# hand or foot. Smoothing real clips this much moves their joints by 5.1 mm on average (the VAE's own error: 9 mm).
DECODE_SMOOTHING_FRAMES = 1.25
DECODE_SMOOTHING_TRUNCATE = 3.0  # the kernel ends at 3 sigma (4 frames each side)
FLOOR_JOINTS = (10, 11)  # the toes: whose low heights define the floor when decoded bones get exact lengths
FLOOR_PERCENTILE = 5.0

TRAJECTORY_DIMS = slice(ROOT_YAW_VELOCITY.start, ROOT_LINEAR_VELOCITY.stop)  # dims 0..2
# Dims copied from the content with trajectory "keep": root yaw velocity, root x/z velocity, root local x/z velocity.
KEEP_TRAJECTORY_DIMS = np.r_[TRAJECTORY_DIMS, LOCAL_VELOCITIES.start, LOCAL_VELOCITIES.start + 2]

MotionInput = np.ndarray  # joints (T, 22, 3) or features (T-1, 263)
StyleInput = Union[str, np.ndarray]  # a preset name, joints, features, or a style embedding (E,)
Progress = Callable[[int, int], None]


# ----------------------------------------------------------------------------------------------------------------
# Windows


def window_starts(num_rows: int, window: int, overlap: float = WINDOW_OVERLAP) -> list[int]:
    """Starts of evenly spaced windows covering ``num_rows`` rows, neighbours overlapping by at least ``overlap``
    of a window (first flush with row 0, last flush with the end); ``[0]`` when one window covers the clip."""
    if num_rows <= window:
        return [0]
    hop = max(1, int(round(window * (1.0 - overlap))))
    count = int(np.ceil((num_rows - window) / hop)) + 1
    return [int(s) for s in np.round(np.linspace(0, num_rows - window, count))]


def crop_windows(rows: np.ndarray, starts: Sequence[int], window: int) -> np.ndarray:
    """Rows ``(R, F)`` -> windows ``(K, window, F)``; past the end the last row repeats."""
    padded_length = max(len(rows), starts[-1] + window)
    padded = np.concatenate([rows, np.repeat(rows[-1:], padded_length - len(rows), axis=0)])
    return np.stack([padded[s : s + window] for s in starts])


def blend_weights(starts: Sequence[int], window: int) -> np.ndarray:
    """Cross-fade weights ``(K, window)``: 1 inside a window, linear ramps over the rows it shares with its
    neighbours. Where two windows overlap, their weights sum to one."""
    weights = np.ones((len(starts), window))
    rows = np.arange(window)
    for k, start in enumerate(starts):
        if k > 0:
            shared = starts[k - 1] + window - start
            weights[k] = np.minimum(weights[k], (rows + 1) / (shared + 1))
        if k + 1 < len(starts):
            shared = start + window - starts[k + 1]
            weights[k] = np.minimum(weights[k], (window - rows) / (shared + 1))
    return weights


def blend_windows(windows: np.ndarray, starts: Sequence[int], num_rows: int) -> np.ndarray:
    """Windows ``(K, W, F)`` -> rows ``(num_rows, F)``: the normalised weighted sum of :func:`blend_weights`."""
    window = windows.shape[1]
    length = max(num_rows, starts[-1] + window)
    total = np.zeros((length, windows.shape[2]))
    weight_sum = np.zeros((length, 1))
    for weights, rows, start in zip(blend_weights(starts, window), windows, starts):
        total[start : start + window] += weights[:, None] * rows
        weight_sum[start : start + window] += weights[:, None]
    return (total / weight_sum)[:num_rows]


def with_skeleton_lengths(joints_m: np.ndarray) -> np.ndarray:
    """Decoded joints ``(T, 22, 3)`` rebuilt with SMPL-22's bone lengths (each bone's direction and the root kept),
    then raised or lowered as a whole so that the toes' low heights (``FLOOR_PERCENTILE``) stay where they were.

    Decoded bones are off by about a centimetre (shins shorter on average); every rig retarget rebuilds the chain
    with exact lengths, which would move pinned feet by as much. Foot lock therefore works on exact lengths."""
    rebuilt = smpl22.reproportion(joints_m)
    toes = list(FLOOR_JOINTS)
    rebuilt[..., 1] += np.percentile(joints_m[:, toes, 1], FLOOR_PERCENTILE) - np.percentile(
        rebuilt[:, toes, 1], FLOOR_PERCENTILE
    )
    return rebuilt.astype(np.float32)


# ----------------------------------------------------------------------------------------------------------------
# Inputs


def _as_features(motion: np.ndarray, what: str) -> tuple[np.ndarray, np.ndarray | None]:
    """Joints ``(T, 22, 3)`` or features ``(N, 263)`` -> (canonical features (N, 263) float32, joints or None)."""
    array = np.asarray(motion, dtype=np.float32)
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{what} contains NaN or infinite values")
    if array.ndim == 3 and array.shape[1:] == (smpl22.NUM_JOINTS, 3):
        if len(array) < 2:
            raise ValueError(f"{what} needs at least 2 frames, got {len(array)}")
        return features_from_joints(array, FPS), array
    if array.ndim == 2 and array.shape[1] == FEATURE_DIM:
        if len(array) < 1:
            raise ValueError(f"{what} has no frames")
        return array, None
    raise ValueError(
        f"{what} must be SMPL-22 joints (T, {smpl22.NUM_JOINTS}, 3) or features (T, {FEATURE_DIM}), got {array.shape}"
    )


def _unit(vector: np.ndarray, what: str) -> np.ndarray:
    norm = float(np.linalg.norm(vector))
    if not np.isfinite(norm) or norm < 1e-8:
        raise ValueError(f"{what} is zero or not finite; cannot normalise it")
    return (vector / norm).astype(np.float32)


def preset_embedding(model: ModelFolder, name: str) -> np.ndarray:
    """The style embedding ``(E,)`` of a preset; `ValueError` listing the known presets when unknown."""
    try:
        return model.style_presets[name]
    except KeyError:
        known = ", ".join(sorted(model.style_presets)) or "none (this model has no presets)"
        raise ValueError(f"unknown style preset {name!r}; known presets: {known}") from None


def mix_weights(count: int, weights: Sequence[float] | None) -> np.ndarray:
    """Mixing weights ``(count,)`` summing to 1 (equal by default); `ValueError` for a bad count or values."""
    if weights is None:
        return np.full(count, 1.0 / count)
    values = np.asarray(list(weights), dtype=np.float64)
    if values.shape != (count,):
        raise ValueError(f"{len(values)} style weights given for {count} styles")
    if not np.all(np.isfinite(values)) or np.any(values < 0) or values.sum() <= 0:
        raise ValueError(f"style weights must be non-negative with a positive sum, got {list(values)}")
    return values / values.sum()


# ----------------------------------------------------------------------------------------------------------------
# Results


@dataclass
class TransferResult:
    """A stylized motion.

    features: ``(T-1, 263)`` canonical HumanML3D features (not normalised).
    joints: ``(T, 22, 3)`` metres at 20 fps, foot-locked when asked, in the content's world placement when the
        content was given as joints (canonical when it was given as features).
    contacts: ``(T, 4)`` bool predicted foot contacts (left ankle, left foot, right ankle, right foot): the decoded
        contact dims (with the content's detail added, as every dim) above 0.5, the last row repeated for the final
        frame.
    seconds: wall time per stage (``prepare`` for the encoders, 0 when cached; ``denoise``, ``decode``, ``total``).
    """

    features: np.ndarray
    joints: np.ndarray
    contacts: np.ndarray
    seconds: dict[str, float] = field(default_factory=dict)


@dataclass
class _ContentCondition:
    """What the encoders gave for one content clip (all windows at once)."""

    features: np.ndarray  # (R, 263) canonical, R feature rows
    placement: Placement | None
    starts: list[int]
    mu: np.ndarray  # (K, N, L): the content condition (root dims 0..2 zeroed, as in training)
    logvar: np.ndarray  # (K, N, L)
    trajectory_emb: np.ndarray  # (K, D)
    windows: np.ndarray  # (K, W, 263) normalised feature windows
    treadmill: np.ndarray | None = None  # (T, 3) travel added to an in-place locomotion clip (`treadmill`)
    motion_latent: np.ndarray | None = None  # (K, N, L): VAE mean of the full windows (the SDEdit start), on demand
    own_style: np.ndarray | None = None  # (E,): the content's own style embedding (the inversion's), on demand
    detail: np.ndarray | None = None  # (R, 263): the features minus their VAE reconstruction (`_detail`), on demand


# ----------------------------------------------------------------------------------------------------------------
# The session


def _resolve_model(model: ModelFolder | str | Path | None) -> ModelFolder:
    return model if isinstance(model, ModelFolder) else ModelFolder.load(model)


class StyleTransferSession:
    """Cached conditions for repeated transfers of one content with one style (e.g. a live guidance slider).

    ``set_content`` runs the VAE encoder and the trajectory encoder over the content's windows; ``set_style`` runs
    the style encoder (not needed for presets and embeddings); ``run`` draws the noise, denoises and decodes only,
    and a run that changes only how the latents are decoded (``detail``, ``trajectory``, ``foot_lock``) decodes the
    last run's latents again.
    """

    def __init__(self, model: ModelFolder | str | Path | None = None, runtime: Backend | None = None, *,
                 options: SamplingOptions | None = None, **changes: object):  # fmt: skip
        """``options`` (default: the model's), changed by ``changes`` (field names, e.g. ``backend="onnx"``): the
        session's defaults for `run`. ``runtime``: the networks (a `Backend`); by default the one the options'
        ``backend``, ``device``, ``threads`` and ``precision`` choose (`load_backend`)."""
        self.model = _resolve_model(model)
        options = (options or SamplingOptions.defaults(self.model.config)).replace(**changes)
        self.options = options.validate(self.model.config)
        if runtime is None:
            runtime = load_backend(self.model, backend=self.options.backend, device=self.options.device,
                                   threads=self.options.threads, precision=self.options.precision)  # fmt: skip
        self.backend = runtime
        self._content: _ContentCondition | None = None
        self._style: np.ndarray | None = None
        self._encode_seconds = 0.0
        self._last_sampling: tuple[SamplingOptions, np.ndarray] | None = None  # (its options, its latents)

    @property
    def window(self) -> int:
        return self.model.config.window

    # -- conditions ---------------------------------------------------------------------------------------------

    def set_content(self, content: MotionInput) -> None:
        """Encode the content: joints ``(T, 22, 3)`` (T >= `MIN_CONTENT_FRAMES`) or features ``(T-1, 263)``.

        Joints of in-place locomotion (a walk cycle whose root does not travel) are given the travel their feet
        imply (`treadmill.treadmill_travel`) before encoding, and the result is put back in place."""
        begin = time.perf_counter()
        treadmill = None
        if np.ndim(content) == 3:
            treadmill = treadmill_travel(np.asarray(content))
            if treadmill is not None:
                content = np.asarray(content, dtype=np.float32) + treadmill[:, None].astype(np.float32)
        features, joints = _as_features(content, "content")
        if len(features) < MIN_CONTENT_FRAMES - 1:
            raise ValueError(
                f"the content clip is too short: {len(features) + 1} frames; the minimum is {MIN_CONTENT_FRAMES} "
                f"frames ({MIN_CONTENT_FRAMES / FPS:g} s at {FPS} fps)"
            )
        normalized = self.model.normalizer.normalize(features)
        starts = window_starts(len(normalized), self.window)
        windows = crop_windows(normalized, starts, self.window)  # (K, W, 263)
        content_input = windows.copy()
        content_input[..., TRAJECTORY_DIMS] = 0.0
        mu, logvar = self.backend.encode_motion(content_input)
        trajectory_emb = self.backend.encode_trajectory(np.ascontiguousarray(windows[..., TRAJECTORY_DIMS]))
        placement = Placement.of(joints) if joints is not None else None
        self._last_sampling = None
        self._content = _ContentCondition(
            features=features,
            placement=placement,
            starts=starts,
            mu=np.asarray(mu, np.float32),
            logvar=np.asarray(logvar, np.float32),
            trajectory_emb=np.asarray(trajectory_emb, np.float32),
            windows=windows,
            treadmill=treadmill,
        )
        self._encode_seconds += time.perf_counter() - begin

    def _motion_latent(self) -> np.ndarray:
        """The content's own latent (K, N, L) (the VAE mean of its full windows), the start of an edit; cached."""
        content = self._content
        assert content is not None
        if content.motion_latent is None:
            mu, _ = self.backend.encode_motion(content.windows)
            content.motion_latent = np.asarray(mu, np.float32)
        return content.motion_latent

    def _own_style(self) -> np.ndarray:
        """The content's own unit style embedding (E,) (the mean over its windows), the inversion's style; cached."""
        content = self._content
        assert content is not None
        if content.own_style is None:
            embeddings = np.asarray(self.backend.embed_style(content.windows), dtype=np.float64)
            content.own_style = _unit(embeddings.mean(axis=0), "the content's own style embedding").astype(np.float32)
        return content.own_style

    def style_embedding(self, style: StyleInput | Sequence[StyleInput], weights: Sequence[float] | None = None
                        ) -> np.ndarray:  # fmt: skip
        """The unit style embedding ``(E,)`` of a style input or a weighted mix of several (mixed, renormalised).

        A style is a preset name, an embedding ``(E,)``, SMPL-22 joints or features of any length (the mean of its
        windows' embeddings, renormalised).
        """
        items = list(style) if isinstance(style, (list, tuple)) else [style]
        if not items:
            raise ValueError("no style given")
        mix = mix_weights(len(items), weights)
        embeddings = np.stack([self._single_style(item, k) for k, item in enumerate(items)])
        return _unit((mix[:, None] * embeddings).sum(axis=0), "the mixed style embedding")

    def _single_style(self, style: StyleInput, index: int) -> np.ndarray:
        embed_dim = self.model.config.style.embed_dim
        if isinstance(style, str):
            return preset_embedding(self.model, style)
        array = np.asarray(style, dtype=np.float32)
        if array.ndim == 1:
            if array.shape != (embed_dim,):
                raise ValueError(f"style embedding {index} must have {embed_dim} dims, got {array.shape[0]}")
            return _unit(array, f"style embedding {index}")
        features, _ = _as_features(array, f"style {index}")
        normalized = self.model.normalizer.normalize(features)
        windows = crop_windows(normalized, window_starts(len(normalized), self.window), self.window)
        embeddings = np.asarray(self.backend.embed_style(windows), dtype=np.float64)  # (K, E)
        return _unit(embeddings.mean(axis=0), f"style {index}'s embedding")

    def set_style(self, style: StyleInput | Sequence[StyleInput], weights: Sequence[float] | None = None) -> None:
        """Set the style (see :meth:`style_embedding`)."""
        begin = time.perf_counter()
        self._style = self.style_embedding(style, weights)
        self._last_sampling = None
        self._encode_seconds += time.perf_counter() - begin

    def prepare(self, content: MotionInput, style: StyleInput | Sequence[StyleInput],
                style_weights: Sequence[float] | None = None) -> None:  # fmt: skip
        """``set_content`` and ``set_style`` in one call."""
        self.set_content(content)
        self.set_style(style, style_weights)

    # -- sampling -----------------------------------------------------------------------------------------------

    def run(self, options: SamplingOptions | None = None, *, progress: Progress | None = None,
            reuse_latents: bool = True, **changes: object) -> TransferResult:  # fmt: skip
        """Stylize the prepared content with ``options`` (default: the session's), changed by ``changes`` (option
        names: ``guidance``, ``steps``, ``strength``, ``start``, ``detail``, ``seed``, ``trajectory``, ``foot_lock``);
        `OptionsError` (a ValueError) for values the model does not accept. The backend options were used when the
        session opened. Guidance 1.0 uses the conditional prediction alone (no unconditional batch).

        With ``reuse_latents``, a run whose sampling options (all but ``detail``, ``trajectory``, ``foot_lock``) are
        the last run's, on the same conditions, decodes the last run's latents again (the same result, no
        denoising: a detail or trajectory slider); ``reuse_latents=False`` always samples (timings)."""
        if self._content is None or self._style is None:
            raise RuntimeError("call prepare() (or set_content() and set_style()) before run()")
        options = (options or self.options).replace(**changes).validate(self.model.config)
        seconds = {"prepare": self._encode_seconds}
        self._encode_seconds = 0.0
        begin = time.perf_counter()
        sampling = _sampling_part(options)
        if reuse_latents and self._last_sampling is not None and self._last_sampling[0] == sampling:
            z0 = self._last_sampling[1]
        else:
            z0 = _sample(self.backend, self.model, [self._sampling_inputs(options)], options, progress)[0]
            self._last_sampling = (sampling, z0)
        seconds["denoise"] = time.perf_counter() - begin
        begin = time.perf_counter()
        result = self._decode(z0, options)
        seconds["decode"] = time.perf_counter() - begin
        seconds["total"] = seconds["prepare"] + seconds["denoise"] + seconds["decode"]
        result.seconds = seconds
        return result

    def _sampling_inputs(self, options: SamplingOptions) -> _SamplingInputs:
        """The prepared pair's sampler inputs with ``options.seed``: one noise stream, drawn window by window (a
        window's noise does not depend on how many follow it)."""
        content, style = self._content, self._style
        if content is None or style is None:
            raise RuntimeError("call prepare() (or set_content() and set_style()) before run()")
        rng = np.random.default_rng(options.seed)
        num_windows, tokens, latent_dim = content.mu.shape
        draws = np.stack([rng.standard_normal((2, tokens, latent_dim)) for _ in range(num_windows)])
        inversion = options.start == "inversion"
        return _SamplingInputs(
            z_content=(content.mu + np.exp(0.5 * content.logvar) * draws[:, 0]).astype(np.float32),
            style=np.broadcast_to(style, (num_windows, len(style))).astype(np.float32),
            trajectory_emb=content.trajectory_emb,
            noise=draws[:, 1],
            z_init=self._motion_latent() if options.strength < 1.0 or inversion else None,
            own_style=np.broadcast_to(self._own_style(), (num_windows, len(style))).astype(np.float32)
            if inversion else None,
        )

    def reconstruct(self) -> TransferResult:
        """The prepared content through the VAE alone (its own latent decoded as `run` decodes, trajectory kept, no
        foot lock, no detail put back): the closest a transfer without detail can come to the content (the floor of
        self-transfer errors at detail 0)."""
        if self._content is None:
            raise RuntimeError("call set_content() before reconstruct()")
        as_is = self.options.replace(trajectory="keep", foot_lock=False, detail=0.0)
        return self._decode(self._motion_latent(), as_is)

    def _decoded_features(self, z0: np.ndarray) -> np.ndarray:
        """Latents (K, N, L) of the content's windows -> their features (R, 263), blended and smoothed."""
        content = self._content
        assert content is not None
        decoded = self.model.normalizer.denormalize(self.backend.decode_latent(z0.astype(np.float32)))
        features = blend_windows(decoded, content.starts, len(content.features))
        return gaussian_smooth(features, DECODE_SMOOTHING_FRAMES, DECODE_SMOOTHING_TRUNCATE).astype(np.float32)

    def _detail(self) -> np.ndarray:
        """The content's features (R, 263) minus their VAE reconstruction, what the decoder cannot give, but for the
        trajectory's dims (the ``trajectory`` option's); cached."""
        content = self._content
        assert content is not None
        if content.detail is None:
            detail = content.features - self._decoded_features(self._motion_latent())
            detail[:, KEEP_TRAJECTORY_DIMS] = 0.0
            content.detail = detail.astype(np.float32)
        return content.detail

    def _decode(self, z0: np.ndarray, options: SamplingOptions) -> TransferResult:
        """Latents (K, N, L) of the content's windows -> the motion in the content's placement: blended, smoothed,
        ``options.detail`` of the content's detail added, the trajectory and foot lock as ``options`` say."""
        content = self._content
        assert content is not None
        trajectory = options.trajectory
        features = self._decoded_features(z0)
        if options.detail > 0.0:
            features += np.float32(options.detail) * self._detail()
        if trajectory == "keep":
            features[:, KEEP_TRAJECTORY_DIMS] = content.features[:, KEEP_TRAJECTORY_DIMS]
        joints = joints_from_features(features, with_final_frame=True)
        # The final frame comes from the last row's decoded joint velocities, which need not agree with its decoded
        # positions (a 1-4 cm jump): hold the last pose around the root instead, moved as the root moves.
        joints[-1] = joints[-2] + (joints[-1, :1] - joints[-2, :1])
        joints = with_skeleton_lengths(joints)
        if trajectory == "model":  # the model's root motion, its slow drift from the content's route removed
            joints = follow_route(joints, root_from_features(content.features))
        contacts = features[:, FOOT_CONTACTS] > CONTACT_PROBABILITY
        contacts = np.concatenate([contacts, contacts[-1:]])
        if options.foot_lock:
            joints = lock_feet(joints, contacts)
        if content.placement is not None:
            joints = content.placement.to_world(joints)
        if content.treadmill is not None:  # back in place, as the content was
            joints = joints - content.treadmill[: len(joints), None].astype(np.float32)
        return TransferResult(features=features, joints=joints.astype(np.float32), contacts=contacts)


def _sampling_part(options: SamplingOptions) -> SamplingOptions:
    """``options`` with the decoding's options (``detail``, ``trajectory``, ``foot_lock``) at fixed values: two runs
    whose sampling parts are equal denoise to the same latents."""
    return options.replace(detail=0.0, trajectory="keep", foot_lock=False)


@dataclass
class _SamplingInputs:
    """What the sampler needs for one pair's K windows."""

    z_content: np.ndarray  # (K, N, L) the sampled content condition
    style: np.ndarray  # (K, E)
    trajectory_emb: np.ndarray  # (K, D)
    noise: np.ndarray  # (K, N, L)
    z_init: np.ndarray | None  # (K, N, L) the content's own latent (edits below strength 1, inversion), else None
    own_style: np.ndarray | None  # (K, E) the content's own style (the inversion's condition), else None


def _sample(backend: Backend, model: ModelFolder, pairs: Sequence[_SamplingInputs], options: SamplingOptions,
            progress: Progress | None) -> list[np.ndarray]:  # fmt: skip
    """Denoise the windows of every pair in shared network calls; the clean latents (K, N, L) of each pair."""
    cfg = model.config
    names = ("z_content", "style", "trajectory_emb", "noise")
    joined = {name: np.concatenate([getattr(p, name) for p in pairs]) for name in names}
    z_init = np.concatenate([p.z_init for p in pairs]) if pairs[0].z_init is not None else None
    eps_fn = guided_eps_fn(backend, cfg.denoiser.guidance_input, joined["z_content"], joined["style"],
                           joined["trajectory_emb"], options.guidance)  # fmt: skip
    invert_eps_fn = None
    if options.start == "inversion":  # the content's own style, at the same guidance: its own style gives it back
        invert_eps_fn = guided_eps_fn(backend, cfg.denoiser.guidance_input, joined["z_content"],
                                      np.concatenate([p.own_style for p in pairs]), joined["trajectory_emb"],
                                      options.guidance)  # fmt: skip
    alphas_cumprod = scaled_linear_alphas_cumprod(cfg.diffusion.train_steps, cfg.diffusion.beta_start,
                                                  cfg.diffusion.beta_end)  # fmt: skip
    z0 = ddim_sample(eps_fn, joined["noise"], alphas_cumprod, options.steps, callback=progress,
                     strength=options.strength, z_init=z_init, invert_eps_fn=invert_eps_fn)  # fmt: skip
    ends = np.cumsum([len(p.noise) for p in pairs])
    return np.split(z0, ends[:-1])


def transfer_pairs(model: ModelFolder | str | Path | None, runtime: Backend | None,
                   pairs: Sequence[tuple[MotionInput, StyleInput]], options: SamplingOptions | None = None, *,
                   progress: Progress | None = None, **changes: object) -> list[TransferResult]:  # fmt: skip
    """Many (content, style) pairs with every window of every pair in one network call per sampling step (the
    throughput path). Pair k samples with seed ``options.seed + k``: its result is what a `StyleTransferSession`
    gives that pair alone with that seed (up to float rounding of the larger batch)."""
    first = StyleTransferSession(model, runtime, options=options, **changes)
    sessions = [first] + [StyleTransferSession(first.model, first.backend, options=first.options)
                          for _ in range(len(pairs) - 1)]  # fmt: skip
    for session, (content, style) in zip(sessions, pairs):
        session.prepare(content, style)
    options = first.options
    inputs = [session._sampling_inputs(options.replace(seed=options.seed + k)) for k, session in enumerate(sessions)]
    latents = _sample(first.backend, first.model, inputs, options, progress)
    return [session._decode(z0, options) for session, z0 in zip(sessions, latents)]


def guided_eps_fn(backend: Backend, guidance_input: bool, z_content: np.ndarray, style: np.ndarray,
                  trajectory_emb: np.ndarray, guidance: float) -> EpsFn:  # fmt: skip
    """The guided eps(z_t, t) of B windows (z_content (B, N, L), style (B, E), trajectory_emb (B, D)).

    A ``guidance_input`` model (a guidance-distilled student) predicts the guided noise itself: one call per step
    with w = ``guidance`` for every row. Otherwise classifier-free guidance: the conditional prediction alone at
    guidance 1, else both halves (style, and the null style: zeros) in one batched call.
    """
    batch = len(z_content)
    if guidance_input:
        scales = np.full(batch, guidance, dtype=np.float32)

        def distilled_eps_fn(z_t: np.ndarray, t: int) -> np.ndarray:
            timesteps = np.full(batch, t, dtype=np.int64)
            return backend.predict_noise(z_t.astype(np.float32), timesteps, z_content, style, trajectory_emb,
                                         guidance=scales)  # fmt: skip

        return distilled_eps_fn
    if guidance == 1.0:

        def eps_fn(z_t: np.ndarray, t: int) -> np.ndarray:
            timesteps = np.full(batch, t, dtype=np.int64)
            return backend.predict_noise(z_t.astype(np.float32), timesteps, z_content, style, trajectory_emb)

        return eps_fn

    doubled_content = np.concatenate([z_content, z_content])
    doubled_style = np.concatenate([style, np.zeros_like(style)])  # the null style: zeros
    doubled_trajectory = np.concatenate([trajectory_emb, trajectory_emb])

    def eps_cond_uncond(z_t: np.ndarray, t: int) -> tuple[np.ndarray, np.ndarray]:
        z = z_t.astype(np.float32)
        timesteps = np.full(2 * batch, t, dtype=np.int64)
        eps = backend.predict_noise(np.concatenate([z, z]), timesteps, doubled_content, doubled_style,
                                    doubled_trajectory, shared_halves=True)  # fmt: skip
        return eps[:batch], eps[batch:]

    return guided(eps_cond_uncond, guidance)


Transfer = StyleTransferSession


def transfer(
    content: MotionInput,
    style: StyleInput | Sequence[StyleInput],
    *,
    options: SamplingOptions | None = None,
    model: ModelFolder | str | Path | None = None,
    runtime: Backend | None = None,
    style_weights: Sequence[float] | None = None,
    progress: Progress | None = None,
    **changes: object,
) -> TransferResult:
    """Stylize ``content`` with ``style`` in one call (see `StyleTransferSession` to re-run cheaply).

    ``model``: a `ModelFolder`, a model folder path or None (the shipped model); ``options``: a `SamplingOptions`
    (default: the model's), changed by ``changes`` (any of its field names: ``guidance=4``, ``strength=1``,
    ``backend="onnx"``, ...); ``runtime``: a `Backend` (default: the one the options name). Same inputs and seed ->
    the same result.
    """
    session = StyleTransferSession(model, runtime, options=options, **changes)
    session.prepare(content, style, style_weights)
    return session.run(progress=progress)
