"""Shared test fixtures: where the shared data lives, and a few real Bandai Namco clips extracted on demand."""

from __future__ import annotations

import tarfile
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parent.parent
SHARED_DIR = REPO_ROOT.parent / "shared"
DATA_DIR = SHARED_DIR / "data"
REFERENCE_DIR = SHARED_DIR / "reference" / "humanml3d"
PART1_ARCHIVE = DATA_DIR / "bandai-namco-1.tar.xz"
SAMPLE_CLIPS = (
    "dataset-1_walk_normal_001",
    "dataset-1_walk_old_001",
    "dataset-1_run_active_001",
    "dataset-1_bow_active_001",
    "dataset-1_kick_proud_001",
)


def require_shared_data() -> Path:
    if not PART1_ARCHIVE.exists():
        pytest.skip(f"shared data not found at {DATA_DIR} (tests that need real motion capture skip without it)")
    return DATA_DIR


@pytest.fixture(scope="session")
def bandai_clips(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A few real clips of part 1 (name -> .bvh path), extracted from the shared archive into a temporary folder."""
    require_shared_data()
    out = tmp_path_factory.mktemp("bandai")
    wanted = {f"{name}.{ext}" for name in SAMPLE_CLIPS for ext in ("bvh", "json")}
    with tarfile.open(PART1_ARCHIVE) as tar:
        members = [m for m in tar.getmembers() if Path(m.name).name in wanted or "/cfg/" in m.name]
        tar.extractall(out, members=members, filter="data")
    return {p.stem: p for p in out.rglob("*.bvh")}


@pytest.fixture(scope="session")
def shared_data_dir() -> Path:
    """The shared data folder with both archives (skips when absent)."""
    return require_shared_data()
