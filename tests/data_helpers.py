"""Where the shared data lives, and extracting a few real Bandai Namco clips from it (never committed: licence)."""

from __future__ import annotations

import tarfile
from pathlib import Path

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
MISSING_DATA_REASON = f"shared data not found at {DATA_DIR} (tests that need real motion capture skip without it)"


def extract_sample_clips(out_dir: Path, names: tuple[str, ...] = SAMPLE_CLIPS) -> dict[str, Path]:
    """Extract the named clips (.bvh + .json) and the cfg/ labels of part 1 under ``out_dir``; name -> .bvh path.

    Returns an empty dict when the shared archive is absent.
    """
    if not PART1_ARCHIVE.exists():
        return {}
    wanted = {f"{name}.{ext}" for name in names for ext in ("bvh", "json")}
    with tarfile.open(PART1_ARCHIVE) as tar:
        members = [m for m in tar.getmembers() if Path(m.name).name in wanted or "/cfg/" in m.name]
        tar.extractall(out_dir, members=members, filter="data")
    return {p.stem: p for p in sorted(Path(out_dir).rglob("*.bvh"))}
