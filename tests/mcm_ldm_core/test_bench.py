"""``mcm-ldm bench``: the report's keys and figures (on the tiny model; the real figures come from the command)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mcm_ldm_core.commands.bench import CONTENT_FRAMES, LATENCY_STEPS, STAGES, batched_transfer
from mcm_ldm_core.commands.cli import EXIT_USER_ERROR, main
from mcm_ldm_core.demo_clip import demo_walk
from mcm_ldm_core.model_files import ModelFolder
from mcm_ldm_core.runtime.onnx_backend import OnnxBackend
from tests.mcm_ldm_core.test_pipeline import make_tiny_model_folder

pytest.importorskip("onnx", reason="the ONNX export needs the onnx package")


@pytest.fixture(scope="module")
def tiny_onnx(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = make_tiny_model_folder(tmp_path_factory.mktemp("tiny"))
    assert main(["export", "onnx", "--model", str(folder)]) == 0
    return folder


def test_bench_reports_every_stage_backend_and_batch(tiny_onnx: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "bench.json"
    args = ["bench", "--model", str(tiny_onnx), "--repeats", "2", "--warmup", "0", "--batches", "1,3",
            "--throughput-steps", "2", "--backends", "onnx_cpu,torch_cpu", "--threads", "1",
            "--json", str(out)]  # fmt: skip
    assert main(args) == 0
    report = json.loads(out.read_text())
    assert report["settings"]["content_frames"] == CONTENT_FRAMES
    for label in ("onnx_cpu", "torch_cpu"):
        latency = report["latency_s"][label]
        assert sorted(latency, key=int) == sorted(map(str, LATENCY_STEPS), key=int)
        for seconds in latency.values():
            assert all(seconds[stage] > 0 for stage in (*STAGES, "cpu"))
            assert seconds["e2e"] == pytest.approx(sum(seconds[stage] for stage in STAGES))
        assert report[f"{label}_e2e_s"] == latency["50"]["e2e"]
        assert latency["50"]["denoise"] > latency["10"]["denoise"]  # 5x the steps
        assert set(report["throughput_pairs_per_s"][label]) == {"1", "3"}
    assert report["onnx_speedup_vs_torch_cpu"] == pytest.approx(report["torch_cpu_e2e_s"] / report["onnx_cpu_e2e_s"])
    peak = report["sampling_peak"]["onnx_cpu"]  # measured in the same run, on the same threads
    assert peak["gflop_per_step"] > 0 and peak["gemm_peak_gflops"] > 0
    assert peak["share_of_peak"] == pytest.approx(peak["gflops"] / peak["gemm_peak_gflops"])
    cold = report["cold_start"]  # a fresh `mcm-ldm transfer` process, beside the warm in-process transfer
    assert cold["cold_cli_s"] > cold["warm_s"] > 0
    printed = capsys.readouterr().out
    assert "onnx_cpu" in printed and "pairs/s" in printed and f"wrote {out}" in printed
    assert "GEMM peak" in printed and "cold" in printed


def test_batched_pairs_are_full_clips(tiny_onnx: Path) -> None:
    content, style = demo_walk(duration_s=3.0), demo_walk(duration_s=2.0)
    joints = batched_transfer(OnnxBackend(tiny_onnx), ModelFolder.load(tiny_onnx), content, style, pairs=3, steps=2)
    assert len(joints) == 3 and all(j.shape == content.shape and np.all(np.isfinite(j)) for j in joints)
    assert not np.allclose(joints[0], joints[1])  # each pair draws its own noise


@pytest.mark.parametrize(
    "bad",
    [["--repeats", "0"], ["--batches", "8,x"], ["--batches", "0"], ["--backends", "tpu"], ["--threads", "0"]],
)
def test_bad_options_are_one_line_errors(tiny_onnx: Path, bad: list[str], capsys) -> None:
    assert main(["bench", "--model", str(tiny_onnx), *bad]) == EXIT_USER_ERROR
    assert capsys.readouterr().err.count("\n") == 1
