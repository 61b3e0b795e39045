"""The same seed and default options give a byte-identical BVH on one machine, whatever the load (issue 14).

What the product promises (README, "Backends and speed"): all noise is drawn in numpy from the seed, so a seed
gives the same motion; and with the default options the ONNX backend "uses one thread per idle core (sampled when
the backend is created)". The default thread count therefore depends on the load at the moment a transfer
starts, so "byte-identical whatever the load" holds only if the result does not depend on the thread count
either. It does not, on one machine: onnxruntime's CPU kernels split a matrix product over blocks of its output,
never over the sum inside one output value, so every float32 (and int8) value is computed in the same order on
1 thread or several (measured on the 2-core development CPU with the shipped model: ``--threads 1`` and
``--threads 2`` write byte-identical BVHs at float32 and at int8). So these tests assert byte identity between a
run on an idle CPU and one on a busy CPU (default threads), and between ``--threads 1`` and the default and every
other allowed count. Across machines (another SIMD instruction set) or across backends (torch vs ONNX) only the
README's tolerance is promised (0.002 mm), not bytes; that is not tested here.

The model is the tiny untrained one with its ONNX graphs exported, so ``--device cpu`` with the default backend
(auto) runs ONNX, as Blender and a plain install do; the content is a BVH file, the output a BVH file.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mcm_ldm_core.commands.cli import main
from mcm_ldm_core.demo_clip import demo_walk
from retarget.bvh import write_bvh
from retarget.smpl_clip import smpl22_clip
from tests.mcm_ldm_core.test_pipeline import make_tiny_model_folder

pytest.importorskip("onnx", reason="the ONNX export needs the onnx package")

LOAD_SECONDS = 8.0  # the load generator stops by itself after this long, even if never told to
# One numpy matrix-product loop per core, each process single-threaded and bounded by LOAD_SECONDS.
LOAD_SCRIPT = """
import sys, time
import numpy as np
a = np.random.default_rng(0).standard_normal((256, 256))
end = time.monotonic() + float(sys.argv[1])
print("busy", flush=True)
while time.monotonic() < end:
    a = np.tanh(a @ a)
"""


@pytest.fixture(scope="module")
def onnx_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = make_tiny_model_folder(tmp_path_factory.mktemp("tiny_onnx_model"))
    assert main(["export", "onnx", "--model", str(folder)]) == 0
    return folder


@pytest.fixture(scope="module")
def content_bvh(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("content") / "walk.bvh"
    write_bvh(path, smpl22_clip(demo_walk(6.0)))
    return path


def transfer(model: Path, content: Path, output: Path, *extra: str) -> bytes:
    """``mcm-ldm transfer`` with the model's default options (seed 0, steps, guidance, ...): the BVH's bytes."""
    argv = ["transfer", "--content", str(content), "--style-preset", "elderly", "--output", str(output),
            "--model", str(model), "--device", "cpu", "--quiet", *extra]  # fmt: skip
    assert main(argv) == 0
    return output.read_bytes()


class BusyCPU:
    """Every core kept busy by numpy matrix products in child processes (bounded: each stops after
    `LOAD_SECONDS` by itself, and is terminated when the block ends)."""

    def __init__(self, processes: int):
        self.count = processes
        self.children: list[subprocess.Popen] = []

    def __enter__(self) -> BusyCPU:
        env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
        for _ in range(self.count):
            child = subprocess.Popen([sys.executable, "-c", LOAD_SCRIPT, str(LOAD_SECONDS)], env=env,
                                     stdout=subprocess.PIPE, text=True)  # fmt: skip
            self.children.append(child)
        for child in self.children:
            assert child.stdout is not None and child.stdout.readline().strip() == "busy"
        time.sleep(0.2)  # let the load show in /proc/stat before the backend samples the idle cores
        return self

    def __exit__(self, *exc: object) -> None:
        for child in self.children:
            child.terminate()
        for child in self.children:
            child.wait(timeout=10)
            if child.stdout is not None:
                child.stdout.close()


def test_same_seed_same_bytes_idle_and_busy(onnx_model: Path, content_bvh: Path, tmp_path: Path) -> None:
    """Default options twice: once on the CPU as it is, once while every core is busy (the default thread
    count, one per idle core, is then likely another): the two BVH files are byte-identical."""
    first = transfer(onnx_model, content_bvh, tmp_path / "idle.bvh")
    with BusyCPU(os.cpu_count() or 1) as load:
        busy = transfer(onnx_model, content_bvh, tmp_path / "busy.bvh")
        assert all(child.poll() is None for child in load.children), "the load stopped before the transfer ended"
    assert busy == first
    assert first.startswith(b"HIERARCHY") and b"Frame Time:" in first


def test_thread_counts_give_the_same_bytes(onnx_model: Path, content_bvh: Path, tmp_path: Path) -> None:
    """``--threads 1`` and every other allowed count (1 to the CPU count) give the default's bytes, at float32
    (the default) and at int8 (per precision: int8 is a different motion, see the README)."""
    counts = range(1, (os.cpu_count() or 1) + 1)
    for precision in ("float32", "int8"):
        default = transfer(onnx_model, content_bvh, tmp_path / f"{precision}_default.bvh", "--precision", precision)
        for threads in counts:
            out = tmp_path / f"{precision}_{threads}.bvh"
            assert transfer(onnx_model, content_bvh, out, "--precision", precision, "--threads", str(threads)) == \
                default, f"{precision}: --threads {threads} differs from the default threads"  # fmt: skip


def test_another_seed_gives_another_motion(onnx_model: Path, content_bvh: Path, tmp_path: Path) -> None:
    """The seed is what decides (so the byte identity above is not that of a result that ignores the noise)."""
    seed0 = transfer(onnx_model, content_bvh, tmp_path / "seed0.bvh")
    assert transfer(onnx_model, content_bvh, tmp_path / "seed0_again.bvh", "--seed", "0") == seed0
    assert transfer(onnx_model, content_bvh, tmp_path / "seed1.bvh", "--seed", "1") != seed0
