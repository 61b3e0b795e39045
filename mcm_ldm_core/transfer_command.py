"""The ``mcm-ldm transfer`` and ``mcm-ldm demo`` sub-commands.

Motion files in: BVH (any rig the retargeter maps), SMPL-22 joints ``.npy`` or features ``.npy`` (20 fps).
Outputs: ``X.bvh`` (on the content's own skeleton, fps and frame count when the content is a BVH file; on an
SMPL-22 skeleton at 20 fps otherwise), ``X_263.npy`` (features) or ``X.npy`` (SMPL-22 joints, metres, 20 fps, in the
content's world placement). Every file is written to a temporary file and renamed, so a failure leaves none.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from retarget.bvh import BVHClip, read_bvh, write_bvh
from retarget.bvh_smpl import guess_units_to_m, smpl22_to_bvh
from retarget.mapping import MappingError
from retarget.retarget import RetargetError

from .cli import CommandError
from .files import write_atomically
from .model_files import ModelFolder
from .motion_io import FPS, MotionFileError, load_motion
from .pipeline import MIN_CONTENT_FRAMES, StyleTransferSession, TransferResult, mix_weights, preset_embedding
from .runtime.backend import BACKENDS, DEVICES, PRECISIONS, BackendError, load_backend
from .smpl_bvh import smpl22_clip

FEATURES_SUFFIX = "_263.npy"
DEMO_PREVIEW_SIZE_PX = 240
MIN_STYLE_FRAMES = 2  # one feature row


# ---------------------------------------------------------------------------------------------------------------
# Shared helpers: content files, outputs, progress
# ---------------------------------------------------------------------------------------------------------------


@dataclass
class ContentClip:
    """A content motion: SMPL-22 joints (T, 22, 3) at 20 fps, and its BVH clip and units when it came from BVH."""

    joints_m: np.ndarray
    bvh: BVHClip | None = None
    units_to_m: float | None = None


def load_content(path: Path) -> ContentClip:
    """Read a content file (BVH or .npy); `CommandError` with the file's problem."""
    try:
        joints = load_motion(path).joints_m
    except MotionFileError as error:
        raise CommandError(str(error)) from None
    if len(joints) < MIN_CONTENT_FRAMES:
        raise CommandError(
            f"{path}: the clip is too short ({len(joints)} frames at {FPS} fps); the minimum is "
            f"{MIN_CONTENT_FRAMES} frames ({MIN_CONTENT_FRAMES / FPS:g} s)"
        )
    if not path.name.lower().endswith((".bvh", ".bvh.gz")):
        return ContentClip(joints)
    clip = read_bvh(path)  # load_motion has read it successfully already
    return ContentClip(joints, clip, guess_units_to_m(clip))


def output_kind(path: Path) -> str:
    """``"bvh"``, ``"features"`` (``_263.npy``) or ``"joints"`` (``.npy``); `CommandError` for anything else."""
    name = path.name.lower()
    if name.endswith(".bvh"):
        return "bvh"
    if name.endswith(FEATURES_SUFFIX):
        return "features"
    if name.endswith(".npy"):
        return "joints"
    raise CommandError(f"{path}: unsupported output type (use .bvh, _263.npy for features or .npy for joints)")


def _save_npy_atomically(path: Path, array: np.ndarray) -> None:
    write_atomically(path, lambda tmp: np.save(tmp, array))


def write_result(path: Path, result: TransferResult, content: ContentClip) -> tuple[int, float]:
    """Write ``result`` as ``path``'s kind (see the module docstring), atomically; returns (frames, fps) written."""
    kind = output_kind(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if kind == "features":
        _save_npy_atomically(path, result.features.astype(np.float32))
        return len(result.features), FPS
    if kind == "joints":
        _save_npy_atomically(path, result.joints.astype(np.float32))
        return len(result.joints), FPS
    if content.bvh is not None:
        assert content.units_to_m is not None
        try:
            clip = smpl22_to_bvh(result.joints, content.bvh, units_to_m=content.units_to_m, fps=FPS)
        except (MappingError, RetargetError) as error:
            raise CommandError(f"cannot write {path} on the content's skeleton: {error}") from None
    else:
        clip = smpl22_clip(result.joints, fps=FPS)
    write_bvh(path, clip)
    return clip.num_frames, clip.fps


def _progress_printer(label: str) -> Callable[[int, int], None]:
    """A one-line progress counter on stderr for the sampling steps."""

    def show(step: int, total: int) -> None:
        end = "\n" if step == total else ""
        print(f"\r{label}: step {step}/{total}", end=end, file=sys.stderr, flush=True)

    return show


def _load_model(model_dir: Path | None) -> ModelFolder:
    return ModelFolder.load(model_dir)  # ModelNotFoundError reaches cli.main, which prints it (exit code 2)


def add_backend_arguments(parser: argparse.ArgumentParser) -> None:
    """``--backend``, ``--device``, ``--threads`` and ``--precision``: where and how the networks run."""
    parser.add_argument("--backend", choices=BACKENDS, default="auto",
                        help="auto (default: torch on a CUDA GPU, else ONNX on the CPU), onnx or torch")  # fmt: skip
    parser.add_argument("--device", choices=DEVICES, default="auto", help="auto (default), cpu or cuda")
    parser.add_argument("--threads", type=int, default=None,
                        help="CPU threads (default: ONNX one per idle core, torch its own choice)")  # fmt: skip
    parser.add_argument("--precision", choices=PRECISIONS, default="float32",
                        help="float32 (default; ONNX and torch agree) or int8 (ONNX only: sampling about 1.5x "
                             "faster, a slightly different result of the same quality)")  # fmt: skip


def _open_session(model: ModelFolder, args: argparse.Namespace) -> StyleTransferSession:
    """A session on the backend ``args`` ask for; prints the backend chosen once on stderr."""
    if args.threads is not None and args.threads < 1:
        raise CommandError(f"--threads must be at least 1, got {args.threads}")
    try:
        backend = load_backend(model, backend=args.backend, device=args.device, threads=args.threads,
                               precision=args.precision)  # fmt: skip
    except BackendError as error:
        raise CommandError(str(error)) from None
    device = getattr(backend, "device", "cpu")
    threads = f", {backend.threads} threads" if backend.threads else ""
    print(f"backend: {backend.name} on {device}{threads}, {backend.precision}", file=sys.stderr)
    return StyleTransferSession(model, backend)


# ---------------------------------------------------------------------------------------------------------------
# transfer
# ---------------------------------------------------------------------------------------------------------------


def add_transfer_parser(subparsers: argparse._SubParsersAction) -> None:
    transfer = subparsers.add_parser(
        "transfer", help="stylize a content motion with the style of other motions (or a style preset)"
    )
    transfer.add_argument("--content", type=Path, required=True, help="content motion: .bvh, joints .npy or _263.npy")
    transfer.add_argument("--style", type=Path, action="append", default=[],
                          help="style motion (repeat to mix several styles)")  # fmt: skip
    transfer.add_argument("--style-preset", action="append", default=[], metavar="NAME",
                          help="a style preset of the model (repeatable, mixes with --style)")  # fmt: skip
    transfer.add_argument("--style-weights", default=None,
                          help="comma-separated mixing weights, one per --style then per --style-preset")  # fmt: skip
    transfer.add_argument("--output", "-o", type=Path, required=True, help="OUT.bvh, OUT.npy (joints) or OUT_263.npy")
    transfer.add_argument(
        "--guidance", type=float, default=None, help="classifier-free guidance (default: model's, 2.5)"
    )
    transfer.add_argument("--steps", type=int, default=None, help="DDIM sampling steps (default: model's, 50)")
    transfer.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    transfer.add_argument("--trajectory", choices=("keep", "model"), default="keep",
                          help="keep the content's root path (default) or use the model's")  # fmt: skip
    transfer.add_argument("--no-foot-lock", action="store_true", help="do not pin the feet during contacts")
    add_backend_arguments(transfer)
    transfer.add_argument("--model", type=Path, default=None, help="model folder (default: the bundled model)")
    transfer.set_defaults(handler=run_transfer)


def _parse_weights(text: str | None, count: int) -> list[float] | None:
    if text is None:
        return None
    try:
        weights = [float(w) for w in text.split(",")]
    except ValueError:
        raise CommandError(f"--style-weights must be comma-separated numbers, got {text!r}") from None
    try:
        mix_weights(count, weights)
    except ValueError as error:
        raise CommandError(f"--style-weights: {error}") from None
    return weights


def run_transfer(args: argparse.Namespace) -> int:
    output_kind(args.output)
    if not args.style and not args.style_preset:
        raise CommandError("give at least one --style file or --style-preset")
    if args.steps is not None and args.steps < 1:
        raise CommandError(f"--steps must be at least 1, got {args.steps}")
    weights = _parse_weights(args.style_weights, len(args.style) + len(args.style_preset))
    model = _load_model(args.model)
    try:
        presets = [(name, preset_embedding(model, name)) for name in args.style_preset]
    except ValueError as error:
        raise CommandError(str(error)) from None
    content = load_content(args.content)
    styles: list[np.ndarray] = []
    for path in args.style:
        try:
            style = load_motion(path).joints_m
        except MotionFileError as error:
            raise CommandError(str(error)) from None
        if len(style) < MIN_STYLE_FRAMES:
            raise CommandError(f"{path}: the style clip needs at least {MIN_STYLE_FRAMES} frames, got {len(style)}")
        styles.append(style)
    styles += [embedding for _, embedding in presets]

    session = _open_session(model, args)
    try:
        session.prepare(content.joints_m, styles, weights)
        result = session.run(args.guidance, args.seed, args.steps, trajectory=args.trajectory,
                             foot_lock=not args.no_foot_lock, progress=_progress_printer("transfer"))  # fmt: skip
    except ValueError as error:
        raise CommandError(str(error)) from None
    frames, fps = write_result(args.output, result, content)
    print(f"wrote {args.output} ({frames} frames at {fps:g} fps) in {result.seconds['total']:.1f} s")
    return 0


# ---------------------------------------------------------------------------------------------------------------
# demo
# ---------------------------------------------------------------------------------------------------------------


def add_demo_parser(subparsers: argparse._SubParsersAction) -> None:
    demo = subparsers.add_parser("demo", help="stylize a built-in walk with every style preset of the model")
    demo.add_argument("--out", type=Path, default=Path("mcm-ldm-demo"), help="output folder (default mcm-ldm-demo)")
    demo.add_argument("--content", type=Path, default=None, help="your own content clip instead of the built-in walk")
    demo.add_argument("--model", type=Path, default=None, help="model folder (default: the bundled model)")
    demo.add_argument("--steps", type=int, default=None, help="DDIM sampling steps (default: model's)")
    demo.add_argument("--guidance", type=float, default=None, help="classifier-free guidance (default: model's)")
    demo.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    add_backend_arguments(demo)
    demo.set_defaults(handler=run_demo)


def run_demo(args: argparse.Namespace) -> int:
    from .demo_clip import demo_walk
    from .preview import PreviewClip, render_preview

    if args.steps is not None and args.steps < 1:
        raise CommandError(f"--steps must be at least 1, got {args.steps}")
    model = _load_model(args.model)
    if not model.style_presets:
        raise CommandError(f"the model at {model.path} has no style presets to demonstrate")
    content = load_content(args.content) if args.content is not None else ContentClip(demo_walk())
    session = _open_session(model, args)
    try:
        session.set_content(content.joints_m)
    except ValueError as error:
        raise CommandError(str(error)) from None
    args.out.mkdir(parents=True, exist_ok=True)
    content_file = args.out / "content.bvh"
    write_bvh(content_file, content.bvh if content.bvh is not None else smpl22_clip(content.joints_m, fps=FPS))
    panels = [PreviewClip(label="content", joints_m=content.joints_m, fps=FPS)]
    for name in sorted(model.style_presets):
        session.set_style(name)
        result = session.run(args.guidance, args.seed, args.steps, progress=_progress_printer(name))
        write_result(args.out / f"{name}.bvh", result, content)
        panels.append(PreviewClip(label=name, joints_m=result.joints, contacts=result.contacts, fps=FPS))
    try:
        preview = render_preview(panels, args.out / "preview.gif", fps=FPS, size_px=DEMO_PREVIEW_SIZE_PX)
    except (ValueError, RuntimeError) as error:
        raise CommandError(f"the BVH files are written, but not the preview: {error}") from None
    print(f"wrote {content_file}, {len(panels) - 1} stylized BVH files and {preview} in {args.out}")
    return 0


__all__ = ["add_demo_parser", "add_transfer_parser", "run_demo", "run_transfer"]
