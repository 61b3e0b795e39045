"""``mcm-ldm batch``: restyle a motion library (every motion file under a folder, each style); see `library_batch`."""

from __future__ import annotations

import argparse
import re
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

from ..model_files import ModelFolder
from .errors import CommandError
from .transfer import add_sampling_arguments, sampling_options

if TYPE_CHECKING:
    from .library_batch import StyleSource

REPORT_NAME = "batch-report.json"


def add_batch_parser(subparsers: argparse._SubParsersAction) -> None:
    batch = subparsers.add_parser("batch", help="restyle every motion file under a folder, in each style given")
    batch.add_argument("--input", type=Path, required=True, help="folder of motion files (.bvh, .npy), searched "
                                                                 "recursively")  # fmt: skip
    batch.add_argument("--output", type=Path, required=True,
                       help="output folder: <stem>__<style>.bvh (.npy for .npy inputs), mirroring the input's "
                            "sub-folders, each with a .json sidecar saying what made it")  # fmt: skip
    batch.add_argument("--style", type=Path, action="append", default=[], help="a style file (repeatable)")
    batch.add_argument("--style-preset", action="append", default=[], metavar="NAME",
                       help="a style preset of the model (repeatable)")  # fmt: skip
    batch.add_argument("--workers", type=int, default=1,
                       help="worker processes (default 1), each loading the model once; the cores are shared")
    batch.add_argument("--ray", default=None, metavar="ADDRESS",
                       help="run on a Ray cluster: its address, 'auto' (the running one) or 'local' (start one "
                            "here); needs pip install 'mcm-ldm[ray]'")  # fmt: skip
    batch.add_argument("--report", type=Path, default=None,
                       help=f"the JSON report (default: {REPORT_NAME} in --output)")  # fmt: skip
    batch.add_argument("--model", type=Path, default=None, help="model folder (default: the bundled model)")
    add_sampling_arguments(batch)
    batch.set_defaults(handler=run_batch)


def _styles(args: argparse.Namespace, model: ModelFolder) -> list[StyleSource]:
    from .library_batch import StyleSource

    styles = []
    for path in args.style:
        if not path.is_file():
            raise CommandError(f"{path}: style file not found")
        styles.append(StyleSource(re.sub(r"\.(bvh|npy)(\.gz)?$", "", path.name, flags=re.IGNORECASE), path=path))
    for name in args.style_preset:
        if name not in model.style_presets:
            known = ", ".join(sorted(model.style_presets)) or "none"
            raise CommandError(f"unknown style preset {name!r}; known presets: {known}")
        styles.append(StyleSource(name, preset=name))
    return styles


def run_batch(args: argparse.Namespace) -> int:
    # imported here, not at the top: `mcm-ldm transfer` builds this parser too, and its start-up is timed
    from .library_batch import plan, progress_bar, run_local, run_ray, threads_per_worker, write_report

    if not args.input.is_dir():
        raise CommandError(f"{args.input}: not a folder")
    if args.output.resolve() == args.input.resolve() or args.input.resolve() in args.output.resolve().parents:
        raise CommandError(f"--output {args.output} must not be inside --input {args.input}")
    if args.workers < 1:
        raise CommandError(f"--workers must be at least 1, got {args.workers}")
    model = ModelFolder.load(args.model)
    options = sampling_options(args, model)
    if options.threads is None and args.ray is None:
        options = options.replace(threads=threads_per_worker(args.workers))
    try:
        tasks = plan(args.input, args.output, _styles(args, model), options.seed)
    except ValueError as error:
        raise CommandError(str(error)) from None
    begin = time.perf_counter()
    show = progress_bar(len(tasks), args.quiet)
    outcomes = []
    runs = (run_ray(tasks, args.model, options, args.workers, args.ray) if args.ray
            else run_local(tasks, args.model, options, args.workers))  # fmt: skip
    try:
        for outcome in runs:
            outcomes.append(outcome)
            show(outcome)
    except RuntimeError as error:  # Ray missing or failing
        raise CommandError(str(error)) from None
    finally:
        seconds = time.perf_counter() - begin
        header = {"input": str(args.input), "output": str(args.output), "model": str(model.path),
                  "workers": args.workers, "ray": args.ray, "seconds": round(seconds, 2)}  # fmt: skip
        report = write_report(args.report or args.output / REPORT_NAME, outcomes, header)
    counts = report["summary"]
    made = counts["ok"]
    rate = f", {made / seconds:.2f} clips/s" if made and seconds > 0 else ""
    print(f"batch: {counts['ok']} written, {counts['skipped']} already done, {counts['error']} failed of "
          f"{len(tasks)} in {seconds:.1f} s{rate}; report {args.report or args.output / REPORT_NAME}",
          file=sys.stderr)  # fmt: skip
    return 1 if counts["error"] or len(outcomes) < len(tasks) else 0
