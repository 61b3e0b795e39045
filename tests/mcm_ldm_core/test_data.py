"""The data set build: index, split, arrays and stats, from real clips; and its refusals."""

from __future__ import annotations

import json
import shutil
import tarfile
from pathlib import Path

import numpy as np
import pytest

from mcm_ldm_core.data import DatasetError, Dataset, assign_split, build_dataset, check_output_dir
from mcm_ldm_core.motion import FEATURE_DIM, Normalizer

REPO_ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def built(bandai_clips, tmp_path_factory) -> Path:
    source = next(iter(bandai_clips.values())).parent.parent  # the extracted part folder with cfg/ and data/
    out = tmp_path_factory.mktemp("dataset") / "ds"
    build_dataset(source, out, workers=1, progress=False, log=lambda *_: None)
    return out


def test_index_arrays_and_stats_agree(built: Path, bandai_clips) -> None:
    ds = Dataset.load(built)
    assert {c.name for c in ds.clips} == set(bandai_clips)
    walk = next(c for c in ds.clips if c.name == "dataset-1_walk_normal_001")
    assert (walk.part, walk.content, walk.style, walk.take) == (1, "walk", "normal", 1)
    assert ds.joints.shape == (sum(c.frames for c in ds.clips), 22, 3)
    assert ds.features.shape == (sum(c.frames - 1 for c in ds.clips), FEATURE_DIM)
    joints = ds.clip_joints(walk)
    assert joints.shape == (walk.frames, 22, 3) and ds.clip_features(walk).shape == (walk.frames - 1, FEATURE_DIM)
    assert 0.8 < np.median(joints[:, 0, 1]) < 1.1  # pelvis height in metres on the SMPL skeleton
    stats = Normalizer.load(built / "stats.npz")
    assert stats.mean.shape == (FEATURE_DIM,) and np.all(stats.std > 0)


def test_rebuild_is_identical_and_replaces_the_old_folder(built: Path, bandai_clips, tmp_path: Path) -> None:
    source = next(iter(bandai_clips.values())).parent.parent
    again = tmp_path / "ds"
    again.mkdir()
    (again / "stale.txt").write_text("old")
    build_dataset(source, again, workers=2, progress=False, log=lambda *_: None)
    assert not (again / "stale.txt").exists()
    first, second = (json.loads((d / "index.json").read_text()) for d in (built, again))
    assert first["clips"] == second["clips"]
    np.testing.assert_array_equal(np.load(built / "features.npy"), np.load(again / "features.npy"))


def _small_motion_archive(out: Path, names: tuple[str, ...]) -> None:
    """``out/cmu-31.tar.xz`` with a few clips of the shared CMU 31-joint archive."""
    shared = REPO_ROOT.parent / "shared" / "data" / "cmu-31.tar.xz"
    if not shared.exists():
        pytest.skip(f"shared data {shared} not found")
    with tarfile.open(shared) as tar, tarfile.open(out / "cmu-31.tar.xz", "w:xz") as small:
        for member in tar:
            if Path(member.name).stem in names:
                small.addfile(member, tar.extractfile(member))


def test_other_rigs_motion_joins_unlabelled_with_subjects_held_out(bandai_clips, tmp_path: Path, monkeypatch) -> None:
    """Motion archives beside the Bandai Namco clips become unlabelled motion clips, on their own rigs (joint map
    and units detected), validation held out by subject; the labelled clips are unchanged; --no-motion leaves
    them out."""
    monkeypatch.setenv("MCM_LDM_CACHE", str(tmp_path / "cache"))
    source = tmp_path / "source"
    shutil.copytree(next(iter(bandai_clips.values())).parent.parent, source / "part1")
    _small_motion_archive(source, ("125_01", "79_02"))
    index = build_dataset(source, tmp_path / "ds", workers=1, progress=False, log=lambda *_: None)
    ds = Dataset.load(tmp_path / "ds")
    assert {c.name for c in ds.clips} == set(bandai_clips) and all(c.labelled for c in ds.clips)
    assert [(c.name, c.family, c.split, c.content, c.style) for c in ds.motion_clips] == [
        ("125_01", "cmu31", "val", "", ""), ("79_02", "cmu31", "train", "", "")]  # fmt: skip
    assert [c.name for c in ds.motion_split("val")] == ["125_01"] and not index["skipped"]
    joints = ds.clip_joints(ds.motion_clips[1])
    assert 0.8 < np.median(joints[:, 0, 1]) < 1.2  # inches guessed: a human-sized pelvis height in metres
    assert ds.clip_features(ds.motion_clips[1]).shape == (ds.motion_clips[1].frames - 1, FEATURE_DIM)
    bandai_only = build_dataset(source, tmp_path / "ds2", workers=1, motion=False, progress=False, log=lambda *_: None)
    assert bandai_only["motion_clips"] == [] and bandai_only["clips"] == index["clips"]


def test_split_is_stratified_by_take() -> None:
    takes = 14
    splits = [assign_split(2, "walk", "elderly", rank, takes) for rank in range(takes)]
    assert splits.count("val") == 2  # one in seven
    assert assign_split(1, "bow", "proud", 0, 1) == "train"  # a single take always trains
    assert splits == [assign_split(2, "walk", "elderly", rank, takes) for rank in range(takes)]


def test_refusals(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="not found"):
        build_dataset(tmp_path / "nowhere", tmp_path / "out", progress=False)
    with pytest.raises(DatasetError, match="no Bandai Namco clips"):
        build_dataset(tmp_path, tmp_path / "out", progress=False)
    if (REPO_ROOT / ".git").exists():
        with pytest.raises(DatasetError, match="inside the repository"):
            check_output_dir(REPO_ROOT / "data-out")
    with pytest.raises(DatasetError, match="mcm-ldm data build"):
        Dataset.load(tmp_path)


@pytest.mark.slow
def test_full_build_indexes_every_clip(shared_data_dir: Path, tmp_path: Path) -> None:
    index = build_dataset(shared_data_dir, tmp_path / "ds", progress=False, log=lambda *_: None)
    assert len(index["clips"]) >= 2735 and not index["skipped"]
