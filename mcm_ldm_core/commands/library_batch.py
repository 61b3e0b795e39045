"""Restyle a motion library: every motion file under a folder, in each of several styles (``mcm-ldm batch``).

A job is a list of `BatchTask`s, one per (input file, style): the output ``<stem>__<style>.bvh`` (``.npy`` for
SMPL-22 inputs) under the output folder, mirroring the input's layout, and a seed derived from the job's base seed
and the (file, style) pair (`task_seed`), so the same job gives the same files whatever the order or the number of
workers. Beside each output a sidecar ``<output>.json`` records what made it (`fingerprint`: the sampling options,
the seed and the model's digest). A task whose output and matching sidecar exist is skipped: a job resumed after a
crash or Ctrl-C redoes nothing; outputs and sidecars are written atomically (output first), so nothing is ever left
half-written.

Locally the tasks run in a pool of worker processes (`run_local`), each loading the model once, with the CPU's
cores shared between them. Every task's outcome (ok / skipped / the error in one line, seconds) goes to the report.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import sys
import time
import zlib
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..files import write_atomically
from ..model_files import ModelFolder, file_sha256
from ..options import SamplingOptions

MOTION_SUFFIXES = (".bvh", ".bvh.gz", ".npy")
SEED_RANGE = 2**31
SIDECAR_SUFFIX = ".json"


@dataclass(frozen=True)
class StyleSource:
    """A style of the job: a style file or a preset, and the name its outputs carry."""

    name: str
    path: Path | None = None
    preset: str | None = None


@dataclass(frozen=True)
class BatchTask:
    input: Path
    relative: Path  # the input's path under the input folder
    style: StyleSource
    output: Path
    seed: int


@dataclass(frozen=True)
class TaskOutcome:
    task: BatchTask
    status: str  # "ok", "skipped" or "error"
    error: str = ""  # one line, for "error"
    seconds: float = 0.0

    def to_json(self) -> dict:
        return {"input": self.task.relative.as_posix(), "style": self.task.style.name,
                "output": str(self.task.output), "seed": self.task.seed, "status": self.status,
                "error": self.error, "seconds": round(self.seconds, 3)}  # fmt: skip


def motion_files(input_dir: Path) -> list[Path]:
    """Motion files under ``input_dir`` (`MOTION_SUFFIXES`), in path order."""
    return sorted(p for p in Path(input_dir).rglob("*") if p.is_file() and p.name.lower().endswith(MOTION_SUFFIXES))


def _stem(path: Path) -> str:
    name = path.name
    for suffix in MOTION_SUFFIXES:
        if name.lower().endswith(suffix):
            return name[: -len(suffix)]
    return path.stem


def task_seed(base_seed: int, relative: Path, style_name: str) -> int:
    """The seed of one (file, style) pair: the base seed moved by a hash of the pair (stable across runs)."""
    return (base_seed + zlib.crc32(f"{relative.as_posix()}|{style_name}".encode())) % SEED_RANGE


def plan(input_dir: Path, output_dir: Path, styles: Sequence[StyleSource], base_seed: int) -> list[BatchTask]:
    """Every (motion file under ``input_dir``, style) task; `ValueError` when there is nothing to do."""
    inputs = motion_files(input_dir)
    if not inputs:
        raise ValueError(f"no motion files ({', '.join(MOTION_SUFFIXES)}) under {input_dir}")
    if not styles:
        raise ValueError("no style: give --style files or --style-preset names")
    names = [s.name for s in styles]
    shared = sorted({n for n in names if names.count(n) > 1})
    if shared:
        raise ValueError(f"two styles share an output name: {', '.join(shared)}")
    tasks = []
    for path in inputs:
        relative = path.relative_to(input_dir)
        suffix = ".npy" if path.name.lower().endswith(".npy") else ".bvh"
        for style in styles:
            output = Path(output_dir) / relative.parent / f"{_stem(path)}__{style.name}{suffix}"
            tasks.append(BatchTask(path, relative, style, output, task_seed(base_seed, relative, style.name)))
    return tasks


def model_digest(model: ModelFolder) -> str:
    """The model folder's identity: its manifest's digest of every file, else the sha256 of its files' hashes."""
    manifest = model.path / "MANIFEST.json"
    if manifest.exists():
        return json.loads(manifest.read_text(encoding="utf-8"))["files_sha256"]
    files = sorted(p for p in model.path.iterdir() if p.is_file() and not p.name.startswith("."))
    table = {p.name: file_sha256(p) for p in files if p.name != "MODEL_CARD.md"}
    return hashlib.sha256(json.dumps(table, sort_keys=True).encode()).hexdigest()


def fingerprint(task: BatchTask, options: SamplingOptions, digest: str) -> dict:
    """What made an output: the sampling options with the task's seed (threads aside: they change no result), the
    style and the model's digest."""
    chosen = dataclasses.asdict(options.replace(seed=task.seed))
    chosen.pop("threads")
    style = {"name": task.style.name, "preset": task.style.preset,
             "file": str(task.style.path) if task.style.path else None}  # fmt: skip
    return {"options": chosen, "style": style, "model": digest}


def sidecar_path(output: Path) -> Path:
    return output.with_name(output.name + SIDECAR_SUFFIX)


def is_done(task: BatchTask, made_by: dict) -> bool:
    """The output exists and its sidecar says it was made by ``made_by``."""
    sidecar = sidecar_path(task.output)
    if not (task.output.exists() and sidecar.exists()):
        return False
    try:
        return json.loads(sidecar.read_text(encoding="utf-8")) == made_by
    except (OSError, ValueError):
        return False


# ---------------------------------------------------------------------------------------------------------------
# Running tasks


class TaskRunner:
    """Runs tasks in one process: the model loaded once, each style file read once."""

    def __init__(self, model_dir: Path | None, options: SamplingOptions):
        from ..pipeline import StyleTransferSession

        self.model = ModelFolder.load(model_dir)
        self.options = options
        self.session = StyleTransferSession(self.model, options=options)
        self.digest = model_digest(self.model)
        self._styles: dict[StyleSource, np.ndarray] = {}

    def _style(self, style: StyleSource) -> np.ndarray:
        from ..motion_io import load_motion
        from ..pipeline import preset_embedding

        if style not in self._styles:
            if style.preset is not None:
                self._styles[style] = preset_embedding(self.model, style.preset)
            else:
                self._styles[style] = load_motion(style.path, skeleton=self.model.config.skeleton).joints_m
        return self._styles[style]

    def run(self, task: BatchTask) -> TaskOutcome:
        from .transfer import load_content, write_result

        made_by = fingerprint(task, self.options, self.digest)
        if is_done(task, made_by):
            return TaskOutcome(task, "skipped")
        begin = time.perf_counter()
        try:
            content = load_content(task.input, self.model.config.skeleton)
            self.session.prepare(content.joints_m, [self._style(task.style)])
            result = self.session.run(self.options.replace(seed=task.seed))
            write_result(task.output, result, content)
            text = json.dumps(made_by, indent=1)
            write_atomically(sidecar_path(task.output), lambda tmp: Path(tmp).write_text(text, encoding="utf-8"))
        except Exception as error:  # noqa: BLE001 - every failure is one line of the report, the job goes on
            message = " ".join(str(error).split()) or type(error).__name__
            return TaskOutcome(task, "error", message, time.perf_counter() - begin)
        return TaskOutcome(task, "ok", seconds=time.perf_counter() - begin)


_WORKER: TaskRunner | None = None


def _start_worker(model_dir: Path | None, options: SamplingOptions) -> None:
    global _WORKER
    _WORKER = TaskRunner(model_dir, options)


def _run_in_worker(task: BatchTask) -> TaskOutcome:
    assert _WORKER is not None
    return _WORKER.run(task)


def threads_per_worker(workers: int) -> int:
    """The CPU's cores shared between ``workers`` processes (at least one thread each)."""
    return max(1, (os.cpu_count() or 1) // workers)


def run_local(tasks: Sequence[BatchTask], model_dir: Path | None, options: SamplingOptions, workers: int
              ) -> Iterator[TaskOutcome]:  # fmt: skip
    """Outcomes of ``tasks`` as they finish: in this process for one worker, else in a pool of ``workers``
    processes (each loading the model once, `threads_per_worker` threads each)."""
    if workers < 1:
        raise ValueError(f"workers must be at least 1, got {workers}")
    options = options.replace(threads=options.threads or threads_per_worker(workers))
    if workers == 1:
        runner = TaskRunner(model_dir, options)
        yield from map(runner.run, tasks)
        return
    with ProcessPoolExecutor(max_workers=workers, initializer=_start_worker, initargs=(model_dir, options)) as pool:
        try:
            yield from pool.map(_run_in_worker, tasks)
        except BaseException:
            pool.shutdown(wait=False, cancel_futures=True)
            raise


# ---------------------------------------------------------------------------------------------------------------
# On a Ray cluster: actors that keep the model loaded; inputs, outputs and the model travel through Ray


def _folder_bytes(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file() and not p.name.startswith(".")}


class RayWorker:
    """A Ray actor's state: the model folder written into a local temporary folder, a `TaskRunner` on it; each
    call gets the input and style files as bytes and returns the output and sidecar as bytes (no shared files)."""

    def __init__(self, model_files: dict[str, bytes], options: SamplingOptions):
        import tempfile

        self.root = Path(tempfile.mkdtemp(prefix="mcm-ldm-ray-"))
        model_dir = self.root / "model"
        model_dir.mkdir()
        for name, data in model_files.items():
            (model_dir / name).write_bytes(data)
        self.runner = TaskRunner(model_dir, options)

    def run(self, task: BatchTask, input_bytes: bytes, style_bytes: bytes | None) -> tuple[TaskOutcome, bytes, bytes]:
        import shutil
        import tempfile

        work = Path(tempfile.mkdtemp(dir=self.root))
        try:
            local_input = work / "input" / task.input.name
            local_input.parent.mkdir()
            local_input.write_bytes(input_bytes)
            style = task.style
            if style_bytes is not None and style.path is not None:
                style_path = work / "style" / style.path.name
                style_path.parent.mkdir()
                style_path.write_bytes(style_bytes)
                style = dataclasses.replace(style, path=style_path)
            local = dataclasses.replace(task, input=local_input, style=style,
                                        output=work / "output" / task.output.name)  # fmt: skip
            outcome = self.runner.run(local)
            if outcome.status != "ok":
                return dataclasses.replace(outcome, task=task), b"", b""
            return (dataclasses.replace(outcome, task=task), local.output.read_bytes(),
                    sidecar_path(local.output).read_bytes())  # fmt: skip
        finally:
            shutil.rmtree(work, ignore_errors=True)


def _write_bytes(path: Path, data: bytes) -> None:
    write_atomically(path, lambda tmp: Path(tmp).write_bytes(data))


def run_ray(tasks: Sequence[BatchTask], model_dir: Path | None, options: SamplingOptions, workers: int,
            address: str) -> Iterator[TaskOutcome]:  # fmt: skip
    """Outcomes of ``tasks`` on the Ray cluster at ``address`` ("auto": the running one; "local": start one here)
    with ``workers`` actors; outputs are written here as they come back. Tasks already done are skipped here."""
    try:
        import ray
    except ImportError:
        raise RuntimeError("--ray needs Ray: pip install 'mcm-ldm[ray]'") from None
    model = ModelFolder.load(model_dir)
    digest = model_digest(model)
    todo = []
    for task in tasks:
        if is_done(task, fingerprint(task, options, digest)):
            yield TaskOutcome(task, "skipped")
        else:
            todo.append(task)
    if not todo:
        return
    if not ray.is_initialized():
        ray.init(address=None if address == "local" else address, log_to_driver=False)
    threads = options.threads or 1
    actor = ray.remote(num_cpus=threads)(RayWorker)
    model_ref = ray.put(_folder_bytes(model.path))
    actors = [actor.remote(model_ref, options.replace(threads=threads)) for _ in range(min(workers, len(todo)))]
    style_bytes = {s: s.path.read_bytes() for s in {t.style for t in todo} if s.path is not None}
    pending = {}
    queue = list(todo)
    free = list(actors)
    while queue or pending:
        while queue and free:
            task, worker = queue.pop(0), free.pop()
            ref = worker.run.remote(task, task.input.read_bytes(), style_bytes.get(task.style))
            pending[ref] = worker
        (ref,), _ = ray.wait(list(pending), num_returns=1)
        free.append(pending.pop(ref))
        outcome, output, sidecar = ray.get(ref)
        if outcome.status == "ok":
            _write_bytes(outcome.task.output, output)
            _write_bytes(sidecar_path(outcome.task.output), sidecar)
        yield outcome


def write_report(path: Path, outcomes: Sequence[TaskOutcome], header: dict) -> dict:
    """The job's JSON report (per task: status, error line, seconds; a summary), written atomically."""
    counts = {status: sum(o.status == status for o in outcomes) for status in ("ok", "skipped", "error")}
    report = {**header, "summary": counts, "tasks": [o.to_json() for o in outcomes]}
    text = json.dumps(report, indent=1)
    write_atomically(path, lambda tmp: Path(tmp).write_text(text, encoding="utf-8"))
    return report


def progress_bar(total: int, quiet: bool) -> Callable[[TaskOutcome], None]:
    """A callback per finished task: a live bar on a terminal, one line per failed task otherwise."""
    if quiet:
        return lambda outcome: None
    if sys.stderr.isatty():
        from tqdm import tqdm

        bar = tqdm(total=total, desc="batch", unit="clip", file=sys.stderr)

        def update(outcome: TaskOutcome) -> None:
            bar.update(1)
            if outcome.status == "error":
                bar.write(f"error {outcome.task.relative} x {outcome.task.style.name}: {outcome.error}")
            if bar.n == total:
                bar.close()

        return update
    done = [0]

    def line(outcome: TaskOutcome) -> None:
        done[0] += 1
        print(f"batch: {done[0]}/{total} {outcome.status} {outcome.task.relative} x {outcome.task.style.name}"
              + (f": {outcome.error}" if outcome.error else ""), file=sys.stderr)  # fmt: skip

    return line
