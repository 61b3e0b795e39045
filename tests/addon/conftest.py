"""Blender test fixtures (the helpers that run scenarios are in ``blender_helpers.py``)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def blender_python() -> str:
    """The Python with the test set-up's bpy (Blender 5.0); skips when bpy is not installed."""
    if importlib.util.find_spec("bpy") is None:
        pytest.skip("the bpy module is not installed (pip install -c constraints.txt -e '.[test]')")
    return sys.executable


@pytest.fixture(scope="session")
def clip_paths(bandai_clips: dict[str, Path]) -> dict[str, Path]:
    """Real Bandai Namco clips by short name (content walk, style walk, and two more contents)."""
    return {
        "walk": bandai_clips["dataset-1_walk_normal_001"],
        "old": bandai_clips["dataset-1_walk_old_001"],
        "run": bandai_clips["dataset-1_run_active_001"],
        "bow": bandai_clips["dataset-1_bow_active_001"],
    }
