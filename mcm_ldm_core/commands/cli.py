"""The ``mcm-ldm`` command line: one argparse sub-command per job, each returning an exit code.

Errors the user can fix (a bad file, a missing data set or model) print one line and exit with code 2.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path

from retarget.canonical import SKELETONS

from .errors import CommandError

EXIT_USER_ERROR = 2


# ---------------------------------------------------------------------------------------------------------------
# data build
# ---------------------------------------------------------------------------------------------------------------


def _add_data(subparsers: argparse._SubParsersAction) -> None:
    data = subparsers.add_parser("data", help="build and inspect the training data set")
    data_sub = data.add_subparsers(dest="data_command", required=True, metavar="{build}")
    build = data_sub.add_parser(
        "build",
        help="convert the Bandai Namco archives (and other rigs' unlabelled motion) to SMPL-22 joints and "
        "HumanML3D features at 20 fps",
    )
    build.add_argument("--source", type=Path, required=True,
                       help="folder with bandai-namco-*.tar.xz (or with extracted .bvh files)")  # fmt: skip
    build.add_argument("--out", type=Path, default=None, help="output folder (default: the user cache folder)")
    build.add_argument("--workers", type=int, default=None, help="conversion processes (default: CPU count, max 4)")
    build.add_argument("--limit", type=int, default=None, help="convert only the first N clips (for quick checks)")
    build.add_argument("--skeleton", choices=SKELETONS, default="canonical",
                       help="retargeting convention: canonical (default: rotations relative to each rig's rest, "
                            "onto SMPL-22's canonical skeleton) or legacy (the rig's bone directions)")  # fmt: skip
    build.add_argument("--no-motion", action="store_true",
                       help="leave out the unlabelled motion archives of other rigs (cmu-31.tar.xz, "
                            "cmu-cc-rig.tar.xz) found in --source; they are added by default")  # fmt: skip
    build.set_defaults(handler=_run_data_build)


def _run_data_build(args: argparse.Namespace) -> int:
    from ..data import DatasetError, build_dataset, default_dataset_dir

    out_dir = args.out or default_dataset_dir()
    try:
        build_dataset(args.source, out_dir, workers=args.workers, limit=args.limit, skeleton=args.skeleton,
                      motion=not args.no_motion)
    except DatasetError as error:
        raise CommandError(str(error)) from None
    return 0


# ---------------------------------------------------------------------------------------------------------------
# preview
# ---------------------------------------------------------------------------------------------------------------


def _add_preview(subparsers: argparse._SubParsersAction) -> None:
    preview = subparsers.add_parser("preview", help="side-by-side stick-figure animation of motion files")
    preview.add_argument("inputs", nargs="+", type=Path, help="BVH, SMPL-22 joints .npy or 263-dim features .npy")
    preview.add_argument("-o", "--output", type=Path, required=True, help="output .gif or .mp4")
    preview.add_argument("--labels", default=None, help="comma-separated panel labels (default: file names)")
    preview.add_argument("--size", type=int, default=320, help="panel size in pixels (default 320)")
    preview.add_argument("--bvh-units", type=float, default=None,
                         help="metres per BVH unit (default: guessed from the skeleton's height)")  # fmt: skip
    preview.set_defaults(handler=_run_preview)


def _run_preview(args: argparse.Namespace) -> int:
    from ..motion_io import FPS, MotionFileError, load_motion
    from ..preview import PreviewClip, render_preview

    labels = args.labels.split(",") if args.labels else [p.name for p in args.inputs]
    if len(labels) != len(args.inputs):
        raise CommandError(f"{len(labels)} labels given for {len(args.inputs)} inputs")
    clips = []
    for path, label in zip(args.inputs, labels):
        try:
            motion = load_motion(path, bvh_units_to_m=args.bvh_units)
        except MotionFileError as error:
            raise CommandError(str(error)) from None
        clips.append(PreviewClip(label=label, joints_m=motion.joints_m, contacts=motion.contacts, fps=FPS))
    try:
        out = render_preview(clips, args.output, fps=FPS, size_px=args.size)
    except (ValueError, RuntimeError) as error:
        raise CommandError(str(error)) from None
    print(f"wrote {out}")
    return 0


# ---------------------------------------------------------------------------------------------------------------
# entry point
# ---------------------------------------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    from .batch import add_batch_parser
    from .bench import add_bench_parser
    from .evaluate import add_eval_parser
    from .export import add_export_parser
    from .train import add_train_parser
    from .transfer import add_demo_parser, add_transfer_parser

    parser = argparse.ArgumentParser(
        prog="mcm-ldm",
        description="Motion style transfer with a multi-condition motion latent diffusion model (MCM-LDM).",
    )
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    add_demo_parser(subparsers)
    add_transfer_parser(subparsers)
    add_batch_parser(subparsers)
    _add_data(subparsers)
    _add_preview(subparsers)
    add_train_parser(subparsers)
    add_eval_parser(subparsers)
    add_export_parser(subparsers)
    add_bench_parser(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    from ..model_files import ModelNotFoundError

    def one_line_warning(message, category, filename, lineno, file=None, line=None) -> None:  # noqa: ANN001
        print(f"mcm-ldm {args.command}: warning: {message}", file=sys.stderr)

    try:
        with warnings.catch_warnings():
            warnings.showwarning = one_line_warning
            return int(args.handler(args))
    except (CommandError, ModelNotFoundError) as error:
        print(f"mcm-ldm {args.command}: error: {error}", file=sys.stderr)
        return EXIT_USER_ERROR
    except KeyboardInterrupt:
        print("mcm-ldm: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
