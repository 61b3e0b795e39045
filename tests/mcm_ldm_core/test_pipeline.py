"""The transfer pipeline, with a deterministic numpy fake backend and with an untrained tiny torch model folder."""

from __future__ import annotations

from collections import Counter
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from mcm_ldm_core.config import load_config
from mcm_ldm_core.demo_clip import demo_walk
from mcm_ldm_core.diffusion import scaled_linear_alphas_cumprod
from mcm_ldm_core.evaluation.metrics import trajectory_similarity_index
from mcm_ldm_core.footlock import CORRECTION_MAX_STEP_M
from mcm_ldm_core.model_files import (
    CONFIG_FILE,
    LDM_WEIGHTS_FILE,
    STATS_FILE,
    STYLE_PRESETS_FILE,
    STYLE_WEIGHTS_FILE,
    VAE_WEIGHTS_FILE,
    ModelFolder,
    ModelNotFoundError,
    save_style_presets,
)
from mcm_ldm_core.motion import RIC_POSITIONS, Normalizer, Placement, canonicalize, features_from_joints
from mcm_ldm_core.motion import gaussian_smooth
from mcm_ldm_core.options import OptionsError
from mcm_ldm_core.pipeline import (
    DECODE_SMOOTHING_FRAMES,
    DECODE_SMOOTHING_TRUNCATE,
    MIN_CONTENT_FRAMES,
    StyleTransferSession,
    blend_weights,
    blend_windows,
    transfer,
    transfer_pairs,
    window_starts,
)
from retarget import quaternion as quat

FAKE_WINDOW = 32
FAKE_EMBED = 8
STYLE_SHIFT = 0.3  # how far a unit style moves the fake's output (normalised units)
WINDOW_SHIFT = 0.2  # a per-window offset of the fake's output: seams unless windows are blended


def walk_normalizer() -> Normalizer:
    return Normalizer.fit(features_from_joints(demo_walk(8.0)))


def fake_model() -> ModelFolder:
    """A model folder in memory for the fake backend: latent = the window itself (N = W tokens, L = 263)."""
    cfg = load_config("tiny")
    cfg = replace(cfg, window=FAKE_WINDOW, vae=replace(cfg.vae, latent_tokens=0, downsample=1, latent_dim=263),
                  style=replace(cfg.style, embed_dim=FAKE_EMBED))  # fmt: skip
    rng = np.random.default_rng(7)
    presets = {name: v / np.linalg.norm(v) for name, v in (("elderly", rng.normal(size=FAKE_EMBED)),
                                                          ("proud", rng.normal(size=FAKE_EMBED)))}  # fmt: skip
    return ModelFolder(path=None, config=cfg, normalizer=walk_normalizer(), style_presets=presets)


class FakeBackend:
    """Deterministic numpy stand-in with the Protocol's shapes.

    The VAE is the identity (mu = features, tiny variance); the trajectory embedding is the flattened trajectory;
    the denoiser predicts exactly the noise that leads to ``target = z_content`` with the trajectory in the root
    dims, plus a style shift and a per-window shift on the joint positions. So the output is the content, moved by
    the style, with a different offset in every window (seams if windows were not blended).
    """

    name = "fake"

    def __init__(self, model: ModelFolder):
        cfg = model.config
        self.alphas_cumprod = scaled_linear_alphas_cumprod(cfg.diffusion.train_steps, cfg.diffusion.beta_start,
                                                           cfg.diffusion.beta_end)  # fmt: skip
        rng = np.random.default_rng(0)
        self.style_projection = rng.normal(size=(263, cfg.style.embed_dim))
        self.style_shift = np.zeros((cfg.style.embed_dim, 263))
        self.style_shift[:, RIC_POSITIONS] = STYLE_SHIFT * rng.normal(size=(cfg.style.embed_dim, 63))
        self.calls: Counter[str] = Counter()
        self.batch_sizes: list[int] = []

    def encode_motion(self, feats):
        self.calls["encode_motion"] += 1
        return feats.astype(np.float32), np.full(feats.shape, -30.0, np.float32)

    def decode_latent(self, z):
        self.calls["decode_latent"] += 1
        return z.astype(np.float32)

    def embed_style(self, feats):
        self.calls["embed_style"] += 1
        e = feats.mean(axis=1) @ self.style_projection
        return (e / np.linalg.norm(e, axis=-1, keepdims=True)).astype(np.float32)

    def encode_trajectory(self, trajectory):
        self.calls["encode_trajectory"] += 1
        return trajectory.reshape(len(trajectory), -1).astype(np.float32)

    def predict_noise(self, z_t, t, z_content, style, trajectory_emb, guidance=None, *, shared_halves=False):
        assert guidance is None  # this fake is not a guidance-distilled model
        self.calls["predict_noise"] += 1
        self.batch_sizes.append(len(z_t))
        if shared_halves:  # the caller's promise: the two CFG halves share content, step and trajectory
            self.calls["shared_halves"] += 1
            half = len(z_t) // 2
            for both in (z_content, t, trajectory_emb):
                np.testing.assert_array_equal(both[:half], both[half:])
        target = z_content.astype(np.float64).copy()
        target[..., 0:3] = trajectory_emb.reshape(len(z_t), -1, 3)
        target += (style @ self.style_shift)[:, None]
        target[..., RIC_POSITIONS] += WINDOW_SHIFT * z_content[..., RIC_POSITIONS].mean(axis=1, keepdims=True)
        a = self.alphas_cumprod[t].reshape(-1, 1, 1)
        return ((z_t - np.sqrt(a) * target) / np.sqrt(1.0 - a)).astype(np.float32)


def max_jump(joints: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(joints, axis=0), axis=-1).max())


@pytest.fixture()
def fake() -> tuple[ModelFolder, FakeBackend]:
    model = fake_model()
    return model, FakeBackend(model)


# ---------------------------------------------------------------------------------------------------------------
# Windows and placement


def test_gaussian_smooth_keeps_constants_and_ramps_and_spreads_a_step() -> None:
    rows = np.column_stack([np.full(40, 2.0), np.arange(40.0), (np.arange(40) >= 20).astype(float)])
    smoothed = gaussian_smooth(rows, 1.0)
    np.testing.assert_allclose(smoothed[:, 0], 2.0)
    np.testing.assert_allclose(smoothed[4:-4, 1], rows[4:-4, 1], atol=1e-9)  # symmetric kernel: ramps unchanged
    assert 0.3 < np.abs(np.diff(smoothed[:, 2])).max() < 0.42  # a one-frame unit step, spread over a few frames
    assert gaussian_smooth(rows, 0.0) is rows


def test_windows_cover_the_clip_and_blend_weights_sum_to_one() -> None:
    assert window_starts(20, 32) == [0]
    for rows in (33, 64, 100, 1199):
        starts = window_starts(rows, 32)
        assert starts[0] == 0 and starts[-1] == rows - 32
        assert all(0 < b - a <= 24 for a, b in zip(starts, starts[1:]))  # overlap >= 25 %
        coverage = np.zeros(rows)
        for w, s in zip(blend_weights(starts, 32), starts):
            coverage[s : s + 32] += w
        np.testing.assert_allclose(coverage, 1.0)


def test_blending_constant_windows_is_continuous() -> None:
    starts = window_starts(200, 32)
    windows = np.stack([np.full((32, 1), float(k)) for k in range(len(starts))])  # each window a different level
    blended = blend_windows(windows, starts, 200)[:, 0]
    overlap = min(s + 32 - t for s, t in zip(starts, starts[1:]))
    assert np.abs(np.diff(blended)).max() <= 1.0 / (overlap + 1) + 1e-9


def test_placement_inverts_canonicalisation() -> None:
    walk = demo_walk().astype(np.float64)
    yaw = quat.from_axis_angle(np.array([0.0, 1.0, 0.0]), np.array(2.1))
    world = quat.qrot(yaw, walk) + np.array([3.0, 0.25, -1.5])
    placement = Placement.of(world)
    np.testing.assert_allclose(placement.to_world(canonicalize(world)), world, atol=1e-4)
    bigger = world * 1.2  # another skeleton size: the root path comes back exactly
    np.testing.assert_allclose(Placement.of(bigger).to_world(canonicalize(bigger))[:, 0], bigger[:, 0], atol=1e-4)


# ---------------------------------------------------------------------------------------------------------------
# The pipeline with the fake backend


def test_shapes_units_and_the_content_path(fake) -> None:
    model, backend = fake
    content = demo_walk()
    result = transfer(content, demo_walk(3.0), steps=4, model=model, runtime=backend)
    assert result.features.shape == (79, 263) and result.features.dtype == np.float32
    assert result.joints.shape == (80, 22, 3) and result.joints.dtype == np.float32
    assert result.contacts.shape == (80, 4) and result.contacts.dtype == bool
    np.testing.assert_allclose(result.joints[:, 0, [0, 2]], content[:, 0, [0, 2]], atol=2e-3)  # metres, in place
    assert 0.0 < result.joints[..., 1].max() < 2.0
    assert set(result.seconds) == {"prepare", "denoise", "decode", "total"}
    # The fake reconstructs the content, so its contacts are the content's (the toes are down most of the time).
    assert result.contacts[:, [1, 3]].mean() > 0.4


def test_features_in_features_out(fake) -> None:
    model, backend = fake
    feats = features_from_joints(demo_walk())
    result = transfer(feats, feats, steps=3, model=model, runtime=backend, foot_lock=False)
    assert result.features.shape == feats.shape and result.joints.shape == (80, 22, 3)
    np.testing.assert_allclose(result.features[:, :3], feats[:, :3], atol=1e-5)  # trajectory kept


def test_guidance_one_uses_only_the_conditional_prediction(fake) -> None:
    model, backend = fake
    session = StyleTransferSession(model, backend)
    session.prepare(demo_walk(), "elderly")
    steps = 4
    session.run(guidance=1.0, steps=steps)
    windows = len(window_starts(79, FAKE_WINDOW))
    assert backend.batch_sizes == [windows] * steps  # one call per step, no unconditional half
    backend.batch_sizes.clear()
    session.run(guidance=2.5, steps=steps)
    assert backend.batch_sizes == [2 * windows] * steps  # all windows and both CFG halves in one call
    assert backend.calls["shared_halves"] == steps  # and the pipeline says so (the backend need not guess)

    class NullStyleIsPoison(FakeBackend):
        def predict_noise(self, z_t, t, z_content, style, trajectory_emb, guidance=None, *, shared_halves=False):
            eps = super().predict_noise(z_t, t, z_content, style, trajectory_emb, shared_halves=shared_halves)
            eps[np.all(style == 0, axis=-1)] = np.nan
            return eps

    poisoned = StyleTransferSession(model, NullStyleIsPoison(model))
    poisoned.prepare(demo_walk(), "elderly")
    clean = poisoned.run(guidance=1.0, steps=steps)
    np.testing.assert_array_equal(clean.features, session.run(guidance=1.0, steps=steps).features)


def test_cfg_extrapolates_the_style(fake) -> None:
    model, backend = fake
    session = StyleTransferSession(model, backend)
    session.prepare(demo_walk(), "proud")
    plain = session.run(guidance=0.0, steps=3, foot_lock=False).features  # unconditional: the content
    one = session.run(guidance=1.0, steps=3, foot_lock=False).features
    two = session.run(guidance=2.0, steps=3, foot_lock=False).features
    np.testing.assert_allclose(two - plain, 2.0 * (one - plain), atol=1e-3)


def test_rerunning_skips_the_encoders(fake) -> None:
    model, backend = fake
    session = StyleTransferSession(model, backend)
    session.prepare(demo_walk(), demo_walk(2.0))
    encoders = {k: backend.calls[k] for k in ("encode_motion", "encode_trajectory", "embed_style")}
    assert all(v == 1 for v in encoders.values())
    first = session.run(guidance=2.5, seed=0, steps=3)
    for guidance, seed in ((1.5, 0), (3.0, 7), (2.5, 0)):
        session.run(guidance=guidance, seed=seed, steps=3)
    assert {k: backend.calls[k] for k in encoders} == encoders
    assert backend.calls["predict_noise"] == 4 * 3 and backend.calls["decode_latent"] == 4
    again = session.run(guidance=2.5, seed=0, steps=3)
    np.testing.assert_array_equal(first.joints, again.joints)
    assert again.seconds["prepare"] == 0.0


def test_a_minute_of_content_has_no_seams(fake) -> None:
    model, backend = fake
    content = demo_walk(60.0)
    result = transfer(content, "elderly", steps=4, model=model, runtime=backend)
    assert result.joints.shape == content.shape
    assert len(window_starts(len(content) - 1, FAKE_WINDOW)) > 40
    assert max_jump(result.joints) <= max_jump(content) + 5e-3  # a seam would jump by about WINDOW_SHIFT
    # The root path is the content's over the whole minute (integrated over the whole clip, no drift).
    np.testing.assert_allclose(result.joints[:, 0, [0, 2]], content[:, 0, [0, 2]], atol=5e-3)


def test_short_content_is_padded_and_cropped_and_too_short_is_refused(fake) -> None:
    model, backend = fake
    short = demo_walk(0.8)  # 16 frames < one window of 32 rows
    result = transfer(short, "proud", steps=2, model=model, runtime=backend)
    assert result.joints.shape == (16, 22, 3)
    with pytest.raises(ValueError, match=f"minimum is {MIN_CONTENT_FRAMES} frames"):
        transfer(demo_walk()[: MIN_CONTENT_FRAMES - 1], "proud", steps=2, model=model, runtime=backend)


def test_style_presets_mixing_and_embeddings(fake) -> None:
    model, backend = fake
    session = StyleTransferSession(model, backend)
    elderly, proud = model.style_presets["elderly"], model.style_presets["proud"]
    np.testing.assert_allclose(session.style_embedding("elderly"), elderly, atol=1e-6)
    mixed = 0.7 * elderly + 0.3 * proud
    np.testing.assert_allclose(session.style_embedding(["elderly", "proud"], [0.7, 0.3]),
                               mixed / np.linalg.norm(mixed), atol=1e-6)  # fmt: skip
    np.testing.assert_allclose(session.style_embedding(3.0 * proud), proud, atol=1e-6)  # embeddings renormalised
    walk_style = session.style_embedding(demo_walk(9.0))  # a long style: mean of its windows, unit length
    assert walk_style.shape == (FAKE_EMBED,) and abs(np.linalg.norm(walk_style) - 1) < 1e-5
    assert backend.calls["embed_style"] == 1  # all windows of the style in one call
    with pytest.raises(ValueError, match="known presets: elderly, proud"):
        session.style_embedding("sleepy")
    with pytest.raises(ValueError, match="2 style weights given for 3 styles"):
        session.style_embedding(["elderly", "proud", "elderly"], [0.5, 0.5])
    a = transfer(demo_walk(), ["elderly", "proud"], style_weights=[0.7, 0.3], steps=2, model=model, runtime=backend)
    b = transfer(demo_walk(), mixed, steps=2, model=model, runtime=backend)
    np.testing.assert_allclose(a.features, b.features, atol=1e-5)


def test_trajectory_model_uses_the_decoded_root(fake) -> None:
    model, backend = fake
    session = StyleTransferSession(model, backend)
    session.prepare(demo_walk(), "proud")
    keep = session.run(steps=2, trajectory="keep")
    own = session.run(steps=2, trajectory="model")
    # The fake decodes the content's path; "model" keeps it as decoded (and smoothed), "keep" copies the content's.
    smoothed_path = gaussian_smooth(keep.features[:, :3].astype(np.float64), DECODE_SMOOTHING_FRAMES,
                                    DECODE_SMOOTHING_TRUNCATE)  # fmt: skip
    np.testing.assert_allclose(own.features[:, :3], smoothed_path, atol=1e-4)
    with pytest.raises(ValueError, match="trajectory"):
        session.run(steps=2, trajectory="straight")  # type: ignore[arg-type]


# ---------------------------------------------------------------------------------------------------------------
# An untrained tiny torch model folder


def make_tiny_model_folder(folder: Path, seed: int = 0) -> Path:
    """A model folder with randomly initialised tiny networks (as training writes it)."""
    torch = pytest.importorskip("torch")
    from safetensors.torch import save_file

    from mcm_ldm_core.networks import MCMLDM, MotionVAE, StyleEncoder

    cfg = load_config("tiny")
    torch.manual_seed(seed)
    folder.mkdir(parents=True, exist_ok=True)
    for module, name in ((MotionVAE(cfg.vae, window=cfg.window), VAE_WEIGHTS_FILE),
                         (StyleEncoder(cfg.style, window=cfg.window), STYLE_WEIGHTS_FILE),
                         (MCMLDM(cfg), LDM_WEIGHTS_FILE)):  # fmt: skip
        save_file({k: v.contiguous() for k, v in module.state_dict().items()}, str(folder / name))
    (folder / CONFIG_FILE).write_text(cfg.to_toml())
    walk_normalizer().save(folder / STATS_FILE)
    rng = np.random.default_rng(seed)
    save_style_presets(folder / STYLE_PRESETS_FILE, {"elderly": rng.normal(size=cfg.style.embed_dim),
                                                     "proud": rng.normal(size=cfg.style.embed_dim)})  # fmt: skip
    return folder


@pytest.fixture(scope="module")
def tiny_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_tiny_model_folder(tmp_path_factory.mktemp("tiny_model"))


def test_model_folder_reads_everything(tiny_model: Path) -> None:
    model = ModelFolder.load(tiny_model)
    assert model.config.name == "tiny" and model.config.window == 16
    assert sorted(model.style_presets) == ["elderly", "proud"]
    assert model.style_presets["proud"].shape == (model.config.style.embed_dim,)
    assert model.weight_path(VAE_WEIGHTS_FILE).name == VAE_WEIGHTS_FILE


@pytest.mark.parametrize("broken", [CONFIG_FILE, STATS_FILE, STYLE_PRESETS_FILE, VAE_WEIGHTS_FILE, LDM_WEIGHTS_FILE])
@pytest.mark.parametrize("how", ["missing", "garbage"])
def test_missing_or_broken_model_files_are_named(tiny_model: Path, tmp_path: Path, broken: str, how: str) -> None:
    from mcm_ldm_core.runtime import load_backend

    folder = tmp_path / "model"
    folder.mkdir()
    for path in tiny_model.iterdir():
        (folder / path.name).write_bytes(path.read_bytes())
    if how == "missing":
        if broken == STYLE_PRESETS_FILE:
            pytest.skip("style presets are optional")
        (folder / broken).unlink()
    else:
        (folder / broken).write_bytes(b"\x00garbage\xff[")
    with pytest.raises(ModelNotFoundError, match=broken.replace(".", r"\.")):
        load_backend(folder, device="cpu")


def test_weights_of_another_configuration_are_refused(tiny_model: Path, tmp_path: Path) -> None:
    from mcm_ldm_core.runtime import load_backend

    folder = tmp_path / "model"
    folder.mkdir()
    for path in tiny_model.iterdir():
        (folder / path.name).write_bytes(path.read_bytes())
    cfg = load_config("tiny")
    (folder / CONFIG_FILE).write_text(replace(cfg, denoiser=replace(cfg.denoiser, d_model=48)).to_toml())
    with pytest.raises(ModelNotFoundError, match="ldm.safetensors"):
        load_backend(folder, device="cpu")


def test_torch_backend_shapes(tiny_model: Path) -> None:
    from mcm_ldm_core.runtime import Backend, load_backend

    backend = load_backend(tiny_model, device="cpu")
    assert isinstance(backend, Backend) and backend.name == "torch"
    cfg = ModelFolder.load(tiny_model).config
    feats = np.random.default_rng(0).normal(size=(3, cfg.window, 263)).astype(np.float32)
    mu, logvar = backend.encode_motion(feats)
    assert mu.shape == logvar.shape == (3, cfg.latent_tokens, cfg.vae.latent_dim)
    assert backend.decode_latent(mu).shape == (3, cfg.window, 263)
    style = backend.embed_style(feats)
    np.testing.assert_allclose(np.linalg.norm(style, axis=-1), 1.0, atol=1e-5)
    traj = backend.encode_trajectory(feats[..., :3])
    eps = backend.predict_noise(mu, np.array([0, 500, 999]), mu, style, traj)
    assert eps.shape == mu.shape and eps.dtype == np.float32


def test_tiny_model_is_deterministic_and_guidance_one_is_conditional(tiny_model: Path) -> None:
    session = StyleTransferSession(tiny_model, device="cpu")
    session.prepare(demo_walk(), [demo_walk(2.0), "elderly"], [0.5, 0.5])
    a = session.run(guidance=2.5, seed=3, steps=5)
    b = session.run(guidance=2.5, seed=3, steps=5, reuse_latents=False)  # sampled again, not the last latents
    c = session.run(guidance=2.5, seed=4, steps=5)
    np.testing.assert_array_equal(a.features, b.features)
    np.testing.assert_array_equal(a.joints, b.joints)
    assert np.abs(a.features - c.features).max() > 1e-3
    fresh = transfer(demo_walk(), [demo_walk(2.0), "elderly"], style_weights=[0.5, 0.5], guidance=2.5, seed=3,
                     steps=5, model=tiny_model, device="cpu")  # fmt: skip
    np.testing.assert_array_equal(fresh.features, a.features)


def test_tiny_model_keeps_the_content_path(tiny_model: Path) -> None:
    content = demo_walk()
    keep = transfer(content, "proud", steps=3, model=tiny_model, device="cpu", foot_lock=False)
    np.testing.assert_allclose(keep.joints[:, 0, [0, 2]], content[:, 0, [0, 2]], atol=2e-3)
    free = transfer(content, "proud", steps=3, model=tiny_model, device="cpu", trajectory="free")
    assert np.abs(free.joints[:, 0, [0, 2]] - content[:, 0, [0, 2]]).max() > 0.05
    # "model": the same motion moved back onto the content's route (its drift removed), a horizontal shift of the
    # whole body.
    own = transfer(content, "proud", steps=3, model=tiny_model, device="cpu", trajectory="model", foot_lock=False)
    free = transfer(content, "proud", steps=3, model=tiny_model, device="cpu", trajectory="free", foot_lock=False)
    np.testing.assert_allclose(own.features, free.features)
    shift = own.joints - free.joints
    np.testing.assert_allclose(shift, np.broadcast_to(shift[:, :1], shift.shape), atol=1e-5)
    np.testing.assert_allclose(shift[..., 1], 0.0, atol=1e-6)
    assert trajectory_similarity_index(own.joints, content) < 0.5 * trajectory_similarity_index(free.joints, content)


def test_tiny_model_minute_long_output_has_no_seams(tiny_model: Path) -> None:
    """The largest joint jump stays below the content's own, and the steps where a window's weight starts or ends
    are no jumpier on average than any other (no systematic seam)."""
    content = demo_walk(60.0)
    result = transfer(content, "elderly", steps=3, model=tiny_model, device="cpu")
    assert result.joints.shape == content.shape
    np.testing.assert_allclose(result.joints[:, 0, [0, 2]], content[:, 0, [0, 2]], atol=5e-3)
    assert max_jump(result.joints) <= max_jump(content)
    window = ModelFolder.load(tiny_model).config.window
    starts = window_starts(len(content) - 1, window)
    jumps = np.linalg.norm(np.diff(result.joints, axis=0), axis=-1).max(axis=1)  # (T-1,) largest joint move
    edges = sorted({s - 1 for s in starts[1:]} | {s + window - 1 for s in starts[:-1]})
    assert jumps[edges].mean() <= 1.1 * jumps.mean()


# The largest frame-to-frame joint move (20 fps) in the built data set's 180 walk clips (train + val), per skeleton
# (the canonical one has HumanML3D's proportions): legacy 0.3344 m, canonical 0.3369 m. A jump (a seam between
# windows, a foot pin letting go) is a discontinuity far beyond that; a fast arm swing may graze it, hence the
# margin (the canonical model's "normal" minute at 10 steps, guidance 5, strength 0.7: 0.3278 m).
REAL_WALK_MAX_JUMP_M = {"legacy": 0.3344, "canonical": 0.3369}
JUMP_MARGIN = 1.02
# Foot lock lets a pin go at CORRECTION_MAX_STEP_M per frame at most, so a toe released in its fastest swing frame
# may move that much further than the sampled toe did (0.360 m against 0.328 m in that minute); the knee and ankle
# that the leg IK moves with it, a few millimetres more.
LOCK_STEP_MARGIN_M = CORRECTION_MAX_STEP_M + 0.005


@pytest.mark.parametrize("style", ["elderly", "normal"])
def test_shipped_model_minute_of_walking_has_no_jumps(style: str) -> None:
    """A minute of the built-in walk through the shipped model: no joint moves further in one frame than any joint
    of a real walk does, foot lock adds no more than its release rate, and the root path is the content's."""
    content = demo_walk(60.0)
    result = transfer(content, style, steps=10, seed=0)
    unlocked = transfer(content, style, steps=10, seed=0, foot_lock=False)
    assert result.joints.shape == content.shape
    np.testing.assert_allclose(result.joints[:, 0, [0, 2]], content[:, 0, [0, 2]], atol=5e-3)
    skeleton = ModelFolder.load(None).config.skeleton
    assert max_jump(unlocked.joints) <= JUMP_MARGIN * REAL_WALK_MAX_JUMP_M[skeleton]
    assert max_jump(result.joints) <= max_jump(unlocked.joints) + LOCK_STEP_MARGIN_M


@pytest.mark.parametrize(("strength", "start"), [(1.0, "noise"), (0.6, "noise"), (0.6, "inversion")])
def test_pairs_in_one_batch_are_the_single_transfers(fake, strength: float, start: str) -> None:
    model, backend = fake
    pairs = [(demo_walk(), "elderly"), (demo_walk(6.0), demo_walk(2.0)), (demo_walk(3.0), "proud")]
    batched = transfer_pairs(model, backend, pairs, seed=3, steps=4, strength=strength, start=start)
    windows = sum(len(window_starts(len(c) - 1, FAKE_WINDOW)) for c, _ in pairs)
    assert backend.batch_sizes[-1] == 2 * windows  # every window of every pair (and both CFG halves) in one call
    for k, ((content, style), result) in enumerate(zip(pairs, batched)):
        single = transfer(content, style, model=model, runtime=FakeBackend(model), seed=3 + k, steps=4,
                          strength=strength, start=start)  # fmt: skip
        np.testing.assert_allclose(result.joints, single.joints, atol=1e-5)


def test_a_strength_below_one_runs_fewer_steps_from_the_contents_own_latent(fake) -> None:
    model, backend = fake
    session = StyleTransferSession(model, backend)
    session.prepare(demo_walk(), "proud")
    assert backend.calls["encode_motion"] == 1
    session.run(strength=1.0, steps=10)
    assert backend.calls["encode_motion"] == 1  # strength 1 needs no latent of the content's own
    calls = backend.calls["predict_noise"]
    session.run(strength=0.3, steps=10)
    session.run(strength=0.5, steps=10)
    assert backend.calls["predict_noise"] - calls == 3 + 5  # round(S x 10) steps each
    assert backend.calls["encode_motion"] == 2  # its full windows encoded once, then cached


def test_an_inversion_runs_each_step_twice_with_the_contents_own_style_encoded_once(fake) -> None:
    model, backend = fake
    session = StyleTransferSession(model, backend)
    session.prepare(demo_walk(), "proud")
    styles, calls = backend.calls["embed_style"], backend.calls["predict_noise"]
    noised = session.run(strength=0.5, steps=10, start="noise")
    assert backend.calls["predict_noise"] - calls == 5 and backend.calls["embed_style"] == styles
    inverted = session.run(strength=0.5, steps=10, start="inversion")
    session.run(strength=0.5, steps=10, start="inversion", seed=1)
    assert backend.calls["predict_noise"] - calls == 5 + 2 * 10  # up and down the 5 steps, twice
    assert backend.calls["embed_style"] == styles + 1  # the content's own style, then cached
    assert not np.allclose(inverted.joints, noised.joints)


def test_the_shipped_model_gives_a_clip_styled_as_itself_back_closest_from_its_inversion() -> None:
    """Self-transfer of the built-in walk (its own joints as the style): from the content's inverted latent the result
    stays within 1.5x the VAE's own reconstruction error of it; from the noised latent (SDEdit) it does not."""
    content = demo_walk(6.0)
    session = StyleTransferSession(None, backend="onnx")
    session.prepare(content, content)

    def error_m(joints: np.ndarray) -> float:
        return float(np.linalg.norm((joints - joints[:, :1]) - (content - content[:, :1]), axis=-1).mean())

    floor = error_m(session.reconstruct().joints)
    assert error_m(session.run(start="inversion", detail=0.0).joints) < 1.5 * floor
    assert error_m(session.run(start="noise", detail=0.0).joints) > 1.5 * floor
    assert error_m(session.run(start="inversion", detail=1.0).joints) < 0.5 * floor  # what the decoder missed, back


def test_detail_puts_back_what_the_decoder_misses_and_a_rerun_only_decodes(fake) -> None:
    """A decoder that loses part of the motion (a constant pose offset, a damped arm swing): detail D adds D times
    the content's features minus their reconstruction to the result; the conditions and that difference are
    computed once per content, and a run that changes only the decoding's options does not denoise again."""
    model, _ = fake

    class LossyDecoder(FakeBackend):
        def decode_latent(self, z):
            decoded = super().decode_latent(z).astype(np.float64)
            decoded[..., RIC_POSITIONS] = 0.6 * decoded[..., RIC_POSITIONS] + 0.3  # normalised units
            return decoded.astype(np.float32)

    backend = LossyDecoder(model)
    session = StyleTransferSession(model, backend)
    content = demo_walk(4.0)
    session.prepare(content, "proud")
    missed = features_from_joints(content) - session.reconstruct().features
    assert np.abs(missed[:, RIC_POSITIONS]).max() > 0.05  # the decoder loses something to put back
    plain = session.run(detail=0.0, steps=4, foot_lock=False)
    encoded, decoded, denoised = (backend.calls[name] for name in ("encode_motion", "decode_latent", "predict_noise"))
    half = session.run(detail=0.5, steps=4, foot_lock=False)
    full = session.run(detail=1.0, steps=4, foot_lock=False)
    np.testing.assert_allclose(half.features - plain.features, 0.5 * missed, atol=1e-4)
    np.testing.assert_allclose(full.features - plain.features, missed, atol=1e-4)
    assert backend.calls["encode_motion"] == encoded  # nothing encoded again
    assert backend.calls["decode_latent"] == decoded + 3  # each run's latent, and the content's own once (cached)
    assert backend.calls["predict_noise"] == denoised and full.seconds["denoise"] < 1e-3  # the last latents again
    session.run(detail=1.0, steps=4, foot_lock=False, seed=1)
    assert backend.calls["predict_noise"] == denoised + 4  # another seed: sampled again
    again = session.run(detail=1.0, steps=4, foot_lock=False, seed=1, reuse_latents=False)
    assert backend.calls["predict_noise"] == denoised + 8 and again.seconds["denoise"] > 0.0  # asked to sample
    session.set_style("elderly")
    session.run(detail=1.0, steps=4, foot_lock=False, seed=1)
    assert backend.calls["predict_noise"] == denoised + 12  # another style: sampled again
    with pytest.raises(OptionsError, match="^detail must be 0 to 1, got 1.5$"):
        session.run(detail=1.5)


def test_the_final_frame_holds_the_last_pose_whatever_the_decoded_velocities(fake) -> None:
    model, _ = fake

    class WrongVelocities(FakeBackend):
        def decode_latent(self, z):
            decoded = super().decode_latent(z)
            decoded[..., 193:259] += 5.0  # joint velocities that disagree with the positions (normalised units)
            return decoded

    result = transfer(demo_walk(), "proud", model=model, runtime=WrongVelocities(model), steps=2, foot_lock=False)
    relative = result.joints - result.joints[:, :1]
    np.testing.assert_allclose(relative[-1], relative[-2], atol=1e-4)
