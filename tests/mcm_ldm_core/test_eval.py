"""Evaluation: pair rules, the classifier and baseline stages (tiny runs on the synthetic data set), packing and
loading the evaluation networks, the quality bar, an end-to-end ``mcm-ldm eval`` on the synthetic data, and
``mcm-ldm eval --quick`` on the real archives (skipped without the shared data)."""

from __future__ import annotations

import json
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import torch

from mcm_ldm_core.commands.cli import main
from mcm_ldm_core.commands.evaluate import QUICK_PAIRS
from mcm_ldm_core.commands.train import train
from mcm_ldm_core.data import Dataset
from mcm_ldm_core.evaluation.clips import DatasetClips, EvalClip
from mcm_ldm_core.evaluation.evaluator import BASELINE_ROW, DEFAULT_ROW, REFERENCE_ROWS
from mcm_ldm_core.evaluation.networks_io import PACKED_FILES, AdaINTransfer, MotionClassifiers, pack_eval_folder
from mcm_ldm_core.evaluation.pairs import make_pairs, reference_clips
from mcm_ldm_core.evaluation.report import quality_bar
from mcm_ldm_core.model_files import MANIFEST_FILE
from mcm_ldm_core.training.eval_stages import batch_hard_triplet
from tests.data_helpers import DATA_DIR, MISSING_DATA_REASON, PART1_ARCHIVE
from tests.mcm_ldm_core.test_training import write_synthetic_dataset

TINY_EVAL_CONFIG = """name = "eval-tiny"
window = 16
skeleton = "canonical"

[classifier]
channels = 16
layers = 2
kernel = 3
embed_dim = 8
dropout = 0.0
part = 0

[baseline]
channels = 16
style_dim = 8
downsample_layers = 2
kernel = 3

[train_classifier]
batch_size = 16
lr = 3e-3
max_steps = 60
val_every_steps = 20
warmup_steps = 5

[train_baseline]
batch_size = 8
lr = 1e-3
max_steps = 40
val_every_steps = 20
warmup_steps = 5
"""


def _clip(name: str, content: str, style: str, split: str = "val") -> EvalClip:
    return EvalClip(name, 2, content, style, 1, split)


def test_pairs_follow_the_rules_and_the_seed() -> None:
    clips = [_clip(f"{c}-{s}-{split}", c, s, split) for c in ("walk", "run", "wave") for s in ("normal", "old", "sad")
             for split in ("val", "train")]  # fmt: skip
    clips.append(_clip("other-part", "dance", "happy"))  # labels the classifiers do not know: never used
    pairs = make_pairs(clips, 12, contents=("walk", "run", "wave"), styles=("normal", "old", "sad"), seed=3)
    assert len(pairs) == 12 and [p.index for p in pairs] == list(range(12))
    for p in pairs:
        assert p.content.style == "normal" and p.content.split == "val"
        assert p.style.style != "normal" and p.style.split == "val"
        assert (p.reference.content, p.reference.style) == p.target == (p.content.content, p.style.style)
        assert p.reference.split == "val"
    assert Counter(p.content.content for p in pairs) == {"walk": 4, "run": 4, "wave": 4}  # cycles the contents
    assert Counter(p.style.style for p in pairs) == {"old": 6, "sad": 6}  # and the styles
    assert pairs == make_pairs(clips, 12, ("walk", "run", "wave"), ("normal", "old", "sad"), seed=3)
    assert pairs != make_pairs(clips, 12, ("walk", "run", "wave"), ("normal", "old", "sad"), seed=4)
    refs = reference_clips(clips, pairs, per_cell=5)
    assert refs and all(c.split == "train" for c in refs)
    assert {(c.content, c.style) for c in refs} == {p.target for p in pairs}
    with pytest.raises(ValueError, match="at least 1"):
        make_pairs(clips, 0, ("walk",), ("normal", "old"))
    with pytest.raises(ValueError, match="neutral-style clips"):
        make_pairs([c for c in clips if c.style != "normal"], 3, ("walk", "run", "wave"), ("old", "sad"))


def test_batch_hard_triplet_is_zero_for_separated_styles() -> None:
    labels = torch.tensor([0, 0, 1, 1])
    separated = torch.tensor([[1.0, 0.0], [1.0, 0.0], [0.0, 1.0], [0.0, 1.0]])
    assert float(batch_hard_triplet(separated, labels, 0.2)) == 0.0
    mixed = torch.tensor([[1.0, 0.0], [0.0, 1.0], [1.0, 0.0], [0.0, 1.0]])
    assert float(batch_hard_triplet(mixed, labels, 0.2)) == pytest.approx(np.sqrt(2) + 0.2)
    assert float(batch_hard_triplet(separated[:2], labels[:2], 0.2)) == 0.0  # no negatives: no anchors


def test_quality_bar_passes_and_fails_with_the_shortfall() -> None:
    row = {"sra": 0.7, "cra": 0.9, "fmd": 5.0, "foot_skate": 0.05, "tsi_m": 0.01}
    rows = {DEFAULT_ROW: row, REFERENCE_ROWS[0].name: {**row, "foot_skate": 0.045},
            BASELINE_ROW.name: {**row, "sra": 0.5, "cra": 0.97, "fmd": 9.0}}  # fmt: skip
    items = {item.criterion: item for item in quality_bar(rows)}
    assert len(items) == 7
    failed = [name for name, item in items.items() if not item.passed]
    assert failed == ["CRA at most 5 points below the baseline's"]
    assert items[failed[0]].shortfall() == "0.020 below"
    assert items["foot skate <= 1.2 x real clips'"].threshold == pytest.approx(0.054)
    assert quality_bar({}) == []


# ---------------------------------------------------------------------------------------------------------------
# Tiny runs on the synthetic data set, and an end-to-end eval
# ---------------------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The synthetic data set, a tiny model (vae, style, ldm) and tiny evaluation networks trained on it."""
    root = tmp_path_factory.mktemp("eval")
    data = write_synthetic_dataset(root / "dataset")
    config = root / "eval-tiny.toml"
    config.write_text(TINY_EVAL_CONFIG)
    quiet = {"data": data, "device": "cpu", "progress": False, "log": lambda *_: None}
    for stage in ("vae", "style", "ldm"):
        train(stage, out=root / "model", tiny=True, **quiet)
    for stage in ("classifier", "baseline"):
        train(stage, out=root / "eval-run", config=config, **quiet)
    return {"data": data, "model": root / "model", "run": root / "eval-run", "root": root}


@pytest.mark.parametrize("stage", ["classifier", "baseline"])
def test_evaluation_stages_train_and_their_loss_falls(synthetic: dict[str, Path], stage: str) -> None:
    lines = [json.loads(x) for x in (synthetic["run"] / f"{stage}.log.jsonl").read_text().splitlines()]
    losses = [x["loss"] for x in lines if "loss" in x]
    assert np.mean(losses[-5:]) < np.mean(losses[:5]), losses
    entry = json.loads((synthetic["run"] / "run.json").read_text())[stage]
    if stage == "classifier":
        assert entry["labels"] == {"contents": ["run", "walk", "wave"],
                                   "styles": ["elderly", "exhausted", "normal", "proud"]}  # fmt: skip
        assert 0.0 <= entry["validation"]["style_accuracy"] <= 1.0
    else:
        assert {"rec", "cycle"} <= set(entry["validation"])
        assert {"rec", "cycle", "triplet", "adversarial", "disc"} <= set(lines[0])


def test_packed_networks_are_half_precision_and_load(synthetic: dict[str, Path], tmp_path: Path) -> None:
    from safetensors.numpy import load_file

    packed = pack_eval_folder(synthetic["run"], tmp_path / "eval")
    assert sorted(p.name for p in packed) == sorted([*PACKED_FILES, MANIFEST_FILE])  # the manifest proves them intact
    assert all(v.dtype == np.float16 for v in load_file(str(tmp_path / "eval" / "classifier.safetensors")).values())
    assert not any(k.startswith("discriminator") for k in load_file(str(tmp_path / "eval" / "baseline.safetensors")))
    dataset = Dataset.load(synthetic["data"])
    clips = DatasetClips(dataset)
    classifiers = MotionClassifiers(tmp_path / "eval")
    clip = clips.clips[0]
    label = classifiers.classify_features(clips.features(clip))
    assert label.content in classifiers.contents and label.style in classifiers.styles
    assert label.embedding.shape == (16,)
    joints = AdaINTransfer(tmp_path / "eval").transfer(clips.features(clips.clips[0]), clips.features(clips.clips[5]))
    assert joints.shape == (clip_frames := len(clips.features(clip)) + 1, 22, 3) and np.all(np.isfinite(joints))
    assert clip_frames == dataset.clips[0].frames


def test_eval_command_end_to_end_on_the_synthetic_data(synthetic: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "report"
    argv = [
        "eval",
        "--model",
        str(synthetic["model"]),
        "--data",
        str(synthetic["data"]),
        "--networks",
        str(synthetic["run"]),
        "--pairs",
        "4",
        "--out",
        str(out),
        "--ablation",
        f"same model={synthetic['model']}",
    ]
    assert main(argv) == 0
    report = json.loads((out / "report.json").read_text())
    names = [r["name"] for r in report["rows"]]
    assert names[:4] == [*(r.name for r in REFERENCE_ROWS), BASELINE_ROW.name] and DEFAULT_ROW in names
    assert names[-1] == "same model (trajectory free)"
    rows = {r["name"]: r for r in report["rows"]}
    assert rows["content copy"]["tsi_m"] == pytest.approx(0.0, abs=1e-6)  # the content itself
    assert rows[DEFAULT_ROW]["tsi_m"] < 0.01  # trajectory "keep": the content's root path
    for row in report["rows"]:
        assert row["pairs"] == 4 and 0 <= row["cra"] <= 1 and 0 <= row["sra"] <= 1 and row["fmd"] >= 0
    assert rows[DEFAULT_ROW]["seconds_per_pair"] > 0 and rows["content copy"]["seconds_per_pair"] is None
    # The same model as an ablation at trajectory "free" gives the "ours trajectory free" figures.
    assert rows["same model (trajectory free)"]["sra"] == rows["ours trajectory free"]["sra"]
    assert {item["criterion"] for item in report["bar"]} >= {"SRA >= 60 %", "FMD below the baseline's"}
    for name in ("report.md", "tradeoff.png", "preview.gif"):
        assert (out / name).stat().st_size > 0
    assert "| ours g 4.0 |" in (out / "report.md").read_text()


def test_eval_user_errors(synthetic: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    base = ["eval", "--model", str(synthetic["model"]), "--out", str(tmp_path / "r")]
    assert main([*base, "--data", str(tmp_path / "none"), "--source", str(tmp_path / "none"),
                 "--networks", str(synthetic["run"])]) == 2  # fmt: skip
    assert "no data set" in capsys.readouterr().err
    assert main([*base, "--data", str(synthetic["data"]), "--networks", str(tmp_path)]) == 2
    assert "missing" in capsys.readouterr().err
    assert main([*base, "--data", str(synthetic["data"]), "--networks", str(synthetic["run"]), "--ablation", "x"]) == 2
    assert "LABEL=DIR" in capsys.readouterr().err
    assert main([*base, "--data", str(synthetic["data"]), "--blender-families", str(tmp_path / "none")]) == 2
    assert "--blender-families" in capsys.readouterr().err


def test_blender_family_clips_are_read_spread_and_checked(tmp_path: Path) -> None:
    """The Blender families' clips as scripts/export_blender_families.py writes them: up to the limit, spread over
    the files in name order, in the asked convention only; a wrong shape or a NaN is left out."""
    from mcm_ldm_core.demo_clip import demo_walk
    from mcm_ldm_core.evaluation.families import blender_family_clips
    from mcm_ldm_core.motion import features_from_joints

    folder = tmp_path / "quaternius" / "canonical"
    folder.mkdir(parents=True)
    walk = demo_walk(duration_s=3.0).astype(np.float32)
    for k in range(5):
        np.save(folder / f"clip_{k}.npy", walk)
    broken = walk.copy()
    broken[3, 4] = np.nan
    np.save(folder / "clip_5_nan.npy", broken)
    np.save(folder / "clip_6_shape.npy", walk[:, :21])
    clips = blender_family_clips(tmp_path, "quaternius", "canonical", limit=3)
    assert [c.name for c in clips] == ["clip_0", "clip_3"]  # of clip_0, clip_3, clip_6: clip_6 is left out
    np.testing.assert_allclose(clips[0].features, features_from_joints(walk), atol=1e-6)
    assert {c.name for c in blender_family_clips(tmp_path, "quaternius", "canonical", limit=10)} == {
        f"clip_{k}" for k in range(5)}  # fmt: skip
    assert blender_family_clips(tmp_path, "quaternius", "legacy", limit=3) == []
    assert blender_family_clips(tmp_path, "rigify", "canonical", limit=3) == []


def test_cross_rig_consistency_measures_how_far_two_readings_of_one_motion_are(tmp_path: Path) -> None:
    """One motion read twice (turned and moved on the second rig: the same motion) is 0 mm apart, content and
    result; a wrist 10 cm higher on one rig is apart in the content (at most 10 cm / 22 joints), and the results
    differ."""
    from mcm_ldm_core.demo_clip import demo_walk
    from mcm_ldm_core.evaluation.families import FamilyClip, cross_rig, same_motion_pairs
    from mcm_ldm_core.motion import features_from_joints
    from mcm_ldm_core.pipeline import StyleTransferSession

    walk = demo_walk(duration_s=3.0).astype(np.float32)
    quarter_turn = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]], dtype=np.float32)
    turned = walk @ quarter_turn.T + np.array([2.0, 0.0, -1.0], dtype=np.float32)
    raised = walk.copy()
    raised[:, 20, 1] += 0.1

    def clip(family: str, joints: np.ndarray) -> FamilyClip:
        return FamilyClip(family, "walk", features_from_joints(joints))

    session = StyleTransferSession(None, backend="onnx")
    style = [features_from_joints(walk[::-1].copy())]
    same = cross_rig(session, [(clip("cmu31", walk), clip("rigify", turned))], style, session.options)
    assert same["pairs"] == 1 and same["content_mm"] < 0.5 and same["result_mm"] < 0.5, same
    apart = cross_rig(session, [(clip("cmu31", walk), clip("rigify", raised))], style, session.options)
    # read back on the canonical skeleton the wrist moves less than 10 cm (the forearm keeps its length)
    assert 1.0 < apart["content_mm"] < 100 / 22 and apart["result_mm"] > 0.5, apart

    assert same_motion_pairs(tmp_path) == [] and same_motion_pairs(None) == []
    (tmp_path / "index.json").write_text(json.dumps({"rigify": ["125_01"], "same_motion": [
        [["cmu31", "125_01"], ["rigify", "rigify_125_01"]]]}))  # fmt: skip
    assert same_motion_pairs(tmp_path) == [(("cmu31", "125_01"), ("rigify", "rigify_125_01"))]


def test_the_blender_families_index_pairs_each_motion_on_two_rigs() -> None:
    """scripts/export_blender_families.py: each Rigify clip with its CMU-31 source, each Quaternius action shared
    by the first character and another; an action one character lacks is not paired."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("export_families", Path("scripts/export_blender_families.py"))
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    index = {"rigify": ["125_01"], "quaternius": {
        "Female_A": ["Female_A_Walk", "Female_A_Run", "Female_A_Idle"], "Male_B": ["Male_B_Walk", "Male_B_Run"]}}
    assert script.same_motion_pairs(index) == [
        [["cmu31", "125_01"], ["rigify", "rigify_125_01"]],
        [["quaternius", "Female_A_Run"], ["quaternius", "Male_B_Run"]],
        [["quaternius", "Female_A_Walk"], ["quaternius", "Male_B_Walk"]],
    ]  # fmt: skip


# ---------------------------------------------------------------------------------------------------------------
# The quick mode on the real archives (what CI runs): shipped model, shipped evaluation networks
# ---------------------------------------------------------------------------------------------------------------


@pytest.mark.skipif(not PART1_ARCHIVE.exists(), reason=MISSING_DATA_REASON)
def test_eval_quick_on_the_real_archives(tmp_path: Path) -> None:
    out = tmp_path / "quick"
    begin = time.monotonic()
    # No built data set here: the clips come straight from the archives.
    assert main(["eval", "--quick", "--data", str(tmp_path / "no-dataset"), "--source", str(DATA_DIR),
                 "--out", str(out), "--device", "cpu"]) == 0  # fmt: skip
    assert time.monotonic() - begin < 180
    report = json.loads((out / "report.json").read_text())
    assert report["quick"] and report["pairs"] == QUICK_PAIRS
    rows = {r["name"]: r for r in report["rows"]}
    assert set(rows) == {REFERENCE_ROWS[0].name, "content copy", BASELINE_ROW.name, DEFAULT_ROW}
    # Real clips are what the classifiers were trained to read; copies of the content keep its content.
    assert rows["content copy"]["cra"] >= 0.8 and rows["content copy"]["sra"] == 0.0
    assert report["classifier_accuracy"]["content"] >= 0.8
    assert len(report["bar"]) == 7
    for name in ("report.md", "tradeoff.png", "preview.gif"):
        assert (out / name).stat().st_size > 0


# ---------------------------------------------------------------------------------------------------------------
# The two ablation switches of the denoiser
# ---------------------------------------------------------------------------------------------------------------


def test_ablation_switches_drop_their_modules_and_leave_the_default_alone() -> None:
    import dataclasses

    from mcm_ldm_core.config import load_config
    from mcm_ldm_core.networks import MCMLDM

    cfg = load_config("tiny")
    assert cfg.denoiser.style_remover and cfg.denoiser.trajectory_condition  # the defaults: the shipped layout
    full = MCMLDM(cfg)
    no_remover = MCMLDM(dataclasses.replace(cfg, denoiser=dataclasses.replace(cfg.denoiser, style_remover=False)))
    without_trajectory = dataclasses.replace(cfg.denoiser, trajectory_condition=False)
    no_trajectory = MCMLDM(dataclasses.replace(cfg, denoiser=without_trajectory))
    keys = set(full.state_dict())
    assert set(no_remover.state_dict()) == {k for k in keys if not k.startswith("content_encoder.transformer.")}
    assert set(no_trajectory.state_dict()) == {k for k in keys if not k.startswith("trajectory_encoder.")}
    torch.manual_seed(0)
    tokens, latent = cfg.latent_tokens, cfg.vae.latent_dim
    z, zc = torch.randn(2, tokens, latent), torch.randn(2, tokens, latent)
    style, t = torch.randn(2, cfg.style.embed_dim), torch.tensor([3, 500])
    for module in no_trajectory.modules():  # AdaLN-Zero starts at zero: give the blocks something to do
        if isinstance(module, torch.nn.Linear):
            torch.nn.init.normal_(module.weight, std=0.1)
    a = no_trajectory(z, t, zc, style, torch.randn(2, cfg.window, 3))
    b = no_trajectory(z, t, zc, style, torch.randn(2, cfg.window, 3))
    torch.testing.assert_close(a, b)  # the trajectory input is ignored
    # Without the StyleRemover, a per-channel offset of the content latent reaches the output (InstanceNorm would
    # remove it).
    for module in (*no_remover.modules(), *full.modules()):
        if isinstance(module, torch.nn.Linear):
            torch.nn.init.normal_(module.weight, std=0.1)
    traj = torch.randn(2, cfg.window, 3)
    shift = torch.randn(1, 1, latent)
    torch.testing.assert_close(full(z, t, zc, style, traj), full(z, t, zc + shift, style, traj), atol=1e-4, rtol=1e-4)
    assert not torch.allclose(no_remover(z, t, zc, style, traj), no_remover(z, t, zc + shift, style, traj), atol=1e-3)


def test_cross_family_counts_the_results_left_in_their_contents_own_style() -> None:
    """A session that hands every content back unchanged (it takes no style): SRA only where the target is the
    content's own style, 0 mm from the contents, and every other result still in its content's own style."""
    from types import SimpleNamespace

    from mcm_ldm_core.demo_clip import demo_walk
    from mcm_ldm_core.evaluation.evaluator import canonical_joints
    from mcm_ldm_core.evaluation.families import FamilyClip, cross_family
    from mcm_ldm_core.motion import features_from_joints

    class ContentCopy:
        def prepare(self, content: np.ndarray, style: object) -> None:
            self.content = content

        def run(self, options: object) -> SimpleNamespace:
            return SimpleNamespace(joints=canonical_joints(self.content))

    class ByLength:  # the style a classifier sees: "active" for clips over 4 s, else "elderly"
        def classify(self, joints: np.ndarray) -> SimpleNamespace:
            return SimpleNamespace(style="active" if len(joints) > 80 else "elderly")

    contents = [FamilyClip("cmu31", f"c{k}", features_from_joints(demo_walk(duration_s=d)))
                for k, d in enumerate((3.0, 5.0, 3.0))]  # own styles: elderly, active, elderly
    styles = [SimpleNamespace(style=s) for s in ("active", "active", "elderly")]  # targets: a miss, two hits
    clips = SimpleNamespace(features=lambda style: None)
    options = SimpleNamespace(replace=lambda **changes: changes)
    figures = cross_family(ContentCopy(), contents, styles, clips, ByLength(), options)
    assert figures["sra"] == pytest.approx(2 / 3)
    assert figures["content_mm"] < 0.5
    assert figures["kept_own_style"] == 1.0  # the one pair that asked for another style did not get it
