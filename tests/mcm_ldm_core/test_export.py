"""``mcm-ldm export model``: a run folder packed into a model folder with float16 weights that still transfer."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from safetensors.numpy import load_file

from mcm_ldm_core.cli import EXIT_USER_ERROR, main
from mcm_ldm_core.demo_clip import demo_walk
from mcm_ldm_core.model_files import LDM_WEIGHTS_FILE, MODEL_FOLDER_FILES
from mcm_ldm_core.pipeline import transfer
from tests.mcm_ldm_core.test_pipeline import make_tiny_model_folder


def test_packed_folder_has_half_weights_and_transfers_the_same(tmp_path: Path) -> None:
    run = make_tiny_model_folder(tmp_path / "run")
    (run / "ldm.ckpt.pt").write_bytes(b"training state that must not ship")
    packed = tmp_path / "model"
    assert main(["export", "model", "--run", str(run), "--out", str(packed)]) == 0
    assert sorted(p.name for p in packed.iterdir()) == sorted(MODEL_FOLDER_FILES)
    assert all(v.dtype == np.float16 for v in load_file(str(packed / LDM_WEIGHTS_FILE)).values())
    assert (packed / LDM_WEIGHTS_FILE).stat().st_size < 0.6 * (run / LDM_WEIGHTS_FILE).stat().st_size

    walk = demo_walk(duration_s=2.0)
    full = transfer(walk, "elderly", model=run, steps=3, seed=1)
    half = transfer(walk, "elderly", model=packed, steps=3, seed=1)
    assert np.abs(full.joints - half.joints).max() < 5e-3  # metres


def test_incomplete_run_folder_is_refused_and_nothing_written(tmp_path: Path) -> None:
    run = make_tiny_model_folder(tmp_path / "run")
    (run / LDM_WEIGHTS_FILE).unlink()
    out = tmp_path / "model"
    assert main(["export", "model", "--run", str(run), "--out", str(out)]) == EXIT_USER_ERROR
    assert not out.exists()
