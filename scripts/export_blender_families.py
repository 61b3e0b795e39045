"""The Blender rig families of ``mcm-ldm eval``: motions on Blender rigs, read onto SMPL-22 by the add-on's reader.

    python scripts/export_blender_families.py [--out DIR] [--characters 2]

Runs in Blender (the PyPI bpy module) and writes ``DIR/<family>/<skeleton>/<clip>.npy``, SMPL-22 joints (T, 22, 3)
in metres at 20 fps, for both retargeting conventions (``legacy``, ``canonical``); ``mcm-ldm eval`` scores them beside
the BVH families when they are in its default folder (the user cache's ``blender-families``, the default here too).
``index.json`` lists the clips written and the pairs of clips of one motion on two rigs (``same_motion``: the
evaluation's cross-rig consistency).

- ``quaternius``: every hand-keyed action of the first ``--characters`` Quaternius CC0 characters (FBX, imported with
  Blender's importer; `../shared/data/quaternius-cc0.tar.xz`). No character or action is in the training data.
- ``rigify``: the held-out CMU-31 subject's clips (`data.MOTION_VALIDATION_SUBJECTS`), imported with Blender's BVH
  importer and put onto Rigify's human metarig by Blender's own constraints, baked (``tests/addon/constraint_bake``):
  a rig of Rigify's names, rest and proportions, its motion made without our writer. As a retarget matches two
  rigs (`constraint_bake.direction_points`): each metarig limb is aimed along its segment of the source, and every
  other bone turns as the source's bone of its joint turns from its rest, so neither the two rigs' proportions nor
  their joint placements (CMU's zero offsets, the metarig's collars and neck) bend the motion.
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
sys.path.insert(0, str(REPO_ROOT))
sys.path.insert(0, str(REPO_ROOT / "tests" / "addon"))

from mcm_ldm_core.data import default_cache_dir, find_motion_clips, motion_split  # noqa: E402
from mcm_ldm_core.evaluation.families import BLENDER_FAMILIES_DIR, MAX_CLIP_SECONDS  # noqa: E402

DATA_DIR = REPO_ROOT.parent / "shared" / "data"
SKELETONS = ("legacy", "canonical")
RIGIFY_SOURCE_FAMILY = "cmu31"
RIGIFY_FPS = 30  # the scene's rate for the Rigify family (the 120 fps CMU clips resampled by Blender's importer)


def _fresh_scene() -> None:
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.preferences.addon_enable(module="addon")


def _save(out: Path, family: str, name: str, obj, action) -> list[str]:
    """Read ``action`` on ``obj`` in each convention and save it; the conventions that failed (with why)."""
    import bpy

    from addon import job

    failed = []
    for skeleton in SKELETONS:
        try:
            joints = job.smpl22_joints(bpy.context, obj, action, "content", skeleton)[3]
        except job.TransferError as error:
            failed.append(f"{skeleton}: {error}")
            continue
        path = out / family / skeleton / f"{name}.npy"
        path.parent.mkdir(parents=True, exist_ok=True)
        np.save(path, joints.astype(np.float32))
    return failed


def export_quaternius(out: Path, characters: int) -> dict[str, list[str]]:
    import bpy

    archive = DATA_DIR / "quaternius-cc0.tar.xz"
    if not archive.exists():
        print(f"quaternius: skipped, {archive} is absent", file=sys.stderr)
        return {}
    folder = Path(tempfile.mkdtemp())
    with tarfile.open(archive) as tar:
        tar.extractall(folder, filter="data")
    written: dict[str, list[str]] = {}
    for path in sorted(folder.rglob("*.fbx"))[:characters]:
        _fresh_scene()
        bpy.ops.import_scene.fbx(filepath=str(path))
        (armature,) = [obj for obj in bpy.data.objects if obj.type == "ARMATURE"]
        for action in sorted(bpy.data.actions, key=lambda a: a.name):
            name = f"{path.stem}_{action.name.split('|')[-1]}"
            failed = _save(out, "quaternius", name, armature, action)
            if failed:
                print(f"quaternius: skipped {name}: {'; '.join(failed)}", file=sys.stderr)
            else:
                written.setdefault(path.stem, []).append(name)
    return written


def export_rigify(out: Path) -> list[str]:
    from constraint_bake import bake_onto_metarig

    sources = [p for f, p in find_motion_clips(DATA_DIR, default_cache_dir() / "raw")
               if f == RIGIFY_SOURCE_FAMILY and motion_split(f, p) == "val"]  # fmt: skip
    written = []
    for path in sources:
        name = f"rigify_{path.stem}"
        metarig, action, *_ = bake_onto_metarig(path, RIGIFY_FPS, MAX_CLIP_SECONDS, name)
        failed = _save(out, "rigify", name, metarig, action)
        if failed:
            print(f"rigify: skipped {path.stem}: {'; '.join(failed)}", file=sys.stderr)
        else:
            written.append(path.stem)
    return written


def same_motion_pairs(index: dict) -> list[list[list[str]]]:
    """Clips of one motion on two rigs, as [[family, clip], [family, clip]] (the evaluation's cross-rig
    consistency): each Rigify clip with its CMU-31 source, and each action of the first Quaternius character with
    the same action on every other."""
    pairs = [[[RIGIFY_SOURCE_FAMILY, stem], ["rigify", f"rigify_{stem}"]] for stem in index["rigify"]]
    actions = [{name[len(character) + 1 :]: name for name in names} for character, names in index["quaternius"].items()]
    for other in actions[1:]:
        pairs += [[["quaternius", actions[0][a]], ["quaternius", other[a]]] for a in sorted(actions[0].keys() & other)]
    return pairs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=default_cache_dir() / BLENDER_FAMILIES_DIR,
                        help="output folder (default: the user cache's, where mcm-ldm eval looks)")  # fmt: skip
    parser.add_argument("--characters", type=int, default=2, help="Quaternius characters (in name order)")
    args = parser.parse_args()
    index = {"quaternius": export_quaternius(args.out, args.characters), "rigify": export_rigify(args.out)}
    index["same_motion"] = same_motion_pairs(index)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "index.json").write_text(json.dumps(index, indent=1))
    print(f"wrote {sum(len(v) for v in index['quaternius'].values())} Quaternius and {len(index['rigify'])} Rigify "
          f"clips to {args.out}")  # fmt: skip
    sys.stdout.flush()


if __name__ == "__main__":
    main()
