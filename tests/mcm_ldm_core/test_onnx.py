"""ONNX export, the onnxruntime backend and backend selection: parity with torch, shared weights, torch-free runs."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mcm_ldm_core.commands.cli import EXIT_USER_ERROR, main
from mcm_ldm_core.demo_clip import demo_walk
from mcm_ldm_core.model_files import (
    DEFAULT_MODEL_DIR,
    LDM_WEIGHTS_FILE,
    ModelFolder,
    ModelNotFoundError,
    pack_model_folder,
    write_manifest,
)
from mcm_ldm_core.pipeline import StyleTransferSession
from mcm_ldm_core.runtime import BackendError, load_backend
from mcm_ldm_core.runtime import onnx_backend
from mcm_ldm_core.runtime.onnx_backend import ONNX_FILES, OnnxBackend, has_onnx_files, thread_plan
from tests.mcm_ldm_core.test_pipeline import make_tiny_model_folder

REPO_ROOT = Path(__file__).resolve().parents[2]
PARITY_M = 1e-3  # the bound: 1 mm between backends after full sampling


def _live_tiny_model(folder: Path) -> Path:
    """A tiny model folder whose AdaLN-Zero layers are not zero (so style, trajectory and step all matter)."""
    torch = pytest.importorskip("torch")
    from safetensors.torch import load_file, save_file

    make_tiny_model_folder(folder)
    generator = torch.Generator().manual_seed(3)
    state = load_file(str(folder / LDM_WEIGHTS_FILE))
    state = {k: v + 0.2 * torch.randn(v.shape, generator=generator) if not v.any() else v for k, v in state.items()}
    save_file(state, str(folder / LDM_WEIGHTS_FILE))
    return folder


@pytest.fixture(scope="module")
def tiny_half(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A live tiny model packed with float16 weights (as shipped), with its ONNX graphs."""
    pytest.importorskip("onnx", reason="the ONNX export needs the onnx package")
    run = _live_tiny_model(tmp_path_factory.mktemp("tiny_run"))
    folder = tmp_path_factory.mktemp("tiny_half")
    pack_model_folder(run, folder, half=True)
    assert main(["export", "onnx", "--model", str(folder)]) == 0
    return folder


def test_export_copies_the_folder_and_keeps_weights_in_safetensors(tmp_path: Path) -> None:
    onnx = pytest.importorskip("onnx", reason="the ONNX export needs the onnx package")

    run = _live_tiny_model(tmp_path / "run")  # float32 weights: initializers without a Cast
    out = tmp_path / "exported"
    assert main(["export", "onnx", "--model", str(run), "--out", str(out)]) == 0
    assert has_onnx_files(ModelFolder.load(out)) and not has_onnx_files(ModelFolder.load(run))
    for file_name in ONNX_FILES.values():
        graph = onnx.load(str(out / file_name), load_external_data=False)
        external = [t for t in graph.graph.initializer if t.data_location == onnx.TensorProto.EXTERNAL]
        inline_bytes = sum(len(t.raw_data) for t in graph.graph.initializer if t not in external)
        assert external and inline_bytes < 4096, file_name  # only tiny constants (timestep frequencies) inline
        locations = {e.value for t in external for e in t.external_data if e.key == "location"}
        assert locations <= {"vae.safetensors", "style.safetensors", "ldm.safetensors"}
    _assert_network_parity(out, batch=3)


def _assert_network_parity(folder: Path, batch: int) -> None:
    torch_backend, onnx_backend = load_backend(folder, backend="torch", device="cpu"), OnnxBackend(folder)
    cfg = ModelFolder.load(folder).config
    rng = np.random.default_rng(0)
    feats = rng.standard_normal((batch, cfg.window, 263)).astype(np.float32)
    z = rng.standard_normal((batch, cfg.latent_tokens, cfg.vae.latent_dim)).astype(np.float32)
    style = rng.standard_normal((batch, cfg.style.embed_dim)).astype(np.float32)
    t = rng.integers(0, 1000, size=batch)
    pairs = [
        (b.encode_motion(feats) for b in (torch_backend, onnx_backend)),
        ([b.decode_latent(z)] for b in (torch_backend, onnx_backend)),
        ([b.embed_style(feats)] for b in (torch_backend, onnx_backend)),
    ]
    trajectories = [b.encode_trajectory(feats[..., :3]) for b in (torch_backend, onnx_backend)]
    pairs.append(([x] for x in trajectories))
    pairs.append(
        ([b.predict_noise(z, t, z[::-1].copy(), style, trajectories[0])] for b in (torch_backend, onnx_backend))
    )
    for reference, onnx_out in pairs:
        for a, b in zip(reference, onnx_out):
            assert a.shape == b.shape
            np.testing.assert_allclose(b, a, atol=1e-4, rtol=1e-4)


def test_half_precision_graphs_match_torch_call_by_call(tiny_half: Path) -> None:
    _assert_network_parity(tiny_half, batch=4)


@pytest.mark.parametrize("guidance", [1.0, 2.5])
def test_tiny_transfer_matches_torch_after_full_sampling(tiny_half: Path, guidance: float) -> None:
    content, style = demo_walk(duration_s=3.0), demo_walk(duration_s=2.0)[::-1].copy()
    results = {}
    for name in ("torch", "onnx"):
        session = StyleTransferSession(tiny_half, backend=name, device="cpu")
        assert session.backend.name == name
        session.prepare(content, style)
        results[name] = session.run(guidance=guidance, seed=5, steps=10)
    assert np.abs(results["torch"].joints - results["onnx"].joints).max() <= PARITY_M
    np.testing.assert_array_equal(results["torch"].contacts, results["onnx"].contacts)


@pytest.mark.skipif(not has_onnx_files(ModelFolder.load(DEFAULT_MODEL_DIR)), reason="the shipped model has no ONNX")
@pytest.mark.parametrize(("style", "seed"), [("elderly", 0), ("proud", 1)])
def test_shipped_model_onnx_matches_torch(style: str, seed: int) -> None:
    pytest.importorskip("torch")
    content = demo_walk(duration_s=4.0)  # two windows
    joints = {}
    for name in ("torch", "onnx"):
        session = StyleTransferSession(backend=name, device="cpu")
        session.prepare(content, style)
        joints[name] = session.run(seed=seed, steps=50).joints
    assert np.abs(joints["torch"] - joints["onnx"]).max() <= PARITY_M


def test_auto_picks_onnx_on_cpu_when_graphs_exist(tiny_half: Path, tmp_path: Path, monkeypatch) -> None:
    from mcm_ldm_core.runtime import loading

    monkeypatch.setattr(loading, "_torch_sees_cuda", lambda: False)
    assert load_backend(tiny_half).name == "onnx"
    assert load_backend(tiny_half, device="cpu", threads=1).name == "onnx"
    without_graphs = make_tiny_model_folder(tmp_path / "plain")
    assert load_backend(without_graphs).name == "torch"
    with pytest.raises(BackendError, match="export onnx"):
        load_backend(without_graphs, backend="onnx")
    with pytest.raises(BackendError, match="CPU only"):
        load_backend(tiny_half, backend="onnx", device="cuda")
    with pytest.raises(BackendError, match="no CUDA"):
        load_backend(tiny_half, device="cuda")
    with pytest.raises(BackendError, match="unknown backend"):
        load_backend(tiny_half, backend="tensorflow")
    with pytest.raises(BackendError, match="threads"):
        load_backend(tiny_half, threads=0)


def test_broken_graph_is_named(tiny_half: Path, tmp_path: Path) -> None:
    folder = tmp_path / "broken"
    folder.mkdir()
    for path in tiny_half.iterdir():
        (folder / path.name).write_bytes(path.read_bytes())
    (folder / ONNX_FILES["denoiser"]).write_bytes(b"not a graph")
    with pytest.raises(ModelNotFoundError, match="denoiser.onnx"):
        load_backend(folder, backend="onnx")


def test_graphs_refuse_repacked_weights(tiny_half: Path, tmp_path: Path) -> None:
    from safetensors.numpy import load_file, save_file

    folder = tmp_path / "repacked"
    folder.mkdir()
    for path in tiny_half.iterdir():
        (folder / path.name).write_bytes(path.read_bytes())
    tensors = load_file(str(folder / LDM_WEIGHTS_FILE))
    save_file({k: v.astype(np.float32) for k, v in tensors.items()}, str(folder / LDM_WEIGHTS_FILE))  # new offsets
    write_manifest(folder)  # the weights re-exported, the graphs not
    with pytest.raises(BackendError, match="re-export"):
        load_backend(folder, backend="onnx")
    assert main(["export", "onnx", "--model", str(folder)]) == 0
    assert load_backend(folder, backend="onnx").name == "onnx"


def test_transfer_command_prints_the_backend_once(tiny_half: Path, tmp_path: Path, capsys) -> None:
    content = tmp_path / "walk.npy"
    np.save(content, demo_walk(duration_s=2.0))
    out = tmp_path / "out.npy"
    args = ["transfer", "--content", str(content), "--style-preset", "elderly", "-o", str(out), "--model",
            str(tiny_half), "--steps", "3"]  # fmt: skip
    assert main([*args, "--backend", "onnx", "--threads", "1"]) == 0
    assert capsys.readouterr().err.count("backend: onnx on cpu") == 1
    assert np.load(out).shape == (40, 22, 3)
    assert main([*args, "--backend", "onnx", "--device", "cuda"]) == EXIT_USER_ERROR
    assert "CPU only" in capsys.readouterr().err
    assert main([*args, "--threads", "0"]) == EXIT_USER_ERROR


TORCH_BLOCKER = """
import sys

class _NoTorch:
    def find_spec(self, name, path=None, target=None):
        if name == "torch" or name.startswith("torch."):
            raise ImportError("torch is blocked in this test")
        return None

sys.meta_path.insert(0, _NoTorch())
"""

TORCH_FREE_SCRIPT = (
    TORCH_BLOCKER
    + """
import mcm_ldm_core.model_files, mcm_ldm_core.pipeline, mcm_ldm_core.runtime  # noqa: E401
assert "torch" not in sys.modules
from mcm_ldm_core.commands.cli import main
from mcm_ldm_core.runtime import BackendError, load_backend
try:
    load_backend(backend="torch")
except BackendError as error:
    assert "torch" in str(error), error
else:
    raise AssertionError("the torch backend loaded without torch")
code = main(sys.argv[1:])
assert "torch" not in sys.modules
sys.exit(code)
"""
)


@pytest.mark.skipif(not has_onnx_files(ModelFolder.load(DEFAULT_MODEL_DIR)), reason="the shipped model has no ONNX")
def test_full_transfer_runs_where_torch_cannot_be_imported(tmp_path: Path) -> None:
    content = tmp_path / "walk.npy"
    np.save(content, demo_walk(duration_s=4.0))
    out = tmp_path / "out.bvh"
    env = {**os.environ, "PYTHONPATH": str(REPO_ROOT), "OMP_NUM_THREADS": "1"}
    completed = subprocess.run(
        [
            sys.executable,
            "-c",
            TORCH_FREE_SCRIPT,
            "transfer",
            "--content",
            str(content),
            "--style-preset",
            "elderly",
            "-o",
            str(out),
            "--steps",
            "10",
            "--threads",
            "1",
        ],  # fmt: skip
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
        check=False,
    )
    assert completed.returncode == 0, completed.stderr
    assert "backend: onnx on cpu" in completed.stderr
    assert out.read_text().startswith("HIERARCHY")


@pytest.mark.parametrize(
    ("idle", "asked", "plan"),
    [
        (2.0, None, (2, True)),  # a quiet 2-core machine: both cores, spinning between kernels
        (1.6, None, (2, True)),
        (1.1, None, (1, False)),  # one core busy elsewhere: one thread (spinning two would halve the speed)
        (0.1, None, (1, False)),
        (15.0, None, (4, True)),  # at most MAX_AUTO_THREADS by default
        (1.2, 2, (2, False)),  # threads asked for are kept; they spin only while that many cores are idle
        (1.8, 2, (2, True)),
        (8.0, 1, (1, False)),
    ],
)
def test_thread_plan_spins_only_on_idle_cores(monkeypatch, idle: float, asked: int | None, plan) -> None:
    monkeypatch.setattr(onnx_backend, "idle_cores", lambda: idle)
    assert thread_plan(asked) == plan


def test_large_batches_run_in_chunks_with_the_same_result(tiny_half: Path, monkeypatch) -> None:
    from mcm_ldm_core.runtime import onnx_backend

    content = demo_walk(duration_s=8.0)  # several windows, both guidance halves: more rows than a chunk
    session = StyleTransferSession(tiny_half, backend="onnx", device="cpu")
    session.prepare(content, "elderly")
    whole = session.run(seed=1, steps=3).joints
    monkeypatch.setattr(onnx_backend, "MAX_BATCH_ROWS", 3)
    calls = []
    real_run = session.backend._sessions["denoiser"].run
    monkeypatch.setattr(session.backend._sessions["denoiser"], "run", lambda out, feeds: calls.append(
        len(next(iter(feeds.values())))) or real_run(out, feeds))  # fmt: skip
    chunked = session.run(seed=1, steps=3, reuse_latents=False).joints
    assert calls and max(calls) <= 3
    np.testing.assert_array_equal(chunked, whole)
