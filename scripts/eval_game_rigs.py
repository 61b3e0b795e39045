"""Self-transfer on game rigs in Blender (the PyPI bpy module): the Quaternius CC0 characters' hand-keyed actions.

    python scripts/eval_game_rigs.py [--model DIR] [--characters 2] [--json OUT.json]

Each action of each character (imported with Blender's FBX importer from ``../shared/data/quaternius-cc0.tar.xz``)
is read onto SMPL-22 through the add-on's reader in the model's skeleton, then given as its own content and style;
the figure is the root-relative joint error against the content (mm; mean, wrists, feet) at the model's default
strength and at strength 1, beside the VAE's own reconstruction (the floor), as `mcm-ldm eval` reports the BVH rig
families. None of these characters or actions is in the training data.
"""

from __future__ import annotations

import argparse
import json
import sys
import tarfile
import tempfile
from pathlib import Path

import numpy as np

REPO_ROOT = Path(__file__).resolve().parent.parent
ARCHIVE = REPO_ROOT.parent / "shared" / "data" / "quaternius-cc0.tar.xz"
WRISTS, FEET = (20, 21), (7, 8, 10, 11)


def _errors_mm(result: np.ndarray, content: np.ndarray) -> np.ndarray:
    """(T, 22) root-relative joint errors in mm."""
    frames = min(len(result), len(content))
    a, b = result[:frames] - result[:frames, :1], content[:frames] - content[:frames, :1]
    return 1000 * np.linalg.norm(a - b, axis=-1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--model", type=Path, default=None, help="model folder (default: the bundled model)")
    parser.add_argument("--characters", type=int, default=2, help="how many characters (in name order)")
    parser.add_argument("--json", type=Path, default=None, help="write the figures here too")
    args = parser.parse_args()
    if not ARCHIVE.exists():
        sys.exit(f"error: the Quaternius characters are not at {ARCHIVE}")
    sys.path.insert(0, str(REPO_ROOT))
    import bpy

    from addon import job
    from mcm_ldm_core.model_files import ModelFolder
    from mcm_ldm_core.pipeline import StyleTransferSession

    folder = Path(tempfile.mkdtemp())
    with tarfile.open(ARCHIVE) as tar:
        tar.extractall(folder, filter="data")
    characters = sorted(folder.rglob("*.fbx"))[: args.characters]
    model = ModelFolder.load(args.model)
    session = StyleTransferSession(model)
    strengths = sorted({session.options.strength, 1.0})
    rows: dict[str, list[np.ndarray]] = {"floor": [], **{f"{s:g}": [] for s in strengths}}
    for path in characters:
        bpy.ops.wm.read_factory_settings(use_empty=True)
        bpy.ops.preferences.addon_enable(module="addon")
        bpy.ops.import_scene.fbx(filepath=str(path))
        (armature,) = [obj for obj in bpy.data.objects if obj.type == "ARMATURE"]
        for action in sorted(bpy.data.actions, key=lambda a: a.name):
            try:
                content = job.smpl22_joints(bpy.context, armature, action, "content", model.config.skeleton)[3]
            except job.TransferError as error:
                print(f"skip {path.stem} {action.name}: {error}", file=sys.stderr)
                continue
            session.prepare(content, content)
            rows["floor"].append(_errors_mm(session.reconstruct().joints, content))
            for strength in strengths:
                result = session.run(session.options.replace(strength=strength, seed=0))
                rows[f"{strength:g}"].append(_errors_mm(result.joints, content))
    figures = {key: {"clips": len(errors), "mean_mm": float(np.mean([e.mean() for e in errors])),
                     "wrists_mm": float(np.mean([e[:, WRISTS].mean() for e in errors])),
                     "feet_mm": float(np.mean([e[:, FEET].mean() for e in errors]))}
               for key, errors in rows.items()}  # fmt: skip
    for key, row in figures.items():
        label = "VAE floor" if key == "floor" else f"strength {key}"
        print(f"{label:12s} {row['clips']} clips: mean {row['mean_mm']:.0f} / wrists {row['wrists_mm']:.0f} / "
              f"feet {row['feet_mm']:.0f} mm")  # fmt: skip
    if args.json:
        args.json.write_text(json.dumps({"model": str(model.path), "skeleton": model.config.skeleton,
                                         "characters": [p.stem for p in characters], "figures": figures}, indent=1))


if __name__ == "__main__":
    main()
