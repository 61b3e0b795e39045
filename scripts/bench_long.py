"""Long and large clips through ``mcm-ldm transfer``: wall time and peak memory per length (issue 14).

Not a CI test. For each length (minutes; default 1, 10 and 60) a content clip is built as a 30 fps BVH on a real
rig skeleton, then stylized by ``mcm-ldm transfer`` in a child process with the shipped model at its defaults
(``--backend onnx``, 50 steps, guidance 2.5, seed 0, foot lock) and a style preset; the child's wall time and peak
resident memory (``os.wait4``'s rusage of that child alone, so lengths do not mask each other) are reported.

The clip: the procedural walk (``mcm_ldm_core.demo_clip.demo_walk``, SMPL-22 joints at 20 fps, as long as asked)
written onto the Bandai Namco rig of ``bandai-namco-2.tar.xz`` (one .bvh extracted with tarfile, streamed) by
``retarget.bvh_smpl.smpl22_to_bvh`` against a reference that is that take tiled to the clip's length at 30 fps
(the rig's twist and unmapped bones come from the reference). ``--rig smpl`` uses the SMPL-22 skeleton instead
(``smpl22_clip`` of the walk resampled to 30 fps). Clips are cached in ``--work`` (default a temporary folder).

    python scripts/bench_long.py --lengths 1,10 --json long.json
    python scripts/bench_long.py --lengths 60

Targets (issue 14): time and memory linear in length, under 1.5 GB peak for 10 minutes; 60 minutes must not
exhaust memory.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

import numpy as np

REPO_ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO_ROOT))

from mcm_ldm_core.demo_clip import demo_walk  # noqa: E402
from mcm_ldm_core.model_files import ModelFolder  # noqa: E402
from retarget.bvh import BVHClip, read_bvh, write_bvh  # noqa: E402
from retarget.bvh_smpl import guess_units_to_m, smpl22_to_bvh  # noqa: E402
from retarget.resample import resample_linear  # noqa: E402
from retarget.smpl_clip import smpl22_clip  # noqa: E402

ARCHIVE = REPO_ROOT.parent / "shared" / "data" / "bandai-namco-2.tar.xz"
BVH_FPS = 30.0
SOURCE_FPS = 20.0  # demo_walk's rate


def extract_rig_take(archive: Path, out_dir: Path) -> Path:
    """The first .bvh of ``archive`` (streamed: stops at the first one), extracted under ``out_dir``."""
    out = out_dir / "bandai_rig.bvh"
    if out.exists():
        return out
    with tarfile.open(archive, "r|xz") as tar:
        for member in tar:
            if member.isfile() and member.name.endswith(".bvh"):
                data = tar.extractfile(member)
                assert data is not None
                out.write_bytes(data.read())
                print(f"rig: {member.name}", file=sys.stderr)
                return out
    raise SystemExit(f"no .bvh in {archive}")


def tiled_reference(take: BVHClip, num_frames: int) -> BVHClip:
    """``take`` at 30 fps repeated (whole takes, then cut) to ``num_frames`` frames."""
    motion = take.motion
    if abs(take.fps - BVH_FPS) > 1e-6:
        motion = resample_linear(motion, take.fps, BVH_FPS)
    reps = -(-num_frames // len(motion))
    return BVHClip(take.skeleton, 1.0 / BVH_FPS, np.tile(motion, (reps, 1))[:num_frames])


def build_clip(minutes: float, rig: str, work: Path, skeleton: str) -> tuple[Path, int]:
    """The content BVH of ``minutes`` at 30 fps (cached) and its frame count."""
    path = work / f"walk_{minutes:g}min_{rig}_{skeleton}.bvh"
    num_frames = int(round(minutes * 60 * BVH_FPS))
    if path.exists():
        return path, num_frames
    begin = time.perf_counter()
    joints = demo_walk(minutes * 60.0)  # (T, 22, 3) at 20 fps
    if rig == "smpl":
        joints30 = resample_linear(joints, SOURCE_FPS, BVH_FPS, out_frames=num_frames)
        clip = smpl22_clip(joints30, fps=BVH_FPS)
    else:
        take = read_bvh(extract_rig_take(ARCHIVE, work))
        reference = tiled_reference(take, num_frames)
        clip = smpl22_to_bvh(joints, reference, units_to_m=guess_units_to_m(take), fps=SOURCE_FPS,
                             skeleton=skeleton)  # fmt: skip
    write_bvh(path, clip)
    print(f"built {path.name}: {clip.num_frames} frames at {clip.fps:g} fps, {len(clip.skeleton.names)} joints, "
          f"{path.stat().st_size / 1e6:.0f} MB in {time.perf_counter() - begin:.0f} s", file=sys.stderr)  # fmt: skip
    return path, clip.num_frames


def run_transfer(content: Path, output: Path, extra: list[str]) -> tuple[float, float, int, str]:
    """``mcm-ldm transfer`` in a child: (wall seconds, peak RSS MB of the child, exit code, its stderr tail)."""
    argv = [sys.executable, "-m", "mcm_ldm_core", "transfer", "--content", str(content), "--style-preset", "elderly",
            "--output", str(output), "--backend", "onnx", "--timings", *extra]  # fmt: skip
    log = output.with_suffix(".log")
    begin = time.perf_counter()
    with log.open("w") as log_file:
        child = subprocess.Popen(argv, cwd=REPO_ROOT, stdout=log_file, stderr=subprocess.STDOUT)
        _, status, usage = os.wait4(child.pid, 0)  # this child's own rusage (not Popen.wait, which reaps it)
    seconds = time.perf_counter() - begin
    child.returncode = code = os.waitstatus_to_exitcode(status)
    peak_kb = usage.ru_maxrss  # kilobytes on Linux
    tail = "\n".join(log.read_text().strip().splitlines()[-12:])
    return seconds, peak_kb / 1024.0, code, tail


def cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--lengths", default="1,10,60", help="comma-separated clip lengths in minutes")
    parser.add_argument("--rig", choices=("bandai", "smpl"), default="bandai",
                        help="the content's skeleton: the Bandai Namco rig (default) or SMPL-22")  # fmt: skip
    parser.add_argument("--work", type=Path, default=None, help="folder for the clips and outputs (cached)")
    parser.add_argument("--json", type=Path, default=None, help="also write the results as JSON")
    parser.add_argument("extra", nargs="*", help="more `mcm-ldm transfer` arguments (after --)")
    args = parser.parse_args(argv)
    lengths = [float(x) for x in args.lengths.split(",") if x.strip()]
    work = args.work or Path(tempfile.mkdtemp(prefix="bench_long_"))
    work.mkdir(parents=True, exist_ok=True)
    skeleton = ModelFolder.load(None).config.skeleton

    rows = []
    for minutes in lengths:
        content, frames = build_clip(minutes, args.rig, work, skeleton)
        output = work / f"out_{minutes:g}min.bvh"
        seconds, peak_mb, code, tail = run_transfer(content, output, args.extra)
        row = {"minutes": minutes, "frames": frames, "fps": BVH_FPS, "seconds": round(seconds, 2),
               "seconds_per_minute": round(seconds / minutes, 2), "peak_mb": round(peak_mb, 1), "exit_code": code,
               "stages": tail}  # fmt: skip
        if code == 0:
            written = read_bvh(output)
            row["output_frames"] = written.num_frames
            row["output_frame_time_s"] = written.frame_time_s
        rows.append(row)
        print(f"{minutes:g} min: exit {code}, {seconds:.1f} s, peak {peak_mb:.0f} MB\n{tail}", file=sys.stderr)

    print(f"CPU: {cpu_name()}, {os.cpu_count()} logical cores; rig: {args.rig}; model skeleton: {skeleton}")
    print(f"{'minutes':>8} {'frames':>8} {'seconds':>9} {'s/min':>7} {'peak MB':>9} {'exit':>5}")
    for row in rows:
        print(f"{row['minutes']:>8g} {row['frames']:>8d} {row['seconds']:>9.1f} {row['seconds_per_minute']:>7.2f} "
              f"{row['peak_mb']:>9.0f} {row['exit_code']:>5d}")  # fmt: skip
    if args.json:
        report = {"cpu": cpu_name(), "cores": os.cpu_count(), "rig": args.rig, "skeleton": skeleton,
                  "argv": sys.argv, "rows": rows}  # fmt: skip
        args.json.write_text(json.dumps(report, indent=2) + "\n")
    return 0 if all(r["exit_code"] == 0 for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
