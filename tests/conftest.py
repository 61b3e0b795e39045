"""Shared test fixtures: the shared data folder, and a few real Bandai Namco clips extracted on demand."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.data_helpers import DATA_DIR, MISSING_DATA_REASON, PART1_ARCHIVE, extract_sample_clips


@pytest.fixture(scope="session")
def shared_data_dir() -> Path:
    """The shared data folder with both archives (skips when absent)."""
    if not PART1_ARCHIVE.exists():
        pytest.skip(MISSING_DATA_REASON)
    return DATA_DIR


@pytest.fixture(scope="session")
def bandai_clips(shared_data_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A few real clips of part 1 (name -> .bvh path), extracted from the shared archive into a temporary folder."""
    return extract_sample_clips(tmp_path_factory.mktemp("bandai"))
