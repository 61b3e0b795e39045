"""Side-by-side stick-figure previews of SMPL-22 motions, so people can judge motion by looking at it.

Every clip gets its own square panel; panels sit side by side (wrapping into rows past four) and advance
in time together: each clip is resampled by time to the output frame rate, and a clip shorter than the
longest holds its last frame. All panels share one fixed 3/4 perspective camera (from the character's
front-left, slightly above), so figures are at the same scale and directly comparable. The camera follows
each clip's root horizontally (a walk stays in view) while the ground grid, the floor shadow and a short
root trail scroll underneath, so travel stays visible. Left limbs are blue, right limbs orange, the spine
grey; foot joints get a filled red dot while in contact.

World frame as in :mod:`retarget.smpl22`: Y up, the character faces +Z, its left side is +X, metres,
floor at y = 0.

Pillow (and, for ``.mp4``, imageio-ffmpeg) are imported lazily, so importing this module costs nothing;
install them with ``pip install 'mcm-ldm[preview]'``.

    from mcm_ldm_core.preview import PreviewClip, render_preview
    render_preview([PreviewClip("content", a), PreviewClip("stylised", b)], "compare.gif")
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from retarget.resample import resample_linear
from retarget.smpl22 import JOINT_NAMES, NUM_JOINTS, PARENTS

from .files import write_atomically
from .footlock import detect_contacts
from .motion import CONTACT_JOINTS, FPS

if TYPE_CHECKING:  # pragma: no cover
    from PIL import Image as PILImage

__all__ = [
    "COLORS",
    "SUPPORTED_EXTENSIONS",
    "PreviewClip",
    "iter_frames",
    "output_frame_count",
    "project_clip",
    "render_frames",
    "render_preview",
]

SUPPORTED_EXTENSIONS = (".gif", ".mp4")
INSTALL_HINT = "pip install 'mcm-ldm[preview]'"

# A clip without contacts gets `footlock.detect_contacts`'s, the floor at y = 0: a foot joint touches it while
# below 5 cm and slower than 0.5 m/s horizontally.

COLORS: dict[str, tuple[int, int, int]] = {
    "background": (250, 250, 247),
    "grid": (168, 172, 182),
    "shadow": (221, 222, 227),
    "trail": (160, 178, 214),
    "left": (33, 102, 214),
    "right": (236, 132, 14),
    "center": (68, 70, 82),
    "head": (232, 233, 238),
    "contact": (222, 22, 34),
    "text": (28, 29, 36),
    "subtext": (112, 114, 126),
    "separator": (196, 198, 206),
}

# Camera: fixed 3/4 view shared by every panel, looking at a point above the (followed) root.
_CAM_YAW_DEG = 40.0  # around +Y, from the front (+Z) towards the character's left (+X)
_CAM_PITCH_DEG = 14.0  # above the horizon
_CAM_DISTANCE_M = 4.3
_CAM_TARGET_Y_M = 0.85
_CAM_HALF_HEIGHT_M = 1.25  # half the visible height at the target's depth
_CAM_NEAR_M = 0.05
_GRID_STEP_M = 0.5
_GRID_RADIUS_M = 2.0  # the grid is a disc around the followed root, fading out towards its rim
_GRID_SEGMENTS = 8  # pieces per grid line, each with its own fade
_FOLLOW_WINDOW_S = 0.5  # the camera follows a centred moving average of the root (keeps the sway visible)
_TRAIL_S = 2.0  # seconds of root trail drawn on the floor (a dot every _TRAIL_DOT_S)
_TRAIL_DOT_S = 0.2
_HEAD_RADIUS_M = 0.095
_SUPERSAMPLE = 2  # geometry is drawn at 2x and box-downsampled: cheap antialiasing
_MAX_COLUMNS = 4


@dataclass
class PreviewClip:
    """One motion to preview.

    label: the title of its panel.
    joints_m: ``(T, 22, 3)`` SMPL-22 world joint positions in metres (Y up, floor at y = 0).
    contacts: ``(T, 4)`` foot contacts (left ankle, left foot, right ankle, right foot) as 0/1 or bool,
        or None to derive them (height < 5 cm and horizontal speed < 0.5 m/s: `footlock.detect_contacts`).
    fps: frame rate of ``joints_m``.
    """

    label: str
    joints_m: np.ndarray
    contacts: np.ndarray | None = None
    fps: float = FPS

    def __post_init__(self) -> None:
        _validate_clip(self, None)


# ----------------------------------------------------------------------------------------------------------
# Validation and preparation (numpy only)


def _validate_clip(clip: object, index: int | None) -> tuple[np.ndarray, np.ndarray | None, float]:
    where = "PreviewClip" if index is None else f"clip {index}"
    if not isinstance(clip, PreviewClip):
        raise TypeError(f"{where}: expected a PreviewClip, got {type(clip).__name__}")
    if not isinstance(clip.label, str):
        raise ValueError(f"{where}: label must be a str, got {type(clip.label).__name__}")
    where = f"{where} ({clip.label!r})"
    try:
        joints = np.asarray(clip.joints_m, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: joints_m is not a numeric array: {exc}") from None
    if joints.ndim != 3 or joints.shape[1:] != (NUM_JOINTS, 3) or joints.shape[0] < 1:
        raise ValueError(f"{where}: joints_m must have shape (T>=1, {NUM_JOINTS}, 3), got {joints.shape}")
    if not np.isfinite(joints).all():
        raise ValueError(f"{where}: joints_m contains NaN or infinite values")
    contacts = None
    if clip.contacts is not None:
        try:
            raw = np.asarray(clip.contacts)
            contacts_f = raw.astype(np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{where}: contacts is not a numeric or bool array: {exc}") from None
        if raw.shape != (joints.shape[0], 4):
            raise ValueError(
                f"{where}: contacts must have shape (T, 4) = ({joints.shape[0]}, 4) "
                f"(left ankle, left foot, right ankle, right foot), got {raw.shape}"
            )
        if not np.isfinite(contacts_f).all():
            raise ValueError(f"{where}: contacts contains NaN or infinite values")
        contacts = contacts_f > 0.5
    try:
        fps = float(clip.fps)
    except (TypeError, ValueError):
        raise ValueError(f"{where}: fps must be a number, got {clip.fps!r}") from None
    if not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"{where}: fps must be a positive finite number, got {clip.fps!r}")
    return joints, contacts, fps


def _check_render_args(clips: Sequence[PreviewClip], fps: float, size_px: int) -> list[tuple]:
    if isinstance(clips, PreviewClip):
        raise TypeError("clips must be a sequence of PreviewClip, not a single PreviewClip (wrap it in a list)")
    clips = list(clips)
    if not clips:
        raise ValueError("clips is empty: pass at least one PreviewClip")
    try:
        fps = float(fps)
    except (TypeError, ValueError):
        raise ValueError(f"fps must be a number, got {fps!r}") from None
    if not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be a positive finite number, got {fps!r}")
    if isinstance(size_px, bool) or not isinstance(size_px, (int, np.integer)) or not 64 <= size_px <= 4096:
        raise ValueError(f"size_px must be an int in [64, 4096], got {size_px!r}")
    return [_validate_clip(clip, i) for i, clip in enumerate(clips)]


def _frame_count(checked: list[tuple], fps: float) -> int:
    # A clip of T frames at f fps lasts T / f seconds.
    return max(max(1, math.ceil(len(joints) / clip_fps * fps - 1e-6)) for joints, _, clip_fps in checked)


def output_frame_count(clips: Sequence[PreviewClip], fps: float = 20) -> int:
    """Number of frames ``render_frames`` / ``render_preview`` produce: ``ceil(longest duration * fps)``,
    where a clip of T frames at f fps lasts T / f seconds."""
    return _frame_count(_check_render_args(clips, fps, 320), float(fps))


@dataclass
class _Prepared:
    label: str
    joints: np.ndarray  # (N, 22, 3) resampled to the output times
    contacts: np.ndarray  # (N, 4) bool
    follow: np.ndarray  # (N, 2) camera follow point (x, z)
    now: np.ndarray  # (N,) output time, seconds
    ended: np.ndarray  # (N,) bool, the output time is past the clip's duration (it holds its last frame)
    duration: float


def _prepare(checked: tuple, label: str, fps_out: float, n_out: int) -> _Prepared:
    joints, contacts, fps = checked
    t_count = joints.shape[0]
    if contacts is None:
        contacts = detect_contacts(joints, fps, floor_y=0.0)
    # Camera follow point: centred moving average of the root's x, z at the clip's own fps, padded by odd
    # reflection at both ends so that straight-line constant-speed travel is followed exactly.
    root_xz = joints[:, 0, [0, 2]]
    half = min(int(round(_FOLLOW_WINDOW_S * fps / 2)), t_count - 1)
    if half > 0:
        head = 2 * root_xz[0] - root_xz[1 : half + 1][::-1]
        tail = 2 * root_xz[-1] - root_xz[-half - 1 : -1][::-1]
        padded = np.concatenate([head, root_xz, tail])
        kernel = np.ones(2 * half + 1) / (2 * half + 1)
        follow_src = np.stack([np.convolve(padded[:, c], kernel, mode="valid") for c in range(2)], axis=1)
    else:
        follow_src = root_xz
    t_out = np.arange(n_out) / fps_out
    src = np.minimum(t_out * fps, t_count - 1)
    joints_out = resample_linear(joints, fps, fps_out, n_out)  # past the clip's end: its last frame
    follow = resample_linear(follow_src, fps, fps_out, n_out)
    nearest = np.minimum(np.floor(src + 0.5).astype(np.int64), t_count - 1)
    return _Prepared(
        label=label,
        joints=joints_out,
        contacts=contacts[nearest],
        follow=follow,
        now=t_out,
        ended=t_out >= t_count / fps - 1e-9,
        duration=t_count / fps,
    )


class _Camera:
    """Fixed 3/4 perspective camera for a square panel of ``size`` pixels, target at the origin's column."""

    def __init__(self, size: float) -> None:
        yaw, pitch = math.radians(_CAM_YAW_DEG), math.radians(_CAM_PITCH_DEG)
        target = np.array([0.0, _CAM_TARGET_Y_M, 0.0])
        direction = np.array([math.sin(yaw) * math.cos(pitch), math.sin(pitch), math.cos(yaw) * math.cos(pitch)])
        self.eye = target + _CAM_DISTANCE_M * direction
        forward = -direction
        right = np.cross(forward, [0.0, 1.0, 0.0])
        right /= np.linalg.norm(right)
        up = np.cross(right, forward)
        self.basis = np.stack([right, up, forward], axis=1)  # world -> (right, up, forward) columns
        self.size = float(size)
        self.focal = (size / 2) * _CAM_DISTANCE_M / _CAM_HALF_HEIGHT_M

    def to_camera(self, points: np.ndarray) -> np.ndarray:
        return (points - self.eye) @ self.basis

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixel coordinates ``(..., 2)`` (x right, y down) and depth ``(...)`` of world points ``(..., 3)``
        given relative to the followed root."""
        cam = self.to_camera(points)
        depth = cam[..., 2]
        z = np.maximum(depth, _CAM_NEAR_M)
        xy = np.empty(cam.shape[:-1] + (2,))
        xy[..., 0] = self.size / 2 + self.focal * cam[..., 0] / z
        xy[..., 1] = self.size / 2 - self.focal * cam[..., 1] / z
        return xy, depth


def _relative(prep: _Prepared) -> np.ndarray:
    """Joints relative to the camera follow point (horizontal only)."""
    offset = np.zeros((len(prep.follow), 1, 3))
    offset[:, 0, 0] = prep.follow[:, 0]
    offset[:, 0, 2] = prep.follow[:, 1]
    return prep.joints - offset


def project_clip(clip: PreviewClip, *, fps: float = 20, size_px: int = 320) -> np.ndarray:
    """Pixel coordinates ``(N, 22, 2)`` (x right, y down) of the clip's joints inside its own panel, frame by
    frame as the renderer draws them (resampled to ``fps``, camera following the root)."""
    checked = _check_render_args([clip], fps, size_px)
    n_out = _frame_count(checked, float(fps))
    prep = _prepare(checked[0], clip.label, float(fps), n_out)
    xy, _ = _Camera(size_px).project(_relative(prep))
    return xy


# ----------------------------------------------------------------------------------------------------------
# Drawing (Pillow, imported lazily)


def _require_pillow():
    try:
        from PIL import Image, ImageDraw, ImageFont
    except ImportError as exc:
        raise RuntimeError(f"motion previews need Pillow: {INSTALL_HINT} ({exc})") from exc
    return Image, ImageDraw, ImageFont


def _require_ffmpeg():
    try:
        import imageio_ffmpeg
    except ImportError as exc:
        raise RuntimeError(f"MP4 previews need imageio-ffmpeg: {INSTALL_HINT} ({exc})") from exc
    try:
        imageio_ffmpeg.get_ffmpeg_exe()
    except RuntimeError as exc:
        raise RuntimeError(f"imageio-ffmpeg has no usable ffmpeg binary: {INSTALL_HINT} ({exc})") from exc
    return imageio_ffmpeg


@lru_cache(maxsize=16)
def _font(size: int):
    _, _, ImageFont = _require_pillow()
    try:
        return ImageFont.load_default(size=size)  # scalable font, Pillow >= 10.1 with FreeType
    except (TypeError, AttributeError, OSError, ImportError):
        return ImageFont.load_default()


def _blend(color: tuple[int, int, int], toward: tuple[int, int, int], amount: float) -> tuple[int, int, int]:
    return tuple(int(round(c + (t - c) * amount)) for c, t in zip(color, toward))


def _bone_side(joint: int) -> str:
    name = JOINT_NAMES[joint]
    return "left" if name.startswith("left_") else "right" if name.startswith("right_") else "center"


_BONES = np.array([(PARENTS[j], j) for j in range(1, NUM_JOINTS)])  # (21, 2) parent, child
_BONE_SIDES = [_bone_side(j) for j in range(1, NUM_JOINTS)]
_HEAD = JOINT_NAMES.index("head")
_FADE_LEVELS = 6  # lightening levels for far-side bones and the grid fade


def _grid_segments(cx: float, cz: float) -> tuple[np.ndarray, np.ndarray]:
    """Grid pieces (S, 2, 3) relative to the follow point (cx, cz) and their fade level (S,) in [0, 1]."""
    step, radius = _GRID_STEP_M, _GRID_RADIUS_M
    pieces, fades = [], []
    for axis, centre in ((0, cx), (2, cz)):
        first = math.ceil((centre - radius) / step)
        last = math.floor((centre + radius) / step)
        values = np.arange(first, last + 1) * step - centre  # line offsets from the follow point
        values = values[np.abs(values) < radius - 1e-6]
        if values.size == 0:
            continue
        half = np.sqrt(radius**2 - values**2)  # chord half-length inside the disc
        s = np.linspace(-1.0, 1.0, _GRID_SEGMENTS + 1)
        along = half[:, None] * s[None, :]  # (L, K+1)
        start, end = along[:, :-1], along[:, 1:]
        mid = (start + end) / 2
        dist = np.sqrt(values[:, None] ** 2 + mid**2) / radius
        seg = np.zeros(start.shape + (2, 3))
        seg[..., 0, axis] = values[:, None]
        seg[..., 1, axis] = values[:, None]
        seg[..., 0, 2 - axis] = start
        seg[..., 1, 2 - axis] = end
        pieces.append(seg.reshape(-1, 2, 3))
        fades.append(np.clip(dist, 0, 1).reshape(-1) ** 2)
    if not pieces:
        return np.zeros((0, 2, 3)), np.zeros(0)
    return np.concatenate(pieces), np.concatenate(fades)


class _PanelGeometry:
    """Everything of one clip projected once, in supersampled panel pixels, ready to draw frame by frame."""

    def __init__(self, prep: _Prepared, camera: _Camera, fps_out: float) -> None:
        self.prep = prep
        rel = _relative(prep)
        self.joints_xy, depth = camera.project(rel)  # (N, 22, 2), (N, 22)
        floor = rel.copy()
        floor[..., 1] = 0.0
        self.shadow_xy, _ = camera.project(floor)
        # Bone depth order (far first) and far-side lightening relative to the root's depth.
        bone_depth = (depth[:, _BONES[:, 0]] + depth[:, _BONES[:, 1]]) / 2  # (N, 21)
        self.bone_order = np.argsort(-bone_depth, axis=1, kind="stable")
        far = np.clip((bone_depth - depth[:, :1]) / 0.35, 0.0, 1.0)
        self.bone_fade = np.round(far * (_FADE_LEVELS - 1)).astype(int)  # 0 (near) .. levels-1 (far)
        dist = np.maximum(depth[:, _HEAD], _CAM_NEAR_M)
        self.head_r = camera.focal * _HEAD_RADIUS_M / dist
        self.camera = camera
        # Root trail on the floor, in world coordinates, projected per frame relative to the follow point.
        self.trail_every = max(1, int(round(_TRAIL_DOT_S * fps_out)))
        self.trail_dots = max(1, int(round(_TRAIL_S / _TRAIL_DOT_S)))
        live = np.flatnonzero(~prep.ended)
        self.last_live_frame = int(live[-1]) if live.size else 0
        self.root_floor = np.stack([prep.joints[:, 0, 0], np.zeros(len(prep.joints)), prep.joints[:, 0, 2]], 1)


class _Style:
    def __init__(self, size_px: int) -> None:
        ss = _SUPERSAMPLE
        bg = COLORS["background"]
        self.bone_w = max(2, int(round(size_px * ss / 78)))
        self.shadow_w = max(2, int(round(self.bone_w * 0.9)))
        self.grid_w = max(1, int(round(size_px * ss / 320)))
        self.trail_r = max(1.5, size_px * ss / 220)
        self.trail_colors = [_blend(COLORS["trail"], bg, lvl / _FADE_LEVELS) for lvl in range(_FADE_LEVELS)]
        self.contact_r = max(3.0 * ss, size_px * ss / 48)
        self.side_colors = {
            side: [_blend(COLORS[side], bg, 0.5 * lvl / (_FADE_LEVELS - 1)) for lvl in range(_FADE_LEVELS)]
            for side in ("left", "right", "center")
        }
        self.grid_colors = [_blend(COLORS["grid"], bg, lvl / (_FADE_LEVELS - 1)) for lvl in range(_FADE_LEVELS)]
        self.label_font = _font(max(10, int(round(size_px * 0.05))))
        self.small_font = _font(max(9, int(round(size_px * 0.036))))
        self.margin = max(4, int(round(size_px * 0.025)))


def _layout(n: int) -> tuple[int, int]:
    """(columns, rows): side by side up to four panels, then balanced rows."""
    rows = math.ceil(n / _MAX_COLUMNS)
    cols = math.ceil(n / rows)
    return cols, rows


def _draw_panel(draw, geo: _PanelGeometry, k: int, ox: float, oy: float, style: _Style, size: float) -> None:
    """Draw frame ``k`` of one panel's geometry (supersampled pixels) at offset (ox, oy)."""
    prep = geo.prep
    camera = geo.camera
    off = np.array([ox, oy])

    # Ground grid: a fading disc of lines that scrolls under the followed root.
    cx, cz = prep.follow[k]
    segs, fades = _grid_segments(float(cx), float(cz))
    if len(segs):
        seg_xy, seg_depth = camera.project(segs)
        seg_xy = seg_xy + off
        levels = np.minimum((fades * _FADE_LEVELS).astype(int), _FADE_LEVELS - 1)
        visible = (seg_depth > _CAM_NEAR_M).all(axis=1)
        for (a, b), lvl, vis in zip(seg_xy.tolist(), levels.tolist(), visible.tolist()):
            if vis and lvl < _FADE_LEVELS - 1:
                draw.line((a[0], a[1], b[0], b[1]), fill=style.grid_colors[lvl], width=style.grid_w)

    # Root trail on the floor: a dot every _TRAIL_DOT_S over the last _TRAIL_S, fading with age.
    if geo.trail_dots:
        k_clip = min(k, geo.last_live_frame)  # a clip that has ended holds its trail too
        ages = np.arange(geo.trail_dots) * geo.trail_every + (k_clip % geo.trail_every)
        idx = k_clip - ages
        ages, idx = ages[idx >= 0], idx[idx >= 0]
        if len(idx):
            pts = geo.root_floor[idx] - np.array([cx, 0.0, cz])
            trail_xy, trail_depth = camera.project(pts)
            r = style.trail_r
            for (x, y), age, d in zip((trail_xy + off).tolist(), ages.tolist(), trail_depth.tolist()):
                if age > 0 and d > _CAM_NEAR_M:
                    lvl = min(_FADE_LEVELS - 1, int(age / (geo.trail_dots * geo.trail_every) * _FADE_LEVELS))
                    draw.ellipse((x - r, y - r, x + r, y + r), fill=style.trail_colors[lvl])

    # Floor shadow of the skeleton.
    shadow = (geo.shadow_xy[k] + off).tolist()
    for p, c in _BONES.tolist():
        draw.line((*shadow[p], *shadow[c]), fill=COLORS["shadow"], width=style.shadow_w)

    # Skeleton, far bones first; round caps at both ends.
    joints = (geo.joints_xy[k] + off).tolist()
    r_cap = style.bone_w / 2
    for b in geo.bone_order[k].tolist():
        p, c = _BONES[b]
        color = style.side_colors[_BONE_SIDES[b]][geo.bone_fade[k, b]]
        (x0, y0), (x1, y1) = joints[p], joints[c]
        draw.line((x0, y0, x1, y1), fill=color, width=style.bone_w)
        for x, y in ((x0, y0), (x1, y1)):
            draw.ellipse((x - r_cap, y - r_cap, x + r_cap, y + r_cap), fill=color)
        if c == _HEAD:
            hx, hy = joints[_HEAD]
            r = float(geo.head_r[k])
            draw.ellipse(
                (hx - r, hy - r, hx + r, hy + r),
                fill=COLORS["head"],
                outline=style.side_colors["center"][geo.bone_fade[k, b]],
                width=max(1, style.bone_w * 2 // 3),
            )

    # Foot contacts: filled red dots with a light rim, on top of everything.
    r = style.contact_r
    rim = max(1, int(round(r / 3)))
    for col, j in enumerate(CONTACT_JOINTS):
        if prep.contacts[k, col]:
            x, y = joints[j]
            draw.ellipse((x - r, y - r, x + r, y + r), fill=COLORS["contact"], outline=COLORS["background"], width=rim)


def _fit_text(draw, text: str, font, width: float) -> str:
    if draw.textlength(text, font=font) <= width:
        return text
    while text and draw.textlength(text + "...", font=font) > width:
        text = text[:-1]
    return text + "..."


def _draw_panel_text(draw, prep: _Prepared, k: int, ox: int, oy: int, size: int, style: _Style) -> None:
    m = style.margin
    label = _fit_text(draw, prep.label, style.label_font, size - 2 * m)
    draw.text((ox + m, oy + m), label, font=style.label_font, fill=COLORS["text"])
    # The shared clock, with this clip's duration; every frame shows a new time, so no two frames are equal.
    if prep.ended[k]:
        t = f"{prep.now[k]:.2f} s (ended at {prep.duration:.2f} s)"
    else:
        t = f"{prep.now[k]:.2f} / {prep.duration:.2f} s"
    font = style.small_font
    # Bottom-aligned by the text's box (no anchors: Pillow's bitmap fallback font has none).
    y = oy + size - m - draw.textbbox((0, 0), "0.0 sleft", font=font)[3]
    words = (("left", "left"), ("right", "right"), ("contact", "contact"))
    legend_w = draw.textlength(" ".join(w for w, _ in words), font=font)
    time_w = draw.textlength(t, font=font)
    if time_w <= size - 2 * m and size >= 96:
        draw.text((ox + m, y), t, font=font, fill=COLORS["subtext"])
    # Legend, bottom right, where there is room: "left right contact" in their colours.
    if time_w + legend_w + 3 * m <= size:
        x = ox + size - m - legend_w
        for word, key in words:
            draw.text((x, y), word, font=font, fill=COLORS[key])
            x += draw.textlength(word + " ", font=font)


def _prepare_all(clips: Sequence[PreviewClip], fps: float, size_px: int):
    checked = _check_render_args(clips, fps, size_px)
    fps = float(fps)
    n_out = _frame_count(checked, fps)
    camera = _Camera(size_px * _SUPERSAMPLE)
    geos = [_PanelGeometry(_prepare(chk, clip.label, fps, n_out), camera, fps) for chk, clip in zip(checked, clips)]
    return geos, n_out


def _iter_frames(geos: list[_PanelGeometry], n_out: int, size_px: int, pad_even: bool) -> Iterator:
    Image, ImageDraw, _ = _require_pillow()
    style = _Style(size_px)
    ss = _SUPERSAMPLE
    cols, rows = _layout(len(geos))
    width, height = cols * size_px, rows * size_px
    if pad_even:
        width += width % 2
        height += height % 2
    big_size = size_px * ss
    origins = [((i % cols) * size_px, (i // cols) * size_px) for i in range(len(geos))]
    for k in range(n_out):
        frame = Image.new("RGB", (width, height), COLORS["background"])
        for geo, (ox, oy) in zip(geos, origins):
            # Each panel on its own supersampled image, so nothing spills into its neighbours.
            panel = Image.new("RGB", (big_size, big_size), COLORS["background"])
            _draw_panel(ImageDraw.Draw(panel), geo, k, 0, 0, style, big_size)
            frame.paste(panel.reduce(ss), (ox, oy))
        draw = ImageDraw.Draw(frame)
        for geo, (ox, oy) in zip(geos, origins):
            _draw_panel_text(draw, geo.prep, k, ox, oy, size_px, style)
        for c in range(1, cols):
            draw.line((c * size_px, 0, c * size_px, height), fill=COLORS["separator"], width=1)
        for r in range(1, rows):
            draw.line((0, r * size_px, width, r * size_px), fill=COLORS["separator"], width=1)
        yield frame


def iter_frames(clips: Sequence[PreviewClip], *, fps: float = 20, size_px: int = 320) -> Iterator[PILImage.Image]:
    """Yield the preview frames (RGB ``PIL.Image``, ``cols * size_px`` by ``rows * size_px``) one by one.

    Input is validated (and Pillow imported) before the first frame is yielded.
    """
    _require_pillow()
    geos, n_out = _prepare_all(clips, fps, size_px)
    return _iter_frames(geos, n_out, size_px, pad_even=False)


def render_frames(clips: Sequence[PreviewClip], *, fps: float = 20, size_px: int = 320) -> list[PILImage.Image]:
    """All preview frames as a list of RGB ``PIL.Image`` (see :func:`iter_frames`);
    ``len() == output_frame_count(clips, fps)``."""
    return list(iter_frames(clips, fps=fps, size_px=size_px))


# ----------------------------------------------------------------------------------------------------------
# Writing


def _gif_palette(Image):
    """A fixed 256-colour palette: every scheme colour blended towards the background (antialiasing)."""
    bg = COLORS["background"]
    colors: list[tuple[int, int, int]] = [bg]
    for name, color in COLORS.items():
        if name == "background":
            continue
        for i in range(16):
            colors.append(_blend(color, bg, i / 16))
    for a, b in (("left", "shadow"), ("right", "shadow"), ("center", "shadow"), ("contact", "left")):
        for i in range(1, 8):
            colors.append(_blend(COLORS[a], COLORS[b], i / 8))
    for a in ("left", "right", "center", "contact"):
        for i in range(1, 5):
            colors.append(_blend(COLORS[a], (255, 255, 255), i / 5))
    unique = list(dict.fromkeys(colors))[:256]
    unique += [bg] * (256 - len(unique))
    pal = Image.new("P", (1, 1))
    pal.putpalette([v for c in unique for v in c])
    return pal


def _gif_durations_ms(n: int, fps: float) -> list[int]:
    """Per-frame durations in ms, multiples of 10 ms (GIF's unit) whose running sum tracks k / fps."""
    ends = [int(round((k + 1) * 100 / fps)) for k in range(n)]
    durations = [(e - s) * 10 for s, e in zip([0] + ends[:-1], ends)]
    return [max(10, d) for d in durations]


def _write_gif(frames: Iterator, tmp: Path, fps: float) -> None:
    Image, _, _ = _require_pillow()
    pal = _gif_palette(Image)
    dither = getattr(getattr(Image, "Dither", Image), "NONE", 0)
    quantized = [frame.quantize(palette=pal, dither=dither) for frame in frames]
    quantized[0].save(
        tmp,
        format="GIF",
        save_all=True,
        append_images=quantized[1:],
        duration=_gif_durations_ms(len(quantized), fps),
        loop=0,
        optimize=False,
    )


def _write_mp4(frames: Iterator, tmp: Path, fps: float, size: tuple[int, int]) -> None:
    imageio_ffmpeg = _require_ffmpeg()
    writer = imageio_ffmpeg.write_frames(
        str(tmp),
        size,
        fps=fps,
        codec="libx264",
        pix_fmt_in="rgb24",
        pix_fmt_out="yuv420p",
        quality=6,
        macro_block_size=2,
        ffmpeg_log_level="error",
        output_params=["-preset", "veryfast", "-movflags", "+faststart"],
    )
    writer.send(None)
    try:
        for frame in frames:
            writer.send(frame.tobytes())
    finally:
        writer.close()


def render_preview(
    clips: Sequence[PreviewClip],
    out_path: str | Path,
    *,
    fps: float = 20,
    size_px: int = 320,
    progress: bool = True,
) -> Path:
    """Render the clips side by side into ``out_path`` (``.gif`` with Pillow, ``.mp4`` H.264/yuv420p with
    imageio-ffmpeg's ffmpeg) and return its path.

    ``output_frame_count(clips, fps)`` frames at ``fps``; each panel ``size_px`` square, up to four panels per
    row. MP4 frames are padded to even dimensions. The file is written to a temporary file in the same folder
    and moved into place with ``os.replace``, so a failure never leaves a partial or missing-but-replaced file.
    Every frame shows the shared clock (two decimals), so no two frames are equal and a GIF holds exactly
    that many frames (at fps up to 100; Pillow merges identical consecutive GIF frames).
    """
    out_path = Path(out_path)
    ext = out_path.suffix.lower()
    if ext not in SUPPORTED_EXTENSIONS:
        raise ValueError(
            f"unsupported preview extension {out_path.suffix or '(none)'!r} for {out_path.name!r}; "
            f"supported: {', '.join(SUPPORTED_EXTENSIONS)}"
        )
    _require_pillow()
    if ext == ".mp4":
        _require_ffmpeg()
    geos, n_out = _prepare_all(clips, fps, size_px)
    fps = float(fps)
    cols, rows = _layout(len(geos))
    pad_even = ext == ".mp4"
    size = (cols * size_px + (cols * size_px) % 2 * pad_even, rows * size_px + (rows * size_px) % 2 * pad_even)

    frames = _iter_frames(geos, n_out, size_px, pad_even=pad_even)
    if progress:
        from .progress import progress_bar

        frames = progress_bar(frames, total=n_out, desc=f"preview {out_path.name}", unit="frame", leave=False)

    def write(tmp: Path) -> None:
        if ext == ".gif":
            _write_gif(frames, tmp, fps)
        else:
            _write_mp4(frames, tmp, fps, size)

    try:
        write_atomically(out_path, write)
    finally:
        if progress and hasattr(frames, "close"):
            frames.close()
    return out_path
