"""The training data set: BVH clips -> SMPL-22 joints and HumanML3D features at 20 fps.

Labelled clips: the Bandai Namco archives (content and style labels). Unlabelled *motion* clips: other studios'
archives found beside them (`MOTION_ARCHIVES`: CMU motions on two rigs, free for research and commercial use), for
the motion the VAE and the denoiser's self-reconstruction batches see; they carry no label, so the style encoder,
pairing and the evaluation's classifiers never see them. Their validation split is held out by subject
(`MOTION_VALIDATION_SUBJECTS`), so that the rig-family evaluation scores motion no network was trained on.

Layout of a built data set folder::

    index.json      {"version", "source", "clips": [ClipRecord...], "motion_clips": [ClipRecord...],
                     "skipped": [{"name", "reason"}...]}
    joints.npy      (sum of frames, 22, 3) float32, metres, every clip's joints one after another
    features.npy    (sum of frames - clips, 263) float32, every clip's features one after another
    stats.npz       the normaliser (mean, std) fitted on the training split (labelled and motion clips)
"""

from __future__ import annotations

import json
import os
import re
import tarfile
import tempfile
import zlib
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from retarget.bvh import BVHError, read_bvh
from retarget.bvh_smpl import bvh_to_smpl22, guess_units_to_m
from retarget.mapping import JointMap, MappingError, detect_mapping
from retarget.retarget import RetargetError

from .motion import Normalizer, features_from_joints

FORMAT_VERSION = 1
BVH_UNITS_TO_M = 0.01  # the Bandai Namco files are in centimetres
VALIDATION_PERIOD = 7  # one take in seven of each (content, style) pair with 2+ takes goes to validation
MIN_FRAMES_20FPS = 2
DEFAULT_SKELETON = "canonical"  # the retargeting convention of new data sets (retarget.canonical.SKELETONS)
LEGACY_SKELETON = "legacy"  # data sets built before the key existed
# Unlabelled motion archives (family -> file name in the source folder) and the subjects held out for validation
# (CMU-31: subject 125, 7 clips; CC rig: subject 007, 12 clips). A file's subject is its name up to the first "_".
MOTION_ARCHIVES = {"cmu31": "cmu-31.tar.xz", "cc": "cmu-cc-rig.tar.xz"}
MOTION_VALIDATION_SUBJECTS = {"cmu31": ("125",), "cc": ("007",)}
BANDAI_FAMILY = "bandai"
_NAME_RE = re.compile(r"^dataset-(?P<part>\d+)_(?P<content>[a-z-]+)_(?P<style>[a-z-]+)_(?P<take>\d+)$")


class DatasetError(RuntimeError):
    """The source data or an output folder is unusable."""


@dataclass
class ClipRecord:
    """One clip of the data set; ``joint_start``/``feature_start`` are row offsets into joints.npy/features.npy."""

    name: str
    part: int
    content: str
    style: str
    take: int
    frames: int  # at 20 fps
    split: str  # "train" or "val"
    joint_start: int
    feature_start: int
    family: str = BANDAI_FAMILY  # the rig family: "bandai" (labelled) or a key of MOTION_ARCHIVES (content, style "")

    @property
    def labelled(self) -> bool:
        return self.family == BANDAI_FAMILY


def default_cache_dir() -> Path:
    """The user's cache folder for mcm-ldm (``$MCM_LDM_CACHE``, else the platform's cache location)."""
    if os.environ.get("MCM_LDM_CACHE"):
        return Path(os.environ["MCM_LDM_CACHE"]).expanduser()
    if os.name == "nt" and os.environ.get("LOCALAPPDATA"):
        return Path(os.environ["LOCALAPPDATA"]) / "mcm-ldm"
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "mcm-ldm"


def default_dataset_dir() -> Path:
    return default_cache_dir() / "dataset"


def _repo_root() -> Path | None:
    """The source checkout this package runs from, if any (a folder with pyproject.toml and .git)."""
    root = Path(__file__).resolve().parent.parent
    return root if (root / "pyproject.toml").exists() and (root / ".git").exists() else None


def check_output_dir(out_dir: Path) -> None:
    """Refuse to write a data set inside the source checkout (licence: the data may never be committed)."""
    root = _repo_root()
    if root is not None and out_dir.resolve().is_relative_to(root):
        raise DatasetError(f"refusing to write the data set inside the repository ({root}); use the default "
                           f"({default_dataset_dir()}) or a folder outside it")  # fmt: skip


# ---------------------------------------------------------------------------------------------------------------
# Source discovery and extraction
# ---------------------------------------------------------------------------------------------------------------


def extract_archive(archive: Path, raw_dir: Path) -> None:
    """Extract ``archive`` under ``raw_dir`` once (a marker records which archive was extracted)."""
    marker = raw_dir / f".{archive.name}.extracted"
    stamp = f"{archive.stat().st_size} {int(archive.stat().st_mtime)}"
    if marker.exists() and marker.read_text() == stamp:
        return
    raw_dir.mkdir(parents=True, exist_ok=True)
    try:
        with tarfile.open(archive) as tar:
            tar.extractall(raw_dir, filter="data")
    except (tarfile.TarError, OSError, EOFError) as error:
        raise DatasetError(f"cannot extract {archive}: {error}") from None
    marker.write_text(stamp)


def find_clips(source: Path, raw_dir: Path) -> list[Path]:
    """BVH files of the data set: extract ``bandai-namco-*.tar.xz`` archives in ``source`` into ``raw_dir``,
    or use ``source`` itself when it already holds extracted ``*.bvh`` files."""
    if not source.exists():
        raise DatasetError(f"data source not found: {source}")
    archives = sorted(source.glob("bandai-namco-*.tar.xz")) if source.is_dir() else [source]
    if archives:
        for archive in archives:
            extract_archive(archive, raw_dir)
        search_root = raw_dir
    else:
        search_root = source
    clips = sorted(p for p in search_root.rglob("*.bvh") if _NAME_RE.match(p.stem))
    if not clips:
        raise DatasetError(f"no Bandai Namco clips (dataset-N_<content>_<style>_<take>.bvh) found in {source}")
    return clips


def find_motion_clips(source: Path, raw_dir: Path) -> list[tuple[str, Path]]:
    """(family, BVH path) of the unlabelled motion archives (`MOTION_ARCHIVES`) in the folder ``source``, extracted
    into ``raw_dir``; none when ``source`` is not a folder or holds none of them."""
    found = []
    for family, name in MOTION_ARCHIVES.items():
        archive = Path(source) / name
        if archive.is_file():
            extract_archive(archive, raw_dir)
            found += [(family, p) for p in sorted((raw_dir / name.removesuffix(".tar.xz")).rglob("*.bvh"))]
    return found


def motion_split(family: str, bvh_path: Path) -> str:
    """"val" for the held-out subjects of a motion family (`MOTION_VALIDATION_SUBJECTS`), else "train"."""
    return "val" if bvh_path.stem.split("_")[0] in MOTION_VALIDATION_SUBJECTS[family] else "train"


def clip_labels(bvh_path: Path) -> tuple[int, str, str, int]:
    """(part, content, style, take) from the clip's JSON labels and the part's cfg label files."""
    match = _NAME_RE.match(bvh_path.stem)
    assert match is not None  # find_clips only returns matching names
    part = int(match["part"])
    label_path = bvh_path.with_suffix(".json")
    cfg = bvh_path.parent.parent / "cfg"
    try:
        labels = json.loads(label_path.read_text())
        contents = (cfg / "content_label.txt").read_text().split()
        styles = (cfg / "style_label.txt").read_text().split()
        content = contents[labels["content"]].removeprefix(f"dataset-{part}_")
        style = styles[labels["style"]].removeprefix(f"dataset-{part}_")
    except (OSError, ValueError, KeyError, IndexError, TypeError) as error:
        raise DatasetError(f"bad labels for {bvh_path.name}: {error}") from None
    if (content, style) != (match["content"], match["style"]):
        raise DatasetError(f"labels of {bvh_path.name} ({content}, {style}) disagree with its name")
    return part, content, style, int(match["take"])


def assign_split(part: int, content: str, style: str, take_rank: int, num_takes: int) -> str:
    """Deterministic split by take, stratified by (part, content, style): 1 in ``VALIDATION_PERIOD`` takes of every
    pair with two or more takes is validation, the phase of the cycle set by a hash of the pair."""
    if num_takes < 2:
        return "train"
    phase = zlib.crc32(f"{part}/{content}/{style}".encode()) % VALIDATION_PERIOD
    return "val" if (take_rank + phase) % VALIDATION_PERIOD == 0 else "train"


# ---------------------------------------------------------------------------------------------------------------
# Conversion
# ---------------------------------------------------------------------------------------------------------------


def convert_clip(bvh_path: Path, joint_map: JointMap | None, skeleton: str = DEFAULT_SKELETON
                 ) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Joints (T, 22, 3) float32 in metres at 20 fps and features (T-1, 263) float32 of one BVH clip, put onto
    SMPL-22 in the retargeting convention ``skeleton`` (``retarget.canonical.SKELETONS``). ``joint_map``: the
    Bandai Namco files' (centimetres); None for another studio's clip (its own map detected, its units guessed)."""
    clip = read_bvh(bvh_path)
    units_to_m = BVH_UNITS_TO_M if joint_map is not None else guess_units_to_m(clip)
    joints_m, _ = bvh_to_smpl22(clip, units_to_m=units_to_m, joint_map=joint_map, skeleton=skeleton)
    if len(joints_m) < MIN_FRAMES_20FPS:
        raise ValueError(f"only {len(joints_m)} frames at 20 fps (need {MIN_FRAMES_20FPS})")
    features = features_from_joints(joints_m)
    return joints_m.astype(np.float32), features.astype(np.float32)


def _convert_job(job: tuple[Path, JointMap | None, str]) -> _Converted:
    path, joint_map, skeleton = job
    try:
        joints, features = convert_clip(path, joint_map, skeleton)
    except (BVHError, MappingError, RetargetError, ValueError) as error:
        return path, None, None, str(error)
    return path, joints, features, ""


_Converted = tuple[Path, np.ndarray | None, np.ndarray | None, str]  # path, joints, features, reason skipped


def _converted(jobs: list[tuple[Path, JointMap | None, str]], workers: int) -> Iterator[_Converted]:
    if workers <= 1:
        yield from map(_convert_job, jobs)
        return
    with ProcessPoolExecutor(max_workers=workers) as pool:
        yield from pool.map(_convert_job, jobs, chunksize=8)


def build_dataset(
    source: Path,
    out_dir: Path,
    *,
    workers: int | None = None,
    limit: int | None = None,
    skeleton: str = DEFAULT_SKELETON,
    motion: bool = True,
    progress: bool = True,
    log=print,
) -> dict:
    """Build the data set from ``source`` into ``out_dir``; returns the index. ``limit`` keeps the first N clips;
    ``skeleton``: the retargeting convention (a model trains on a data set of its own ``skeleton``); ``motion``:
    add the unlabelled motion archives found in ``source`` (`MOTION_ARCHIVES`; not with ``limit``)."""
    from .progress import progress_bar

    out_dir = Path(out_dir)
    check_output_dir(out_dir)
    paths = find_clips(Path(source), default_cache_dir() / "raw")
    if limit is not None:
        paths = paths[:limit]
    labelled = []
    skipped: list[dict] = []
    for path in paths:
        try:
            labelled.append((path, clip_labels(path)))
        except DatasetError as error:
            skipped.append({"name": path.stem, "reason": str(error)})
    # Every file of the data set shares one hierarchy; detect its joint map once.
    first = read_bvh(labelled[0][0])
    joint_map = detect_mapping(first.skeleton.names, first.skeleton.parents)

    takes: dict[tuple[int, str, str], list[int]] = {}
    for _, (part, content, style, take) in labelled:
        takes.setdefault((part, content, style), []).append(take)

    workers = workers or min(os.cpu_count() or 1, 4)
    jobs = [(path, joint_map, skeleton) for path, _ in labelled]
    records: list[ClipRecord] = []
    joints_rows: list[np.ndarray] = []
    feature_rows: list[np.ndarray] = []
    joint_start = feature_start = 0
    labels_of = dict(labelled)
    bar = progress_bar(_converted(jobs, workers), total=len(jobs), desc="converting clips", unit="clip",
                       disable=not progress)  # fmt: skip
    for path, joints, features, reason in bar:
        if joints is None:
            skipped.append({"name": path.stem, "reason": reason})
            continue
        part, content, style, take = labels_of[path]
        group = sorted(takes[(part, content, style)])
        split = assign_split(part, content, style, group.index(take), len(group))
        record = ClipRecord(path.stem, part, content, style, take, len(joints), split, joint_start, feature_start)
        records.append(record)
        joints_rows.append(joints)
        feature_rows.append(features)
        joint_start += len(joints)
        feature_start += len(features)
    if not records:
        raise DatasetError("no clip could be converted: " + "; ".join(s["reason"] for s in skipped[:3]))

    motion_found = find_motion_clips(Path(source), default_cache_dir() / "raw") if motion and limit is None else []
    family_of = {path: family for family, path in motion_found}
    motion_jobs = [(path, None, skeleton) for _, path in motion_found]
    motion_records: list[ClipRecord] = []
    bar = progress_bar(_converted(motion_jobs, workers), total=len(motion_jobs), desc="converting motion clips",
                       unit="clip", disable=not progress or not motion_jobs)  # fmt: skip
    for path, joints, features, reason in bar:
        if joints is None:
            skipped.append({"name": path.stem, "reason": reason})
            continue
        family = family_of[path]
        record = ClipRecord(path.stem, 0, "", "", 0, len(joints), motion_split(family, path), joint_start,
                            feature_start, family)  # fmt: skip
        motion_records.append(record)
        joints_rows.append(joints)
        feature_rows.append(features)
        joint_start += len(joints)
        feature_start += len(features)

    all_records = records + motion_records
    train_features = [f for f, r in zip(feature_rows, all_records) if r.split == "train"] or feature_rows
    normalizer = Normalizer.fit(np.concatenate(train_features))
    index = {
        "version": FORMAT_VERSION,
        "source": str(Path(source).resolve()),
        "joint_map": json.loads(joint_map.to_json()),
        "skeleton": skeleton,
        "clips": [asdict(r) for r in records],
        "motion_clips": [asdict(r) for r in motion_records],
        "skipped": skipped,
    }
    _write_atomically(out_dir, index, np.concatenate(joints_rows), np.concatenate(feature_rows), normalizer)
    for entry in skipped:
        log(f"skipped {entry['name']}: {entry['reason']}")
    num_val = sum(r.split == "val" for r in records)
    log(f"{len(records)} clips ({len(records) - num_val} train, {num_val} val), {len(skipped)} skipped -> {out_dir}")
    for family in MOTION_ARCHIVES:
        clips = [r for r in motion_records if r.family == family]
        if clips:
            val = sum(r.split == "val" for r in clips)
            log(f"{family}: {len(clips)} unlabelled motion clips ({len(clips) - val} train, {val} val: subjects "
                f"{', '.join(MOTION_VALIDATION_SUBJECTS[family])})")
    return index


def _write_atomically(
    out_dir: Path, index: dict, joints: np.ndarray, features: np.ndarray, normalizer: Normalizer
) -> None:
    """Write every file into a temporary folder beside ``out_dir``, then swap it in."""
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}-", dir=out_dir.parent))
    np.save(tmp / "joints.npy", joints)
    np.save(tmp / "features.npy", features)
    normalizer.save(tmp / "stats.npz")
    (tmp / "index.json").write_text(json.dumps(index, indent=1))
    if out_dir.exists():
        old = out_dir.with_name(f".{out_dir.name}-old-{os.getpid()}")
        out_dir.rename(old)
        tmp.rename(out_dir)
        for child in old.iterdir():
            child.unlink()
        old.rmdir()
    else:
        tmp.rename(out_dir)


# ---------------------------------------------------------------------------------------------------------------
# Reading a built data set
# ---------------------------------------------------------------------------------------------------------------


@dataclass
class Dataset:
    """A built data set in memory: clip records plus the joints and features arrays (memory-mapped)."""

    root: Path
    clips: list[ClipRecord]
    joints: np.ndarray
    features: np.ndarray
    normalizer: Normalizer
    skeleton: str = LEGACY_SKELETON  # the retargeting convention its clips were put onto SMPL-22 with
    motion_clips: list[ClipRecord] = field(default_factory=list)  # unlabelled (other studios' rigs)

    @classmethod
    def load(cls, root: str | Path) -> Dataset:
        root = Path(root)
        index_path = root / "index.json"
        if not index_path.exists():
            raise DatasetError(f"no data set at {root} (run `mcm-ldm data build` first)")
        index = json.loads(index_path.read_text())
        if index.get("version") != FORMAT_VERSION:
            raise DatasetError(
                f"data set at {root} has format {index.get('version')}, expected {FORMAT_VERSION}; rebuild it"
            )
        clips = [ClipRecord(**c) for c in index["clips"]]
        joints = np.load(root / "joints.npy", mmap_mode="r")
        features = np.load(root / "features.npy", mmap_mode="r")
        skeleton = index.get("skeleton", LEGACY_SKELETON)
        motion = [ClipRecord(**c) for c in index.get("motion_clips", [])]
        return cls(root, clips, joints, features, Normalizer.load(root / "stats.npz"), skeleton, motion)

    def clip_joints(self, record: ClipRecord) -> np.ndarray:
        """(frames, 22, 3) metres at 20 fps."""
        return np.asarray(self.joints[record.joint_start : record.joint_start + record.frames])

    def clip_features(self, record: ClipRecord) -> np.ndarray:
        """(frames - 1, 263)."""
        return np.asarray(self.features[record.feature_start : record.feature_start + record.frames - 1])

    def split(self, name: str) -> list[ClipRecord]:
        """The labelled clips of split ``name``."""
        return [c for c in self.clips if c.split == name]

    def motion_split(self, name: str) -> list[ClipRecord]:
        """The unlabelled motion clips of split ``name``."""
        return [c for c in self.motion_clips if c.split == name]
