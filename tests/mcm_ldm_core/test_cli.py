"""The mcm-ldm command line: exit codes, one-line errors, outputs; and the import boundaries of the CPU path."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mcm_ldm_core.commands.cli import EXIT_USER_ERROR, main
from mcm_ldm_core.model_files import DEFAULT_MODEL_DIR, ModelFolder
from retarget.bvh import read_bvh
from tests.data_helpers import REFERENCE_DIR
from tests.mcm_ldm_core.test_transfer_command import UNMAPPABLE_BVH

REPO_ROOT = Path(__file__).resolve().parents[2]


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mcm_ldm_core", *args], capture_output=True, text=True,
                          cwd=REPO_ROOT, timeout=120)  # fmt: skip


def test_core_imports_without_torch_or_bpy() -> None:
    code = "import retarget, mcm_ldm_core.motion, sys; assert 'torch' not in sys.modules and 'bpy' not in sys.modules"
    assert subprocess.run([sys.executable, "-c", code], cwd=REPO_ROOT, timeout=60).returncode == 0


def test_the_readme_main_job_runs_on_the_bundled_model(tmp_path: Path) -> None:
    """`mcm-ldm demo` on a fresh install: the shipped model stylizes the built-in walk with every preset."""
    out = tmp_path / "demo"
    result = run_cli("demo", "--out", str(out), "--steps", "4")
    assert result.returncode == 0, result.stderr
    presets = ModelFolder.load(DEFAULT_MODEL_DIR).style_presets
    assert {"elderly", "exhausted", "proud", "feminine"} <= set(presets)
    for name in presets:
        clip = read_bvh(out / f"{name}.bvh")
        assert clip.num_frames > 40 and np.all(np.isfinite(clip.motion))
    assert (out / "preview.gif").stat().st_size > 10_000


def test_preview_of_bvh_and_feature_files(bandai_clips, tmp_path: Path) -> None:
    features = tmp_path / "sample_263.npy"
    np.save(features, np.load(REFERENCE_DIR / "012314_features.npy"))
    out = tmp_path / "compare.gif"
    code = main(["preview", str(bandai_clips["dataset-1_walk_normal_001"]), str(features), "-o", str(out),
                 "--labels", "walk,humanml3d", "--size", "160"])  # fmt: skip
    assert code == 0
    from PIL import Image

    with Image.open(out) as gif:
        assert gif.size == (320, 160) and gif.n_frames > 10


@pytest.mark.parametrize(
    "content, reason",
    [
        ("HIERARCHY\nROOT Hips\n{\n", "bad.bvh:3: unexpected end of file"),  # truncated
        ("not a motion file at all", "bad.bvh:1: not a bvh file"),
        (None, "no such file"),
        (UNMAPPABLE_BVH, "cannot map this rig to smpl-22: no bone found for pelvis, left_hip"),
    ],
)
def test_preview_bad_inputs_give_one_line_and_no_output(tmp_path: Path, content: str | None, reason: str) -> None:
    path = tmp_path / "bad.bvh"
    if content is not None:
        path.write_text(content)
    out = tmp_path / "out.gif"
    result = run_cli("preview", str(path), "-o", str(out))
    assert result.returncode == EXIT_USER_ERROR, result.stderr
    assert "Traceback" not in result.stderr and len(result.stderr.strip().splitlines()) == 1
    assert reason in result.stderr.lower() and str(path) in result.stderr
    assert not out.exists()


def test_preview_rejects_wrong_array_shapes(tmp_path: Path) -> None:
    path = tmp_path / "weird.npy"
    np.save(path, np.zeros((10, 7)))
    result = run_cli("preview", str(path), "-o", str(tmp_path / "x.gif"))
    assert result.returncode == EXIT_USER_ERROR and "(T, 22, 3)" in result.stderr


def test_data_build_missing_source(tmp_path: Path) -> None:
    result = run_cli("data", "build", "--source", str(tmp_path / "nothing"), "--out", str(tmp_path / "ds"))
    assert result.returncode == EXIT_USER_ERROR and "not found" in result.stderr
    assert "Traceback" not in result.stderr
