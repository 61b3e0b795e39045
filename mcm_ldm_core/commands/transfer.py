"""The ``mcm-ldm transfer`` and ``mcm-ldm demo`` sub-commands.

Motion files in: BVH (any rig the retargeter maps), SMPL-22 joints ``.npy`` or features ``.npy`` (20 fps).
Outputs: ``X.bvh`` (on the content's own skeleton, fps and frame count when the content is a BVH file; on an
SMPL-22 skeleton at 20 fps otherwise), ``X_263.npy`` (features) or ``X.npy`` (SMPL-22 joints, metres, 20 fps, in the
content's world placement). Every file is written to a temporary file and renamed, so a failure leaves none.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from retarget.bvh import BVHClip, read_bvh, write_bvh
from retarget.bvh_smpl import guess_units_to_m, smpl22_to_bvh
from retarget.mapping import MappingError
from retarget.retarget import RetargetError
from retarget.smpl_clip import smpl22_clip

from ..files import write_atomically
from ..model_files import ModelFolder
from ..motion_io import FPS, MotionFileError, load_motion
from ..options import BACKENDS, DEVICES, PRECISIONS, STARTS, TRAJECTORIES, OptionsError, SamplingOptions
from ..pipeline import MIN_CONTENT_FRAMES, StyleTransferSession, TransferResult, mix_weights, preset_embedding
from ..runtime import BackendError, load_backend
from .errors import CommandError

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
    skeleton: str = "legacy"  # the retargeting convention of joints_m (the model's)
    rest_frame: int | None = None  # the BVH frame taken as the rig's reference pose (canonical only)


def load_content(path: Path, skeleton: str, rest_frame: int | None = None) -> ContentClip:
    """Read a content file (BVH or .npy), a BVH onto SMPL-22 in the convention ``skeleton`` (the model's) with
    ``rest_frame`` as its reference pose; `CommandError` with the file's problem."""
    try:
        joints = load_motion(path, skeleton=skeleton, rest_frame=rest_frame).joints_m
    except MotionFileError as error:
        raise CommandError(str(error)) from None
    if len(joints) < MIN_CONTENT_FRAMES:
        raise CommandError(
            f"{path}: the clip is too short ({len(joints)} frames at {FPS} fps); the minimum is "
            f"{MIN_CONTENT_FRAMES} frames ({MIN_CONTENT_FRAMES / FPS:g} s)"
        )
    if not path.name.lower().endswith((".bvh", ".bvh.gz")):
        return ContentClip(joints, skeleton=skeleton)
    clip = read_bvh(path)  # load_motion has read it successfully already
    return ContentClip(joints, clip, guess_units_to_m(clip), skeleton, rest_frame)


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
            clip = smpl22_to_bvh(result.joints, content.bvh, units_to_m=content.units_to_m, fps=FPS,
                                 skeleton=content.skeleton, rest_frame=content.rest_frame)  # fmt: skip
        except (MappingError, RetargetError) as error:
            raise CommandError(f"cannot write {path} on the content's skeleton: {error}") from None
    else:
        clip = smpl22_clip(result.joints, fps=FPS)
    write_bvh(path, clip)
    return clip.num_frames, clip.fps


class StepProgress:
    """Progress of the sampling steps on stderr, suited to where it goes: a live bar on a terminal, one line when
    the stage ends on anything else (a log file, CI, a pipe), nothing with ``quiet``. Call it as the sampler's
    ``callback(step, total)``."""

    def __init__(self, label: str, quiet: bool = False):
        self.label, self.quiet = label, quiet
        self._bar = None

    def __call__(self, step: int, total: int) -> None:
        if self.quiet:
            return
        if sys.stderr.isatty():
            from tqdm import tqdm

            if self._bar is None:
                self._bar = tqdm(total=total, desc=self.label, unit="step", file=sys.stderr, leave=False)
            self._bar.update(1)
            if step == total:
                self._bar.close()
                self._bar = None
        elif step == total:
            print(f"{self.label}: {total} denoising steps done", file=sys.stderr, flush=True)


def _load_model(model_dir: Path | None) -> ModelFolder:
    return ModelFolder.load(model_dir)  # ModelNotFoundError reaches cli.main, which prints it (exit code 2)


def add_backend_arguments(parser: argparse.ArgumentParser) -> None:
    """``--backend``, ``--device``, ``--threads`` and ``--precision``: where and how the networks run."""
    parser.add_argument("--backend", choices=BACKENDS, default=None,
                        help="auto (default: torch on a CUDA GPU, else ONNX on the CPU), onnx or torch")  # fmt: skip
    parser.add_argument("--device", choices=DEVICES, default=None, help="auto (default), cpu or cuda")
    parser.add_argument("--threads", type=int, default=None,
                        help="CPU threads (default: ONNX one per idle core, torch its own choice)")  # fmt: skip
    parser.add_argument("--precision", choices=PRECISIONS, default=None,
                        help="float32 (default; ONNX and torch agree) or int8 (ONNX only: sampling about 1.5x "
                             "faster, a slightly different result of the same quality)")  # fmt: skip


def add_sampling_arguments(parser: argparse.ArgumentParser, *, trajectory: bool = True) -> None:
    """The sampling options (`SamplingOptions`) and the backend arguments; unset ones take the model's defaults."""
    parser.add_argument("--guidance", type=float, default=None,
                        help="classifier-free guidance, the style's strength (default: the model's)")  # fmt: skip
    parser.add_argument("--strength", type=float, default=None,
                        help="edit strength in (0, 1]: 1 regenerates from noise, lower keeps more of the content's "
                             "timing and poses (default: the model's)")  # fmt: skip
    parser.add_argument("--start", choices=STARTS, default=None,
                        help="inversion: the content's own latent inverted to the edit's first step (keeps its timing "
                             "and poses closely); noise: noised to it, SDEdit (more of the style on unfamiliar "
                             "motion) (default: the model's)")  # fmt: skip
    parser.add_argument("--detail", type=float, default=None,
                        help="share in [0, 1] of the content's own detail that the model's decoder cannot give, "
                             "put back into the result: 1 keeps the content's small motions and poses, 0 the "
                             "decoded motion alone (default: the model's)")  # fmt: skip
    parser.add_argument("--steps", type=int, default=None, help="DDIM sampling steps (default: the model's)")
    parser.add_argument("--seed", type=int, default=None, help="random seed (default 0)")
    if trajectory:
        parser.add_argument("--trajectory", choices=TRAJECTORIES, default=None,
                            help="keep: the content's root path (default); model: the model's root motion along "
                                 "the content's route; free: the model's root path as generated")  # fmt: skip
        parser.add_argument("--no-foot-lock", action="store_true", help="do not pin the feet during contacts")
    add_backend_arguments(parser)
    parser.add_argument("--quiet", "-q", action="store_true", help="no progress and no backend line on stderr")


def sampling_options(args: argparse.Namespace, model: ModelFolder) -> SamplingOptions:
    """The `SamplingOptions` the arguments ask for, checked against ``model``; `CommandError` (one line) if not."""
    foot_lock = False if getattr(args, "no_foot_lock", False) else None
    try:
        return SamplingOptions.defaults(
            model.config, guidance=args.guidance, steps=args.steps, strength=args.strength, start=args.start,
            detail=args.detail, seed=args.seed,
            trajectory=getattr(args, "trajectory", None), foot_lock=foot_lock, backend=args.backend,
            device=args.device, precision=args.precision, threads=args.threads,
        ).validate(model.config)  # fmt: skip
    except OptionsError as error:
        raise CommandError(f"--{_flag(str(error))}") from None


def _flag(message: str) -> str:
    """An options error (it starts with the option's name) with the name spelt as its flag: ``foot_lock ...`` ->
    ``foot-lock ...`` (the caller adds the ``--``)."""
    name, _, rest = message.partition(" ")
    return f"{name.replace('_', '-')} {rest}"


def _open_session(model: ModelFolder, options: SamplingOptions, quiet: bool = False) -> StyleTransferSession:
    """A session on the backend ``options`` ask for; prints the backend chosen once on stderr (unless ``quiet``)."""
    try:
        backend = load_backend(model, backend=options.backend, device=options.device, threads=options.threads,
                               precision=options.precision)  # fmt: skip
    except BackendError as error:
        raise CommandError(str(error)) from None
    device = getattr(backend, "device", "cpu")
    threads = f", {backend.threads} threads" if backend.threads else ""
    if not quiet:
        print(f"backend: {backend.name} on {device}{threads}, {backend.precision}", file=sys.stderr)
    return StyleTransferSession(model, backend, options=options)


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
    add_sampling_arguments(transfer)
    transfer.add_argument("--timings", action="store_true",
                          help="print the time of each stage in milliseconds (the stages `mcm-ldm bench` reports)")
    transfer.add_argument("--overwrite", action="store_true",
                          help="allow --output to be one of the input files (replaced only once the result is "
                               "complete)")  # fmt: skip
    transfer.add_argument("--rest-frame", type=int, default=None, metavar="N",
                          help="a frame of the content BVH in which the character stands in a T-pose, taken as its "
                               "rig's reference pose (default: the rig's rest pose; models of the canonical "
                               "skeleton only)")  # fmt: skip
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


def _refuse_overwriting_inputs(output: Path, inputs: list[Path], overwrite: bool) -> None:
    """`CommandError` when ``output`` is one of ``inputs`` (the same file, by any path) unless ``overwrite``."""
    if overwrite or not output.exists():
        return
    for path in inputs:
        if path.exists() and output.samefile(path):
            raise CommandError(f"--output {output} is the input {path}: give another output path, or --overwrite "
                               f"to replace it")  # fmt: skip


def run_transfer(args: argparse.Namespace) -> int:
    output_kind(args.output)
    _refuse_overwriting_inputs(args.output, [args.content, *args.style], args.overwrite)
    if not args.style and not args.style_preset:
        raise CommandError("give at least one --style file or --style-preset")
    weights = _parse_weights(args.style_weights, len(args.style) + len(args.style_preset))
    model = _load_model(args.model)
    options = sampling_options(args, model)
    try:
        presets = [(name, preset_embedding(model, name)) for name in args.style_preset]
    except ValueError as error:
        raise CommandError(str(error)) from None
    if args.rest_frame is not None:
        if model.config.skeleton != "canonical":
            raise CommandError(f"--rest-frame needs a model of the canonical skeleton; the model at {model.path} "
                               f"uses the {model.config.skeleton!r} one")  # fmt: skip
        if not args.content.name.lower().endswith((".bvh", ".bvh.gz")):
            raise CommandError(f"--rest-frame is for BVH content; {args.content} is already SMPL-22")
    content = load_content(args.content, model.config.skeleton, args.rest_frame)
    styles: list[np.ndarray] = []
    for path in args.style:
        try:
            style = load_motion(path, skeleton=model.config.skeleton).joints_m
        except MotionFileError as error:
            raise CommandError(str(error)) from None
        if len(style) < MIN_STYLE_FRAMES:
            raise CommandError(f"{path}: the style clip needs at least {MIN_STYLE_FRAMES} frames, got {len(style)}")
        styles.append(style)
    styles += [embedding for _, embedding in presets]

    session = _open_session(model, options, args.quiet)
    try:
        session.prepare(content.joints_m, styles, weights)
        result = session.run(progress=StepProgress("transfer", args.quiet))
    except ValueError as error:
        raise CommandError(str(error)) from None
    begin = time.perf_counter()
    frames, fps = write_result(args.output, result, content)
    if args.timings:
        print(format_timings(stage_seconds(result, time.perf_counter() - begin)), file=sys.stderr)
    print(f"wrote {args.output} ({frames} frames at {fps:g} fps) in {result.seconds['total']:.1f} s")
    return 0


TIMING_STAGES = ("encoders", "denoise", "decode", "retarget_io")  # what `mcm-ldm bench` reports too


def stage_seconds(result: TransferResult, retarget_io_s: float) -> dict[str, float]:
    """A transfer's stages (`TIMING_STAGES`, seconds) and ``e2e``, their sum: encoders (features and the encoder
    networks of both clips), denoise, decode (with foot lock), retarget_io (onto the output skeleton and written)."""
    seconds = {"encoders": result.seconds["prepare"], "denoise": result.seconds["denoise"],
               "decode": result.seconds["decode"], "retarget_io": retarget_io_s}  # fmt: skip
    seconds["e2e"] = sum(seconds.values())
    return seconds


def format_timings(seconds: dict[str, float]) -> str:
    return "timings (ms): " + ", ".join(f"{name} {1000 * seconds[name]:.1f}" for name in (*TIMING_STAGES, "e2e"))


# ---------------------------------------------------------------------------------------------------------------
# demo
# ---------------------------------------------------------------------------------------------------------------


def add_demo_parser(subparsers: argparse._SubParsersAction) -> None:
    demo = subparsers.add_parser("demo", help="stylize a built-in walk with every style preset of the model")
    demo.add_argument("--out", type=Path, default=Path("mcm-ldm-demo"), help="output folder (default mcm-ldm-demo)")
    demo.add_argument("--content", type=Path, default=None, help="your own content clip instead of the built-in walk")
    demo.add_argument("--model", type=Path, default=None, help="model folder (default: the bundled model)")
    add_sampling_arguments(demo, trajectory=False)
    demo.set_defaults(handler=run_demo)


def run_demo(args: argparse.Namespace) -> int:
    from ..demo_clip import demo_walk
    from ..preview import PreviewClip, render_preview

    model = _load_model(args.model)
    options = sampling_options(args, model)
    if not model.style_presets:
        raise CommandError(f"the model at {model.path} has no style presets to demonstrate")
    skeleton = model.config.skeleton
    if args.content is not None:
        content = load_content(args.content, skeleton)
    else:
        content = ContentClip(demo_walk(), skeleton=skeleton)
    session = _open_session(model, options, args.quiet)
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
        result = session.run(progress=StepProgress(name, args.quiet))
        write_result(args.out / f"{name}.bvh", result, content)
        panels.append(PreviewClip(label=name, joints_m=result.joints, contacts=result.contacts, fps=FPS))
    try:
        preview = render_preview(panels, args.out / "preview.gif", fps=FPS, size_px=DEMO_PREVIEW_SIZE_PX)
    except (ValueError, RuntimeError) as error:
        raise CommandError(f"the BVH files are written, but not the preview: {error}") from None
    print(f"wrote {content_file}, {len(panels) - 1} stylized BVH files and {preview} in {args.out}")
    return 0


__all__ = ["add_demo_parser", "add_sampling_arguments", "add_transfer_parser", "run_demo", "run_transfer",
           "sampling_options"]
