"""``mcm-ldm batch``: a library restyled file by file, resumable, with a report; locally and on Ray (slow)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from mcm_ldm_core.commands.cli import build_parser, main
from mcm_ldm_core.commands.library_batch import StyleSource, plan, task_seed

BROKEN_BVH = "HIERARCHY\nROOT a\n{\n OFFSET 0 0 0\n CHANNELS 3 Xposition Yposition Zposition\n}\nMOTION\nFrames: 0\n"


@pytest.fixture()
def library(bandai_clips: dict[str, Path], tmp_path: Path) -> Path:
    """in/walk.bvh, in/sub/old.bvh and in/sub/broken.bvh (no frames)."""
    root = tmp_path / "in"
    (root / "sub").mkdir(parents=True)
    shutil.copy(bandai_clips["dataset-1_walk_normal_001"], root / "walk.bvh")
    shutil.copy(bandai_clips["dataset-1_walk_old_001"], root / "sub" / "old.bvh")
    (root / "sub" / "broken.bvh").write_text(BROKEN_BVH + "Frame Time: 0.033\n")
    return root


def _batch(library: Path, out: Path, *extra: str) -> int:
    return main(["batch", "--input", str(library), "--output", str(out), "--style-preset", "elderly",
                 "--steps", "3", "--quiet", *extra])  # fmt: skip


def test_plan_mirrors_the_layout_and_seeds_each_pair(tmp_path: Path, library: Path) -> None:
    styles = [StyleSource("elderly", preset="elderly"), StyleSource("proud", preset="proud")]
    tasks = plan(library, tmp_path / "out", styles, base_seed=7)
    assert [(t.relative.as_posix(), t.output.relative_to(tmp_path / "out").as_posix()) for t in tasks[:2]] == [
        ("sub/broken.bvh", "sub/broken__elderly.bvh"), ("sub/broken.bvh", "sub/broken__proud.bvh")]  # fmt: skip
    assert len(tasks) == 6 and len({t.seed for t in tasks}) == 6  # one seed per (file, style)
    assert tasks[0].seed == task_seed(7, Path("sub/broken.bvh"), "elderly") != task_seed(8, Path("sub/broken.bvh"),
                                                                                          "elderly")  # fmt: skip
    with pytest.raises(ValueError, match="no motion files"):
        plan(tmp_path / "out", tmp_path / "x", styles, 0)


def test_batch_writes_reports_and_resumes(tmp_path: Path, library: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "out"
    assert _batch(library, out) == 1  # the broken file fails; the others are written
    report = json.loads((out / "batch-report.json").read_text())
    status = {t["input"]: t["status"] for t in report["tasks"]}
    assert status == {"sub/broken.bvh": "error", "sub/old.bvh": "ok", "walk.bvh": "ok"}
    error = next(t["error"] for t in report["tasks"] if t["status"] == "error")
    assert "broken.bvh" in error and "\n" not in error
    assert (out / "walk__elderly.bvh").exists() and (out / "sub" / "old__elderly.bvh").exists()
    sidecar = json.loads((out / "walk__elderly.bvh.json").read_text())
    assert sidecar["options"]["steps"] == 3 and sidecar["options"]["seed"] == task_seed(0, Path("walk.bvh"), "elderly")
    before = (out / "walk__elderly.bvh").stat().st_mtime_ns
    # A second run redoes nothing that is done; other options redo everything.
    assert _batch(library, out) == 1
    again = json.loads((out / "batch-report.json").read_text())
    assert sorted(t["status"] for t in again["tasks"]) == ["error", "skipped", "skipped"]
    assert (out / "walk__elderly.bvh").stat().st_mtime_ns == before
    (library / "sub" / "broken.bvh").unlink()
    assert _batch(library, out, "--guidance", "3") == 0
    third = json.loads((out / "batch-report.json").read_text())
    assert [t["status"] for t in third["tasks"]] == ["ok", "ok"]
    assert "2 written, 0 already done, 0 failed of 2" in capsys.readouterr().err
    assert not list(out.rglob(".*"))  # no temporary files left


def test_batch_refusals_are_one_line(tmp_path: Path, library: Path, capsys: pytest.CaptureFixture) -> None:
    cases = {
        ("--style-preset", "nope"): "unknown style preset 'nope'",
        ("--workers", "0"): "--workers must be at least 1",
        ("--guidance", "-5"): "--guidance",
    }
    for extra, words in cases.items():
        assert main(["batch", "--input", str(library), "--output", str(tmp_path / "o"), "--style-preset",
                     "elderly", *extra]) == 2  # fmt: skip
        message = capsys.readouterr().err.strip()
        assert words in message and message.count("\n") == 0, message
    assert main(["batch", "--input", str(library), "--output", str(library / "o"), "--style-preset", "x"]) == 2
    assert "must not be inside" in capsys.readouterr().err
    assert build_parser().parse_args(["batch", "--input", "a", "--output", "b"]).workers == 1


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["pool", "ray"])
def test_batch_in_worker_processes_and_on_ray_gives_the_same_files(mode: str, tmp_path: Path, library: Path) -> None:
    """Two local worker processes, or two actors on a local Ray started here, write exactly the files that one
    process writes (seeds per file and style, not per worker)."""
    if mode == "ray":
        ray = pytest.importorskip("ray", reason="Ray is not installed (pip install 'mcm-ldm[ray]')")
    (library / "sub" / "broken.bvh").unlink()
    assert _batch(library, tmp_path / "one") == 0
    extra = ("--workers", "2") if mode == "pool" else ("--workers", "2", "--ray", "local", "--threads", "1")
    try:
        assert _batch(library, tmp_path / "two", *extra) == 0
    finally:
        if mode == "ray":
            ray.shutdown()
    for path in sorted((tmp_path / "one").rglob("*.bvh")):
        twin = tmp_path / "two" / path.relative_to(tmp_path / "one")
        assert twin.read_bytes() == path.read_bytes(), path.name
