"""Headless batch: stylize many actions of a .blend with one style.

    blender -b scene.blend -c mcm_ldm batch --style-action old --actions 'walk*' [--guidance G] [--save]
    blender -b scene.blend --python-expr "import sys, bl_ext.user_default.mcm_ldm_style_transfer.batch as b; \
sys.exit(b.main(['batch', '--style-preset', 'proud', '--actions', 'walk*']))"

Each matching action is transferred onto the armature it belongs to (or ``--object``); progress goes to stderr
one line per action, a summary and a JSON report (``--report``, default beside the .blend file) follow, and the exit
code is non-zero when any action failed or none matched.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import bpy

from mcm_ldm_core.model_files import ModelFolder, ModelNotFoundError
from mcm_ldm_core.options import STARTS, OptionsError, SamplingOptions

from . import engine, properties
from . import job as transfer_job

COMMAND = "mcm_ldm"
_handles: list[object] = []  # the registered command line handle


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=f"blender -b FILE.blend -c {COMMAND} batch", description=__doc__.split("\n")[0]
    )
    style = parser.add_mutually_exclusive_group(required=True)
    style.add_argument("--style-action", help="the style action's name")
    style.add_argument("--style-preset", help="a style preset of the model")
    parser.add_argument("--style-object", default="", help="the armature the style action plays on (default: found)")
    parser.add_argument("--actions", required=True, help="content actions: a name or a shell pattern ('walk*')")
    parser.add_argument("--object", default="", help="the content armature (default: each action's own)")
    parser.add_argument("--guidance", type=float, default=None, help="guidance scale (default: the model's)")
    parser.add_argument("--strength", type=float, default=None, help="edit strength in (0, 1] (default: the model's)")
    parser.add_argument("--start", choices=STARTS, default=None, help="inversion or noise (default: the model's)")
    parser.add_argument("--detail", type=float, default=None,
                        help="share in [0, 1] of the content's detail put back (default: the model's)")  # fmt: skip
    parser.add_argument("--steps", type=int, default=None, help="DDIM steps (default: the model's)")
    parser.add_argument("--seed", type=int, default=None, help="random seed (default 0)")
    parser.add_argument("--backend", choices=list(engine.BACKEND_CHOICES), default=None, help="default: auto")
    parser.add_argument("--trajectory", choices=[item[0] for item in properties.TRAJECTORY_ITEMS], default=None,
                        help="keep (default) or model")  # fmt: skip
    parser.add_argument("--no-foot-lock", action="store_true")
    parser.add_argument("--report", help="where to write the JSON report (default: beside the .blend file)")
    parser.add_argument("--save", action="store_true", help="save the .blend file afterwards")
    return parser


def _default_report() -> Path:
    blend = bpy.data.filepath
    return Path(blend).with_suffix(".mcm_ldm_batch.json") if blend else Path.cwd() / "mcm_ldm_batch.json"


def _owner(action_name: str, fallback: str) -> str:
    """The armature the action plays on (or whose bones it animates); ``fallback`` when given."""
    if fallback:
        return fallback
    armatures = [obj for obj in bpy.data.objects if obj.type == "ARMATURE"]
    return transfer_job.owner(bpy.data.actions[action_name], armatures[0]).name if armatures else ""


def sampling_options(args: argparse.Namespace, model_dir: str, threads: int | None) -> SamplingOptions:
    """The options the arguments ask for, on the model's defaults (`OptionsError`/`ModelNotFoundError` if not)."""
    config = ModelFolder.load(model_dir or None).config
    backend, precision = engine.BACKEND_CHOICES[args.backend] if args.backend else (None, None)
    return SamplingOptions.defaults(
        config, guidance=args.guidance, strength=args.strength, start=args.start, steps=args.steps, seed=args.seed,
        detail=args.detail, trajectory=args.trajectory, foot_lock=False if args.no_foot_lock else None, backend=backend,
        precision=precision, threads=threads,
    ).validate(config)  # fmt: skip


def run(args: argparse.Namespace, options: SamplingOptions) -> dict:
    """Transfer every matching action with ``options``; returns the report (also written as JSON)."""
    results = {action.name for action in bpy.data.actions if transfer_job.RESULT_PROPERTY in action}
    names = [n for n in transfer_job.matching_actions(args.actions) if n != args.style_action and n not in results]
    model_dir, _ = properties.preferences(bpy.context)
    entries = []
    for k, name in enumerate(names, start=1):
        begin = time.perf_counter()
        request = transfer_job.Request(
            content_object=_owner(name, args.object),
            content_action=name,
            style_kind="ACTION" if args.style_action else "PRESET",
            style_object=args.style_object,
            style_action=args.style_action or "",
            style_preset=args.style_preset or "",
            options=options,
            model_dir=model_dir,
        )
        entry = {"action": name, "object": request.content_object}
        try:
            job = transfer_job.read_job(bpy.context, request)
            result = transfer_job.compute(job)
            action = transfer_job.write_result(job, result)
            entry.update(status="ok", output=action.name, frames=len(job.content.frames))
        except transfer_job.TransferError as error:
            entry.update(status="failed", error=str(error))
        entry["seconds"] = round(time.perf_counter() - begin, 3)
        outcome = f"-> {entry['output']}" if entry["status"] == "ok" else f"FAILED: {entry['error']}"
        print(f"[{k}/{len(names)}] {name} {outcome} ({entry['seconds']:.1f} s)", file=sys.stderr, flush=True)
        entries.append(entry)
    failed = [e for e in entries if e["status"] != "ok"]
    report = {
        "blend": bpy.data.filepath,
        "pattern": args.actions,
        "style": args.style_action or args.style_preset,
        "options": {name: getattr(options, name) for name in ("guidance", "strength", "start", "detail", "steps",
                                                              "seed", "trajectory", "foot_lock", "backend",
                                                              "precision")},
        "actions": entries,
        "succeeded": len(entries) - len(failed),
        "failed": len(failed),
    }
    return report


def main(argv: list[str]) -> int:
    """The ``mcm_ldm`` command line: ``batch ...``; returns the exit code."""
    if not argv or argv[0] != "batch":
        print(f"usage: blender -b FILE.blend -c {COMMAND} batch --help", file=sys.stderr)
        return 2
    try:
        args = _parser().parse_args(argv[1:])
    except SystemExit as exit_request:  # --help or a usage error: argparse has printed it
        return int(exit_request.code or 0)
    model_dir, threads = properties.preferences(bpy.context)
    try:
        options = sampling_options(args, model_dir, threads)
    except (OptionsError, ModelNotFoundError) as error:
        print(f"mcm_ldm batch: error: {error}", file=sys.stderr)
        return 2
    report = run(args, options)
    report_path = Path(args.report) if args.report else _default_report()
    temporary = report_path.with_suffix(report_path.suffix + ".tmp")
    temporary.write_text(json.dumps(report, indent=2), encoding="utf-8")
    temporary.replace(report_path)
    if args.save and report["succeeded"]:
        bpy.ops.wm.save_mainfile()
    print(
        f"mcm_ldm batch: {report['succeeded']} of {len(report['actions'])} action(s) stylized, "
        f"{report['failed']} failed; report: {report_path}",
        file=sys.stderr,
    )
    if not report["actions"]:
        print(f"mcm_ldm batch: no action matches {args.actions!r}", file=sys.stderr)
        return 1
    return 1 if report["failed"] else 0


def register() -> None:
    _handles.append(bpy.utils.register_cli_command(COMMAND, main))


def unregister() -> None:
    while _handles:
        bpy.utils.unregister_cli_command(_handles.pop())
