"""``mcm-ldm eval``: score the model, the references, the AdaIN baseline and the ablations on the same pairs.

Writes ``report.md``, ``report.json``, ``tradeoff.png`` (SRA against CRA across guidance) and ``preview.gif``
(content | style | ours | baseline for the first pairs) into ``--out``. ``--quick``: a few pairs and rows (under
3 minutes on a laptop CPU, with the real clips converted straight from the archives when no data set is built).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

from ..options import BACKENDS, DEVICES
from .errors import CommandError

DEFAULT_PAIRS, QUICK_PAIRS = 100, 6
REFERENCE_PER_CELL, QUICK_REFERENCE_PER_CELL = 8, 2
PREVIEW_PAIRS, QUICK_PREVIEW_PAIRS = 3, 1
FAMILY_CLIPS = 10  # clips per rig family for self-transfer (and pairs for cross-family style transfer)
DEFAULT_SOURCE = Path(__file__).resolve().parents[2].parent / "shared" / "data"  # a checkout's ../shared/data


def add_eval_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``eval`` (handler: :func:`run_eval`)."""
    ev = subparsers.add_parser(
        "eval", help="evaluate style transfer: FMD, CRA, SRA, TSI, FSF, foot skate against baselines and ablations",
        description="Score the model (several settings), real clips, copies, the AdaIN baseline and ablation models "
                    "on the same held-out pairs; write a markdown + JSON report, a trade-off plot and a preview.",
    )  # fmt: skip
    ev.add_argument("--model", default="default", help="model folder, or 'default' for the shipped model")
    ev.add_argument("--data", type=Path, default=None, help="built data set folder (default: the user cache)")
    ev.add_argument("--source", type=Path, default=DEFAULT_SOURCE,
                    help="Bandai Namco archives, used when no data set is built (default: ../shared/data)")  # fmt: skip
    ev.add_argument("--split", choices=("val", "train"), default="val", help="the split the pairs come from")
    ev.add_argument("--pairs", type=int, default=None, help=f"number of pairs (default {DEFAULT_PAIRS}; quick: "
                    f"{QUICK_PAIRS})")  # fmt: skip
    ev.add_argument("--out", type=Path, default=Path("report"), help="output folder (default: report/)")
    ev.add_argument("--quick", action="store_true", help="a few pairs and rows (a smoke test, under 3 minutes)")
    ev.add_argument("--ablation", action="append", default=[], metavar="LABEL=DIR",
                    help="an ablation model folder and its row label (repeatable)")  # fmt: skip
    ev.add_argument("--networks", type=Path, default=None,
                    help="evaluation networks folder (classifiers + baseline; default: the shipped one)")  # fmt: skip
    ev.add_argument("--blender-families", type=Path, default=None, metavar="DIR",
                    help="the Blender rig families' clips, written by scripts/export_blender_families.py (default: "
                         "the user cache's blender-families, when it exists)")  # fmt: skip
    ev.add_argument("--seed", type=int, default=0, help="seed of the pairs and of the sampling (default 0)")
    ev.add_argument("--backend", choices=BACKENDS, default="auto",
                    help="backend of our model (default auto: as the pipeline picks it)")  # fmt: skip
    ev.add_argument("--device", choices=DEVICES, default="auto", help="device of our model")
    ev.set_defaults(handler=run_eval)


def _ablations(specs: list[str]) -> dict[str, Path]:
    out = {}
    for spec in specs:
        label, sep, folder = spec.partition("=")
        if not sep or not label or not folder:
            raise CommandError(f"--ablation wants LABEL=DIR, got {spec!r}")
        out[label] = Path(folder)
    return out


def weight_digests(model: Path | None) -> dict[str, str]:
    """The first 16 hex digits of the SHA-256 of each weight file of a model folder (None: the shipped one), so a
    report names exactly the weights it scored."""
    import hashlib

    from ..model_files import WEIGHT_FILES, ModelFolder

    folder = ModelFolder.load(model).path
    assert folder is not None
    return {name: hashlib.sha256((folder / name).read_bytes()).hexdigest()[:16] for name in WEIGHT_FILES}


def run_eval(args: argparse.Namespace) -> int:
    from ..evaluation.clips import EvalDataError
    from ..evaluation.networks_io import EvalModelError

    try:
        report = evaluate(args)
    except (EvalDataError, EvalModelError, ValueError) as error:
        raise CommandError(str(error)) from None
    for item in report["bar"]:
        print(f"{'pass' if item['passed'] else 'FAIL'}  {item['criterion']}: {item['value']:.3f} "
              f"(threshold {item['threshold']:.3f})")  # fmt: skip
    print(f"wrote {args.out}/report.md, report.json, tradeoff.png, preview.gif")
    return 0


def evaluate(args: argparse.Namespace) -> dict[str, Any]:
    """Run the evaluation described by the parsed arguments; returns the report (also written to ``args.out``)."""
    from dataclasses import asdict

    from ..data import default_cache_dir, default_dataset_dir
    from ..evaluation.clips import EvalDataError, open_clips
    from ..evaluation.evaluator import (
        BASELINE_ROW,
        DEFAULT_ROW,
        Evaluator,
        RowSpec,
        canonical_joints,
        default_detail,
        default_strength,
        full_rows,
        quick_rows,
    )
    from ..evaluation.families import BLENDER_FAMILIES_DIR, evaluate_families
    from ..evaluation.networks_io import EVAL_MODEL_DIR, AdaINTransfer, MotionClassifiers
    from ..evaluation.pairs import Pair, make_pairs, reference_clips
    from ..evaluation.report import plot_tradeoff, quality_bar, write_preview, write_report
    from ..model_files import ModelFolder
    from ..progress import progress_bar
    from ..runtime.onnx_backend import has_onnx_files

    started = time.perf_counter()
    blender_folder = args.blender_families or default_cache_dir() / BLENDER_FAMILIES_DIR
    if args.blender_families is not None and not blender_folder.is_dir():
        raise CommandError(f"--blender-families {blender_folder}: not a folder")
    ablations = {} if args.quick else _ablations(args.ablation)
    ours = None if args.model == "default" else Path(args.model)
    ours_folder = ModelFolder.load(ours)
    int8 = has_onnx_files(ours_folder, "int8")
    skeleton = ours_folder.config.skeleton
    rows = quick_rows() if args.quick else full_rows(list(ablations), int8=int8)
    count = args.pairs or (QUICK_PAIRS if args.quick else DEFAULT_PAIRS)
    networks = args.networks or EVAL_MODEL_DIR
    classifiers, baseline = MotionClassifiers(networks), AdaINTransfer(networks)
    if classifiers.config.skeleton != skeleton:
        raise EvalDataError(f"the evaluation networks in {networks} were trained on the "
                            f"{classifiers.config.skeleton!r} skeleton, the model uses {skeleton!r}")  # fmt: skip
    clips = open_clips(args.data or default_dataset_dir(), args.source, skeleton)
    usable = [c for c in clips.clips if c.content in classifiers.contents and c.style in classifiers.styles]
    other_split = "train" if args.split == "val" else "val"
    pairs = make_pairs(usable, count, classifiers.contents, classifiers.styles, seed=args.seed, split=args.split)
    per_cell = QUICK_REFERENCE_PER_CELL if args.quick else REFERENCE_PER_CELL
    references = reference_clips(usable, pairs, per_cell, seed=args.seed, split=other_split)
    models = {"ours": ours, **ablations}
    evaluator = Evaluator(clips, classifiers, baseline, models, seed=args.seed, backend=args.backend,
                          device=args.device)  # fmt: skip

    if args.quick:  # only the clips the pairs use (each one is converted when no data set is built)
        ceiling_clips = sorted({c for p in pairs for c in (p.content, p.style, p.reference)}, key=lambda c: c.name)
    else:
        ceiling_clips = [c for c in usable if c.split == args.split]
    ceiling = evaluator.classifier_accuracy(ceiling_clips)
    reference_embeddings = evaluator.embed(references)
    preview_pairs = pairs[: QUICK_PREVIEW_PAIRS if args.quick else PREVIEW_PAIRS]
    preview_rows = {DEFAULT_ROW: "ours", BASELINE_ROW.name: "AdaIN baseline"}
    preview_indices = {p.index for p in preview_pairs}

    def keep(pair: Pair, row: RowSpec) -> bool:
        return pair.index in preview_indices and row.name in preview_rows

    with progress_bar(total=len(pairs), desc="eval pairs", unit="pair") as bar:
        results, kept = evaluator.run(rows, pairs, progress=lambda done, total: bar.update(1), keep=keep)
    summaries = [r.summary(pairs, reference_embeddings) for r in results]
    families, consistency = {}, {}
    if not args.quick:
        if not blender_folder.is_dir():
            print(f"eval: no Blender rig families at {blender_folder} (scripts/export_blender_families.py writes "
                  "them): left out", file=sys.stderr)  # fmt: skip
        print("eval: rig families (self-transfer, cross-family style transfer, cross-rig consistency) ...",
              file=sys.stderr)
        families, consistency = evaluate_families(evaluator.session("ours"), clips, classifiers, args.source,
                                                  args.split, FAMILY_CLIPS, skeleton, blender_folder)  # fmt: skip
    report = {
        "model": args.model,
        "model_weights_sha256": weight_digests(models["ours"]),
        "split": args.split,
        "pairs": len(pairs),
        "seed": args.seed,
        "quick": bool(args.quick),
        "backends": evaluator.backends(),
        "classifier_accuracy": ceiling,
        "reference_clips": len(references),
        "rows": summaries,
        "bar": [asdict(item) for item in quality_bar({s["name"]: s for s in summaries})],
        "default_strength": ours_folder.config.diffusion.strength,
        "strength_rule": default_strength({s["name"]: s for s in summaries}),
        "default_detail": ours_folder.config.diffusion.detail,
        "detail_rule": default_detail({s["name"]: s for s in summaries}),
        "families": families,
        "cross_rig": consistency,
        "pair_clips": [
            {"content": p.content.name, "style": p.style.name, "reference": p.reference.name} for p in pairs
        ],  # fmt: skip
    }
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    plot_tradeoff(summaries, out / "tradeoff.png")
    write_preview(out / "preview.gif", preview_pairs, kept, list(preview_rows.items()),
                  lambda clip: canonical_joints(clips.features(clip)))  # fmt: skip
    report["wall_seconds"] = round(time.perf_counter() - started, 1)
    write_report(out, report)
    return report
