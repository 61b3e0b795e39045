"""Does `mcm-ldm bench` measure what `mcm-ldm transfer` computes? The same clip through both, stage by stage.

    python scripts/compare_cli_bench.py [--runs 7] [--threads N]

The bench's latency content (the built-in walk, `bench.CONTENT_FRAMES` frames) and style (the walk played
backwards) are written as .npy files; `mcm-ldm transfer --timings` runs on them ``--runs`` times (each a fresh
process), `mcm-ldm bench --backends onnx_cpu --repeats RUNS` once; the medians of each stage (ms) are printed side by
side with their ratio. The issue's bar: within 10 %.
"""

from __future__ import annotations

import argparse
import json
import re
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO_ROOT = Path(__file__).resolve().parent.parent


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--runs", type=int, default=7)
    parser.add_argument("--threads", type=int, default=None)
    args = parser.parse_args()
    sys.path.insert(0, str(REPO_ROOT))
    from mcm_ldm_core.commands.bench import CONTENT_FRAMES, STAGES
    from mcm_ldm_core.demo_clip import demo_walk
    from mcm_ldm_core.motion import FPS

    folder = Path(tempfile.mkdtemp())
    np.save(folder / "content.npy", demo_walk(duration_s=CONTENT_FRAMES / FPS).astype(np.float32))
    np.save(folder / "style.npy", demo_walk(duration_s=4.0)[::-1].astype(np.float32))
    threads = ["--threads", str(args.threads)] if args.threads else []
    cli_runs: list[dict[str, float]] = []
    for k in range(args.runs):
        done = subprocess.run([sys.executable, "-m", "mcm_ldm_core", "transfer", "--content",
                               str(folder / "content.npy"), "--style", str(folder / "style.npy"), "--output",
                               str(folder / f"out{k}.bvh"),
                               "--backend", "onnx", "--timings", "--quiet", "--overwrite", *threads],
                              capture_output=True, text=True, check=True, cwd=REPO_ROOT)  # fmt: skip
        line = next(text for text in done.stderr.splitlines() if text.startswith("timings (ms): "))
        cli_runs.append({name: float(ms) for name, ms in re.findall(r"(\w+) ([\d.]+)", line.split(": ", 1)[1])})
    bench_json = folder / "bench.json"
    subprocess.run([sys.executable, "-m", "mcm_ldm_core", "bench", "--backends", "onnx_cpu", "--repeats",
                    str(args.runs), "--batches", "", "--json", str(bench_json), *threads],
                   capture_output=True, text=True, check=True, cwd=REPO_ROOT)  # fmt: skip
    bench = json.loads(bench_json.read_text())["latency_s"]["onnx_cpu"]["50"]  # the model's 50 steps
    print(f"{'stage':12s} {'transfer (ms)':>14s} {'bench (ms)':>11s} {'ratio':>6s}")
    for stage in (*STAGES, "e2e"):
        cli = statistics.median(run[stage] for run in cli_runs)
        ours = 1000 * bench[stage]
        print(f"{stage:12s} {cli:14.1f} {ours:11.1f} {cli / ours:6.2f}")


if __name__ == "__main__":
    main()
