"""``mcm-ldm export model``: a run folder packed into a model folder with float16 weights that still transfer."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
from safetensors.numpy import load_file

from mcm_ldm_core.commands.cli import EXIT_USER_ERROR, main
from mcm_ldm_core.demo_clip import demo_walk
from mcm_ldm_core.model_files import (
    LDM_WEIGHTS_FILE,
    MANIFEST_FILE,
    MODEL_FOLDER_FILES,
    ModelFolder,
    file_sha256,
    verify_model_folder,
)
from mcm_ldm_core.pipeline import transfer
from tests.mcm_ldm_core.test_pipeline import make_tiny_model_folder


def test_packed_folder_has_half_weights_and_transfers_the_same(tmp_path: Path) -> None:
    run = make_tiny_model_folder(tmp_path / "run")
    (run / "ldm.ckpt.pt").write_bytes(b"training state that must not ship")
    packed = tmp_path / "model"
    assert main(["export", "model", "--run", str(run), "--out", str(packed)]) == 0
    assert sorted(p.name for p in packed.iterdir()) == sorted([*MODEL_FOLDER_FILES, MANIFEST_FILE])
    assert_manifest_lists_the_folder(packed)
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


def assert_manifest_lists_the_folder(folder: Path) -> None:
    """The folder's MANIFEST.json lists every other file (not MODEL_CARD.md) with its size and sha256."""
    manifest = json.loads((folder / MANIFEST_FILE).read_text())
    expected = {p.name for p in folder.iterdir() if p.name not in (MANIFEST_FILE, "MODEL_CARD.md")}
    assert set(manifest["files"]) == expected
    for name, entry in manifest["files"].items():
        assert entry["size"] == (folder / name).stat().st_size
        assert entry["sha256"] == hashlib.sha256((folder / name).read_bytes()).hexdigest() == file_sha256(folder / name)
    assert verify_model_folder(folder)


def test_every_export_rewrites_the_manifest(tmp_path: Path) -> None:
    pytest.importorskip("onnx", reason="the ONNX export needs the onnx package")
    run = make_tiny_model_folder(tmp_path / "run")
    packed = tmp_path / "model"
    assert main(["export", "model", "--run", str(run), "--out", str(packed)]) == 0
    before = json.loads((packed / MANIFEST_FILE).read_text())["files"]
    assert not any(name.endswith(".onnx") for name in before)
    assert main(["export", "onnx", "--model", str(packed)]) == 0  # graphs added to the folder itself
    assert_manifest_lists_the_folder(packed)
    assert any(name.endswith(".onnx") for name in json.loads((packed / MANIFEST_FILE).read_text())["files"])
    copy = tmp_path / "copy"
    assert main(["export", "onnx", "--model", str(run), "--out", str(copy)]) == 0  # run folder -> new folder
    assert_manifest_lists_the_folder(copy)
    assert main(["export", "model", "--run", str(run), "--out", str(packed), "--float32"]) == 0  # over the old
    assert_manifest_lists_the_folder(packed)
    assert ModelFolder.load(packed).config.name == "tiny"


def test_shipped_manifests_match_the_shipped_files() -> None:
    from mcm_ldm_core.evaluation.networks_io import EVAL_MODEL_DIR
    from mcm_ldm_core.model_files import DEFAULT_MODEL_DIR

    for folder in (DEFAULT_MODEL_DIR, EVAL_MODEL_DIR):
        assert_manifest_lists_the_folder(folder)
