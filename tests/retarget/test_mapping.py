"""Tests for retarget.mapping: presets, detection, similarity mapping, errors, JSON round trip."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from retarget.mapping import (
    REQUIRED_JOINTS,
    SYNTHESISABLE_JOINTS,
    JointMap,
    MappingError,
    apply_preset,
    detect_mapping,
    list_presets,
    load_preset,
    tokenize,
)
from retarget.smpl22 import JOINT_INDEX, JOINT_NAMES

BANDAI_BVH = Path("/root/.cache/mcm-ldm/raw/Bandai-Namco-Research-Motiondataset-1/data/dataset-1_bow_active_001.bvh")

# ------------------------------------------------------------------------------------------------------------------
# Helpers


def build(edges: list[tuple[str, str | None]]) -> tuple[list[str], list[int]]:
    """(name, parent name or None) pairs -> names, parent indices. Parents must come first."""
    names: list[str] = []
    parents: list[int] = []
    for name, parent in edges:
        parents.append(-1 if parent is None else names.index(parent))
        names.append(name)
    return names, parents


def chain(parent: str | None, *names: str) -> list[tuple[str, str | None]]:
    out: list[tuple[str, str | None]] = []
    for name in names:
        out.append((name, parent))
        parent = name
    return out


def sides(template: str) -> dict[str, str]:
    return {"L": template.format(s="L", side="Left", l="l"), "R": template.format(s="R", side="Right", l="r")}


def expect(mapping: dict[str, str | None], jm: JointMap) -> None:
    want = {j: b for j, b in mapping.items() if b is not None}
    assert jm.bones == want, _diff(want, jm.bones)
    assert set(jm.unmapped) == {j for j in JOINT_NAMES if j not in want}
    assert set(jm.unmapped) <= set(SYNTHESISABLE_JOINTS)
    assert len(set(jm.bones.values())) == len(jm.bones), "a bone is mapped twice"


def _diff(want: dict[str, str], got: dict[str, str]) -> str:
    keys = sorted(set(want) | set(got), key=JOINT_INDEX.get)
    return "; ".join(f"{k}: want {want.get(k)!r} got {got.get(k)!r}" for k in keys if want.get(k) != got.get(k))


def full_map(**joints: str | None) -> dict[str, str | None]:
    assert set(joints) == set(JOINT_NAMES), set(JOINT_NAMES) ^ set(joints)
    return dict(joints)


def lr(left_right: str) -> tuple[str, str]:
    """'thigh_{l}' -> ('thigh_l', 'thigh_r'); '{side}Arm' -> ('LeftArm', 'RightArm'); '{s}' -> L/R."""
    return (
        left_right.format(s="L", side="Left", l="l", lo="left"),
        left_right.format(s="R", side="Right", l="r", lo="right"),
    )


def limb_map(
    hip: str, knee: str, ankle: str, foot: str | None, collar: str | None, shoulder: str, elbow: str, wrist: str
) -> dict[str, str | None]:
    out: dict[str, str | None] = {}
    for slot, tmpl in (
        ("hip", hip), ("knee", knee), ("ankle", ankle), ("foot", foot), ("collar", collar),
        ("shoulder", shoulder), ("elbow", elbow), ("wrist", wrist),
    ):  # fmt: skip
        if tmpl is None:
            out[f"left_{slot}"] = out[f"right_{slot}"] = None
        else:
            out[f"left_{slot}"], out[f"right_{slot}"] = lr(tmpl)
    return out


def parse_bvh_hierarchy(text: str) -> tuple[list[str], list[int]]:
    """Joint names and parent indices of a BVH HIERARCHY section (End Sites skipped)."""
    names: list[str] = []
    parents: list[int] = []
    stack: list[int | None] = []
    pending: int | None = None
    for raw in text.splitlines():
        words = raw.split()
        if not words:
            continue
        if words[0] == "MOTION":
            break
        if words[0] in ("ROOT", "JOINT"):
            parents.append(next((p for p in reversed(stack) if p is not None), -1))
            names.append(words[1])
            pending = len(names) - 1
        elif words[0] == "End":
            pending = None
        elif words[0] == "{":
            stack.append(pending)
            pending = None
        elif words[0] == "}":
            stack.pop()
    return names, parents


# ------------------------------------------------------------------------------------------------------------------
# Rigs


def bandai_rig() -> tuple[list[str], list[int]]:
    edges = [("joint_Root", None), ("Hips", "joint_Root"), *chain("Hips", "Spine", "Chest", "Neck", "Head")]
    for s in "LR":
        edges += chain("Chest", f"Shoulder_{s}", f"UpperArm_{s}", f"LowerArm_{s}", f"Hand_{s}")
    for s in "LR":
        edges += chain("Hips", f"UpperLeg_{s}", f"LowerLeg_{s}", f"Foot_{s}", f"Toes_{s}")
    return build(edges)


BANDAI_MAP = full_map(
    pelvis="Hips", spine1="Spine", spine2="Chest", spine3=None, neck="Neck", head="Head",
    **limb_map("UpperLeg_{s}", "LowerLeg_{s}", "Foot_{s}", "Toes_{s}", "Shoulder_{s}", "UpperArm_{s}",
               "LowerArm_{s}", "Hand_{s}"),
)  # fmt: skip


def cmu_rig() -> tuple[list[str], list[int]]:
    edges: list[tuple[str, str | None]] = [("Hips", None)]
    for s, side in (("L", "Left"), ("R", "Right")):
        edges += chain("Hips", f"{s}HipJoint", f"{side}UpLeg", f"{side}Leg", f"{side}Foot", f"{side}ToeBase")
    edges += chain("Hips", "LowerBack", "Spine", "Spine1", "Neck", "Neck1", "Head")
    for s, side in (("L", "Left"), ("R", "Right")):
        edges += chain("Spine1", f"{side}Shoulder", f"{side}Arm", f"{side}ForeArm", f"{side}Hand")
        edges += chain(f"{side}Hand", f"{side}FingerBase", f"{side}HandIndex1")
        edges += [(f"{s}Thumb", f"{side}Hand")]
    return build(edges)


CMU_MAP = full_map(
    pelvis="Hips", spine1="Spine", spine2="Spine1", spine3=None, neck="Neck1", head="Head",
    **limb_map("{side}UpLeg", "{side}Leg", "{side}Foot", "{side}ToeBase", "{side}Shoulder", "{side}Arm",
               "{side}ForeArm", "{side}Hand"),
)  # fmt: skip


def cmu_daz_rig() -> tuple[list[str], list[int]]:
    edges = [("hip", None), *chain("hip", "abdomen", "chest", "neck", "head"), ("leftEye", "head")]
    edges += [("rightEye", "head")]
    for lr in "lr":
        edges += chain("chest", f"{lr}Collar", f"{lr}Shldr", f"{lr}ForeArm", f"{lr}Hand")
        edges += chain(f"{lr}Hand", f"{lr}Index1", f"{lr}Index2")
        edges += [(f"{lr}Thumb1", f"{lr}Hand")]
        edges += chain("hip", f"{lr}Buttock", f"{lr}Thigh", f"{lr}Shin", f"{lr}Foot")
    return build(edges)


CMU_DAZ_MAP = full_map(
    pelvis="hip", spine1="abdomen", spine2="chest", spine3=None, neck="neck", head="head",
    **limb_map("{l}Thigh", "{l}Shin", "{l}Foot", None,
               "{l}Collar", "{l}Shldr", "{l}ForeArm", "{l}Hand"),
)  # fmt: skip


def mixamo_rig(prefix: str = "mixamorig:") -> tuple[list[str], list[int]]:
    p = prefix
    edges = [(f"{p}Hips", None), *chain(f"{p}Hips", *(p + n for n in ("Spine", "Spine1", "Spine2", "Neck", "Head")))]
    edges += [(f"{p}HeadTop_End", f"{p}Head"), (f"{p}LeftEye", f"{p}Head"), (f"{p}RightEye", f"{p}Head")]
    for side in ("Left", "Right"):
        edges += chain(f"{p}Spine2", *(p + side + n for n in ("Shoulder", "Arm", "ForeArm", "Hand")))
        for finger in ("Thumb", "Index", "Middle", "Ring", "Pinky"):
            edges += chain(f"{p}{side}Hand", *(f"{p}{side}Hand{finger}{k}" for k in range(1, 5)))
        edges += chain(f"{p}Hips", *(p + side + n for n in ("UpLeg", "Leg", "Foot", "ToeBase", "Toe_End")))
    return build(edges)


def mixamo_map(prefix: str = "mixamorig:") -> dict[str, str | None]:
    base = full_map(
        pelvis="Hips", spine1="Spine", spine2="Spine1", spine3="Spine2", neck="Neck", head="Head",
        **limb_map("{side}UpLeg", "{side}Leg", "{side}Foot", "{side}ToeBase", "{side}Shoulder", "{side}Arm",
                   "{side}ForeArm", "{side}Hand"),
    )  # fmt: skip
    return {j: None if b is None else prefix + b for j, b in base.items()}


RIGIFY_CONTROLS = [
    "torso", "hips", "chest", "neck", "head", "tweak_spine", "tweak_spine.001", "tweak_spine.002",
    "MCH-torso.parent", "MCH-spine.001", "MCH-spine.002", "MCH-WGT-hips", "spine_fk", "spine_fk.001",
]  # fmt: skip


def rigify_rig(def_parented_to_org: bool = True) -> tuple[list[str], list[int]]:
    """A generated Rigify human rig: ORG-, MCH-, control and DEF- bones (DEF chain tops hang from ORG bones)."""
    edges: list[tuple[str, str | None]] = [("root", None)]
    spine = ["spine"] + [f"spine.00{k}" for k in range(1, 7)]
    edges += chain("root", *(f"ORG-{b}" for b in spine))
    edges += chain("ORG-spine" if def_parented_to_org else "root", *(f"DEF-{b}" for b in spine))
    for c in RIGIFY_CONTROLS:
        edges.append((c, "root"))
    for s in "LR":
        leg_top = f"ORG-thigh.{s}" if def_parented_to_org else "DEF-spine"
        arm_top = f"ORG-shoulder.{s}" if def_parented_to_org else "DEF-spine.003"
        upper_top = f"ORG-upper_arm.{s}" if def_parented_to_org else f"DEF-shoulder.{s}"
        edges += chain("ORG-spine", *(f"ORG-{b}.{s}" for b in ("thigh", "shin", "foot", "toe")))
        edges += [(f"ORG-heel.02.{s}", f"ORG-foot.{s}"), (f"ORG-pelvis.{s}", "ORG-spine")]
        edges += chain("ORG-spine.003", *(f"ORG-{b}.{s}" for b in ("shoulder", "upper_arm", "forearm", "hand")))
        edges += [(f"ORG-breast.{s}", "ORG-spine.003")]
        edges += chain(leg_top, f"DEF-thigh.{s}", f"DEF-thigh.{s}.001", f"DEF-shin.{s}", f"DEF-shin.{s}.001",
                       f"DEF-foot.{s}", f"DEF-toe.{s}")  # fmt: skip
        edges += [(f"DEF-pelvis.{s}", f"ORG-pelvis.{s}"), (f"DEF-breast.{s}", f"ORG-breast.{s}")]
        edges += [(f"DEF-shoulder.{s}", arm_top)]
        edges += chain(upper_top, f"DEF-upper_arm.{s}", f"DEF-upper_arm.{s}.001", f"DEF-forearm.{s}",
                       f"DEF-forearm.{s}.001", f"DEF-hand.{s}")  # fmt: skip
        for finger in ("thumb", "f_index", "f_middle", "f_ring", "f_pinky"):
            edges += chain(f"DEF-hand.{s}", *(f"DEF-{finger}.0{k}.{s}" for k in range(1, 4)))
        edges += [(f"DEF-palm.01.{s}", f"DEF-hand.{s}")]
        for ctl in ("thigh_ik", "thigh_fk", "thigh_parent", "shin_fk", "foot_fk", "foot_ik", "foot_heel_ik",
                    "foot_spin_ik", "toe_fk", "toe_ik", "shin_tweak", "thigh_tweak", "foot_tweak",
                    "MCH-thigh_ik", "MCH-shin_ik", "MCH-thigh_parent", "MCH-foot_roll", "thigh_ik_target",
                    "shoulder", "upper_arm_fk", "forearm_fk", "hand_fk", "hand_ik", "upper_arm_ik",
                    "upper_arm_parent", "upper_arm_tweak", "forearm_tweak", "hand_tweak", "MCH-upper_arm_ik",
                    "MCH-forearm_ik", "MCH-shoulder_follow", "upper_arm_ik_target"):  # fmt: skip
            edges.append((f"{ctl}.{s}", "root"))
    return build(edges)


RIGIFY_MAP = full_map(
    pelvis="DEF-spine", spine1="DEF-spine.001", spine2="DEF-spine.002", spine3="DEF-spine.003",
    neck="DEF-spine.004", head="DEF-spine.006",
    **limb_map("DEF-thigh.{s}", "DEF-shin.{s}", "DEF-foot.{s}", "DEF-toe.{s}", "DEF-shoulder.{s}",
               "DEF-upper_arm.{s}", "DEF-forearm.{s}", "DEF-hand.{s}"),
)  # fmt: skip


def unreal_rig(ue5: bool) -> tuple[list[str], list[int]]:
    spines = [f"spine_0{k}" for k in range(1, 6 if ue5 else 4)]
    necks = ["neck_01", "neck_02"] if ue5 else ["neck_01"]
    edges = [("root", None), ("pelvis", "root"), *chain("pelvis", *spines, *necks, "head")]
    for lr in "lr":
        edges += chain(spines[-1], f"clavicle_{lr}", f"upperarm_{lr}", f"lowerarm_{lr}", f"hand_{lr}")
        edges += [(f"upperarm_twist_01_{lr}", f"upperarm_{lr}"), (f"lowerarm_twist_01_{lr}", f"lowerarm_{lr}")]
        for finger in ("thumb", "index", "middle", "ring", "pinky"):
            edges += chain(f"hand_{lr}", *(f"{finger}_0{k}_{lr}" for k in range(1, 4)))
        edges += chain("pelvis", f"thigh_{lr}", f"calf_{lr}", f"foot_{lr}", f"ball_{lr}")
        edges += [(f"thigh_twist_01_{lr}", f"thigh_{lr}"), (f"calf_twist_01_{lr}", f"calf_{lr}")]
        if ue5:
            edges += [(f"thigh_twist_02_{lr}", f"thigh_{lr}"), (f"calf_correctiveRoot_{lr}", f"calf_{lr}")]
            edges += [(f"upperarm_correctiveRoot_{lr}", f"upperarm_{lr}"), (f"ball_leg_{lr}", "root")]
    edges += chain("root", "ik_foot_root", "ik_foot_l")
    edges += [("ik_foot_r", "ik_foot_root")]
    edges += chain("root", "ik_hand_root", "ik_hand_gun", "ik_hand_r")
    edges += [("ik_hand_l", "ik_hand_gun")]
    return build(edges)


def unreal_map(ue5: bool) -> dict[str, str | None]:
    spines = ("spine_01", "spine_03", "spine_05") if ue5 else ("spine_01", "spine_02", "spine_03")
    return full_map(
        pelvis="pelvis", spine1=spines[0], spine2=spines[1], spine3=spines[2], neck="neck_01", head="head",
        **limb_map("thigh_{l}", "calf_{l}", "foot_{l}", "ball_{l}", "clavicle_{l}", "upperarm_{l}",
                   "lowerarm_{l}", "hand_{l}"),
    )  # fmt: skip


def smpl_rig(prefix: str = "") -> tuple[list[str], list[int]]:
    smpl_names = [
        "Pelvis", "L_Hip", "R_Hip", "Spine1", "L_Knee", "R_Knee", "Spine2", "L_Ankle", "R_Ankle", "Spine3",
        "L_Foot", "R_Foot", "Neck", "L_Collar", "R_Collar", "Head", "L_Shoulder", "R_Shoulder", "L_Elbow",
        "R_Elbow", "L_Wrist", "R_Wrist", "L_Hand", "R_Hand",
    ]  # fmt: skip
    smpl_parents = [-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21]
    edges: list[tuple[str, str | None]] = [(f"{prefix}root", None)]
    for name, p in zip(smpl_names, smpl_parents):
        edges.append((prefix + name, prefix + (smpl_names[p] if p >= 0 else "root")))
    return build(edges)


def smpl_map(prefix: str = "") -> dict[str, str | None]:
    base = full_map(
        pelvis="Pelvis", spine1="Spine1", spine2="Spine2", spine3="Spine3", neck="Neck", head="Head",
        **limb_map("{s}_Hip", "{s}_Knee", "{s}_Ankle", "{s}_Foot", "{s}_Collar", "{s}_Shoulder", "{s}_Elbow",
                   "{s}_Wrist"),
    )  # fmt: skip
    return {j: prefix + b for j, b in base.items() if b is not None}


def smplx_rig() -> tuple[list[str], list[int]]:
    from retarget.smpl22 import PARENTS

    edges: list[tuple[str, str | None]] = [("root", None)]
    for j, name in enumerate(JOINT_NAMES):
        edges.append((name, "root" if PARENTS[j] < 0 else JOINT_NAMES[PARENTS[j]]))
    edges += [("jaw", "head"), ("left_eye_smplhf", "head"), ("right_eye_smplhf", "head")]
    for side in ("left", "right"):
        for finger in ("index", "middle", "pinky", "ring", "thumb"):
            edges += chain(f"{side}_wrist", *(f"{side}_{finger}{k}" for k in range(1, 4)))
    return build(edges)


def rokoko_rig() -> tuple[list[str], list[int]]:
    edges = [("Hips", None), *chain("Hips", "Spine1", "Spine2", "Spine3", "Spine4", "Neck", "Head", "HeadTop")]
    for side in ("Left", "Right"):
        edges += chain("Spine4", *(side + n for n in ("Shoulder", "Arm", "ForeArm", "Hand")))
        for k in range(1, 6):
            edges += chain(
                f"{side}Hand",
                *(f"{side}Finger{k}{part}" for part in ("Metacarpal", "Proximal", "Medial", "Distal", "Tip")),
            )
        edges += chain("Hips", *(side + n for n in ("Thigh", "Shin", "Foot", "Toe", "ToeTip")))
    return build(edges)


ROKOKO_MAP = full_map(
    pelvis="Hips", spine1="Spine1", spine2="Spine2", spine3="Spine4", neck="Neck", head="Head",
    **limb_map("{side}Thigh", "{side}Shin", "{side}Foot", "{side}Toe", "{side}Shoulder", "{side}Arm",
               "{side}ForeArm", "{side}Hand"),
)  # fmt: skip


def rokoko_live_rig() -> tuple[list[str], list[int]]:
    edges = [("hip", None), *chain("hip", "spine", "chest", "neck", "head")]
    for side in ("left", "right"):
        edges += chain("chest", *(side + n for n in ("Shoulder", "UpperArm", "LowerArm", "Hand")))
        for finger in ("Index", "Middle", "Little", "Ring", "Thumb"):
            edges += chain(f"{side}Hand", *(f"{side}{finger}{part}" for part in ("Proximal", "Medial", "Distal")))
        edges += chain("hip", *(side + n for n in ("UpLeg", "Leg", "Foot", "Toe")))
    return build(edges)


ROKOKO_LIVE_MAP = full_map(
    pelvis="hip", spine1="spine", spine2="chest", spine3=None, neck="neck", head="head",
    **limb_map("{lo}UpLeg", "{lo}Leg", "{lo}Foot", "{lo}Toe", "{lo}Shoulder", "{lo}UpperArm", "{lo}LowerArm",
               "{lo}Hand"),
)  # fmt: skip


# ------------------------------------------------------------------------------------------------------------------
# Preset files


def test_bundled_presets_listed() -> None:
    assert set(list_presets()) >= {
        "bandai_namco", "cmu", "mixamo", "rigify", "unreal_mannequin", "smpl_addon", "rokoko",
    }  # fmt: skip


@pytest.mark.parametrize("name", list_presets())
def test_preset_schema(name: str) -> None:
    data = load_preset(name)
    assert data["name"] == name
    assert isinstance(data["description"], str) and data["description"]
    joints = data["joints"]
    assert set(joints) == set(JOINT_NAMES), "every preset lists all 22 joints (null when absent)"
    for joint, value in joints.items():
        if value is None or value == []:
            assert joint in SYNTHESISABLE_JOINTS, f"{name}: {joint} must have a bone"
        else:
            assert isinstance(value, str) or all(isinstance(v, str) for v in value)
    for joint in REQUIRED_JOINTS:
        assert joints[joint], f"{name}: {joint}"
    assert joints["neck"] or joints["head"]
    # load_preset returns a fresh copy each time
    data["joints"]["pelvis"] = "nonsense"
    assert load_preset(name)["joints"]["pelvis"] != "nonsense"


def test_load_preset_unknown_and_file(tmp_path: Path) -> None:
    with pytest.raises(KeyError, match="unknown preset"):
        load_preset("no_such_rig")
    custom = load_preset("mixamo")
    custom["name"] = "my_rig"
    path = tmp_path / "my_rig.json"
    path.write_text(json.dumps(custom))
    assert load_preset(str(path))["name"] == "my_rig"
    bad = dict(custom, joints={"pelvis": "Hips"})
    path.write_text(json.dumps(bad))
    with pytest.raises(ValueError, match="required"):
        load_preset(str(path))
    path.write_text(json.dumps(dict(custom, joints={**custom["joints"], "tail": "Tail"})))
    with pytest.raises(ValueError, match="unknown SMPL-22 joint"):
        load_preset(str(path))


# ------------------------------------------------------------------------------------------------------------------
# Detection: one test per family


def test_bandai_hard_coded() -> None:
    names, parents = bandai_rig()
    jm = detect_mapping(names, parents)
    assert jm.preset == "bandai_namco"
    expect(BANDAI_MAP, jm)
    assert "joint_Root" not in jm.bones.values()
    assert jm.unmapped == ("spine3",)
    assert jm.score == pytest.approx(21 / 22)


def test_bandai_real_file_hierarchy(request: pytest.FixtureRequest) -> None:
    """The hierarchy of a real Bandai Namco BVH (the local cache, else the shared archive via conftest)."""
    path = BANDAI_BVH if BANDAI_BVH.is_file() else request.getfixturevalue("bandai_clips")["dataset-1_bow_active_001"]
    names, parents = parse_bvh_hierarchy(path.read_text(errors="replace"))
    assert names[0] == "joint_Root" and names[parents[names.index("Hips")]] == "joint_Root"
    jm = detect_mapping(names, parents)
    assert jm.preset == "bandai_namco"
    expect(BANDAI_MAP, jm)
    idx = jm.source_indices(names)
    assert names[idx[JOINT_INDEX["pelvis"]]] == "Hips"
    assert idx[JOINT_INDEX["spine3"]] == -1


def test_cmu() -> None:
    names, parents = cmu_rig()
    jm = detect_mapping(names, parents)
    assert jm.preset == "cmu"
    expect(CMU_MAP, jm)
    for helper in ("LHipJoint", "RHipJoint", "LowerBack", "Neck", "LThumb", "LeftFingerBase"):
        assert helper not in jm.bones.values()


def test_cmu_daz_variant() -> None:
    names, parents = cmu_daz_rig()
    jm = detect_mapping(names, parents)
    assert jm.preset == "cmu"
    expect(CMU_DAZ_MAP, jm)


@pytest.mark.parametrize("prefix", ["mixamorig:", "mixamorig1:", "mixamorig2:", "mixamorig12:", "", "mixamorig_",
                                    "mixamorig", "Armature:mixamorig:", "Character1|"])  # fmt: skip
def test_mixamo_prefixes(prefix: str) -> None:
    names, parents = mixamo_rig(prefix)
    jm = detect_mapping(names, parents)
    assert jm.preset == "mixamo"
    expect(mixamo_map(prefix), jm)


def test_mixamo_case_changes() -> None:
    for change in (str.lower, str.upper):
        names, parents = mixamo_rig("mixamorig:")
        names = [change(n) for n in names]
        jm = detect_mapping(names, parents)
        assert jm.preset == "mixamo"
        expect({j: None if b is None else change(b) for j, b in mixamo_map().items()}, jm)


@pytest.mark.parametrize("def_parented_to_org", [True, False])
def test_rigify_deform_bones_only(def_parented_to_org: bool) -> None:
    names, parents = rigify_rig(def_parented_to_org)
    jm = detect_mapping(names, parents)
    assert jm.preset == "rigify"
    expect(RIGIFY_MAP, jm)
    assert all(bone.startswith("DEF-") for bone in jm.bones.values())
    limbs = [b for j, b in jm.bones.items() if j.startswith(("left_", "right_"))]
    assert not any(re.search(r"\.\d{3}$", b) for b in limbs), "twist segments must not be mapped"


def test_rigify_metarig_names_fallback() -> None:
    names, parents = rigify_rig(False)
    names = [n.removeprefix("DEF-") for n in names if not n.startswith(("ORG-", "MCH-"))]
    # rebuild a plain hierarchy for the metarig-style names
    edges = [("spine", None), *chain("spine", *(f"spine.00{k}" for k in range(1, 7)))]
    for s in "LR":
        edges += chain("spine", f"thigh.{s}", f"shin.{s}", f"foot.{s}", f"toe.{s}", f"heel.02.{s}")
        edges += chain("spine.003", f"shoulder.{s}", f"upper_arm.{s}", f"forearm.{s}", f"hand.{s}")
        edges += chain(f"hand.{s}", f"f_index.01.{s}", f"f_index.02.{s}")
    names, parents = build(edges)
    jm = detect_mapping(names, parents)
    assert jm.preset == "rigify"
    assert jm.bones["left_hip"] == "thigh.L" and jm.bones["head"] == "spine.006"
    assert jm.bones["pelvis"] == "spine" and jm.bones["neck"] == "spine.004"


@pytest.mark.parametrize("ue5", [False, True])
def test_unreal_mannequin(ue5: bool) -> None:
    names, parents = unreal_rig(ue5)
    jm = detect_mapping(names, parents)
    assert jm.preset == "unreal_mannequin"
    expect(unreal_map(ue5), jm)
    assert not any("twist" in b or b.startswith("ik_") for b in jm.bones.values())


@pytest.mark.parametrize("prefix", ["", "m_avg_", "f_avg_"])
def test_smpl_addon(prefix: str) -> None:
    names, parents = smpl_rig(prefix)
    jm = detect_mapping(names, parents)
    assert jm.preset == "smpl_addon"
    expect(smpl_map(prefix), jm)
    assert jm.unmapped == ()
    assert jm.score > 0.95


def test_smplx_lowercase_names() -> None:
    names, parents = smplx_rig()
    jm = detect_mapping(names, parents)
    assert jm.preset == "smpl_addon"
    expect({j: j for j in JOINT_NAMES}, jm)
    np.testing.assert_array_equal(jm.source_indices(names), [names.index(j) for j in JOINT_NAMES])


def test_rokoko() -> None:
    names, parents = rokoko_rig()
    jm = detect_mapping(names, parents)
    assert jm.preset == "rokoko"
    expect(ROKOKO_MAP, jm)


def test_rokoko_live_plugin_names() -> None:
    names, parents = rokoko_live_rig()
    jm = detect_mapping(names, parents)
    assert jm.preset == "rokoko"
    expect(ROKOKO_LIVE_MAP, jm)


def test_bone_order_does_not_matter() -> None:
    names, parents = mixamo_rig()
    order = np.random.default_rng(0).permutation(len(names))
    inverse = {int(old): new for new, old in enumerate(order)}
    shuffled = [names[i] for i in order]
    shuffled_parents = [-1 if parents[i] < 0 else inverse[parents[i]] for i in order]
    jm = detect_mapping(shuffled, shuffled_parents)
    assert jm.preset == "mixamo"
    expect(mixamo_map(), jm)


# ------------------------------------------------------------------------------------------------------------------
# Similarity mapping (no preset fits)


def generic_rig() -> tuple[list[str], list[int]]:
    edges = [("pelvis", None), *chain("pelvis", "spine", "chest", "neck", "head", "head_end")]
    for s in "LR":
        edges += chain("pelvis", f"thigh{s}", f"knee{s}", f"ankle{s}", f"toe{s}")
        edges += chain("chest", f"clavicle{s}", f"shoulder{s}", f"elbow{s}", f"wrist{s}", f"index1{s}")
        edges += [(f"thumb1{s}", f"wrist{s}")]
    return build(edges)


GENERIC_MAP = full_map(
    pelvis="pelvis", spine1="spine", spine2="chest", spine3=None, neck="neck", head="head",
    **limb_map("thigh{s}", "knee{s}", "ankle{s}", "toe{s}", "clavicle{s}", "shoulder{s}", "elbow{s}", "wrist{s}"),
)  # fmt: skip


def test_similarity_generic_names() -> None:
    names, parents = generic_rig()
    jm = detect_mapping(names, parents)
    assert jm.preset is None
    expect(GENERIC_MAP, jm)
    assert 0.5 < jm.score <= 1.0


def test_similarity_generic_names_namespaced_and_cased() -> None:
    names, parents = generic_rig()
    names = [f"Armature:{n.upper()}" if i % 2 else f"rig|{n.capitalize()}" for i, n in enumerate(names)]
    jm = detect_mapping(names, parents)
    assert jm.preset is None
    assert jm.bones["left_knee"].endswith(("KNEEL", "Kneel"))
    assert len(jm.bones) == 21 and jm.unmapped == ("spine3",)


def biped_rig() -> tuple[list[str], list[int]]:
    """3ds Max Character Studio Biped: thighs hang from Bip01 Spine, clavicles from Bip01 Neck."""
    edges = [("Bip01", None), ("Bip01 Pelvis", "Bip01"), ("Bip01 Spine", "Bip01 Pelvis")]
    edges += chain("Bip01 Spine", "Bip01 Spine1", "Bip01 Neck", "Bip01 Head", "Bip01 HeadNub")
    edges += [("Bip01 Ponytail1", "Bip01 Head")]
    for s in "LR":
        edges += chain("Bip01 Spine", f"Bip01 {s} Thigh", f"Bip01 {s} Calf", f"Bip01 {s} Foot", f"Bip01 {s} Toe0",
                       f"Bip01 {s} Toe0Nub")  # fmt: skip
        edges += chain("Bip01 Neck", f"Bip01 {s} Clavicle", f"Bip01 {s} UpperArm", f"Bip01 {s} Forearm",
                       f"Bip01 {s} Hand")  # fmt: skip
        edges += chain(f"Bip01 {s} Hand", f"Bip01 {s} Finger0", f"Bip01 {s} Finger01", f"Bip01 {s} Finger0Nub")
        edges += chain(f"Bip01 {s} Hand", f"Bip01 {s} Finger1", f"Bip01 {s} Finger11")
    edges += [("Bip01 Footsteps", "Bip01")]
    return build(edges)


BIPED_MAP = full_map(
    pelvis="Bip01 Pelvis", spine1="Bip01 Spine", spine2="Bip01 Spine1", spine3=None, neck="Bip01 Neck",
    head="Bip01 Head",
    **limb_map("Bip01 {s} Thigh", "Bip01 {s} Calf", "Bip01 {s} Foot", "Bip01 {s} Toe0", "Bip01 {s} Clavicle",
               "Bip01 {s} UpperArm", "Bip01 {s} Forearm", "Bip01 {s} Hand"),
)  # fmt: skip


def test_similarity_3dsmax_biped() -> None:
    names, parents = biped_rig()
    jm = detect_mapping(names, parents)
    assert jm.preset is None
    expect(BIPED_MAP, jm)


def test_similarity_vroid() -> None:
    edges = [("Root", None), ("J_Bip_C_Hips", "Root")]
    edges += chain("J_Bip_C_Hips", "J_Bip_C_Spine", "J_Bip_C_Chest", "J_Bip_C_UpperChest", "J_Bip_C_Neck",
                   "J_Bip_C_Head")  # fmt: skip
    edges += [("J_Adj_L_FaceEye", "J_Bip_C_Head"), ("J_Sec_Hair1_01", "J_Bip_C_Head")]
    for s in "LR":
        edges += chain("J_Bip_C_UpperChest", f"J_Bip_{s}_Shoulder", f"J_Bip_{s}_UpperArm", f"J_Bip_{s}_LowerArm",
                       f"J_Bip_{s}_Hand", f"J_Bip_{s}_Index1", f"J_Bip_{s}_Index2")  # fmt: skip
        edges += [(f"J_Sec_{s}_Bust1", "J_Bip_C_UpperChest")]
        edges += chain("J_Bip_C_Hips", f"J_Bip_{s}_UpperLeg", f"J_Bip_{s}_LowerLeg", f"J_Bip_{s}_Foot",
                       f"J_Bip_{s}_ToeBase")  # fmt: skip
    names, parents = build(edges)
    jm = detect_mapping(names, parents)
    assert jm.preset is None
    expect(
        full_map(
            pelvis="J_Bip_C_Hips",
            spine1="J_Bip_C_Spine",
            spine2="J_Bip_C_Chest",
            spine3="J_Bip_C_UpperChest",
            neck="J_Bip_C_Neck",
            head="J_Bip_C_Head",
            **limb_map(
                "J_Bip_{s}_UpperLeg",
                "J_Bip_{s}_LowerLeg",
                "J_Bip_{s}_Foot",
                "J_Bip_{s}_ToeBase",
                "J_Bip_{s}_Shoulder",
                "J_Bip_{s}_UpperArm",
                "J_Bip_{s}_LowerArm",
                "J_Bip_{s}_Hand",
            ),
        ),
        jm,
    )


def test_similarity_leg_means_thigh_when_hierarchy_says_so() -> None:
    """SOMA-style names (LeftLeg = thigh, LeftShin = knee), namespaced, two neck bones, static root."""
    p = "Armature:"
    edges = [(p + "Root", None), (p + "Hips", p + "Root")]
    edges += chain(p + "Hips", *(p + n for n in ("Spine1", "Spine2", "Chest", "Neck1", "Neck2", "Head", "Jaw")))
    for side in ("Left", "Right"):
        edges += chain(p + "Chest", *(p + side + n for n in ("Shoulder", "Arm", "ForeArm", "Hand", "HandThumbEnd")))
        edges += chain(p + "Hips", *(p + side + n for n in ("Leg", "Shin", "Foot", "ToeBase", "ToeEnd")))
    names, parents = build(edges)
    jm = detect_mapping(names, parents)
    assert jm.preset is None
    want = full_map(
        pelvis="Hips", spine1="Spine1", spine2="Spine2", spine3="Chest", neck="Neck1", head="Head",
        **limb_map("{side}Leg", "{side}Shin", "{side}Foot", "{side}ToeBase", "{side}Shoulder", "{side}Arm",
                   "{side}ForeArm", "{side}Hand"),
    )  # fmt: skip
    expect({j: None if b is None else p + b for j, b in want.items()}, jm)


def test_similarity_static_root_and_controls_ignored() -> None:
    """Pelvis is where legs and spine branch, not the static root above; IK/control bones are not picked."""
    names, parents = generic_rig()
    edges = [("Reference", None), ("COG", "Reference")]
    edges += [(n, "COG" if p < 0 else names[p]) for n, p in zip(names, parents)]
    for s in "LR":
        edges += [(f"thigh{s}_IK", "Reference"), (f"knee{s}_pole", "Reference"), (f"ankle{s}_ctrl", "Reference")]
        edges += [(f"thigh{s}_twist", f"thigh{s}"), (f"wrist{s}_FK", "Reference")]
    edges += [("head_ctrl", "Reference"), ("pelvis_ctrl", "Reference")]
    names, parents = build(edges)
    jm = detect_mapping(names, parents)
    assert jm.preset is None
    expect(GENERIC_MAP, jm)


def test_similarity_chooses_deform_over_org_mch() -> None:
    """A rig that no preset covers, with ORG-/MCH-/control copies of every deform bone and twist segments."""
    central = ("hips", "spine", "chest", "neck", "head")
    edges: list[tuple[str, str | None]] = [("root", None)]
    edges += chain("root", *(f"ORG-{b}" for b in central))
    edges += chain("root", *(f"DEF-{b}" for b in central))
    edges += [(b, "root") for b in central] + [(f"MCH-{b}", "root") for b in central]
    for s in "LR":
        for prefix, parent in (("ORG-", "ORG-"), ("DEF-", "DEF-")):
            edges += chain(f"{parent}hips", f"{prefix}thigh.{s}", f"{prefix}thigh.{s}.001", f"{prefix}shin.{s}",
                           f"{prefix}shin.{s}.001", f"{prefix}foot.{s}", f"{prefix}toe.{s}")  # fmt: skip
            edges += chain(f"{parent}chest", f"{prefix}shoulder.{s}", f"{prefix}upper_arm.{s}",
                           f"{prefix}upper_arm.{s}.001", f"{prefix}forearm.{s}", f"{prefix}forearm.{s}.001",
                           f"{prefix}hand.{s}", f"{prefix}f_index.01.{s}")  # fmt: skip
        for ctl in (
            "thigh_ik",
            "thigh_fk",
            "shin_fk",
            "foot_ik",
            "MCH-thigh_ik",
            "MCH-shin_ik",
            "shoulder",
            "upper_arm_fk",
            "forearm_fk",
            "hand_ik",
            "MCH-forearm_ik",
            "shin_tweak",
            "foot_heel_ik",
        ):
            edges.append((f"{ctl}.{s}", "root"))
    names, parents = build(edges)
    jm = detect_mapping(names, parents)
    assert jm.preset is None
    expect(
        full_map(
            pelvis="DEF-hips",
            spine1="DEF-spine",
            spine2="DEF-chest",
            spine3=None,
            neck="DEF-neck",
            head="DEF-head",
            **limb_map(
                "DEF-thigh.{s}",
                "DEF-shin.{s}",
                "DEF-foot.{s}",
                "DEF-toe.{s}",
                "DEF-shoulder.{s}",
                "DEF-upper_arm.{s}",
                "DEF-forearm.{s}",
                "DEF-hand.{s}",
            ),
        ),
        jm,
    )


# ------------------------------------------------------------------------------------------------------------------
# Errors, duplicates, robustness


def test_missing_legs_raises_naming_joints() -> None:
    names, parents = mixamo_rig()
    keep = [i for i, n in enumerate(names) if not any(k in n for k in ("UpLeg", "Leg", "Foot", "Toe"))]
    remap = {old: new for new, old in enumerate(keep)}
    names2 = [names[i] for i in keep]
    parents2 = [-1 if parents[i] < 0 else remap[parents[i]] for i in keep]
    with pytest.raises(MappingError) as info:
        detect_mapping(names2, parents2)
    err = info.value
    assert isinstance(err, ValueError)
    assert set(err.missing) == {"left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle"}
    msg = str(err)
    assert msg.startswith("cannot map this rig to SMPL-22: no bone found for left_hip, right_hip, left_knee")
    assert "(bones: mixamorig:Hips, mixamorig:Spine" in msg


def test_missing_neck_and_head_raises() -> None:
    names, parents = generic_rig()
    keep = [i for i, n in enumerate(names) if not n.startswith(("neck", "head"))]
    remap = {old: new for new, old in enumerate(keep)}
    with pytest.raises(MappingError, match="no bone found for neck or head") as info:
        detect_mapping([names[i] for i in keep], [-1 if parents[i] < 0 else remap[parents[i]] for i in keep])
    assert info.value.missing == ("neck", "head")


def test_unrelated_names_raise() -> None:
    names, parents = build(chain(None, *(f"bone{k}" for k in range(30))))
    with pytest.raises(MappingError) as info:
        detect_mapping(names, parents)
    assert set(REQUIRED_JOINTS) <= set(info.value.missing)
    assert "..." in str(info.value) or "bone29" in str(info.value)


def test_duplicated_bones_not_mapped_twice() -> None:
    names, parents = mixamo_rig()
    # A duplicated leg chain (Blender '.001' copies) under the same hips, and duplicated exact names.
    extra = [("mixamorig:LeftUpLeg.001", "mixamorig:Hips"), ("mixamorig:LeftLeg.001", "mixamorig:LeftUpLeg.001"),
             ("mixamorig:Hips.001", "mixamorig:Hips"), ("mixamorig:Head", "mixamorig:Neck")]  # fmt: skip
    edges = [(n, None if p < 0 else names[p]) for n, p in zip(names, parents)] + extra
    all_names = [n for n, _ in edges]
    all_parents = [-1 if p is None else all_names.index(p) for _, p in edges]
    jm = detect_mapping(all_names, all_parents)
    assert jm.preset == "mixamo"
    expect(mixamo_map(), jm)


def test_only_duplicate_suffixed_names_still_map() -> None:
    names, parents = unreal_rig(False)
    names = [f"{n}.001" for n in names]
    jm = detect_mapping(names, parents)
    assert jm.preset == "unreal_mannequin"
    expect({j: None if b is None else b + ".001" for j, b in unreal_map(False).items()}, jm)


def test_bad_parents_rejected() -> None:
    names, parents = generic_rig()
    with pytest.raises(ValueError, match="parents"):
        detect_mapping(names, parents[:-1])
    with pytest.raises(ValueError, match="out of range"):
        detect_mapping(names, [*parents[:-1], 999])
    cyclic = list(parents)
    cyclic[0] = 1
    with pytest.raises(ValueError, match="cycle"):
        detect_mapping(names, cyclic)


def test_tokenize_and_sides() -> None:
    assert tokenize("mixamorig:LeftUpLeg") == ("left", "up", "leg")
    assert tokenize("DEF-upper_arm.L.001") == ("def", "upper", "arm", "l", "001")
    assert tokenize("Bip01 L Toe0Nub") == ("bip", "01", "l", "toe", "0", "nub")
    assert tokenize("LHipJoint") == ("l", "hip", "joint")
    assert tokenize("lShldr") == ("l", "shldr")
    assert tokenize("thighL") == ("thigh", "l")
    assert tokenize("LEFTFOREARM") == ("left", "fore", "arm")
    assert tokenize("calf_twist_01_r") == ("calf", "twist", "01", "r")


# ------------------------------------------------------------------------------------------------------------------
# apply_preset, JSON, source_indices


def test_apply_preset_explicit() -> None:
    names, parents = mixamo_rig("mixamorig1:")
    jm = apply_preset("mixamo", names)
    expect(mixamo_map("mixamorig1:"), jm)
    with pytest.raises(MappingError, match="with preset 'rigify': no bone found for left_hip"):
        apply_preset("rigify", names, parents)
    partial = apply_preset("cmu", names, parents, strict=False)
    assert partial.preset == "cmu" and "spine3" in partial.unmapped
    custom = load_preset("mixamo")
    custom["name"] = "my_mixamo"
    custom["joints"]["spine3"] = None
    jm2 = detect_mapping(names, parents, presets=[custom])
    assert jm2.preset == "my_mixamo" and "spine3" in jm2.unmapped


def test_json_round_trip() -> None:
    names, parents = rigify_rig()
    jm = detect_mapping(names, parents)
    text = jm.to_json()
    data = json.loads(text)
    assert data["format"] == "mcm-ldm/joint-map" and data["preset"] == "rigify"
    back = JointMap.from_json(text)
    assert back == jm
    # a user edits the map: drop the toes, rename a bone; unmapped and score may be left out
    data["bones"].pop("left_foot")
    data["bones"]["head"] = "DEF-spine.005"
    del data["unmapped"], data["score"]
    edited = JointMap.from_json(json.dumps(data))
    assert "left_foot" in edited.unmapped and edited.bones["head"] == "DEF-spine.005"
    assert edited.missing_required() == ()
    similarity = detect_mapping(*biped_rig())
    assert JointMap.from_json(similarity.to_json()) == similarity


def test_json_validation() -> None:
    good = {"bones": {"pelvis": "Hips"}}
    assert JointMap.from_json(json.dumps(good)).missing_required()
    with pytest.raises(ValueError, match="unknown SMPL-22 joint"):
        JointMap.from_json(json.dumps({"bones": {"tail": "Tail"}}))
    with pytest.raises(ValueError, match="mapped to both"):
        JointMap.from_json(json.dumps({"bones": {"pelvis": "Hips", "spine1": "Hips"}}))
    with pytest.raises(ValueError, match="does not match"):
        JointMap.from_json(json.dumps({"bones": {"pelvis": "Hips"}, "unmapped": ["pelvis"]}))
    with pytest.raises(ValueError, match="invalid JSON"):
        JointMap.from_json("{not json")
    with pytest.raises(ValueError, match="format"):
        JointMap.from_json(json.dumps({"format": "other", "bones": {}}))


def test_source_indices() -> None:
    names, parents = mixamo_rig("mixamorig:")
    jm = detect_mapping(names, parents)
    idx = jm.source_indices(names)
    assert idx.shape == (22,) and idx.dtype.kind == "i"
    for joint, bone in jm.bones.items():
        assert names[idx[JOINT_INDEX[joint]]] == bone
    cmu_names, cmu_parents = cmu_rig()
    cmu = detect_mapping(cmu_names, cmu_parents)
    assert cmu.source_indices(cmu_names)[JOINT_INDEX["spine3"]] == -1
    # a map saved on one Mixamo import applies to another namespace (loose, unique lookup)
    other, _ = mixamo_rig("mixamorig2:")
    np.testing.assert_array_equal(jm.source_indices(other), idx)
    with pytest.raises(MappingError, match="bones not found: .*left_knee -> 'mixamorig:LeftLeg'"):
        jm.source_indices([n for n in names if not n.endswith("LeftLeg")])


def test_similarity_unnamed_neck_and_head_follow_the_hierarchy() -> None:
    """Without presets, Rigify's DEF-spine.004..006 (no neck/head names) are found above the arm branch."""
    names, parents = rigify_rig(def_parented_to_org=False)
    jm = detect_mapping(names, parents, presets=[])
    assert jm.preset is None
    expect(RIGIFY_MAP, jm)


@pytest.mark.parametrize(
    "rig, want",
    [
        (bandai_rig, BANDAI_MAP),
        (cmu_daz_rig, CMU_DAZ_MAP),
        (mixamo_rig, mixamo_map()),
        (lambda: unreal_rig(True), unreal_map(True)),
        (lambda: smpl_rig("m_avg_"), smpl_map("m_avg_")),
        (rokoko_rig, ROKOKO_MAP),
        (rokoko_live_rig, ROKOKO_LIVE_MAP),
    ],
)
def test_similarity_alone_recovers_preset_rigs(rig, want) -> None:  # type: ignore[no-untyped-def]
    """The name+hierarchy fallback agrees with the presets on these families (CMU's zero-length helper bones
    and a disconnected Rigify DEF hierarchy are the known exceptions, covered by their presets)."""
    names, parents = rig()
    jm = detect_mapping(names, parents, presets=[])
    assert jm.preset is None
    expect(want, jm)


def test_two_namespaced_copies_map_one_consistently() -> None:
    a_names, a_parents = mixamo_rig("A:")
    b_names, b_parents = mixamo_rig("B:")
    names = a_names + b_names
    parents = a_parents + [-1 if p < 0 else p + len(a_names) for p in b_parents]
    jm = detect_mapping(names, parents)
    assert jm.preset == "mixamo"
    expect(mixamo_map("A:"), jm)


def test_head_named_prop_under_a_hand_is_ignored() -> None:
    """With no real head bone, a 'hammer_head' under the hand must not become the head; the neck is used."""
    names, parents = generic_rig()
    edges = [(n, None if p < 0 else names[p]) for n, p in zip(names, parents) if not n.startswith("head")]
    names2, parents2 = build([*edges, ("hammer", "wristR"), ("hammer_head", "hammer")])
    jm = detect_mapping(names2, parents2)
    expect({**GENERIC_MAP, "head": None}, jm)
