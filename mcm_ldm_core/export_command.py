"""``mcm-ldm export model``: pack a training run folder into a model folder (what the package ships)."""

from __future__ import annotations

import argparse
from pathlib import Path

from .cli import CommandError
from .model_files import ModelNotFoundError, pack_model_folder


def add_export_parser(subparsers: argparse._SubParsersAction) -> None:
    export = subparsers.add_parser("export", help="export a trained model")
    targets = export.add_subparsers(dest="export_target", required=True, metavar="{model}")
    model = targets.add_parser("model", help="copy a run folder's model files (weights in float16) into a model folder")
    model.add_argument("--run", type=Path, required=True, help="training run folder (runs/NAME)")
    model.add_argument("--out", type=Path, required=True, help="model folder to write")
    model.add_argument("--float32", action="store_true", help="keep the weights in float32 (twice the size)")
    model.set_defaults(handler=_run_export_model)


def _run_export_model(args: argparse.Namespace) -> int:
    try:
        written = pack_model_folder(args.run, args.out, half=not args.float32)
    except ModelNotFoundError as error:
        raise CommandError(str(error)) from None
    total_mb = sum(p.stat().st_size for p in written) / 2**20
    print(f"wrote {len(written)} files ({total_mb:.1f} MB) to {args.out}")
    return 0
