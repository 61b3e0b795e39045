"""The torch networks: shapes, AdaLN-Zero identity at init, invariances, determinism, safetensors round trip."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file, save_file

from mcm_ldm_core.config import ModelConfig, load_config
from mcm_ldm_core.motion import FEATURE_DIM
from mcm_ldm_core.networks import MCMLDM, TRAJECTORY_DIM, MotionVAE, StyleEncoder

BATCH = 2


def _inputs(cfg: ModelConfig, seed: int = 0) -> dict[str, torch.Tensor]:
    """Random network inputs of the right shapes for ``cfg``."""
    g = torch.Generator().manual_seed(seed)
    n, latent = cfg.latent_tokens, cfg.vae.latent_dim
    return {
        "feats": torch.randn(BATCH, cfg.window, FEATURE_DIM, generator=g),
        "z_t": torch.randn(BATCH, n, latent, generator=g),
        "t": torch.randint(0, cfg.diffusion.train_steps, (BATCH,), generator=g),
        "z_content": torch.randn(BATCH, n, latent, generator=g),
        "style": torch.nn.functional.normalize(torch.randn(BATCH, cfg.style.embed_dim, generator=g), dim=-1),
        "trajectory": torch.randn(BATCH, cfg.window, TRAJECTORY_DIM, generator=g),
    }


def _perturbed(module: torch.nn.Module, seed: int = 1) -> torch.nn.Module:
    """The module with every parameter nudged, so zero-initialised layers no longer hide the computation."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in module.parameters():
            p.add_(0.05 * torch.randn(p.shape, generator=g))
    return module


def _modules(cfg: ModelConfig) -> tuple[MotionVAE, StyleEncoder, MCMLDM]:
    return MotionVAE(cfg.vae, cfg.window).eval(), StyleEncoder(cfg.style, cfg.window).eval(), MCMLDM(cfg).eval()


@pytest.fixture(scope="module")
def tiny() -> ModelConfig:
    return load_config("tiny")


@pytest.mark.parametrize("name", ["tiny", "default", "paper"])
def test_shapes_and_dtypes(name: str) -> None:
    cfg = load_config(name)
    vae, style_encoder, ldm = _modules(cfg)
    x = _inputs(cfg)
    n, latent, d_model = cfg.latent_tokens, cfg.vae.latent_dim, cfg.denoiser.d_model
    with torch.no_grad():
        mu, logvar = vae.encode(x["feats"])
        recon, mu2, logvar2 = vae(x["feats"])
        style = style_encoder(x["feats"])
        t_emb = ldm.t_embedder(x["t"])
        content = ldm.content_encoder(x["z_content"], t_emb)
        trajectory_emb = ldm.encode_trajectory(x["trajectory"])
        eps = ldm.predict_noise(x["z_t"], x["t"], x["z_content"], style, trajectory_emb)
    expected = {
        "mu": (mu, (BATCH, n, latent)),
        "logvar": (logvar, (BATCH, n, latent)),
        "decode": (vae.decode(mu), (BATCH, cfg.window, FEATURE_DIM)),
        "recon": (recon, (BATCH, cfg.window, FEATURE_DIM)),
        "style": (style, (BATCH, cfg.style.embed_dim)),
        "t_emb": (t_emb, (BATCH, d_model)),
        "content": (content, (BATCH, cfg.denoiser.content_tokens, d_model)),
        "trajectory_emb": (trajectory_emb, (BATCH, d_model)),
        "eps": (eps, (BATCH, n, latent)),
    }
    for what, (tensor, shape) in expected.items():
        assert tuple(tensor.shape) == shape, what
        assert tensor.dtype == torch.float32, what
        assert torch.isfinite(tensor).all(), what
    assert torch.equal(mu, mu2) and torch.equal(logvar, logvar2)


def test_vae_query_tokens(tiny: ModelConfig) -> None:
    """latent_tokens > 0: that many learned latent tokens (MLD), whatever the window."""
    cfg = dataclasses.replace(tiny, vae=dataclasses.replace(tiny.vae, latent_tokens=3))
    vae = MotionVAE(cfg.vae, cfg.window).eval()
    feats = _inputs(cfg)["feats"]
    mu, logvar = vae.encode(feats)
    assert mu.shape == logvar.shape == (BATCH, 3, cfg.vae.latent_dim) == (BATCH, cfg.latent_tokens, cfg.vae.latent_dim)
    assert vae.decode(mu).shape == feats.shape
    assert MCMLDM(cfg)(**{k: v for k, v in _inputs(cfg).items() if k != "feats"}).shape == mu.shape


def test_vae_forward_samples_the_latent(tiny: ModelConfig) -> None:
    vae = MotionVAE(tiny.vae, tiny.window).eval()
    feats = _inputs(tiny)["feats"]
    with torch.no_grad():
        first, mu, _ = vae(feats, generator=torch.Generator().manual_seed(1))
        second, _, _ = vae(feats, generator=torch.Generator().manual_seed(2))
        again, _, _ = vae(feats, generator=torch.Generator().manual_seed(1))
    assert not torch.allclose(first, second)
    assert torch.equal(first, again)
    assert not torch.allclose(first, vae.decode(mu))


def test_every_denoiser_block_is_the_identity_at_init(tiny: ModelConfig) -> None:
    cfg = load_config("default")  # several blocks
    ldm = MCMLDM(cfg).eval()
    g = torch.Generator().manual_seed(0)
    d_model = cfg.denoiser.d_model
    x = torch.randn(BATCH, cfg.denoiser.content_tokens + cfg.latent_tokens, d_model, generator=g)
    c_attn, c_mlp = torch.randn(BATCH, d_model, generator=g), torch.randn(BATCH, d_model, generator=g)
    assert len(ldm.denoiser.blocks) == cfg.denoiser.blocks > 1
    for block in ldm.denoiser.blocks:
        assert torch.equal(block(x, c_attn, c_mlp), x)
    inputs = _inputs(cfg)
    eps = ldm(inputs["z_t"], inputs["t"], inputs["z_content"], inputs["style"], inputs["trajectory"])
    assert torch.count_nonzero(eps) == 0


def test_style_embedding_has_unit_norm(tiny: ModelConfig) -> None:
    style = _perturbed(StyleEncoder(tiny.style, tiny.window)).eval()(_inputs(tiny)["feats"])
    torch.testing.assert_close(style.norm(dim=-1), torch.ones(BATCH))


def test_content_encoder_ignores_per_channel_affine_changes(tiny: ModelConfig) -> None:
    """InstanceNorm over the tokens: z * a + b (a > 0, b per latent channel) gives the same content tokens."""
    ldm = _perturbed(MCMLDM(tiny)).eval()
    x = _inputs(tiny)
    g = torch.Generator().manual_seed(3)
    scale = 0.5 + 1.5 * torch.rand(1, 1, tiny.vae.latent_dim, generator=g)
    shift = torch.randn(1, 1, tiny.vae.latent_dim, generator=g)
    with torch.no_grad():
        t_emb = ldm.t_embedder(x["t"])
        content = ldm.content_encoder(x["z_content"], t_emb)
        restyled = ldm.content_encoder(x["z_content"] * scale + shift, t_emb)
        other = ldm.content_encoder(x["z_t"], t_emb)
    torch.testing.assert_close(restyled, content, atol=1e-4, rtol=1e-4)
    assert not torch.allclose(other, content, atol=1e-3)


def test_trajectory_embedding_follows_the_trajectory(tiny: ModelConfig) -> None:
    ldm = MCMLDM(tiny).eval()
    trajectory = _inputs(tiny)["trajectory"]
    with torch.no_grad():
        first = ldm.encode_trajectory(trajectory)
        changed = ldm.encode_trajectory(trajectory + 0.5)
    assert not torch.allclose(first, changed, atol=1e-3)


def test_predict_noise_with_cached_trajectory_equals_forward(tiny: ModelConfig) -> None:
    ldm = _perturbed(MCMLDM(tiny)).eval()
    x = _inputs(tiny)
    with torch.no_grad():
        eps = ldm(x["z_t"], x["t"], x["z_content"], x["style"], x["trajectory"])
        cached = ldm.predict_noise(x["z_t"], x["t"], x["z_content"], x["style"], ldm.encode_trajectory(x["trajectory"]))
        null_style = ldm(x["z_t"], x["t"], x["z_content"], torch.zeros_like(x["style"]), x["trajectory"])
    assert torch.count_nonzero(eps) > 0
    assert torch.equal(eps, cached)
    assert not torch.allclose(eps, null_style)


def test_every_parameter_gets_a_gradient(tiny: ModelConfig) -> None:
    vae, style_encoder, ldm = (_perturbed(m).train() for m in _modules(tiny))
    x = _inputs(tiny)
    recon, mu, logvar = vae(x["feats"])
    loss = recon.square().mean() + mu.square().mean() + logvar.square().mean() + style_encoder(x["feats"]).sum()
    loss = loss + ldm(x["z_t"], x["t"], x["z_content"], x["style"], x["trajectory"]).square().mean()
    loss.backward()
    for module in (vae, style_encoder, ldm):
        missing = [name for name, p in module.named_parameters() if p.grad is None]
        assert not missing, missing


def _outputs(
    vae: MotionVAE, style_encoder: StyleEncoder, ldm: MCMLDM, x: dict[str, torch.Tensor]
) -> list[torch.Tensor]:
    """Every network's outputs on the inputs ``x`` (the VAE's with a fixed sampling generator)."""
    with torch.no_grad():
        recon, mu, logvar = vae(x["feats"], generator=torch.Generator().manual_seed(0))
        eps = ldm(x["z_t"], x["t"], x["z_content"], x["style"], x["trajectory"])
        return [recon, mu, logvar, vae.decode(x["z_t"]), style_encoder(x["feats"]), eps]


def test_safetensors_round_trip_gives_identical_outputs(tiny: ModelConfig, tmp_path: Path) -> None:
    torch.manual_seed(0)
    trained = [_perturbed(m).eval() for m in _modules(tiny)]
    torch.manual_seed(1)
    loaded = list(_modules(tiny))
    for index, (source, target) in enumerate(zip(trained, loaded)):
        path = tmp_path / f"{index}.safetensors"
        save_file(source.state_dict(), str(path))
        target.load_state_dict(load_file(str(path)))
    x = _inputs(tiny)
    for expected, actual in zip(_outputs(*trained, x), _outputs(*loaded, x)):
        assert torch.equal(expected, actual)


def test_fixed_seed_gives_identical_networks(tiny: ModelConfig) -> None:
    runs = []
    for _ in range(2):
        torch.manual_seed(7)
        runs.append(_outputs(*(_perturbed(m).eval() for m in _modules(tiny)), _inputs(tiny)))
    for first, second in zip(*runs):
        assert torch.equal(first, second)


def test_window_must_be_a_multiple_of_the_downsampling(tiny: ModelConfig) -> None:
    window = tiny.vae.downsample * 4 + 1
    assert window % tiny.style.downsample != 0
    with pytest.raises(ValueError, match="multiple of downsample"):
        MotionVAE(tiny.vae, window)
    with pytest.raises(ValueError, match="multiple of downsample"):
        StyleEncoder(tiny.style, window)
    with pytest.raises(ValueError, match="multiple of downsample"):
        MCMLDM(dataclasses.replace(tiny, window=window))
