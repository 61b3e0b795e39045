"""Guidance distillation: the guidance-input denoiser, the student's initialisation, the ``distill`` stage, one-pass
sampling on both backends, and its ONNX export (parity with torch after full sampling)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from mcm_ldm_core.commands.cli import main
from mcm_ldm_core.config import ConfigError, load_config
from mcm_ldm_core.demo_clip import demo_walk
from mcm_ldm_core.model_files import LDM_WEIGHTS_FILE, ModelFolder, pack_model_folder
from mcm_ldm_core.pipeline import StyleTransferSession, guided_eps_fn
from mcm_ldm_core.runtime import load_backend
from mcm_ldm_core.runtime.onnx_backend import ONNX_FILES, has_onnx_files
from mcm_ldm_core.training import TrainingError
from tests.mcm_ldm_core.test_training import _log, _train, synthetic_data, tiny_run  # noqa: F401 - fixtures

torch = pytest.importorskip("torch")

from mcm_ldm_core.networks import MCMLDM  # noqa: E402 - needs torch
from mcm_ldm_core.training.distill import (  # noqa: E402
    GUIDANCE_ONE_SHARE,
    GUIDANCE_ZERO_SHARE,
    DistillStage,
    initialise_student,
    sample_guidance,
)

PARITY_M = 1e-3  # issue 5: 1 mm between backends after full sampling


def _student_config(blocks: int = 2, content_layers: int = 1, **distill):
    """The tiny configuration as a guidance-input student (teacher: the tiny configuration with 3 blocks)."""
    cfg = load_config("distill-tiny")
    cfg.denoiser = dataclasses.replace(cfg.denoiser, blocks=blocks, content_layers=content_layers)
    cfg.distill = dataclasses.replace(cfg.distill, **distill)
    return cfg


def _teacher_config():
    cfg = load_config("tiny")
    cfg.denoiser = dataclasses.replace(cfg.denoiser, blocks=3, content_layers=2)
    return cfg


def _live(module: torch.nn.Module, seed: int) -> torch.nn.Module:
    """Random values in every parameter (AdaLN-Zero layers included), so every input matters."""
    generator = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in module.parameters():
            p.copy_(0.3 * torch.randn(p.shape, generator=generator))
    return module.eval()


def _inputs(cfg, batch: int = 3) -> dict[str, torch.Tensor]:
    generator = torch.Generator().manual_seed(1)
    tokens, latent = cfg.latent_tokens, cfg.vae.latent_dim
    return {
        "z_t": torch.randn(batch, tokens, latent, generator=generator),
        "t": torch.tensor([999, 500, 0][:batch]),
        "z_content": torch.randn(batch, tokens, latent, generator=generator),
        "style": torch.randn(batch, cfg.style.embed_dim, generator=generator),
        "trajectory": torch.randn(batch, cfg.window, 3, generator=generator),
    }


# ---------------------------------------------------------------------------------------------------------------
# networks and initialisation
# ---------------------------------------------------------------------------------------------------------------


def test_guidance_input_starts_neutral_then_changes_the_noise() -> None:
    cfg = _student_config()
    torch.manual_seed(0)
    model = MCMLDM(cfg).eval()
    x = _inputs(cfg)
    with torch.no_grad():
        _live(model, 2)
        model.denoiser.guidance_embedder.zero_output()  # as initialised
        low = model(**x, guidance=torch.zeros(3))
        high = model(**x, guidance=torch.full((3,), 5.0))
        torch.testing.assert_close(low, high, rtol=0, atol=0)  # zero-initialised: w has no effect yet
        _live(model.denoiser.guidance_embedder, 3)
        assert (model(**x, guidance=torch.zeros(3)) - model(**x, guidance=torch.full((3,), 5.0))).abs().max() > 1e-3
    with pytest.raises(ValueError, match="guidance"):
        model(**x)


def test_student_copies_the_chosen_teacher_layers_and_starts_as_the_conditional_teacher() -> None:
    teacher_cfg, cfg = _teacher_config(), _student_config(teacher_blocks=[0, 2], teacher_content_layers=[1])
    torch.manual_seed(0)
    teacher, student = _live(MCMLDM(teacher_cfg), 4), MCMLDM(cfg).eval()
    fresh = initialise_student(student, teacher, cfg, teacher_cfg)
    assert fresh and all(key.startswith("denoiser.guidance_embedder.") for key in fresh)
    t_state, s_state = teacher.state_dict(), student.state_dict()
    for s_key, t_key in (("denoiser.blocks.1.attn.in_proj_weight", "denoiser.blocks.2.attn.in_proj_weight"),
                         ("denoiser.blocks.0.mlp.0.weight", "denoiser.blocks.0.mlp.0.weight"),
                         ("content_encoder.transformer.layers.0.linear1.weight",
                          "content_encoder.transformer.layers.1.linear1.weight"),
                         ("trajectory_encoder.summary_token", "trajectory_encoder.summary_token")):  # fmt: skip
        torch.testing.assert_close(s_state[s_key], t_state[t_key], rtol=0, atol=0)

    # A student with all the teacher's layers, at initialisation: the teacher's conditional prediction for any w.
    full_cfg = _student_config(blocks=3, content_layers=2)
    full = MCMLDM(full_cfg).eval()
    initialise_student(full, teacher, full_cfg, teacher_cfg)
    x = _inputs(cfg)
    with torch.no_grad():
        torch.testing.assert_close(full(**x, guidance=torch.full((3,), 3.0)), teacher(**x), rtol=1e-6, atol=1e-6)


def test_bad_layer_choice_is_a_training_error() -> None:
    teacher_cfg = _teacher_config()
    for choice in ([0], [0, 3]):  # too few; out of range
        cfg = _student_config(teacher_blocks=choice)
        with pytest.raises(TrainingError, match="teacher_blocks"):
            initialise_student(MCMLDM(cfg), MCMLDM(teacher_cfg), cfg, teacher_cfg)


def test_guidance_samples_cover_the_range_and_the_anchors() -> None:
    w = sample_guidance(20_000, 6.0, torch.Generator().manual_seed(0), torch.device("cpu")).numpy()
    assert w.min() >= 0.0 and w.max() <= 6.0 and w.max() > 5.9
    assert abs(np.mean(w == 1.0) - GUIDANCE_ONE_SHARE) < 0.01
    assert abs(np.mean(w == 0.0) - GUIDANCE_ZERO_SHARE) < 0.01
    assert abs(np.mean((w > 3.0) & (w < 6.0)) - 0.5 * (1 - GUIDANCE_ONE_SHARE - GUIDANCE_ZERO_SHARE)) < 0.02


# ---------------------------------------------------------------------------------------------------------------
# the distill stage (tiny)
# ---------------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("self_target", ["teacher", "data"])
def test_self_reconstruction_rows_learn_the_chosen_target(self_target: str) -> None:
    """``distill.self_target``: the paired rows learn the teacher's guided noise; the self-reconstruction rows the
    same, or with ``"data"`` the noise that made z_t (a student predicting zeros loses the square of its target)."""
    import types

    class ZeroStudent:
        def predict_noise(self, z_t, *args):
            return torch.zeros_like(z_t)

    stage = types.SimpleNamespace(model=ZeroStudent(), cfg=types.SimpleNamespace(
        distill=dataclasses.replace(load_config("distill").distill, self_target=self_target)))
    guided, noise = torch.full((4, 2, 3), 2.0), torch.full((4, 2, 3), 3.0)
    batch = {"z_t": torch.zeros(4, 2, 3), "t": None, "z_content": None, "style": None, "trajectory_emb": None,
             "guidance": None, "guided": guided, "noise": noise}  # fmt: skip
    paired = torch.tensor([True, True, False, False])
    losses = DistillStage._row_losses(stage, batch, paired)
    self_loss = 9.0 if self_target == "data" else 4.0
    torch.testing.assert_close(losses, torch.tensor([4.0, 4.0, self_loss, self_loss]))


def test_an_unknown_self_target_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match="self_target"):
        dataclasses.replace(load_config("distill").distill, self_target="both")


def _distill_config(teacher: Path, tmp_path: Path) -> Path:
    cfg = load_config("distill-tiny")
    cfg.distill = dataclasses.replace(cfg.distill, teacher=str(teacher))
    path = tmp_path / "distill-tiny.toml"
    path.write_text(cfg.to_toml())
    return path


@pytest.fixture(scope="module")
def distilled(tiny_run: Path, synthetic_data: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:  # noqa: F811
    """A tiny student of the tiny run, trained by ``mcm-ldm train distill`` (its run folder)."""
    work = tmp_path_factory.mktemp("distill")
    out = work / "run"
    _train("distill", synthetic_data, out, config=_distill_config(tiny_run, work))
    return out


def test_distill_loss_falls_and_the_run_folder_is_a_model(distilled: Path) -> None:
    train_lines, val_lines = _log(distilled, "distill")
    assert len(train_lines) == 60 and len(val_lines) == 3
    first, last = np.mean([x["loss"] for x in train_lines[:10]]), np.mean([x["loss"] for x in train_lines[-10:]])
    assert last < first
    assert {"w1_loss", "paired_loss"} <= set(val_lines[-1])
    model = ModelFolder.load(distilled)
    assert model.config.denoiser.guidance_input and model.style_presets
    session = StyleTransferSession(distilled, backend="torch", device="cpu")
    session.prepare(demo_walk(duration_s=2.0), "elderly")
    assert np.all(np.isfinite(session.run(seed=0, steps=5).joints))


def test_distill_refuses_a_teacher_of_another_size(synthetic_data: Path, tmp_path: Path) -> None:  # noqa: F811
    with pytest.raises(TrainingError, match="teacher"):
        _train("distill", synthetic_data, tmp_path / "run", config=_distill_config(tmp_path / "missing", tmp_path))
    cfg = load_config("distill-tiny")
    cfg.distill = dataclasses.replace(cfg.distill, teacher="default")  # the shipped model: another size
    (tmp_path / "other.toml").write_text(cfg.to_toml())
    if (Path(__file__).resolve().parents[2] / "mcm_ldm_core/models/default/config.toml").exists():
        with pytest.raises(TrainingError, match="differs"):
            _train("distill", synthetic_data, tmp_path / "run2", config=tmp_path / "other.toml")


# ---------------------------------------------------------------------------------------------------------------
# sampling and backends
# ---------------------------------------------------------------------------------------------------------------


class _CountingBackend:
    """Records the rows and guidance of every predict_noise call; eps = 0.1 z_t."""

    def __init__(self) -> None:
        self.calls: list[tuple[int, np.ndarray | None]] = []

    def predict_noise(self, z_t, t, z_content, style, trajectory_emb, guidance=None, *, shared_halves=False):
        self.calls.append((len(z_t), guidance))
        return 0.1 * z_t


def test_distilled_sampling_makes_one_pass_with_the_guidance_scale() -> None:
    z = np.ones((4, 2, 3), np.float32)
    style, trajectory = np.ones((4, 5), np.float32), np.ones((4, 6), np.float32)
    backend = _CountingBackend()
    guided_eps_fn(backend, True, z, style, trajectory, 3.5)(z, 10)
    ((rows, guidance),) = backend.calls
    assert rows == 4 and guidance is not None
    np.testing.assert_array_equal(guidance, np.full(4, 3.5, np.float32))
    backend = _CountingBackend()
    guided_eps_fn(backend, False, z, style, trajectory, 3.5)(z, 10)
    assert backend.calls == [(8, None)]  # classifier-free guidance: both halves in one call


@pytest.fixture(scope="module")
def distilled_half(distilled: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The tiny student with live guidance weights, packed as float16 (as shipped), with its ONNX graphs."""
    pytest.importorskip("onnx", reason="the ONNX export needs the onnx package")
    from safetensors.torch import load_file, save_file

    run = tmp_path_factory.mktemp("distilled_run")
    pack_model_folder(distilled, run, half=False)
    state = load_file(str(run / LDM_WEIGHTS_FILE))
    generator = torch.Generator().manual_seed(7)
    state = {k: v + 0.2 * torch.randn(v.shape, generator=generator) if "guidance" in k else v
             for k, v in state.items()}  # fmt: skip
    save_file(state, str(run / LDM_WEIGHTS_FILE))
    folder = tmp_path_factory.mktemp("distilled_half")
    pack_model_folder(run, folder, half=True)
    (folder / ONNX_FILES["content_encoder"]).write_bytes(b"left by an earlier export")
    assert main(["export", "onnx", "--model", str(folder)]) == 0
    return folder


def test_distilled_export_has_the_content_encoder_inside_the_denoiser(distilled_half: Path) -> None:
    import onnx

    assert has_onnx_files(ModelFolder.load(distilled_half))
    assert not (distilled_half / ONNX_FILES["content_encoder"]).exists()  # the stale graph is gone
    graph = onnx.load(str(distilled_half / ONNX_FILES["denoiser"]), load_external_data=False).graph
    assert [i.name for i in graph.input] == ["z_t", "t", "z_content", "style", "trajectory_emb", "guidance"]


def test_backends_check_the_guidance_argument(distilled_half: Path, tiny_run: Path) -> None:  # noqa: F811
    cfg = ModelFolder.load(distilled_half).config
    rng = np.random.default_rng(0)
    z = rng.standard_normal((2, cfg.latent_tokens, cfg.vae.latent_dim)).astype(np.float32)
    style = rng.standard_normal((2, cfg.style.embed_dim)).astype(np.float32)
    trajectory = rng.standard_normal((2, cfg.denoiser.d_model)).astype(np.float32)
    t = np.array([900, 10])
    eps = {}
    for name in ("torch", "onnx"):
        backend = load_backend(distilled_half, backend=name, device="cpu")
        with pytest.raises(ValueError, match="guidance"):
            backend.predict_noise(z, t, z, style, trajectory)
        eps[name] = [backend.predict_noise(z, t, z, style, trajectory, guidance=np.array([w, w], np.float32))
                     for w in (0.0, 4.0)]  # fmt: skip
        assert np.abs(eps[name][0] - eps[name][1]).max() > 1e-3  # the scale matters
    for a, b in zip(eps["torch"], eps["onnx"]):
        np.testing.assert_allclose(b, a, atol=1e-4, rtol=1e-4)
    teacher = load_backend(tiny_run, backend="torch", device="cpu")
    with pytest.raises(ValueError, match="no guidance input"):
        teacher.predict_noise(z, t, z, style, trajectory, guidance=np.ones(2, np.float32))


@pytest.mark.parametrize(("guidance", "seed"), [(1.0, 0), (2.5, 1), (5.0, 2)])
def test_distilled_onnx_matches_torch_after_full_sampling(distilled_half: Path, guidance: float, seed: int) -> None:
    content, style = demo_walk(duration_s=3.0), demo_walk(duration_s=2.0)[::-1].copy()
    joints = {}
    for name in ("torch", "onnx"):
        session = StyleTransferSession(distilled_half, backend=name, device="cpu")
        session.prepare(content, style)
        joints[name] = session.run(guidance=guidance, seed=seed, steps=20).joints
    assert np.abs(joints["torch"] - joints["onnx"]).max() <= PARITY_M


def test_bench_batches_run_the_distilled_model(distilled_half: Path) -> None:
    from mcm_ldm_core.commands.bench import batched_transfer
    from mcm_ldm_core.runtime.onnx_backend import OnnxBackend

    content, style = demo_walk(duration_s=3.0), demo_walk(duration_s=2.0)
    joints = batched_transfer(OnnxBackend(distilled_half), ModelFolder.load(distilled_half), content, style, 2, 3)
    assert len(joints) == 2 and all(j.shape == content.shape and np.all(np.isfinite(j)) for j in joints)
