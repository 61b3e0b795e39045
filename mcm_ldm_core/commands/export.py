"""``mcm-ldm export model``: pack a training run folder into a model folder (what the package ships);
``mcm-ldm export onnx``: write a model folder's ONNX graphs (for the torch-free onnxruntime backend)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..model_files import DEFAULT_MODEL_DIR, ModelNotFoundError, pack_model_folder
from .errors import CommandError


def add_export_parser(subparsers: argparse._SubParsersAction) -> None:
    export = subparsers.add_parser("export", help="export a trained model")
    targets = export.add_subparsers(dest="export_target", required=True, metavar="{model,onnx}")
    model = targets.add_parser("model", help="copy a run folder's model files (weights in float16) into a model folder")
    model.add_argument("--run", type=Path, required=True, help="training run folder (runs/NAME)")
    model.add_argument("--out", type=Path, required=True, help="model folder to write")
    model.add_argument("--float32", action="store_true", help="keep the weights in float32 (twice the size)")
    model.set_defaults(handler=_run_export_model)
    onnx = targets.add_parser(
        "onnx", help="export a model folder's networks as ONNX graphs that read the folder's safetensors weights"
    )
    onnx.add_argument("--model", default="default", help="'default' (the bundled model) or a model folder")
    out_help = "folder for the graphs (default: the model folder; another folder gets a copy of the model)"
    onnx.add_argument("--out", type=Path, default=None, help=out_help)
    onnx.set_defaults(handler=_run_export_onnx)


def _run_export_model(args: argparse.Namespace) -> int:
    try:
        written = pack_model_folder(args.run, args.out, half=not args.float32)
    except ModelNotFoundError as error:
        raise CommandError(str(error)) from None
    total_mb = sum(p.stat().st_size for p in written) / 2**20
    print(f"wrote {len(written)} files ({total_mb:.1f} MB) to {args.out}")
    return 0


def _run_export_onnx(args: argparse.Namespace) -> int:
    from ..onnx_tools.export import ExportError, export_onnx

    model_dir = DEFAULT_MODEL_DIR if args.model == "default" else Path(args.model)
    out_dir = args.out if args.out is not None else model_dir
    try:
        written = export_onnx(model_dir, out_dir, progress=lambda name: print(f"exporting {name}", file=sys.stderr))
    except ExportError as error:
        raise CommandError(str(error)) from None
    total_kb = sum(p.stat().st_size for p in written) / 2**10
    print(
        f"wrote {len(written)} ONNX graphs ({total_kb:.0f} KB; float32 weights shared with the safetensors files, "
        f"int8 weights inside the int8 graphs) to {out_dir}"
    )
    return 0
