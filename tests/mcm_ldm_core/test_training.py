"""Training: window sampling and label pairing, the three stages' tiny runs (loss falls), the run folder,
exact resume, and the user errors. Runs on a synthetic data set (no shared data needed); one test also uses the
real sample clips when the shared data is there."""

from __future__ import annotations

import argparse
import json
from collections import Counter
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from mcm_ldm_core.commands.errors import CommandError
from mcm_ldm_core.commands.train import add_train_parser, train
from mcm_ldm_core.config import CONFIG_DIR, load_config
from mcm_ldm_core.data import DEFAULT_SKELETON, FORMAT_VERSION, ClipRecord, Dataset, DatasetError, build_dataset
from mcm_ldm_core.diffusion import add_noise as add_noise_numpy
from mcm_ldm_core.diffusion import scaled_linear_alphas_cumprod
from mcm_ldm_core.motion import FEATURE_DIM, Normalizer, features_from_joints
from mcm_ldm_core.networks import MCMLDM, MotionVAE, StyleEncoder
from mcm_ldm_core.training import TrainingError
from mcm_ldm_core.training.stages import add_noise, knn_accuracy, supervised_contrastive_loss
from mcm_ldm_core.windows import ClipWindows, Labels, crop, style_label, tile_starts
from retarget import quaternion as quat
from retarget import smpl22
from tests.data_helpers import MISSING_DATA_REASON, extract_sample_clips

FPS = 20
SYNTH_CONTENTS = ("walk", "run", "wave")
SYNTH_STYLES = ("normal", "old", "proud", "tired")
SYNTH_TAKES = 3  # the last take of each pair is validation


# ---------------------------------------------------------------------------------------------------------------
# A synthetic data set: style = the limbs' swing pattern, content = the root's path
# ---------------------------------------------------------------------------------------------------------------


def synthetic_motion(frames: int, content: int, style: int, take: int) -> np.ndarray:
    """(frames, 22, 3) metres: limbs swing with a per-style pattern, the root walks a per-content curve."""
    t = np.arange(frames) / FPS
    pattern = np.random.default_rng(100 + style)
    freqs = pattern.uniform(0.5, 2.0, size=(smpl22.NUM_JOINTS, 3))
    amps = pattern.uniform(0.1, 0.6, size=(smpl22.NUM_JOINTS, 3))
    phases = np.random.default_rng(1000 * content + 10 * style + take).uniform(0, 2 * np.pi, (smpl22.NUM_JOINTS, 3))
    local = quat.from_euler(amps * np.sin(2 * np.pi * freqs * t[:, None, None] + phases), "XYZ")  # (T, 22, 4)
    yaw = 0.4 * (content - 1) * t
    local[:, 0] = quat.from_axis_angle(np.array([0.0, 1.0, 0.0]), yaw)
    step = 0.8 * content / FPS * np.stack([np.sin(yaw), 0 * yaw, np.cos(yaw)], -1)
    joints = np.zeros((frames, smpl22.NUM_JOINTS, 3))
    joints[:, 0] = np.cumsum(step, axis=0) + np.array([0.0, 0.9, 0.0])
    glob = np.empty_like(local)
    glob[:, 0] = local[:, 0]
    for j in range(1, smpl22.NUM_JOINTS):
        p = smpl22.PARENTS[j]
        glob[:, j] = quat.qmul(glob[:, p], local[:, j])
        joints[:, j] = joints[:, p] + quat.qrot(glob[:, p], smpl22.REST_OFFSETS_M[j])
    return joints


def write_synthetic_dataset(root: Path) -> Path:
    """A built data set folder (data.py's layout) of SYNTH_CONTENTS x SYNTH_STYLES x SYNTH_TAKES part-1 clips,
    12 to 40 frames long (some shorter than the tiny window)."""
    records, joints_rows, feature_rows = [], [], []
    joint_start = feature_start = 0
    for ci, content in enumerate(SYNTH_CONTENTS):
        for si, style in enumerate(SYNTH_STYLES):
            for take in range(1, SYNTH_TAKES + 1):
                frames = 12 + 7 * ((ci + si + take) % 5)
                joints = synthetic_motion(frames, ci, si, take).astype(np.float32)
                feats = features_from_joints(joints).astype(np.float32)
                split = "val" if take == SYNTH_TAKES else "train"
                name = f"dataset-1_{content}_{style}_{take:03d}"
                records.append(ClipRecord(name, 1, content, style, take, frames, split, joint_start, feature_start))
                joints_rows.append(joints)
                feature_rows.append(feats)
                joint_start += len(joints)
                feature_start += len(feats)
    root.mkdir(parents=True, exist_ok=True)
    np.save(root / "joints.npy", np.concatenate(joints_rows))
    np.save(root / "features.npy", np.concatenate(feature_rows))
    train_rows = [f for f, r in zip(feature_rows, records) if r.split == "train"]
    Normalizer.fit(np.concatenate(train_rows)).save(root / "stats.npz")
    index = {"version": FORMAT_VERSION, "source": "synthetic", "skeleton": DEFAULT_SKELETON,
             "clips": [asdict(r) for r in records], "skipped": []}
    (root / "index.json").write_text(json.dumps(index))
    return root


@pytest.fixture(scope="module")
def synthetic_data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_synthetic_dataset(tmp_path_factory.mktemp("synthetic") / "dataset")


def _train(stage: str, data: Path, out: Path, **kwargs) -> dict:
    kwargs.setdefault("tiny", True)
    return train(stage, data=data, out=out, device="cpu", progress=False, log=lambda *_: None, **kwargs)


@pytest.fixture(scope="module")
def tiny_run(synthetic_data: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """All three stages, tiny, into one run folder."""
    out = tmp_path_factory.mktemp("runs") / "tiny"
    for stage in ("vae", "style", "ldm"):
        _train(stage, synthetic_data, out)
    return out


def _log(run: Path, stage: str) -> tuple[list[dict], list[dict]]:
    """(train lines, validation lines) of a stage's log."""
    lines = [json.loads(line) for line in (run / f"{stage}.log.jsonl").read_text().splitlines()]
    return [x for x in lines if "loss" in x], [x for x in lines if "val_loss" in x]


# ---------------------------------------------------------------------------------------------------------------
# windows.py
# ---------------------------------------------------------------------------------------------------------------


def _clip(name: str, part: int, content: str, style: str, take: int = 1, frames: int = 30) -> ClipRecord:
    return ClipRecord(name, part, content, style, take, frames, "train", 0, 0)


def _windows(clips: list[ClipRecord], window: int = 8) -> ClipWindows:
    feats = [np.full((c.frames - 1, FEATURE_DIM), i, dtype=np.float32) for i, c in enumerate(clips)]
    return ClipWindows(clips, feats, window, Labels.of(clips))


def test_style_aliases_merge_the_parts_and_keep_other_names() -> None:
    assert [style_label(s) for s in ("old", "tired", "masculinity", "proud", "elderly")] == [
        "elderly", "exhausted", "masculine", "proud", "elderly"]  # fmt: skip
    clips = [_clip("a", 1, "walk", "old"), _clip("b", 2, "walk", "elderly"), _clip("c", 1, "bow", "proud")]
    labels = Labels.of(clips)
    assert labels.styles == ("elderly", "proud") and labels.contents == ("bow", "walk")
    windows = _windows(clips)
    assert windows.style_ids[0] == windows.style_ids[1] and windows.content_ids[0] == windows.content_ids[1]


def test_crops_pad_short_clips_and_tiles_cover_clips() -> None:
    rows = np.arange(5, dtype=np.float32)[:, None] * np.ones((1, 3), dtype=np.float32)
    np.testing.assert_array_equal(crop(rows, 0, 8)[:, 0], [0, 1, 2, 3, 4, 4, 4, 4])
    np.testing.assert_array_equal(crop(rows, 1, 3)[:, 0], [1, 2, 3])
    assert tile_starts(5, 8) == [0] and tile_starts(16, 8) == [0, 8] and tile_starts(20, 8) == [0, 8, 12]
    windows = _windows([_clip("short", 1, "walk", "normal", frames=4), _clip("long", 1, "walk", "sad", frames=40)])
    rng = np.random.default_rng(0)
    assert windows.random_windows([0, 1, 1], rng).shape == (3, 8, FEATURE_DIM)
    assert windows.tiles(1).shape == (5, 8, FEATURE_DIM)


def _pairing_clips() -> list[ClipRecord]:
    part1 = [("w-n", "walk", "normal"), ("w-o", "walk", "old"), ("r-n", "run", "normal"), ("r-t", "run", "tired"),
             ("b-p", "bow", "proud"), ("k-o", "kick", "old")]  # fmt: skip
    clips = [_clip(name, 1, content, style) for name, content, style in part1]
    clips += [_clip(f"2w-n{i}", 2, "walk", "normal", take=i) for i in range(3)]
    clips += [_clip(f"2w-e{i}", 2, "walk", "elderly", take=i) for i in range(3)]
    return clips + [_clip("2r-x", 2, "run", "exhausted")]  # no part-2 run/normal: a style source, never a target


def test_pairing_picks_neutral_content_and_a_target_of_the_pair() -> None:
    clips = _pairing_clips()
    windows = _windows(clips)
    content, style, target = windows.paired_clips(np.random.default_rng(0), 400)
    targets = Counter()
    for c, s, t in zip(content, style, target):
        cc, sc, tc = clips[c], clips[s], clips[t]
        assert cc.style == "normal" and (cc.part, cc.content) == (tc.part, tc.content)  # (C, normal), same part
        assert style_label(sc.style) == style_label(tc.style) and s != t  # another clip of style S
        if tc.part == 2:  # pairs with other takes never use the target as content
            assert c != t
        targets[(tc.part, tc.content, style_label(tc.style))] += 1
    assert not {(1, "bow", "proud"), (1, "kick", "elderly"), (2, "run", "exhausted")} & set(targets)  # no (C, normal)
    assert {(1, "walk", "elderly"), (1, "run", "exhausted"), (2, "walk", "elderly"), (2, "walk", "normal")} <= set(
        targets)  # fmt: skip
    # The one clip of part-1 walk/old gets style clips from other contents and parts (k-o, 2w-e*).
    w_o = clips.index(next(c for c in clips if c.name == "w-o"))
    assert {clips[s].name for s, t in zip(style, target) if t == w_o} >= {"k-o", "2w-e0"}


def test_balanced_sampling_sees_small_groups() -> None:
    clips = [_clip(f"big{i}", 2, "walk", "normal", take=i) for i in range(36)] + [_clip("small", 1, "bow", "sad")]
    picks = _windows(clips).balanced_clips(np.random.default_rng(0), 7000)
    small_share = np.mean(picks == 36)
    assert 0.1 < small_share < 0.2  # sqrt weighting: 1 / (1 + 6); proportional to clips would give 1 / 37


def test_style_batches_hold_several_styles_with_different_contents() -> None:
    clips = [_clip(f"{c}-{s}", 1, c, s) for c in ("walk", "run", "bow", "kick", "call") for s in ("normal", "sad",
             "proud", "happy", "angry")]  # fmt: skip
    windows = _windows(clips)
    picks = windows.style_batch_clips(np.random.default_rng(0), 16, clips_per_style=4)
    assert len(picks) == 16
    by_style: dict[int, list[int]] = {}
    for p in picks:
        by_style.setdefault(int(windows.style_ids[p]), []).append(int(windows.content_ids[p]))
    assert len(by_style) == 4
    assert all(len(contents) == 4 and len(set(contents)) == 4 for contents in by_style.values())


def test_unlabelled_motion_is_reconstructed_but_never_labelled_or_paired() -> None:
    """Other rigs' motion clips (no content or style label): each its own group in balanced draws (the VAE's and
    the self-reconstruction rows), ids -1, and never in pairing or style batches."""
    labelled = _pairing_clips()
    motion = [ClipRecord(f"cmu{i}", 0, "", "", 0, 30, "train", 0, 0, "cmu31") for i in range(4)]
    windows = _windows(labelled + motion)
    assert Labels.of(labelled + motion) == Labels.of(labelled)
    assert list(windows.style_ids[-4:]) == [-1] * 4 and list(windows.content_ids[-4:]) == [-1] * 4
    rng = np.random.default_rng(0)
    drawn = windows.balanced_clips(rng, 4000)
    share = np.mean(drawn >= len(labelled))
    assert 0.2 < share < 0.5, share  # 4 one-clip groups among 9 labelled groups (sqrt weights 4 / (4 + 10.2))
    content, style, target = windows.paired_clips(rng, 400)
    assert max(content.max(), style.max(), target.max()) < len(labelled)
    batch = windows.style_batch_clips(rng, 30, clips_per_style=4)
    assert batch.max() < len(labelled) and len(batch) == 30


# ---------------------------------------------------------------------------------------------------------------
# Stage pieces
# ---------------------------------------------------------------------------------------------------------------


def test_torch_add_noise_matches_the_numpy_schedule() -> None:
    alphas = scaled_linear_alphas_cumprod()
    rng = np.random.default_rng(0)
    z0, noise = rng.normal(size=(2, 4, 3, 5))
    t = np.array([0, 999, 500, 17])
    expected = add_noise_numpy(z0, noise, t, alphas)
    got = add_noise(torch.tensor(z0), torch.tensor(noise), torch.tensor(t), torch.tensor(alphas))
    np.testing.assert_allclose(got.numpy(), expected, rtol=1e-12)


def test_supervised_contrastive_loss_prefers_style_clusters_and_knn_votes() -> None:
    labels = torch.tensor([0, 0, 1, 1, 2, 2])
    clustered = torch.nn.functional.one_hot(labels, 4).float()
    scattered = torch.nn.functional.one_hot(torch.tensor([0, 1, 2, 3, 0, 1]), 4).float()
    assert supervised_contrastive_loss(clustered, labels, 0.1) < supervised_contrastive_loss(scattered, labels, 0.1)
    base, base_labels = np.eye(3)[[0, 0, 1, 1, 2]], np.array([0, 0, 1, 1, 2])
    assert knn_accuracy(np.eye(3)[[0, 1]], np.array([0, 1]), base, base_labels, k=3) == 1.0
    assert knn_accuracy(base, base_labels, base, base_labels, k=1, leave_one_out=True) == 0.8  # the lone 2 misses


# ---------------------------------------------------------------------------------------------------------------
# Tiny runs
# ---------------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("stage", ["vae", "style", "ldm"])
def test_tiny_training_loss_falls(tiny_run: Path, stage: str) -> None:
    lines, validations = _log(tiny_run, stage)
    losses = [x["loss"] for x in lines]
    assert [x["step"] for x in lines] == list(range(1, 61))
    assert np.mean(losses[-5:]) < np.mean(losses[:5]), losses
    assert [v["step"] for v in validations] == [20, 40, 60]
    assert all(x["lr"] > 0 and x["elapsed_s"] >= 0 for x in lines)


def test_run_folder_is_a_model_folder_with_training_state(tiny_run: Path, synthetic_data: Path) -> None:
    names = {p.name for p in tiny_run.iterdir()}
    stage_files = {f"{s}.{ext}" for s in ("vae", "style", "ldm") for ext in ("safetensors", "ckpt.pt", "log.jsonl")}
    assert names == stage_files | {"config.toml", "stats.npz", "run.json", "style_presets.npz"}
    cfg = load_config(tiny_run / "config.toml")
    assert cfg == load_config("tiny")
    stats = Normalizer.load(tiny_run / "stats.npz")
    np.testing.assert_array_equal(stats.mean, Dataset.load(synthetic_data).normalizer.mean)
    MotionVAE(cfg.vae, window=cfg.window).load_state_dict(load_file(tiny_run / "vae.safetensors"))
    StyleEncoder(cfg.style, window=cfg.window).load_state_dict(load_file(tiny_run / "style.safetensors"))
    MCMLDM(cfg).load_state_dict(load_file(tiny_run / "ldm.safetensors"))

    run = json.loads((tiny_run / "run.json").read_text())
    assert set(run) == {"vae", "style", "ldm"}
    for stage, entry in run.items():
        assert entry["steps"] == 60 and entry["seed"] == 0 and entry["device"] == "cpu"
        assert entry["clips"] == 24 and entry["validation_split"] == "val" and len(entry["data_fingerprint"]) == 64
        assert entry["best_val_loss"] == min(v["val_loss"] for v in _log(tiny_run, stage)[1])
        assert "git_commit" in entry and entry["wall_time_s"] > 0
    assert {"mpjpe_mm", "root_drift_m", "feature_mse"} <= set(run["vae"]["validation"])
    assert {"style_knn_accuracy", "content_knn_accuracy"} <= set(run["style"]["validation"])
    assert {"paired_loss", "self_loss"} <= set(run["ldm"]["validation"])

    presets = np.load(tiny_run / "style_presets.npz")
    assert sorted(presets.files) == ["elderly", "exhausted", "normal", "proud"]
    for name in presets.files:
        assert presets[name].shape == (cfg.style.embed_dim,) and abs(np.linalg.norm(presets[name]) - 1) < 1e-5


def test_resume_continues_exactly(tiny_run: Path, synthetic_data: Path, tmp_path: Path) -> None:
    out = tmp_path / "resumed"
    _train("vae", synthetic_data, out, max_steps=30)
    assert torch.load(out / "vae.ckpt.pt", weights_only=False)["step"] == 30
    entry = _train("vae", synthetic_data, out, max_steps=60, resume=True)
    assert entry["steps"] == 60
    resumed, _ = _log(out, "vae")
    straight, _ = _log(tiny_run, "vae")
    assert [x["step"] for x in resumed] == list(range(1, 61))
    np.testing.assert_allclose([x["loss"] for x in resumed], [x["loss"] for x in straight], rtol=1e-5)


def test_user_errors(tiny_run: Path, synthetic_data: Path, tmp_path: Path) -> None:
    with pytest.raises(TrainingError, match="needs vae.safetensors and style.safetensors"):
        _train("ldm", synthetic_data, tmp_path / "empty")
    assert not (tmp_path / "empty").exists()
    with pytest.raises(TrainingError, match="nothing to resume"):
        _train("vae", synthetic_data, tmp_path / "fresh", resume=True)
    with pytest.raises(TrainingError, match="already has a vae checkpoint"):
        _train("vae", synthetic_data, tiny_run)
    other = tmp_path / "other.toml"
    other.write_text((CONFIG_DIR / "tiny.toml").read_text().replace("lr = 1e-3", "lr = 5e-4", 1))
    with pytest.raises(TrainingError, match="another configuration"):
        _train("vae", synthetic_data, tiny_run, resume=True, tiny=False, config=other)
    with pytest.raises(DatasetError, match="no data set"):
        _train("vae", tmp_path / "no-data", tmp_path / "run")


def test_cli_reports_one_line_errors(tmp_path: Path) -> None:
    parser = argparse.ArgumentParser(prog="mcm-ldm")
    add_train_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["train", "vae", "--tiny", "--data", str(tmp_path / "none"), "--out", str(tmp_path)])
    assert (args.stage, args.tiny, args.seed, args.device, args.resume) == ("vae", True, 0, "auto", False)
    with pytest.raises(CommandError, match="no data set"):
        args.handler(args)
    args = parser.parse_args(["train", "ldm", "--data", str(tmp_path), "--out", str(tmp_path / "run")])
    with pytest.raises(CommandError, match="needs vae.safetensors"):
        args.handler(args)


def test_real_sample_clips_pair_and_train(tmp_path: Path) -> None:
    clips = extract_sample_clips(tmp_path / "bandai")
    if not clips:
        pytest.skip(MISSING_DATA_REASON)
    source = next(iter(clips.values())).parent.parent
    build_dataset(source, tmp_path / "ds", workers=1, progress=False, log=lambda *_: None)
    dataset = Dataset.load(tmp_path / "ds")
    windows = ClipWindows.from_dataset(dataset, dataset.clips, 16, Labels.of(dataset.clips))
    content, style, target = windows.paired_clips(np.random.default_rng(0), 50)
    assert {windows.clips[c].name for c in content} == {"dataset-1_walk_normal_001"}
    assert {windows.clips[t].name for t in target} <= {"dataset-1_walk_normal_001", "dataset-1_walk_old_001"}
    entry = _train("vae", tmp_path / "ds", tmp_path / "run", max_steps=10)
    assert entry["steps"] == 10 and entry["validation_split"] == "train" and entry["validation"]["mpjpe_mm"] > 0


def test_weight_average_switched_on_at_resume(synthetic_data: Path, tmp_path: Path) -> None:
    """A run resumed with ``ema_decay`` keeps an average from the resumed weights on (checkpointed, one update per
    step), and exports it."""
    tiny = (CONFIG_DIR / "tiny.toml").read_text()
    averaged = tmp_path / "tiny_ema.toml"
    averaged.write_text(tiny.replace("[train_vae]\n", "[train_vae]\nema_decay = 0.9\n"))
    assert load_config(averaged).train_vae.ema_decay == 0.9
    out = tmp_path / "run"
    _train("vae", synthetic_data, out, tiny=False, config=CONFIG_DIR / "tiny.toml", max_steps=30)
    assert torch.load(out / "vae.ckpt.pt", weights_only=False)["average"] is None
    entry = _train("vae", synthetic_data, out, tiny=False, config=averaged, max_steps=60, resume=True)
    ckpt = torch.load(out / "vae.ckpt.pt", weights_only=False)
    average = ckpt["average"]
    assert int(average["n_averaged"]) == 30
    raw = ckpt["trainable"]
    differs = [k for k in raw if not torch.equal(raw[k], average[f"module.{k}"])]
    assert differs  # the average lags the raw weights
    assert entry["best_step"] == 60  # the average validated best (the tiny run still improves at every check)
    exported = load_file(str(out / "vae.safetensors"))
    assert all(torch.equal(exported[k], average[f"module.{k}"]) for k in exported)
