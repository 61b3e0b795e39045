"""``mcm-ldm bench``: latency per stage and end to end, and batch throughput, for each backend that runs here.

Latency: a 196-frame content clip (the built-in walk, 9.8 s at 20 fps: 4 windows of 64 rows) stylized by a style
clip with guidance on (2 x 4 = 8 rows per denoiser call; 4 for a guidance-distilled model), at 50, 20 and 10 DDIM
steps. Stages:

- ``encoders``: features of both clips, VAE encoder + trajectory encoder over the content windows, style encoder;
- ``denoise``: the DDIM loop (per step: content encoder and denoiser, both guidance halves in one batch, or one pass
  of a guidance-distilled model);
- ``decode``: VAE decoder, window blending, joint recovery and foot lock;
- ``retarget_io``: the joints retargeted onto a BVH skeleton (rotations by IK) and written to a BVH file;
- ``e2e``: the sum of the four, from joints in to a BVH file out.

Throughput: pairs per second when B pairs (the same 196-frame content and style, B = 8 and 32) share one batch per
network call (``B x 4`` windows, x2 for guidance unless distilled), at ``--throughput-steps`` (default 10, the
preview setting).

Every figure is the median of ``--repeats`` runs after ``--warmup`` runs (wall time; ``cpu`` is the process's CPU
time for the 50-step run, which stays meaningful on a loaded machine). Backends: ``onnx_cpu``, ``onnx_cpu_int8``
when the model has int8 graphs, ``torch_cpu``, and ``torch_cuda`` when torch sees a GPU. The backends take turns,
one run each, back to back: the speed of a shared machine drifts by 10-20 % over seconds, and taking turns lets
every backend see the same drift, so their ratio holds from one bench to the next. (Pausing between runs was
measured to make every run slower, not fairer: an idle CPU starts the next run cold.)

``--parity-pairs N`` (needs the built data set) also transfers N validation pairs (content: a clip in the style
``normal``; style: a clip in another style) on ONNX and on torch with the same seed and full sampling, and reports
the largest joint difference between the two.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ..demo_clip import demo_walk
from ..files import write_atomically
from ..model_files import ModelFolder
from ..motion import FPS
from ..options import OptionsError, SamplingOptions, check_threads
from ..pipeline import StyleTransferSession, transfer_pairs
from ..runtime import Backend, BackendError, load_backend
from ..runtime.onnx_backend import has_onnx_files
from .errors import CommandError
from .transfer import TIMING_STAGES, ContentClip, stage_seconds, write_result

CONTENT_FRAMES = 196  # HumanML3D's longest clip (9.8 s at 20 fps)
COLD_START_FRAMES = 273  # the clip of the cold-start target (13.65 s at 20 fps)
LATENCY_STEPS = (50, 20, 10)
BATCH_SIZES = (8, 32)
STAGES = TIMING_STAGES


def add_bench_parser(subparsers: argparse._SubParsersAction) -> None:
    bench = subparsers.add_parser("bench", help="measure latency and throughput of each backend on this machine")
    bench.add_argument("--json", type=Path, default=None, help="also write the figures to this JSON file")
    bench.add_argument("--model", type=Path, default=None, help="model folder (default: the bundled model)")
    bench.add_argument("--backends", default=None,
                       help="comma-separated onnx_cpu,onnx_cpu_int8,torch_cpu,torch_cuda (default: all that run "
                            "here)")  # fmt: skip
    bench.add_argument("--threads", type=int, default=None,
                       help="CPU threads (default: ONNX one per idle core, torch its own choice)")  # fmt: skip
    bench.add_argument("--repeats", type=int, default=3, help="timed runs per figure; the median is reported")
    bench.add_argument("--warmup", type=int, default=1, help="untimed runs before each figure (default 1)")
    bench.add_argument("--throughput-steps", type=int, default=10, help="DDIM steps for throughput (default 10)")
    bench.add_argument("--batches", default=",".join(map(str, BATCH_SIZES)),
                       help="comma-separated batch sizes in pairs (default 8,32; empty: no throughput)")  # fmt: skip
    bench.add_argument("--parity-pairs", type=int, default=0,
                       help="also compare ONNX and torch on this many validation pairs (default 0)")  # fmt: skip
    bench.add_argument("--dataset", type=Path, default=None, help="built data set (default: the user cache folder)")
    bench.set_defaults(handler=run_bench)


# label -> (backend, device, precision) of load_backend
BENCH_BACKENDS = {
    "onnx_cpu": ("onnx", "cpu", "float32"),
    "onnx_cpu_int8": ("onnx", "cpu", "int8"),
    "torch_cpu": ("torch", "cpu", "float32"),
    "torch_cuda": ("torch", "cuda", "float32"),
}


def available_backends(model: ModelFolder) -> list[str]:
    """``onnx_cpu`` always; ``onnx_cpu_int8`` when ``model`` has int8 graphs; ``torch_cpu`` when torch imports;
    ``torch_cuda`` when it also sees a GPU."""
    labels = ["onnx_cpu"] + (["onnx_cpu_int8"] if has_onnx_files(model, "int8") else [])
    try:
        import torch
    except ImportError:
        return labels
    labels.append("torch_cpu")
    if torch.cuda.is_available():
        labels.append("torch_cuda")
    return labels


def _interleaved_medians(runs: dict[str, Callable[[], dict[str, float]]], repeats: int, warmup: int
                         ) -> dict[str, dict[str, float]]:  # fmt: skip
    """Label -> per-key medians of that label's ``run()`` timings: ``warmup`` untimed runs each, then ``repeats``
    rounds in which every label runs once."""
    for run in runs.values():
        for _ in range(warmup):
            run()
    samples: dict[str, list[dict[str, float]]] = {label: [] for label in runs}
    for _ in range(repeats):
        for label, run in runs.items():
            samples[label].append(run())
    return {label: {key: statistics.median(s[key] for s in timings) for key in timings[0]}
            for label, timings in samples.items()}  # fmt: skip


def _latency_run(session: StyleTransferSession, content: np.ndarray, style: np.ndarray, steps: int, out_dir: Path
                 ) -> Callable[[], dict[str, float]]:  # fmt: skip
    """One transfer as `mcm-ldm transfer` runs it (joints .npy in, BVH out), its stages as ``--timings`` says them."""

    def run() -> dict[str, float]:
        cpu_begin = time.process_time()
        session.prepare(content, style)
        result = session.run(steps=steps)
        begin = time.perf_counter()
        write_result(out_dir / "bench.bvh", result, ContentClip(content, skeleton=session.model.config.skeleton))
        seconds = stage_seconds(result, time.perf_counter() - begin)
        seconds["cpu"] = time.process_time() - cpu_begin
        return seconds

    return run


def batched_transfer(backend: Backend, model: ModelFolder, content: np.ndarray, style: np.ndarray, pairs: int,
                     steps: int) -> list[np.ndarray]:  # fmt: skip
    """``pairs`` copies of one (content joints, style joints) pair through the pipeline's batched path
    (`transfer_pairs`: every window of every pair in one call per network and step). Returns joints per pair."""
    results = transfer_pairs(model, backend, [(content, style)] * pairs, steps=steps)
    return [result.joints for result in results]


def validation_pairs(dataset_dir: Path | None, count: int) -> list[tuple[str, np.ndarray, str, np.ndarray]]:
    """``count`` (content name, joints, style name, joints) pairs: content = a validation clip in style ``normal``,
    style = a validation clip in another style, cycling through contents and styles in name order."""
    from ..data import Dataset, DatasetError, default_dataset_dir

    try:
        dataset = Dataset.load(dataset_dir or default_dataset_dir())
    except DatasetError as error:
        raise CommandError(str(error)) from None
    val = sorted(dataset.split("val"), key=lambda c: c.name)
    contents = [c for c in val if c.style == "normal"]
    styles = [c for c in val if c.style != "normal"]
    if not contents or not styles:
        raise CommandError(f"{dataset.root}: the validation split needs clips in style normal and in other styles")
    picked = [styles[(k * 7) % len(styles)] for k in range(count)]  # 7 is prime to most counts: spread the styles
    return [(contents[k % len(contents)].name, dataset.clip_joints(contents[k % len(contents)]), s.name,
             dataset.clip_joints(s)) for k, s in enumerate(picked)]  # fmt: skip


def parity(model: ModelFolder, pairs: list[tuple[str, np.ndarray, str, np.ndarray]], threads: int | None
           ) -> dict[str, object]:  # fmt: skip
    """Largest joint difference (mm) between ONNX and torch (CPU) over ``pairs``, seed 0, the model's steps."""
    sessions = {name: StyleTransferSession(model, _load(model, f"{name}_cpu", threads)) for name in ("onnx", "torch")}
    per_pair = []
    for k, (content_name, content, style_name, style) in enumerate(pairs):
        print(f"\rbench parity: pair {k + 1}/{len(pairs)}", end="", file=sys.stderr, flush=True)
        joints = {}
        for name, session in sessions.items():
            session.prepare(content, style)
            joints[name] = session.run(seed=0).joints
        difference_mm = float(1000 * np.abs(joints["onnx"] - joints["torch"]).max())
        per_pair.append({"content": content_name, "style": style_name, "max_joint_diff_mm": difference_mm})
    print(file=sys.stderr)
    return {"pairs": per_pair, "max_joint_diff_mm": max(p["max_joint_diff_mm"] for p in per_pair)}


def _load(model: ModelFolder, label: str, threads: int | None) -> Backend:
    name, device, precision = BENCH_BACKENDS[label]
    try:
        return load_backend(model, backend=name, device=device, threads=threads, precision=precision)
    except BackendError as error:
        raise CommandError(f"{label}: {error}") from None


Latency = dict[str, dict[str, dict[str, float]]]  # backend label -> steps -> stage -> seconds
Throughput = dict[str, dict[str, float]]  # backend label -> batch size -> pairs per second


def bench_backends(backends: dict[str, Backend], model: ModelFolder, args: argparse.Namespace, batches: list[int],
                   out_dir: Path) -> tuple[Latency, Throughput]:  # fmt: skip
    """Latency and throughput of the backends, which take turns (`_interleaved_medians`)."""
    content = demo_walk(duration_s=CONTENT_FRAMES / FPS)
    style = demo_walk(duration_s=4.0)[::-1].copy()  # a different motion: the walk played backwards
    sessions = {label: StyleTransferSession(model, backend) for label, backend in backends.items()}
    latency: Latency = {label: {} for label in backends}
    for steps in LATENCY_STEPS:
        print(f"\rbench: {steps} steps ...          ", end="", file=sys.stderr, flush=True)
        runs = {label: _latency_run(session, content, style, steps, out_dir) for label, session in sessions.items()}
        for label, seconds in _interleaved_medians(runs, args.repeats, args.warmup).items():
            latency[label][str(steps)] = seconds
    throughput: Throughput = {label: {} for label in backends}
    for pairs in batches:
        print(f"\rbench: batch of {pairs} pairs ...", end="", file=sys.stderr, flush=True)

        def batch_run(backend: Backend, pairs: int = pairs) -> Callable[[], dict[str, float]]:
            def run() -> dict[str, float]:
                begin = time.perf_counter()
                batched_transfer(backend, model, content, style, pairs, args.throughput_steps)
                return {"seconds": time.perf_counter() - begin}

            return run

        runs = {label: batch_run(backend) for label, backend in backends.items()}
        for label, seconds in _interleaved_medians(runs, args.repeats, args.warmup).items():
            throughput[label][str(pairs)] = pairs / seconds["seconds"]
    print("\rbench: done                    ", file=sys.stderr, flush=True)
    return latency, throughput


def _parse_args(args: argparse.Namespace, model: ModelFolder) -> tuple[list[str], list[int]]:
    """The backend labels and batch sizes asked for; `CommandError` for bad values."""
    if args.repeats < 1 or args.warmup < 0 or args.throughput_steps < 1 or args.parity_pairs < 0:
        raise CommandError(
            "--repeats and --throughput-steps must be at least 1, --warmup and --parity-pairs at least 0"
        )
    try:
        check_threads(args.threads)
    except OptionsError as error:
        raise CommandError(f"--{error}") from None
    try:
        batches = [int(b) for b in args.batches.split(",") if b.strip()]
    except ValueError:
        raise CommandError(f"--batches must be comma-separated numbers, got {args.batches!r}") from None
    if any(b < 1 for b in batches):
        raise CommandError(f"--batches must be positive, got {args.batches!r}")
    labels = available_backends(model)
    if args.backends is None:
        return labels, batches
    asked = [b.strip() for b in args.backends.split(",") if b.strip()]
    missing = [b for b in asked if b not in labels]
    if missing or not asked:
        raise CommandError(f"--backends {args.backends!r}: choose among {', '.join(labels)} (what runs here)")
    return asked, batches


def sampling_peak(model: ModelFolder, backends: dict[str, Backend], latency: Latency) -> dict[str, dict[str, float]]:
    """For each ONNX backend: the sampling loop's GFLOP per step (from its graphs' shapes), the rate it reached in
    the 50-step latency run, and the GEMM peak of onnxruntime on the same threads; empty without ``onnx``."""
    try:
        import onnx  # noqa: F401 - the graphs' shapes need it
    except ImportError:
        return {}
    from .bench_peak import gemm_peak_gflops, step_gflop
    from ..options import steps_to_run
    from ..pipeline import window_starts

    defaults = SamplingOptions.defaults(model.config)
    windows = len(window_starts(CONTENT_FRAMES - 1, model.config.window))
    rows = windows * (1 if model.config.denoiser.guidance_input else 2)
    steps = steps_to_run(LATENCY_STEPS[0], defaults.strength) * (2 if defaults.start == "inversion" else 1)  # calls
    figures = {}
    for label, backend in backends.items():
        if not label.startswith("onnx"):
            continue
        gflop = step_gflop(model, rows, backend.precision)
        rate = gflop * steps / latency[label][str(LATENCY_STEPS[0])]["denoise"]
        peak = gemm_peak_gflops(backend.threads or 1, backend.precision)
        figures[label] = {"gflop_per_step": gflop, "rows": rows, "gflops": rate, "gemm_peak_gflops": peak,
                          "share_of_peak": rate / peak}  # fmt: skip
    return figures


def cold_start(model: ModelFolder, threads: int | None, repeats: int) -> dict[str, float]:
    """The command line's cold start on this machine: ``mcm-ldm transfer`` of a `COLD_START_FRAMES`-frame content
    (.npy) with a style preset to a BVH, timed from process start to the output written (median of ``repeats``
    fresh processes after an untimed one, ONNX), beside the warm figure of the same transfer in this process
    (session and backend loaded; median of ``repeats`` after one untimed run)."""
    with tempfile.TemporaryDirectory() as tmp:
        content_path, output = Path(tmp) / "content.npy", Path(tmp) / "out.bvh"
        joints = demo_walk(duration_s=COLD_START_FRAMES / FPS)
        np.save(content_path, joints)
        preset = sorted(model.style_presets)[0]
        command = [sys.executable, "-m", "mcm_ldm_core", "transfer", "--content", str(content_path), "--style-preset",
                   preset, "--output", str(output), "--backend", "onnx", "--quiet"]  # fmt: skip
        if model.path is not None:
            command += ["--model", str(model.path)]
        if threads is not None:
            command += ["--threads", str(threads)]
        # As an installed package runs: with its bytecode (pip compiles it; PYTHONDONTWRITEBYTECODE, set on some
        # machines, would make every run compile every module again). The first run, untimed, writes it.
        env = {name: value for name, value in os.environ.items() if name != "PYTHONDONTWRITEBYTECODE"}
        cold = []
        for k in range(repeats + 1):
            begin = time.perf_counter()
            subprocess.run(command, check=True, capture_output=True, timeout=300, env=env)
            if k > 0:
                cold.append(time.perf_counter() - begin)
        session = StyleTransferSession(model, _load(model, "onnx_cpu", threads))
        warm = []
        for _ in range(repeats + 1):
            begin = time.perf_counter()
            session.prepare(joints, preset)
            write_result(output, session.run(), ContentClip(joints, skeleton=model.config.skeleton))
            warm.append(time.perf_counter() - begin)
    cold_s, warm_s = statistics.median(cold), statistics.median(warm[1:])
    return {"frames": COLD_START_FRAMES, "cold_cli_s": cold_s, "warm_s": warm_s, "cold_over_warm": cold_s / warm_s}


def run_bench(args: argparse.Namespace) -> int:
    model = ModelFolder.load(args.model)
    labels, batches = _parse_args(args, model)
    defaults = SamplingOptions.defaults(model.config)
    settings = {"content_frames": CONTENT_FRAMES, "guidance": defaults.guidance, "strength": defaults.strength,
                "start": defaults.start, "detail": defaults.detail, "repeats": args.repeats,
                "warmup": args.warmup, "threads": args.threads, "throughput_steps": args.throughput_steps}  # fmt: skip
    import onnxruntime

    machine = {"cpus": os.cpu_count(), "load_average_before": os.getloadavg()[0], "platform": platform.platform(),
               "onnxruntime": onnxruntime.__version__}  # fmt: skip
    backends = {label: _load(model, label, args.threads) for label in labels}
    with tempfile.TemporaryDirectory() as tmp:
        latency, throughput = bench_backends(backends, model, args, batches, Path(tmp))
    report: dict = {"machine": machine, "settings": settings, "latency_s": latency,
                    "throughput_pairs_per_s": throughput}  # fmt: skip
    for label in labels:
        report[f"{label}_e2e_s"] = latency[label]["50"]["e2e"]
    speedups = {"onnx_cpu": "onnx_speedup_vs_torch_cpu", "onnx_cpu_int8": "onnx_int8_speedup_vs_torch_cpu"}
    for onnx_label, key in speedups.items():
        if onnx_label in labels and "torch_cpu" in labels:
            report[key] = report["torch_cpu_e2e_s"] / report[f"{onnx_label}_e2e_s"]
    if args.parity_pairs > 0:
        report["parity"] = parity(model, validation_pairs(args.dataset, args.parity_pairs), args.threads)
    peak = sampling_peak(model, backends, latency)
    if peak:
        report["sampling_peak"] = peak
    if model.style_presets:
        print("\rbench: cold start of the command line ...", end="", file=sys.stderr, flush=True)
        report["cold_start"] = cold_start(model, args.threads, args.repeats)
        print(file=sys.stderr)
    machine["load_average_after"] = os.getloadavg()[0]
    print(format_report(report))
    if args.json is not None:
        write_atomically(args.json, lambda tmp: tmp.write_text(json.dumps(report, indent=2) + "\n"))
        print(f"wrote {args.json}")
    return 0


def format_report(report: dict) -> str:
    """The figures as text tables."""
    settings, machine = report["settings"], report["machine"]
    columns = (*STAGES, "e2e", "cpu")
    lines = [
        f"{settings['content_frames']}-frame content, guidance {settings['guidance']}, {settings['start']} start, "
        f"detail {settings['detail']:g}, "
        f"medians of {settings['repeats']} runs; load average {machine['load_average_before']:.2f} before, "
        f"{machine['load_average_after']:.2f} after, {machine['cpus']} CPUs",
        f"{'backend':14s} {'steps':>5s} " + " ".join(f"{c + ' s':>13s}" for c in columns),
    ]
    for label, by_steps in report["latency_s"].items():
        for steps, seconds in by_steps.items():
            lines.append(f"{label:14s} {steps:>5s} " + " ".join(f"{seconds[c]:13.3f}" for c in columns))
    for label, by_batch in report["throughput_pairs_per_s"].items():
        for pairs, rate in by_batch.items():
            lines.append(f"{label:14s} throughput, batch of {pairs:>3s} pairs at {settings['throughput_steps']} "
                         f"steps: {rate:.2f} pairs/s")  # fmt: skip
    if "onnx_speedup_vs_torch_cpu" in report:
        lines.append(f"ONNX CPU vs torch CPU, 50 steps end to end: {report['onnx_speedup_vs_torch_cpu']:.2f}x faster")
    if "onnx_int8_speedup_vs_torch_cpu" in report:
        lines.append(f"ONNX CPU int8 vs torch CPU, 50 steps end to end: "
                     f"{report['onnx_int8_speedup_vs_torch_cpu']:.2f}x faster")  # fmt: skip
    for label, peak in report.get("sampling_peak", {}).items():
        lines.append(f"{label}: sampling {peak['gflop_per_step']:.3f} GFLOP per step ({peak['rows']} rows) at "
                     f"{peak['gflops']:.0f} GFLOPS = {100 * peak['share_of_peak']:.0f} % of onnxruntime's GEMM peak "
                     f"on these threads ({peak['gemm_peak_gflops']:.0f} GFLOPS)")  # fmt: skip
    if "cold_start" in report:
        cold = report["cold_start"]
        lines.append(f"mcm-ldm transfer of a {cold['frames']}-frame clip: cold {cold['cold_cli_s']:.2f} s (process "
                     f"start to output written), warm {cold['warm_s']:.2f} s in process "
                     f"({cold['cold_over_warm']:.1f}x)")  # fmt: skip
    if "parity" in report:
        lines.append(f"parity over {len(report['parity']['pairs'])} validation pairs: ONNX and torch joints differ by "
                     f"at most {report['parity']['max_joint_diff_mm']:.4f} mm")  # fmt: skip
    return "\n".join(lines)
