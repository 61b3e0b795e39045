"""BVH (Biovision Hierarchy) motion files: read, write and forward kinematics, numpy only.

Conventions (see also :mod:`retarget.quaternion`):

* Lengths are "scaled units": the file's units multiplied by the ``scale`` given to :func:`read_bvh` /
  :func:`parse_bvh` (``scale=0.01`` turns the centimetres of the Bandai Namco files into metres).
  :func:`write_bvh` divides by its ``scale`` again, so ``read(scale=s) -> write(scale=s)`` reproduces the file.
* Rotation channels are degrees in the file and in :attr:`BVHClip.motion`; a joint's Euler angles compose
  intrinsically in the order of its rotation channels (``Zrotation Xrotation Yrotation`` means
  ``R = Rz @ Rx @ Ry``). Quaternions are ``(w, x, y, z)``.
* Joints are stored in file order (depth-first pre-order), so a parent always comes before its children.
  End Sites are not joints; their offsets live in :attr:`BVHSkeleton.end_sites`.
* Position channels *replace* the OFFSET on the axes they cover (what the Bandai Namco files and Blender's
  importer assume); joints without position channels use their OFFSET.

Parsing rules and decisions (each one has a test in ``tests/retarget/test_bvh.py``):

* Every problem with a file raises :class:`BVHError`, whose message starts ``<file>:<line>:``. Nothing else
  escapes from :func:`parse_bvh` for any input (fuzz-tested); :func:`read_bvh` may also raise ``OSError``
  when the file cannot be opened.
* ``.bvh.gz``: gzip data is recognised by its magic bytes (whatever the extension); decompressed size is
  capped at :data:`MAX_DECOMPRESSED_BYTES`.
* Keywords and channel names are matched case-insensitively; tabs, spaces, blank lines, CRLF and CR-only line
  ends, a UTF-8 BOM and a missing final newline are all accepted. Several ROOTs are allowed (each gets
  parent -1).
* ``CHANNELS n`` takes 0..6 distinct names out of the six standard ones, in any order. A joint without a
  CHANNELS line has 0 channels. OFFSET and CHANNELS must come before the joint's children. A skeleton whose
  joints have no channels at all is rejected (there would be no motion to read).
* Frames: every non-blank line after ``Frame Time:`` is one frame and must hold exactly one value per
  channel. Fewer frame lines than ``Frames:`` says (a truncated file) is an error; **more frame lines than**
  ``Frames:`` **says is an error too** (we refuse to guess which count is right). ``Frames: 0`` is valid.
  The frame count is never used to allocate memory, so a file claiming 10^12 frames fails quickly.
* Readers that need motion (``mcm_ldm_core.motion_io``) pass ``min_frames=1``: then ``Frames: 0`` (a
  skeleton-only file) is a :class:`BVHError` at the ``Frames:`` line, like a file with no MOTION section.
* ``Frame Time`` missing, zero, negative or not finite: :class:`BVHError`. (Blender instead guesses the scene
  frame rate for a missing one and skips updating the scene fps for zero; we prefer a clear error.)
* Values must be finite numbers (NaN and inf are errors, also after scaling).

Workarounds copied from Blender's BVH importer (``io_anim_bvh/import_bvh.py``), labelled ``[blender-*]`` in the
code below:

* ``[blender-cr]`` old Mac files with CR-only line ends.
* ``[blender-name-spaces]`` a joint name with spaces is joined with underscores (``JOINT Left Arm`` ->
  ``Left_Arm``).
* ``[blender-end-site-name]`` words after ``End Site`` are ignored.
* ``[blender-duplicate-names]`` duplicate joint names are renamed ``name.001``, ``name.002``, ... (Blender
  objects and bones get such names; its importer would otherwise silently merge the two joints).
* ``[blender-partial-rotation]`` joints with only one or two rotation channels: the missing axes are zero and
  come last in the order (Blender fails on these).
* ``[blender-case]`` keywords are case-insensitive.
* ``[blender-frames-zero]`` ``Frames: 0`` (a file used only to store a skeleton) is accepted.
"""

from __future__ import annotations

import gzip
import io
import os
import re
import tempfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from retarget import quaternion as quat
from retarget.kinematics import forward_kinematics

__all__ = [
    "CHANNEL_NAMES",
    "BVHClip",
    "BVHError",
    "BVHSkeleton",
    "format_bvh",
    "forward_kinematics",
    "parse_bvh",
    "read_bvh",
    "write_bvh",
]

#: The six standard channel names, canonical spelling.
CHANNEL_NAMES: tuple[str, ...] = ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation")
_CHANNEL_LOOKUP = {name.lower(): name for name in CHANNEL_NAMES}

#: Limits on what a file may declare; anything beyond is treated as corrupt.
MAX_JOINTS = 10_000
MAX_DECOMPRESSED_BYTES = 1 << 30

_FRAMES_RE = re.compile(r"^\s*frames\s*:\s*(\S*)\s*$", re.IGNORECASE)
_FRAME_TIME_RE = re.compile(r"^\s*frame\s+time\s*:\s*(\S*)\s*$", re.IGNORECASE)
_UINT_RE = re.compile(r"^\+?[0-9]{1,18}$")


class BVHError(ValueError):
    """A malformed BVH file. ``str(err)`` reads ``<source>:<line>: <message>``; the parts are attributes."""

    def __init__(self, source: str, line: int, message: str) -> None:
        self.source = source
        self.line = line
        self.message = message
        super().__init__(f"{source}:{line}: {message}")

    def __reduce__(self):  # keep pickling (e.g. through multiprocessing) working with our 3-argument init
        return (type(self), (self.source, self.line, self.message))


# ----------------------------------------------------------------------------------------------------------------
# Data classes


@dataclass(eq=False)
class BVHSkeleton:
    """A BVH hierarchy.

    Attributes:
        names: joint names ``(J,)``, End Sites excluded, unique.
        parents: ``(J,)`` int, parent index or -1 for a root; parents come before their children.
        offsets: ``(J, 3)`` float, OFFSET of each joint from its parent, scaled units.
        channels: per joint, its channel names in file order (0..6 of :data:`CHANNEL_NAMES`).
        end_sites: joint index -> End Site offset ``(3,)``, scaled units (first End Site only, if a joint has
            several).
    """

    names: list[str]
    parents: np.ndarray
    offsets: np.ndarray
    channels: list[tuple[str, ...]]
    end_sites: dict[int, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.names = [str(n) for n in self.names]
        self.parents = np.asarray(self.parents, dtype=np.int64).reshape(-1)
        self.offsets = np.asarray(self.offsets, dtype=np.float64).reshape(-1, 3)
        self.channels = [tuple(_canonical_channel(c) for c in chans) for chans in self.channels]
        self.end_sites = {int(j): np.asarray(v, dtype=np.float64).reshape(3) for j, v in self.end_sites.items()}
        n = len(self.names)
        if not (len(self.parents) == len(self.offsets) == len(self.channels) == n):
            raise ValueError(
                f"inconsistent skeleton: {n} names, {len(self.parents)} parents, {len(self.offsets)} offsets, "
                f"{len(self.channels)} channel lists"
            )
        if len(set(self.names)) != n:
            raise ValueError("joint names must be unique")
        for j, p in enumerate(self.parents):
            if not -1 <= p < j:
                raise ValueError(f"joint {j} ({self.names[j]}): parent {p} must be -1 or an earlier joint")
        for j, chans in enumerate(self.channels):
            if len(set(chans)) != len(chans) or len(chans) > 6:
                raise ValueError(f"joint {self.names[j]}: bad channels {chans}")
        for j in self.end_sites:
            if not 0 <= j < n:
                raise ValueError(f"end site for joint {j} out of range")

    @property
    def num_joints(self) -> int:
        """Number of joints ``J``."""
        return len(self.names)

    @property
    def num_channels(self) -> int:
        """Total number of channels ``C`` (columns of the motion block)."""
        return sum(len(c) for c in self.channels)

    @property
    def channel_slices(self) -> list[slice]:
        """Per joint, the slice of motion columns holding its channels."""
        starts = self._channel_starts()
        return [slice(s, s + len(c)) for s, c in zip(starts, self.channels)]

    def _channel_starts(self) -> list[int]:
        starts = []
        start = 0
        for chans in self.channels:
            starts.append(start)
            start += len(chans)
        return starts

    def joint_index(self, name: str) -> int:
        """Index of the joint called ``name`` (``ValueError`` if absent)."""
        return self.names.index(name)

    def children(self, j: int) -> list[int]:
        """Indices of the direct children of joint ``j``."""
        return [int(c) for c in np.flatnonzero(self.parents == j)]

    def rotation_order(self, j: int) -> str:
        """Euler order of joint ``j`` as an axis string like ``"ZXY"`` (intrinsic, channel order).

        Axes without a rotation channel are appended in X, Y, Z order with angle zero; a joint with no rotation
        channels at all gets ``"XYZ"`` (its rotation is the identity), as in Blender.
        """
        axes = [c[0] for c in self.channels[j] if c.endswith("rotation")]
        return "".join(axes) + "".join(a for a in "XYZ" if a not in axes)

    def _rotation_columns(self, j: int, start: int) -> tuple[str, list[int]]:
        """(order, motion column of each of the order's 3 axes or -1 when the joint lacks that channel).

        ``start`` is the joint's first motion column (from :meth:`_channel_starts`).
        """
        cols = {c[0]: start + k for k, c in enumerate(self.channels[j]) if c.endswith("rotation")}
        order = self.rotation_order(j)
        return order, [cols.get(a, -1) for a in order]

    def _position_columns(self, j: int, start: int) -> list[tuple[int, int]]:
        """(axis 0..2, motion column) for each position channel of joint ``j`` whose first column is ``start``."""
        return [("XYZ".index(c[0]), start + k) for k, c in enumerate(self.channels[j]) if c.endswith("position")]

    def position_columns(self) -> np.ndarray:
        """Indices of all position channels in the motion columns, ``(P,)`` int."""
        starts = self._channel_starts()
        cols = [col for j in range(self.num_joints) for _, col in self._position_columns(j, starts[j])]
        return np.asarray(cols, dtype=np.int64)


@dataclass(eq=False)
class BVHClip:
    """A skeleton plus motion.

    Attributes:
        skeleton: the hierarchy.
        frame_time_s: seconds per frame (> 0).
        motion: ``(T, C)`` raw channel values in file column order: positions in scaled units, rotations in
            degrees.
    """

    skeleton: BVHSkeleton
    frame_time_s: float
    motion: np.ndarray

    def __post_init__(self) -> None:
        self.frame_time_s = float(self.frame_time_s)
        self.motion = np.asarray(self.motion, dtype=np.float64)
        if not (np.isfinite(self.frame_time_s) and self.frame_time_s > 0):
            raise ValueError(f"frame_time_s must be positive and finite, got {self.frame_time_s}")
        c = self.skeleton.num_channels
        if self.motion.ndim == 1 and self.motion.size == 0:
            self.motion = self.motion.reshape(0, c)
        if self.motion.ndim != 2 or self.motion.shape[1] != c:
            raise ValueError(f"motion must have shape (T, {c}), got {self.motion.shape}")

    @property
    def num_frames(self) -> int:
        """Number of frames ``T``."""
        return int(self.motion.shape[0])

    @property
    def fps(self) -> float:
        """Frames per second, ``1 / frame_time_s``."""
        return 1.0 / self.frame_time_s

    def local_rotations(self) -> np.ndarray:
        """Joint rotations relative to the parent, ``(T, J, 4)`` unit quaternions (w, x, y, z)."""
        sk = self.skeleton
        q = quat.identity((self.num_frames, sk.num_joints))
        groups: dict[str, list[tuple[int, list[int]]]] = {}
        starts = sk._channel_starts()
        for j in range(sk.num_joints):
            order, cols = sk._rotation_columns(j, starts[j])
            if any(c >= 0 for c in cols):
                groups.setdefault(order, []).append((j, cols))
        padded = np.concatenate([self.motion, np.zeros((self.num_frames, 1))], axis=1)  # column -1 reads 0
        for order, items in groups.items():
            joints = [j for j, _ in items]
            cols = np.asarray([c for _, c in items])  # (Jg, 3)
            angles_deg = padded[:, cols]  # (T, Jg, 3)
            q[:, joints] = quat.from_euler(np.deg2rad(angles_deg), order)
        return q

    def local_translations(self) -> np.ndarray:
        """Joint translations relative to the parent, ``(T, J, 3)`` scaled units.

        Position channels replace the OFFSET on their axes; other axes (and joints) keep the OFFSET.
        """
        sk = self.skeleton
        t = np.broadcast_to(sk.offsets, (self.num_frames, sk.num_joints, 3)).copy()
        starts = sk._channel_starts()
        for j in range(sk.num_joints):
            for axis, col in sk._position_columns(j, starts[j]):
                t[:, j, axis] = self.motion[:, col]
        return t

    def world_positions(self) -> np.ndarray:
        """Joint positions in the BVH world frame, ``(T, J, 3)`` scaled units, by forward kinematics."""
        pos, _ = forward_kinematics(self.skeleton.parents, self.local_rotations(), self.local_translations())
        return pos

    @classmethod
    def from_local(
        cls,
        skeleton: BVHSkeleton,
        frame_time_s: float,
        local_rotations: np.ndarray,
        local_translations: np.ndarray | None = None,
    ) -> BVHClip:
        """Build a clip from local rotations ``(T, J, 4)`` and translations ``(T, J, 3)`` (scaled units).

        Rotations become Euler angles (degrees) in each joint's own channel order, unwrapped over time so the
        curves have no 360-degree jumps. Joints without rotation channels ignore their rotation; joints with
        only some rotation axes keep those angles and lose the rest. Translations are written only into
        position channels (joints without them ignore theirs); ``None`` writes each joint's OFFSET.
        """
        rot = np.asarray(local_rotations, dtype=np.float64)
        j_count = skeleton.num_joints
        if rot.ndim != 3 or rot.shape[1:] != (j_count, 4):
            raise ValueError(f"local_rotations must be (T, {j_count}, 4), got {rot.shape}")
        t_count = rot.shape[0]
        if local_translations is not None:
            trans = np.asarray(local_translations, dtype=np.float64)
            if trans.shape != (t_count, j_count, 3):
                raise ValueError(f"local_translations must be ({t_count}, {j_count}, 3), got {trans.shape}")
        else:
            trans = None
        motion = np.zeros((t_count, skeleton.num_channels))
        groups: dict[str, list[tuple[int, list[int]]]] = {}
        starts = skeleton._channel_starts()
        for j in range(j_count):
            for axis, col in skeleton._position_columns(j, starts[j]):
                motion[:, col] = skeleton.offsets[j, axis] if trans is None else trans[:, j, axis]
            order, cols = skeleton._rotation_columns(j, starts[j])
            if any(c >= 0 for c in cols):
                groups.setdefault(order, []).append((j, cols))
        for order, items in groups.items():
            joints = [j for j, _ in items]
            angles = quat.to_euler(quat.normalize(rot[:, joints]), order)  # (T, Jg, 3) radians
            if t_count > 1:
                angles = np.unwrap(angles, axis=0)
            angles = np.rad2deg(angles)
            for g, (_, cols) in enumerate(items):
                for k, col in enumerate(cols):
                    if col >= 0:
                        motion[:, col] = angles[:, g, k]
        return cls(skeleton=skeleton, frame_time_s=frame_time_s, motion=motion)


# ----------------------------------------------------------------------------------------------------------------
# Parsing


def _canonical_channel(name: str) -> str:
    try:
        return _CHANNEL_LOOKUP[str(name).lower()]
    except KeyError:
        raise ValueError(f"unknown channel name {name!r}") from None


def _check_scale(scale: float) -> float:
    scale = float(scale)
    if not (np.isfinite(scale) and scale > 0):
        raise ValueError(f"scale must be positive and finite, got {scale}")
    return scale


class _Tokens:
    """Whitespace tokens of the hierarchy, line by line, with 1-based line numbers for messages."""

    def __init__(self, lines: list[str], source: str, eof_line: int) -> None:
        self.lines = lines
        self.source = source
        self.eof_line = eof_line
        self.li = -1  # index of the current line
        self.toks: list[str] = []
        self.ti = 0

    def _fill(self) -> bool:
        while self.ti >= len(self.toks):
            if self.li + 1 >= len(self.lines):
                return False
            self.li += 1
            self.toks = self.lines[self.li].split()
            self.ti = 0
        return True

    def peek(self) -> str | None:
        return self.toks[self.ti] if self._fill() else None

    @property
    def line(self) -> int:
        """Line number of the next token, or of the end of the file."""
        return self.li + 1 if self._fill() else self.eof_line

    def error(self, message: str, line: int | None = None) -> BVHError:
        return BVHError(self.source, self.line if line is None else line, message)

    def next(self, what: str) -> str:
        tok = self.peek()
        if tok is None:
            raise self.error(f"unexpected end of file, expected {what}")
        self.ti += 1
        return tok

    def rest_of_line(self) -> list[str]:
        """The remaining tokens of the current line (consumed)."""
        rest = self.toks[self.ti :]
        self.ti = len(self.toks)
        return rest

    def expect(self, keyword: str, context: str) -> None:
        tok = self.peek()
        if tok is None or tok.upper() != keyword.upper():
            got = "end of file" if tok is None else repr(tok)
            raise self.error(f"expected {keyword!r} {context}, got {got}")
        self.ti += 1

    def number(self, what: str, scale: float = 1.0) -> float:
        """The next token as a finite float, times ``scale``."""
        line = self.line
        tok = self.next(what)
        try:
            value = float(tok) * scale
        except ValueError:
            raise self.error(f"expected a number for {what}, got {tok[:40]!r}", line) from None
        if not np.isfinite(value):
            raise self.error(f"{what} must be finite (after scaling), got {tok[:40]!r}", line)
        return value


def _split_lines(text: str) -> list[str]:
    if "\r" in text:  # CRLF, and [blender-cr] CR-only line ends of old Mac files
        text = text.replace("\r\n", "\n").replace("\r", "\n")
    return text.split("\n")


def _decode(data: bytes, source: str) -> str:
    if data[:2] == b"\x1f\x8b":
        try:
            with gzip.GzipFile(fileobj=io.BytesIO(data)) as gz:
                data = gz.read(MAX_DECOMPRESSED_BYTES + 1)
        except (OSError, EOFError, zlib.error) as exc:
            raise BVHError(source, 1, f"corrupt gzip data ({exc})") from None
        if len(data) > MAX_DECOMPRESSED_BYTES:
            raise BVHError(source, 1, f"decompressed data larger than {MAX_DECOMPRESSED_BYTES} bytes")
    if data[:3] == b"\xef\xbb\xbf":
        data = data[3:]
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        return data.decode("latin-1")  # names in legacy encodings; never fails


def parse_bvh(text: str | bytes, *, scale: float = 1.0, source: str = "<string>", min_frames: int = 0) -> BVHClip:
    """Parse BVH text (``str``, or ``bytes`` which may be gzip-compressed) into a :class:`BVHClip`.

    Args:
        text: the file contents.
        scale: multiplies every length (OFFSETs, End Sites, position channels).
        source: the name used in error messages.
        min_frames: fewer frames than this is an error (0, the default, accepts skeleton-only files;
            1 refuses them, for readers that need a motion).

    Raises:
        BVHError: for any malformed input, with ``source`` and the line number in the message.
    """
    scale = _check_scale(scale)
    min_frames = int(min_frames)
    if isinstance(text, (bytes, bytearray, memoryview)):
        text = _decode(bytes(text), source)
    text = text.removeprefix("\ufeff")
    lines = _split_lines(text)
    eof_line = max(1, len(lines) - (1 if lines[-1] == "" else 0))
    tokens = _Tokens(lines, source, eof_line)

    first = tokens.peek()
    if first is None:
        raise BVHError(source, 1, "empty file")
    if first.upper() != "HIERARCHY":  # [blender-case]
        raise tokens.error(f"not a BVH file: expected 'HIERARCHY', got {first[:40]!r}")
    tokens.next("HIERARCHY")

    skeleton = _parse_hierarchy(tokens, scale)
    frame_time, motion = _parse_motion(tokens, skeleton, scale, min_frames)
    return BVHClip(skeleton=skeleton, frame_time_s=frame_time, motion=motion)


def _parse_hierarchy(tokens: _Tokens, scale: float) -> BVHSkeleton:
    names: list[str] = []
    parents: list[int] = []
    offsets: list[tuple[float, float, float] | None] = []
    channels: list[tuple[str, ...]] = []
    end_sites: dict[int, np.ndarray] = {}
    # Per open joint: [index, has OFFSET, has CHANNELS, has children/End Site]
    stack: list[list] = []
    used_names: set[str] = set()

    def open_joint(keyword: str) -> None:
        kw_line = tokens.line
        tokens.next(keyword)
        rest = tokens.rest_of_line()
        brace_on_line = bool(rest) and rest[-1] == "{"
        if brace_on_line:
            rest = rest[:-1]
        if not rest:
            raise tokens.error(f"expected a joint name after {keyword}", kw_line)
        if any("{" in r or "}" in r for r in rest):
            raise tokens.error(f"unexpected brace in the name of {keyword} {' '.join(rest)[:40]}", kw_line)
        name = "_".join(rest)  # [blender-name-spaces]
        if name in used_names:  # [blender-duplicate-names]
            k = 1
            while f"{name}.{k:03d}" in used_names:
                k += 1
            name = f"{name}.{k:03d}"
        if len(names) >= MAX_JOINTS:
            raise tokens.error(f"more than {MAX_JOINTS} joints", kw_line)
        if not brace_on_line:
            tokens.expect("{", f"after {keyword} {name}")
        used_names.add(name)
        names.append(name)
        parents.append(stack[-1][0] if stack else -1)
        offsets.append(None)
        channels.append(())
        if stack:
            stack[-1][3] = True
        stack.append([len(names) - 1, False, False, False])

    while True:
        tok = tokens.peek()
        if tok is None:
            if stack:
                raise tokens.error(f"unexpected end of file inside JOINT {names[stack[-1][0]]} (missing '}}')")
            if names:
                raise tokens.error("unexpected end of file, expected 'MOTION' (a hierarchy without motion)")
            raise tokens.error("unexpected end of file, expected 'MOTION'")
        up = tok.upper()  # [blender-case]
        if not stack:
            if up == "ROOT":
                open_joint("ROOT")
            elif up == "MOTION":
                if not names:
                    raise tokens.error("no joints: expected 'ROOT' before 'MOTION'")
                tokens.next("MOTION")
                if tokens.rest_of_line():
                    raise tokens.error("unexpected text after 'MOTION'", tokens.li + 1)
                break
            elif up == "}":
                raise tokens.error("unbalanced '}'")
            else:
                expected = "'ROOT' or 'MOTION'" if names else "'ROOT'"
                raise tokens.error(f"expected {expected}, got {tok[:40]!r}")
            continue

        top = stack[-1]
        joint = top[0]
        jname = names[joint]
        if up == "JOINT":
            open_joint("JOINT")
        elif up == "END":
            line = tokens.line
            tokens.next("End")
            site = tokens.peek()
            if site is None or site.upper() != "SITE" or tokens.line != line:
                raise tokens.error(f"expected 'Site' after 'End' in JOINT {jname}", line)
            tokens.next("Site")
            rest = tokens.rest_of_line()  # [blender-end-site-name] ignore a name after End Site
            if rest and rest[-1] == "{":
                rest = rest[:-1]
            else:
                tokens.expect("{", f"after End Site of JOINT {jname}")
            if any("{" in r or "}" in r for r in rest):
                raise tokens.error(f"unexpected brace after End Site of JOINT {jname}", line)
            tokens.expect("OFFSET", f"in End Site of JOINT {jname}")
            site_offset = np.array([tokens.number(f"End Site OFFSET of JOINT {jname}", scale) for _ in range(3)])
            tokens.expect("}", f"to close End Site of JOINT {jname}")
            end_sites.setdefault(joint, site_offset)  # several End Sites on one joint: keep the first
            top[3] = True
        elif up == "OFFSET":
            if top[1]:
                raise tokens.error(f"second OFFSET in JOINT {jname}")
            if top[3]:
                raise tokens.error(f"OFFSET of JOINT {jname} after its children")
            tokens.next("OFFSET")
            offsets[joint] = tuple(tokens.number(f"OFFSET of JOINT {jname}", scale) for _ in range(3))
            top[1] = True
        elif up == "CHANNELS":
            if top[2]:
                raise tokens.error(f"second CHANNELS in JOINT {jname}")
            if top[3]:
                raise tokens.error(f"CHANNELS of JOINT {jname} after its children")
            tokens.next("CHANNELS")
            line = tokens.line
            count_tok = tokens.next(f"the channel count of JOINT {jname}")
            if not _UINT_RE.match(count_tok) or int(count_tok) > 6:
                raise tokens.error(f"channel count of JOINT {jname} must be 0..6, got {count_tok[:40]!r}", line)
            chans: list[str] = []
            for _ in range(int(count_tok)):
                line = tokens.line
                ctok = tokens.next(f"a channel name of JOINT {jname}")
                canonical = _CHANNEL_LOOKUP.get(ctok.lower())  # [blender-case]
                if canonical is None:
                    raise tokens.error(f"unknown channel name {ctok[:40]!r} in JOINT {jname}", line)
                if canonical in chans:
                    raise tokens.error(f"channel {canonical} repeated in JOINT {jname}", line)
                chans.append(canonical)
            channels[joint] = tuple(chans)
            top[2] = True
        elif up == "}":
            if not top[1]:
                raise tokens.error(f"JOINT {jname} has no OFFSET")
            tokens.next("}")
            stack.pop()
        else:
            raise tokens.error(f"unexpected {tok[:40]!r} in JOINT {jname}")

    if sum(len(c) for c in channels) == 0:
        raise BVHError(tokens.source, tokens.li + 1, "the hierarchy has no channels, so there is no motion to read")
    return BVHSkeleton(
        names=names,
        parents=np.asarray(parents, dtype=np.int64),
        offsets=np.asarray(offsets, dtype=np.float64),
        channels=channels,
        end_sites=end_sites,
    )


def _parse_motion(
    tokens: _Tokens, skeleton: BVHSkeleton, scale: float, min_frames: int = 0
) -> tuple[float, np.ndarray]:
    lines = tokens.lines
    source = tokens.source
    n = len(lines)
    i = tokens.li + 1  # first line after MOTION

    def next_nonblank(k: int) -> int:
        while k < n and not lines[k].strip():
            k += 1
        return k

    i = next_nonblank(i)
    if i >= n:
        raise BVHError(source, tokens.eof_line, "unexpected end of file, expected 'Frames: <count>'")
    m = _FRAMES_RE.match(lines[i])
    if not m:
        raise BVHError(source, i + 1, f"expected 'Frames: <count>', got {lines[i].strip()[:40]!r}")
    if not _UINT_RE.match(m.group(1)):
        raise BVHError(source, i + 1, f"frame count must be a non-negative integer, got {m.group(1)[:40]!r}")
    frames_line = i + 1
    frame_count = int(m.group(1))
    if frame_count < min_frames:
        what = "no motion (a skeleton-only file)" if frame_count == 0 else f"at least {min_frames} are needed"
        raise BVHError(source, frames_line, f"'Frames: {frame_count}': {what}")

    i = next_nonblank(i + 1)
    if i >= n:
        raise BVHError(source, tokens.eof_line, "unexpected end of file, expected 'Frame Time: <seconds>'")
    m = _FRAME_TIME_RE.match(lines[i])
    if not m:
        raise BVHError(source, i + 1, f"expected 'Frame Time: <seconds>', got {lines[i].strip()[:40]!r}")
    try:
        frame_time = float(m.group(1))
    except ValueError:
        raise BVHError(source, i + 1, f"frame time must be a number, got {m.group(1)[:40]!r}") from None
    if not (np.isfinite(frame_time) and frame_time > 0):
        raise BVHError(source, i + 1, f"frame time must be positive and finite, got {m.group(1)[:40]!r}")

    c = skeleton.num_channels
    flat: list[str] = []
    row_lines: list[int] = []
    for k in range(i + 1, n):
        toks = lines[k].split()
        if not toks:
            continue
        if len(row_lines) >= frame_count:
            raise BVHError(source, k + 1, f"more frame lines than 'Frames: {frame_count}' (line {frames_line})")
        if len(toks) != c:
            raise BVHError(source, k + 1, f"frame {len(row_lines)} has {len(toks)} values, expected {c}")
        flat.extend(toks)
        row_lines.append(k + 1)
    if len(row_lines) < frame_count:
        raise BVHError(
            source,
            tokens.eof_line,
            f"file ends after {len(row_lines)} of the {frame_count} frames that line {frames_line} announces",
        )

    try:
        motion = np.array(flat, dtype=np.float64).reshape(frame_count, c)
    except ValueError:
        for r, line in enumerate(row_lines):
            for tok in flat[r * c : (r + 1) * c]:
                try:
                    float(tok)
                except ValueError:
                    raise BVHError(source, line, f"not a number: {tok[:40]!r}") from None
        raise BVHError(source, row_lines[0] if row_lines else frames_line, "unreadable motion values") from None
    pos_cols = skeleton.position_columns()
    if scale != 1.0 and len(pos_cols):
        with np.errstate(over="ignore"):
            motion[:, pos_cols] *= scale
    finite = np.isfinite(motion)
    if not finite.all():
        r = int(np.flatnonzero(~finite.all(axis=1))[0])
        raise BVHError(source, row_lines[r], "NaN or infinite value in frame (after scaling)")
    return frame_time, motion


def read_bvh(path: str | os.PathLike, *, scale: float = 1.0, min_frames: int = 0) -> BVHClip:
    """Read a ``.bvh`` or ``.bvh.gz`` file; lengths are multiplied by ``scale`` (0.01: centimetres -> metres).

    ``min_frames``: as for :func:`parse_bvh` (1 refuses skeleton-only files).

    Raises:
        BVHError: malformed file (message ``<path>:<line>: ...``).
        OSError: the file cannot be read.
    """
    source = os.fspath(path)
    data = Path(path).read_bytes()
    return parse_bvh(data, scale=scale, source=source, min_frames=min_frames)


# ----------------------------------------------------------------------------------------------------------------
# Writing


def _format_name(name: str) -> str:
    """A joint name that reads back unchanged: whitespace and braces become underscores."""
    cleaned = re.sub(r"[\s{}]+", "_", name)
    return cleaned or "_"


def format_bvh(clip: BVHClip, *, scale: float = 1.0, precision: int = 6) -> str:
    """BVH text for ``clip``; lengths are divided by ``scale``, values printed with ``precision`` decimals.

    Joints are written depth-first; if the skeleton's order is not depth-first pre-order (parents before
    children is enough for :class:`BVHSkeleton`), the file's joint and column order is that of the traversal.
    """
    scale = _check_scale(scale)
    precision = int(precision)
    sk = clip.skeleton
    fmt = f"%.{precision}f"

    def vec(v: np.ndarray) -> str:
        return " ".join(fmt % float(x) for x in np.asarray(v) / scale)

    children: list[list[int]] = [[] for _ in range(sk.num_joints)]
    for j, p in enumerate(sk.parents):
        if p >= 0:
            children[int(p)].append(j)
    out = ["HIERARCHY"]
    order: list[int] = []
    # Explicit stack (deep chains must not hit the recursion limit): ("open", j, depth) / ("close", j, depth).
    stack: list[tuple[str, int, int]] = [("open", j, 0) for j in reversed(range(sk.num_joints)) if sk.parents[j] < 0]
    while stack:
        action, j, depth = stack.pop()
        ind = "\t" * depth
        if action == "close":
            if j in sk.end_sites:
                out += [f"{ind}\tEnd Site", f"{ind}\t{{", f"{ind}\t\tOFFSET {vec(sk.end_sites[j])}", f"{ind}\t}}"]
            out.append(f"{ind}}}")
            continue
        order.append(j)
        keyword = "ROOT" if sk.parents[j] < 0 else "JOINT"
        out += [f"{ind}{keyword} {_format_name(sk.names[j])}", f"{ind}{{", f"{ind}\tOFFSET {vec(sk.offsets[j])}"]
        out.append(f"{ind}\tCHANNELS {len(sk.channels[j])}" + "".join(" " + c for c in sk.channels[j]))
        stack.append(("close", j, depth))
        stack.extend(("open", c, depth + 1) for c in reversed(children[j]))

    slices = sk.channel_slices
    cols = np.concatenate([np.arange(slices[j].start, slices[j].stop) for j in order]).astype(np.int64)
    values = clip.motion[:, cols].copy()
    pos = np.isin(cols, sk.position_columns())
    values[:, pos] /= scale
    out += ["MOTION", f"Frames: {clip.num_frames}", f"Frame Time: {clip.frame_time_s!r}"]
    row_fmt = " ".join([fmt] * values.shape[1])
    out.extend(row_fmt % tuple(row) for row in values.tolist())
    return "\n".join(out) + "\n"


def write_bvh(path: str | os.PathLike, clip: BVHClip, *, scale: float = 1.0, precision: int = 6) -> None:
    """Write ``clip`` to ``path`` atomically (temporary file in the same folder, then ``os.replace``).

    Lengths are divided by ``scale`` (the inverse of :func:`read_bvh`); a path ending in ``.gz`` is gzipped.
    """
    path = Path(path)
    data = format_bvh(clip, scale=scale, precision=precision).encode("utf-8")
    if path.name.lower().endswith(".gz"):
        data = gzip.compress(data, mtime=0)
    folder = path.parent
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=folder)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        try:
            mode = path.stat().st_mode & 0o777
        except FileNotFoundError:
            mode = 0o644
        os.chmod(tmp, mode)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
