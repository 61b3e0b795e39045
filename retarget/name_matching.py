"""Name-and-hierarchy matching: map a rig with no fitting preset by bone-name similarity and the bone hierarchy.

- names are tokenised (:func:`retarget.bone_names.tokenize`: namespace dropped; split at ``_ . - : |``, spaces,
  camelCase and digits; run-together words such as ``leftupleg`` split into known words), the side comes from
  ``l``/``left``/``r``/``right`` tokens (``.L``, ``_l``, ``l_``, ``Left``, ``lThigh``, ``Bip01 L Thigh``), and the
  body part from synonyms (:data:`PHRASES`): thigh / upleg / upperleg / hip, shin / calf / leg / lowerleg / knee,
  foot / ankle, toe / ball, clavicle / shoulder / collar, upperarm / arm, forearm / lowerarm / elbow, hand / wrist,
  spine / chest / torso / back, neck, head;
- finger, face and accessory bones are ignored (:data:`EXCLUDE`); IK/FK, control (``ctrl``, ``MCH-``, ``ORG-``,
  ``tweak``, ``pole``, ``target``...), end/nub/tip and twist/roll bones are strongly penalised;
- each limb is one chain (hip -> knee -> ankle -> toe, collar -> upper arm -> forearm -> hand) chosen to maximise the
  name scores with every bone a descendant of the previous one (:func:`best_chain`); a bone named only "hip" above
  another one of its side on the way to the knee is a pelvis connector, not the hip (:func:`hip_below_connector`);
- the pelvis is where legs and upper body branch: the lowest common ancestor of the four limbs, or the deepest bone
  named pelvis/hips above it (so a static root such as Bandai's ``joint_Root`` is skipped) (:func:`find_pelvis`);
- the spine is the path from the pelvis up to the neck (the first neck-named bone below the pelvis on the way to the
  head): with one spine bone it is spine1, two are spine1/spine2 (spine3 synthesised, as for Bandai), three or more
  give spine1 = the first, spine2 = the middle one, spine3 = the last (:func:`find_head_neck_and_spine`).

Scores: a bone's score for a body part is its synonym strength (1.0: the usual word for it, less: a looser one),
times the penalty factors below; a joint's confidence is its bone's score capped at 1. The constants below are all
the thresholds; changing one changes which bones real rigs get (tests/retarget/test_mapping.py).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

from .bone_names import DUP_SUFFIX_RE, tokenize
from .rig_hierarchy import Hierarchy

__all__ = ["BoneInfo", "best_chain", "bone_info", "map_by_similarity"]

# ----------------------------------------------------------------------------------------------------------------
# Thresholds and weights

CONTROL_PENALTY = 0.2
"""Score factor of a control / helper bone (IK, pole, ``MCH-``, ``ORG-``...): kept only when nothing better exists."""
END_PENALTY = 0.2
"""Score factor of an end / tip marker (``_End``, ``Nub``, ``HeadTop_End``): a leaf, not a joint."""
TWIST_PENALTY = 0.3
"""Score factor of a twist / roll / corrective segment: it sits mid-bone, the joint is the head of the main bone."""
DUPLICATE_SUFFIX_PENALTY = 0.9
"""Score factor of a Blender duplicate (``Hips.001``, Rigify's ``DEF-thigh.L.001``): the original wins a tie."""

UNSIDED_HIP_AS_PELVIS = 0.9
"""Factor on the word "hip" of an unsided bone, read as the pelvis (``Hip``, ``CC_Base_Hip``): below "pelvis"/"hips"."""
SIDED_HIP_AS_THIGH = 0.6
"""Factor on the word "hip" of a sided bone, read as the thigh (``LeftHip``, ``hip.L``): below "thigh"/"upleg", so a
rig with both (``Hip_L`` -> ``Thigh_L``) maps its thigh bone."""

REQUIRED_SLOT_MIN = 0.05
"""Least score for a bone to be a candidate of a required limb slot (hip, knee, ankle, upper arm, forearm, hand):
almost any match, penalised control bones included, beats leaving a required joint empty."""
OPTIONAL_MIN = 0.3
"""Least score for a bone to stand for an optional joint (toe, collar, spine, neck, head): below it the joint is
synthesised rather than given a doubtful bone (a penalised ``toe_end``, 0.2, is not a toe)."""
MISSING_REQUIRED_COST = 10.0
"""What leaving a required limb slot empty costs in a chain's total score: more than any chain's name scores (at
most 4 x 1.0), so a complete chain always beats a better-named incomplete one."""
SCORE_TIE = 1e-9
"""Chain totals closer than this are a tie, which the earlier (shallower) candidate wins: the first segment."""

NAMED_MIN = 0.5
"""Least score for a central bone to count as *named* pelvis / neck / spine bone (vs. one found by position only):
``Hips`` (1.0) or ``Hip`` (0.9) name a pelvis, a penalised ``pelvis_ctrl`` (0.2) does not."""
PLAIN_BONE_MIN_FACTOR = 0.5
"""Least penalty factor of a bone on the unnamed neck/head chain: control, end and twist bones are not followed."""

UNNAMED_PELVIS_CONFIDENCE = 0.7
"""Confidence of a pelvis found only as the limbs' branching bone, without a pelvis/hips name."""
UNNAMED_NECK_HEAD_CONFIDENCE = 0.5
"""Confidence of a neck and head found only by following the unsided chain above the arms (Rigify's
``DEF-spine.004..006``)."""
NAMED_SPINE_CONFIDENCE = 1.0
"""Confidence of a spine joint whose bone is named spine / chest / back... (score >= NAMED_MIN)."""
UNNAMED_SPINE_CONFIDENCE = 0.6
"""Confidence of a spine joint whose bone is only on the path from the pelvis to the neck."""

# ----------------------------------------------------------------------------------------------------------------
# Bone names -> body parts

PHRASES: tuple[tuple[tuple[str, ...], dict[str, float]], ...] = (
    (("upper", "leg"), {"thigh": 1.0}),
    (("up", "leg"), {"thigh": 1.0}),
    (("lower", "leg"), {"knee": 1.0}),
    (("low", "leg"), {"knee": 1.0}),
    (("lo", "leg"), {"knee": 1.0}),
    (("upper", "arm"), {"upperarm": 1.0}),
    (("up", "arm"), {"upperarm": 1.0}),
    (("fore", "arm"), {"forearm": 1.0}),
    (("lower", "arm"), {"forearm": 1.0}),
    (("low", "arm"), {"forearm": 1.0}),
    (("lo", "arm"), {"forearm": 1.0}),
    (("toe", "base"), {"toe": 1.0}),
    (("collar", "bone"), {"collar": 1.0}),
    (("lower", "back"), {"spine": 0.8}),
    (("upper", "chest"), {"spine": 1.0}),
    (("upperleg",), {"thigh": 1.0}),
    (("upleg",), {"thigh": 1.0}),
    (("thigh",), {"thigh": 1.0}),
    (("femur",), {"thigh": 0.8}),
    (("hip",), {"hip": 1.0}),  # sided: thigh, unsided: pelvis (resolved in bone_info)
    (("hips",), {"pelvis": 1.0}),
    (("pelvis",), {"pelvis": 1.0}),
    (("lowerleg",), {"knee": 1.0}),
    (("shin",), {"knee": 1.0}),
    (("calf",), {"knee": 1.0}),
    (("knee",), {"knee": 1.0}),
    (("tibia",), {"knee": 0.8}),
    (("leg",), {"knee": 0.9, "thigh": 0.5}),
    (("ankle",), {"ankle": 1.0}),
    (("foot",), {"ankle": 0.9, "toe": 0.4}),
    (("toebase",), {"toe": 1.0}),
    (("toe",), {"toe": 1.0}),
    (("toes",), {"toe": 1.0}),
    (("ball",), {"toe": 1.0}),
    (("clavicle",), {"collar": 1.0}),
    (("clav",), {"collar": 1.0}),
    (("collar",), {"collar": 1.0}),
    (("shoulder",), {"collar": 0.8, "upperarm": 0.6}),
    (("shldr",), {"upperarm": 1.0}),
    (("upperarm",), {"upperarm": 1.0}),
    (("uparm",), {"upperarm": 1.0}),
    (("humerus",), {"upperarm": 0.8}),
    (("arm",), {"upperarm": 0.9}),
    (("forearm",), {"forearm": 1.0}),
    (("lowerarm",), {"forearm": 1.0}),
    (("elbow",), {"forearm": 0.9}),
    (("hand",), {"hand": 1.0}),
    (("wrist",), {"hand": 1.0}),
    (("spine",), {"spine": 1.0}),
    (("chest",), {"spine": 1.0}),
    (("torso",), {"spine": 0.9}),
    (("abdomen",), {"spine": 1.0}),
    (("back",), {"spine": 0.8}),
    (("waist",), {"spine": 0.7}),
    (("ribs",), {"spine": 0.8}),
    (("neck",), {"neck": 1.0}),
    (("head",), {"head": 1.0}),
)
"""Token phrases -> {body part: synonym strength}. Longest phrases first; matched tokens are consumed, so
``upper leg`` is a thigh and not also a knee. 1.0: the usual word for the part; less: a looser or ambiguous word
(``leg`` is usually the shin, sometimes the thigh; ``shoulder`` is the collar on most rigs, the upper arm on some)."""
_MAX_PHRASE = max(len(p) for p, _ in PHRASES)
_PHRASE_TABLE = {p: parts for p, parts in PHRASES}

EXCLUDE = frozenset(
    "thumb index middle ring pinky pinkie little finger fingers palm metacarpal carpal eye eyes eyeball jaw tongue "
    "teeth tooth lip lips brow eyebrow eyelid lid cheek nose ear ears hair breast skirt cape cloth tail weapon "
    "sword gun prop bag belt hat helmet wing wings knife shield".split()
)
"""Bones with these tokens never stand for a body joint (fingers, face, clothing, props)."""
CONTROL = frozenset(
    "ik fk pole target tgt ctrl ctl control mch org tweak helper hlp aux mech driver socket attach offset null "
    "locator parent prnt master goal vis wgt widget ref snap pivot follow hinge heel".split()
)
"""Control / helper bones: score times CONTROL_PENALTY."""
ENDS = frozenset("end nub tip top site effector".split())
"""End / tip markers: score times END_PENALTY."""
TWIST = frozenset("twist roll bend stretch corrective correct".split())
"""Twist / roll segments: score times TWIST_PENALTY."""
SIDE_TOKENS = {"l": "left", "left": "left", "r": "right", "right": "right"}
"""Tokens that give a bone's side."""
_CENTRAL_PARTS = ("pelvis", "spine", "neck", "head")


@dataclass
class BoneInfo:
    """What a bone's name says: its side, its scores per body part, whether it is excluded, its penalty factor.

    ``hip_word``: its thigh score comes from the ambiguous word "hip" (``LeftHip``, CMU's ``LHipJoint``) rather
    than from a thigh word (thigh, upleg, upperleg, femur, leg).
    """

    side: str | None
    parts: dict[str, float]
    excluded: bool
    factor: float  # penalty multiplier (control, end, twist bones < 1)
    hip_word: bool = field(default=False)


def bone_info(name: str) -> BoneInfo:
    """Read a bone's side and body-part scores from its name.

    A name with both a left and a right token is excluded (no joint is on both sides). The word "hip" means the
    pelvis on an unsided bone and the thigh on a sided one, each weaker than the unambiguous words. A sided bone
    never scores for a central part (pelvis, spine, neck, head): ``Head_L`` is not the head.
    """
    tokens = tokenize(name)
    sides = {SIDE_TOKENS[t] for t in tokens if t in SIDE_TOKENS}
    side = next(iter(sides)) if len(sides) == 1 else None
    ambiguous_side = len(sides) > 1
    words = [t for t in tokens if t not in SIDE_TOKENS and not t.isdigit()]
    excluded = ambiguous_side or any(t in EXCLUDE for t in words)
    factor = 1.0
    if any(t in CONTROL for t in words):
        factor *= CONTROL_PENALTY
    if any(t in ENDS for t in words):
        factor *= END_PENALTY
    if any(t in TWIST for t in words):
        factor *= TWIST_PENALTY
    if DUP_SUFFIX_RE.search(name):
        factor *= DUPLICATE_SUFFIX_PENALTY
    parts: dict[str, float] = {}
    i = 0
    while i < len(words):
        for size in range(min(_MAX_PHRASE, len(words) - i), 0, -1):
            phrase = tuple(words[i : i + size])
            found = _PHRASE_TABLE.get(phrase)
            if found is not None:
                for part, score in found.items():
                    parts[part] = max(parts.get(part, 0.0), score)
                i += size
                break
        else:
            i += 1
    hip_word = False
    if "hip" in parts:
        score = parts.pop("hip")
        if side is None:
            parts["pelvis"] = max(parts.get("pelvis", 0.0), UNSIDED_HIP_AS_PELVIS * score)
        else:
            hip_word = SIDED_HIP_AS_THIGH * score > parts.get("thigh", 0.0)
            parts["thigh"] = max(parts.get("thigh", 0.0), SIDED_HIP_AS_THIGH * score)
    if side is not None:  # a sided bone is never a central one
        for central in _CENTRAL_PARTS:
            parts.pop(central, None)
    parts = {p: s * factor for p, s in parts.items()}
    return BoneInfo(side=side, parts=parts, excluded=excluded, factor=factor, hip_word=hip_word)


# ----------------------------------------------------------------------------------------------------------------
# Limbs

Slot = tuple[str, str, bool]
"""A limb slot: (SMPL joint name without its side, body part its bone is named for, required)."""
LEG_SLOTS: tuple[Slot, ...] = (
    ("hip", "thigh", True),
    ("knee", "knee", True),
    ("ankle", "ankle", True),
    ("foot", "toe", False),
)
ARM_SLOTS: tuple[Slot, ...] = (
    ("collar", "collar", False),
    ("shoulder", "upperarm", True),
    ("elbow", "forearm", True),
    ("wrist", "hand", True),
)


def best_chain(
    slots: Sequence[Slot],
    side: str,
    infos: Sequence[BoneInfo],
    hier: Hierarchy,
    used: set[int],
) -> list[tuple[int, float] | None]:
    """Best assignment of bones to a limb chain: maximal name score, each bone a descendant of the previous one.

    Decides which bone of one side stands for each slot of a leg or an arm. Names alone are ambiguous (``Leg`` may
    be the thigh or the shin, ``Shoulder`` the collar or the upper arm); the hierarchy settles it, because the
    slots of a limb are a chain from the body outwards. Candidates are the unused, non-excluded bones of ``side``
    scoring at least REQUIRED_SLOT_MIN (required slots) or OPTIONAL_MIN (optional ones); a required slot left
    empty costs MISSING_REQUIRED_COST. Among equal totals (within SCORE_TIE) the shallower bone wins: a joint is
    the head of the first segment of a split bone. Returns (bone, score) or None per slot.
    """
    cands: list[list[tuple[int, float]]] = []
    for _, part, required in slots:
        row = [
            (i, info.parts[part])
            for i, info in enumerate(infos)
            if not info.excluded
            and info.side == side
            and i not in used
            and info.parts.get(part, 0.0) >= (REQUIRED_SLOT_MIN if required else OPTIONAL_MIN)
        ]
        row.sort(key=lambda c: (hier.depth[c[0]], c[0]))  # ties: the shallower bone (the first segment)
        cands.append(row)
    memo: dict[tuple[int, int], tuple[float, tuple[tuple[int, float] | None, ...]]] = {}

    def solve(k: int, prev: int) -> tuple[float, tuple[tuple[int, float] | None, ...]]:
        if k == len(slots):
            return 0.0, ()
        key = (k, prev)
        if key in memo:
            return memo[key]
        required = slots[k][2]
        skip_total, skip_rest = solve(k + 1, prev)
        best = (skip_total - (MISSING_REQUIRED_COST if required else 0.0), (None, *skip_rest))
        for bone, score in cands[k]:
            if prev != -1 and not hier.is_ancestor(prev, bone):
                continue
            sub_total, sub_rest = solve(k + 1, bone)
            total = score + sub_total
            if total > best[0] + SCORE_TIE:
                best = (total, ((bone, score), *sub_rest))
        memo[key] = best
        return best

    return list(solve(0, -1)[1])


def hip_below_connector(
    chain: list[tuple[int, float] | None],
    side: str,
    infos: Sequence[BoneInfo],
    hier: Hierarchy,
    used: set[int],
) -> list[tuple[int, float] | None]:
    """Move a leg chain's hip down from a pelvis connector to the thigh bone: the bone whose child is the knee.

    SMPL's hip joint is the head of the thigh. Some rigs put a short connector from the pelvis to the hip above the
    thigh, and name both "hip": CMU's 31-joint BVH has ``Hips -> LHipJoint -> LeftHip -> LeftKnee`` (``LHipJoint``
    starts at the pelvis). Both score SIDED_HIP_AS_THIGH, and :func:`best_chain`'s tie rule (the shallower bone)
    would take the connector. A connector is always above the thigh, never below it, so when the chosen hip's
    thigh score comes only from the word "hip" (:attr:`BoneInfo.hip_word`) and a bone of the same side between it
    and the knee scores at least as much for the thigh, the one nearest the knee is the hip. A split thigh named
    for the thigh (``Thigh_L -> Thigh_L_1 -> Calf_L``) keeps its first segment. Returns the chain, changed or not.
    """
    hip, knee = chain[0], chain[1]
    if hip is None or knee is None or not infos[hip[0]].hip_word:
        return chain
    hip_bone, hip_score = hip
    for bone in hier.ancestors(knee[0]):  # nearest the knee first
        if bone == hip_bone:
            break
        info = infos[bone]
        score = info.parts.get("thigh", 0.0)
        if not info.excluded and info.side == side and bone not in used and score >= hip_score:
            return [(bone, score), *chain[1:]]
    return chain


def _longest_plain_chain(start: int, infos: Sequence[BoneInfo], hier: Hierarchy, used: set[int]) -> list[int]:
    """The longest downward chain below ``start`` through unused, unsided, unpenalised, non-excluded bones.

    Finds a neck and head that have no such names (Rigify's ``DEF-spine.004..006``): above the arms' branching bone
    the only plain chain is the neck and head. Bones with a penalty factor below PLAIN_BONE_MIN_FACTOR are not
    followed. Ties: the path that sorts first by bone index.
    """
    if hier.parents is None:
        return []
    children: dict[int, list[int]] = {}
    for i, p in enumerate(hier.parents):
        children.setdefault(p, []).append(i)

    def ok(i: int) -> bool:
        info = infos[i]
        return i not in used and not info.excluded and info.side is None and info.factor >= PLAIN_BONE_MIN_FACTOR

    best: list[int] = []
    stack: list[tuple[int, list[int]]] = [(c, [c]) for c in children.get(start, []) if ok(c)]
    while stack:
        bone, path = stack.pop()
        if len(path) > len(best) or (len(path) == len(best) and path < best):
            best = path
        stack.extend((c, [*path, c]) for c in children.get(bone, []) if ok(c))
    return best


# ----------------------------------------------------------------------------------------------------------------
# The whole rig


@dataclass
class _Matching:
    """The similarity mapping in progress: SMPL joint -> bone, confidence per joint, bones already taken."""

    infos: list[BoneInfo]
    hier: Hierarchy
    assigned: dict[str, int] = field(default_factory=dict)
    conf: dict[str, float] = field(default_factory=dict)
    used: set[int] = field(default_factory=set)

    def take(self, joint: str, bone: int, confidence: float) -> None:
        self.assigned[joint] = bone
        self.conf[joint] = confidence
        self.used.add(bone)

    def central_score(self, i: int, part: str) -> float:
        """Bone ``i``'s score for a central ``part``: 0 when it is excluded, sided or already taken."""
        info = self.infos[i]
        if info.excluded or info.side is not None or i in self.used:
            return 0.0
        return info.parts.get(part, 0.0)


def map_limbs(m: _Matching) -> list[int]:
    """Map both legs, then both arms (:func:`best_chain`, legs with :func:`hip_below_connector`).

    Legs go first because their names are the least ambiguous, and a bone taken by one limb is never offered to
    another. Returns each mapped limb's top bone (hip, collar or upper arm), where the limb leaves the body.
    """
    tops: list[int] = []
    for slots in (LEG_SLOTS, ARM_SLOTS):
        for side in ("left", "right"):
            chain = best_chain(slots, side, m.infos, m.hier, m.used)
            if slots is LEG_SLOTS:
                chain = hip_below_connector(chain, side, m.infos, m.hier, m.used)
            top = None
            for (slot, _, _), pick in zip(slots, chain):
                if pick is None:
                    continue
                bone, score = pick
                m.take(f"{side}_{slot}", bone, min(1.0, score))
                if top is None:
                    top = bone
            if top is not None:
                tops.append(top)
    return tops


def find_pelvis(m: _Matching, tops: Sequence[int]) -> int | None:
    """Map the pelvis: where the legs and the upper body branch.

    With a hierarchy, it is the lowest common ancestor of the limbs' top bones, or the deepest bone at or above it
    named pelvis/hips (score >= NAMED_MIN), so that an unnamed branching bone below a named one defers to it and a
    static root above (Bandai's ``joint_Root``) is skipped. Without a usable branch, the best-named pelvis bone
    (ties: the shallower). Confidence: its name score, or UNNAMED_PELVIS_CONFIDENCE when it is not named.
    """
    hier = m.hier
    pelvis: int | None = None
    branch = hier.lca(tops) if len(tops) >= 2 else None
    if branch is not None and branch not in m.used:
        line = [branch, *hier.ancestors(branch)]  # deepest first
        named = [i for i in line if m.central_score(i, "pelvis") >= NAMED_MIN]
        pelvis = named[0] if named else branch
        confidence = min(1.0, m.central_score(pelvis, "pelvis")) if named else UNNAMED_PELVIS_CONFIDENCE
    else:
        named = sorted(
            (i for i in range(len(m.infos)) if m.central_score(i, "pelvis") >= NAMED_MIN),
            key=lambda i: (-m.central_score(i, "pelvis"), hier.depth[i], i),
        )
        if named:
            pelvis = named[0]
            confidence = min(1.0, m.central_score(pelvis, "pelvis"))
    if pelvis is not None:
        m.take("pelvis", pelvis, confidence)
    return pelvis


def find_head_neck_and_spine(m: _Matching, pelvis: int | None) -> None:
    """Map the head, the neck and spine1..3: the central chain from the pelvis up to the head.

    Candidates are unsided bones below the pelvis and not below any limb bone (a ``hammer_head`` under a hand is
    not the head). The head is the best head-named bone (score >= OPTIONAL_MIN, ties: the shallower); without one
    the best neck-named bone ends the chain; with neither, the longest plain chain rising from the arms' branching
    bone gives the head (its last bone) and the neck (its first), at UNNAMED_NECK_HEAD_CONFIDENCE. The neck is the
    first neck-named bone (score >= NAMED_MIN) on the way from the pelvis to the head. The bones between the pelvis
    and the neck that are named neither head nor neck are the spine: one is spine1, two are spine1/spine2 (spine3
    synthesised), three or more give spine1 = the first, spine2 = the middle one, spine3 = the last.
    """
    hier, assigned = m.hier, m.assigned
    limb_bones = {b for j, b in assigned.items() if j != "pelvis"}

    def below_pelvis(i: int) -> bool:
        return pelvis is None or hier.parents is None or hier.is_ancestor(pelvis, i)

    def off_limbs(i: int) -> bool:
        return not any(a in limb_bones for a in hier.ancestors(i))

    def best_central(part: str, among: Iterable[int]) -> int | None:
        scored = [(m.central_score(i, part), i) for i in among if below_pelvis(i) and off_limbs(i)]
        scored = [(s, i) for s, i in scored if s >= OPTIONAL_MIN]
        if not scored:
            return None
        return min(scored, key=lambda si: (-si[0], hier.depth[si[1]], si[1]))[1]

    everyone = range(len(m.infos))
    neck: int | None = None
    head = best_central("head", everyone)
    end = head if head is not None else best_central("neck", everyone)
    head_conf = neck_conf = None
    if end is None:
        # No neck/head names (e.g. Rigify's DEF-spine.004..006): follow the longest plain, unsided chain that
        # rises from where the arms branch; its last bone is the head, its first the neck.
        arm_tops = [assigned.get(f"{s}_collar", assigned.get(f"{s}_shoulder")) for s in ("left", "right")]
        arm_tops = [b for b in arm_tops if b is not None]
        branch_arm = hier.lca(arm_tops) if len(arm_tops) == 2 else None
        if branch_arm is not None and below_pelvis(branch_arm):
            rise = _longest_plain_chain(branch_arm, m.infos, hier, m.used)
            if rise:
                head, head_conf = rise[-1], UNNAMED_NECK_HEAD_CONFIDENCE
                end = head
                if len(rise) >= 2:
                    neck, neck_conf = rise[0], UNNAMED_NECK_HEAD_CONFIDENCE
    spine: list[int] = []
    if end is not None:
        above = hier.ancestors(end)  # nearest first
        if pelvis is not None and pelvis in above:
            above = above[: above.index(pelvis)]
        path = [i for i in reversed(above) if i not in m.used]  # from the pelvis upwards, end excluded
        if head is None:
            neck = end
        elif neck is not None:
            path = path[: path.index(neck)] if neck in path else path
        else:
            for k, i in enumerate(path):
                if m.central_score(i, "neck") >= NAMED_MIN:
                    neck = i
                    path = path[:k]
                    break
        spine = [i for i in path if m.central_score(i, "head") == 0.0 and m.central_score(i, "neck") == 0.0]
    for joint, bone, fixed in (("head", head, head_conf), ("neck", neck, neck_conf)):
        if bone is not None and bone not in m.used:
            m.take(joint, bone, fixed if fixed is not None else min(1.0, m.central_score(bone, joint)))
    n = len(spine)
    if n == 1:
        picks = {"spine1": spine[0]}
    elif n == 2:
        picks = {"spine1": spine[0], "spine2": spine[1]}
    elif n >= 3:
        picks = {"spine1": spine[0], "spine2": spine[(n - 1) // 2], "spine3": spine[-1]}
    else:
        picks = {}
    for joint, bone in picks.items():
        named = m.central_score(bone, "spine") >= NAMED_MIN
        m.take(joint, bone, NAMED_SPINE_CONFIDENCE if named else UNNAMED_SPINE_CONFIDENCE)


def map_by_similarity(names: Sequence[str], hier: Hierarchy) -> tuple[dict[str, int], dict[str, float]]:
    """Map a rig by name similarity and hierarchy: SMPL joint -> bone index, and each joint's confidence (0..1).

    Limbs first (:func:`map_limbs`), then the pelvis where they branch (:func:`find_pelvis`), then the central
    chain up to the head (:func:`find_head_neck_and_spine`). Joints it cannot place are absent; the caller decides
    whether what is left is usable.
    """
    m = _Matching(infos=[bone_info(n) for n in names], hier=hier)
    tops = map_limbs(m)
    pelvis = find_pelvis(m, tops)
    find_head_neck_and_spine(m, pelvis)
    return m.assigned, m.conf
