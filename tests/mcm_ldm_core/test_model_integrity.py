"""Model folders that prove they are intact: ``MANIFEST.json`` (written by the exports) lists every file's size and
sha256; a missing, resized or altered file is a one-line `ModelIntegrityError` naming it and how to restore it."""

from __future__ import annotations

import os
import shutil
import warnings
from pathlib import Path

import pytest

from mcm_ldm_core import model_files
from mcm_ldm_core.commands.cli import main
from mcm_ldm_core.model_files import (
    CONFIG_FILE,
    LDM_WEIGHTS_FILE,
    MANIFEST_FILE,
    STATS_FILE,
    STYLE_PRESETS_FILE,
    VAE_WEIGHTS_FILE,
    ModelFolder,
    ModelIntegrityError,
    ModelNotFoundError,
    UnverifiedModelWarning,
    verify_model_folder,
)
from tests.mcm_ldm_core.test_pipeline import make_tiny_model_folder
from tests.mcm_ldm_core.test_transfer_command import error_of, transfer_args, walk_npy  # noqa: F401 - fixture

DENOISER_GRAPH = "denoiser.onnx"
KINDS = [LDM_WEIGHTS_FILE, VAE_WEIGHTS_FILE, DENOISER_GRAPH, STATS_FILE, STYLE_PRESETS_FILE, CONFIG_FILE, MANIFEST_FILE]


@pytest.fixture(autouse=True)
def fresh_process_state(monkeypatch: pytest.MonkeyPatch) -> None:
    """Each test sees the hash cache and the warnings of a new process."""
    monkeypatch.setattr(model_files, "_HASH_CACHE", {})
    monkeypatch.setattr(model_files, "_WARNED", set())


@pytest.fixture(scope="module")
def exported(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny model exported as the package ships one: float16 weights, ONNX graphs, a manifest."""
    run = make_tiny_model_folder(tmp_path_factory.mktemp("run"))
    folder = tmp_path_factory.mktemp("exported") / "model"
    assert main(["export", "model", "--run", str(run), "--out", str(folder)]) == 0
    if _has_onnx_export():
        assert main(["export", "onnx", "--model", str(folder)]) == 0
    return folder


def _has_onnx_export() -> bool:
    try:
        import onnx  # noqa: F401
    except ImportError:
        return False
    return True


def copy_of(folder: Path, target: Path) -> Path:
    shutil.copytree(folder, target)
    return target


def overwrite_middle(path: Path) -> None:
    data = bytearray(path.read_bytes())
    n = max(1, min(1000, len(data) // 4))
    start = (len(data) - n) // 2
    data[start : start + n] = bytes(b ^ 0x5A for b in data[start : start + n])
    stat = path.stat()
    path.write_bytes(bytes(data))
    os.utime(path, ns=(stat.st_atime_ns, stat.st_mtime_ns))  # same size and mtime: only the hash can tell


def truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def delete(path: Path) -> None:
    path.unlink()


def _one_line_error(folder: Path) -> str:
    with pytest.raises(ModelNotFoundError) as info:
        ModelFolder.load(folder)
    message = str(info.value)
    assert len(message.splitlines()) == 1, message
    return message


@pytest.mark.parametrize("damage", [overwrite_middle, truncate, delete], ids=lambda f: f.__name__)
@pytest.mark.parametrize("kind", KINDS)
def test_damaged_file_is_refused_naming_it(exported: Path, tmp_path: Path, kind: str, damage) -> None:
    if kind.endswith(".onnx") and not (exported / kind).exists():
        pytest.skip("the ONNX export needs the onnx package")
    folder = copy_of(exported, tmp_path / "model")
    damage(folder / kind)
    if kind == MANIFEST_FILE and damage is delete:  # indistinguishable from a folder exported before manifests
        with pytest.warns(UnverifiedModelWarning, match="no MANIFEST.json"):
            ModelFolder.load(folder)
        return
    message = _one_line_error(folder)
    assert str(folder / kind) in message, message
    assert "re-export" in message, message
    if kind != MANIFEST_FILE:
        with pytest.raises(ModelIntegrityError, match="damaged|missing"):
            verify_model_folder(folder)


def test_messages_say_what_happened_and_how_to_restore(exported: Path, tmp_path: Path) -> None:
    folder = copy_of(exported, tmp_path / "model")
    overwrite_middle(folder / LDM_WEIGHTS_FILE)
    message = _one_line_error(folder)
    assert message == (
        f"{folder / LDM_WEIGHTS_FILE}: damaged (its sha256 differs from MANIFEST.json: the file was altered after "
        f"the export); re-export the model with `mcm-ldm export model --run RUN --out {folder}` (and "
        f"`mcm-ldm export onnx --model {folder}` if it had ONNX graphs)"
    )
    truncate(folder / STATS_FILE)
    assert f"{folder / STATS_FILE}: damaged (" in _one_line_error(folder)
    assert "MANIFEST.json says" in _one_line_error(folder)
    if (folder / DENOISER_GRAPH).exists():
        delete(folder / DENOISER_GRAPH)
        message = _one_line_error(folder)
        assert message.startswith(f"{folder / DENOISER_GRAPH}: missing (listed in MANIFEST.json)"), message
        assert f"re-export the graphs with `mcm-ldm export onnx --model {folder}`" in message


def test_intact_copy_loads_and_hashes_each_file_once_per_process(exported: Path, tmp_path: Path,
                                                                  monkeypatch: pytest.MonkeyPatch) -> None:  # fmt: skip
    hashed: list[str] = []
    real_hash = model_files._hash_file
    monkeypatch.setattr(model_files, "_hash_file", lambda path: hashed.append(path.name) or real_hash(path))
    folder = copy_of(exported, tmp_path / "model")
    listed = sorted(p.name for p in folder.iterdir() if p.name != MANIFEST_FILE)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # an intact exported folder loads without any warning
        for _ in range(3):
            model = ModelFolder.load(folder)
    assert model.config.name == "tiny" and sorted(model.style_presets) == ["elderly", "proud"]
    assert sorted(hashed) == listed  # each file once, not once per load
    hashed.clear()
    path = folder / LDM_WEIGHTS_FILE  # touched (new mtime): hashed again, and still intact
    os.utime(path, ns=(path.stat().st_atime_ns, path.stat().st_mtime_ns + 10**9))
    ModelFolder.load(folder)
    assert hashed == [LDM_WEIGHTS_FILE]
    hashed.clear()
    overwrite_middle(folder / VAE_WEIGHTS_FILE)  # same size, same mtime: the cached hash would miss it...
    ModelFolder.load(folder)
    assert hashed == []  # ...which is the documented limit of the (path, size, mtime) cache
    other = copy_of(folder, tmp_path / "other")  # a fresh process (or path) checks the content
    with pytest.raises(ModelIntegrityError, match=VAE_WEIGHTS_FILE):
        ModelFolder.load(other)


def test_folder_without_a_manifest_loads_with_one_warning(exported: Path, tmp_path: Path) -> None:
    folder = copy_of(exported, tmp_path / "old")
    (folder / MANIFEST_FILE).unlink()
    with pytest.warns(UnverifiedModelWarning) as record:
        ModelFolder.load(folder)
    assert len(record) == 1 and str(folder) in str(record[0].message)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ModelFolder.load(folder)  # once per folder per process
        ModelFolder.load(folder, warn_unverified=False)
    run = make_tiny_model_folder(tmp_path / "run")  # a training run folder: the same
    with pytest.warns(UnverifiedModelWarning, match="no MANIFEST.json"):
        ModelFolder.load(run)


def test_unlisted_files_warn_once_and_the_model_card_is_free(exported: Path, tmp_path: Path) -> None:
    folder = copy_of(exported, tmp_path / "model")
    (folder / "MODEL_CARD.md").write_text("# notes, edited after the export\n")
    (folder / ".DS_Store").write_bytes(b"\0")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ModelFolder.load(folder)  # documentation and hidden files are not part of the model
    (folder / "extra.onnx").write_bytes(b"graph written by hand")
    with pytest.warns(UnverifiedModelWarning, match="extra.onnx not in MANIFEST.json"):
        ModelFolder.load(folder)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ModelFolder.load(folder)


def test_manifest_with_a_consistent_but_forged_entry_is_refused(exported: Path, tmp_path: Path) -> None:
    import json

    folder = copy_of(exported, tmp_path / "model")
    manifest = json.loads((folder / MANIFEST_FILE).read_text())
    manifest["files"][CONFIG_FILE]["sha256"] = "0" * 64  # its own checksum no longer matches
    (folder / MANIFEST_FILE).write_text(json.dumps(manifest))
    message = _one_line_error(folder)
    assert message.startswith(f"{folder / MANIFEST_FILE}: damaged manifest (its checksum"), message
    (folder / MANIFEST_FILE).write_text('{"format": 1, "files": {"../x": {"size": 1, "sha256": "a"}}}')
    assert "damaged manifest" in _one_line_error(folder)


def test_shipped_folder_needs_its_manifest(exported: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    models = tmp_path / "models"
    folder = copy_of(exported, models / "default")
    monkeypatch.setattr(model_files, "MODELS_DIR", models)
    overwrite_middle(folder / CONFIG_FILE)
    message = _one_line_error(folder)
    assert str(folder / CONFIG_FILE) in message and "reinstall the package" in message, message
    (folder / MANIFEST_FILE).unlink()
    message = _one_line_error(folder)
    assert message.startswith(f"{folder / MANIFEST_FILE}: missing") and "reinstall the package" in message


def test_the_shipped_models_are_intact() -> None:
    from mcm_ldm_core.evaluation.networks_io import EVAL_MODEL_DIR

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert verify_model_folder(model_files.DEFAULT_MODEL_DIR) and verify_model_folder(EVAL_MODEL_DIR)
        ModelFolder.load()


def test_transfer_with_a_damaged_model_is_one_line_and_writes_nothing(exported: Path, walk_npy: Path,  # noqa: F811
                                                                      tmp_path: Path, capsys) -> None:  # fmt: skip
    folder = copy_of(exported, tmp_path / "model")
    overwrite_middle(folder / LDM_WEIGHTS_FILE)
    out = tmp_path / "out" / "styled.bvh"
    out.parent.mkdir()
    message = error_of(capsys, transfer_args(folder, walk_npy, out, "--style-preset", "elderly"))
    assert message.startswith(f"mcm-ldm transfer: error: {folder / LDM_WEIGHTS_FILE}: damaged"), message
    assert list(out.parent.iterdir()) == []
