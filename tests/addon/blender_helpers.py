"""Run a scenario of ``scenarios.py`` in its own process under a real ``bpy`` module.

Blender 5.0 is the ``bpy`` wheel of the test set-up (``constraints.txt``); 4.2 LTS and 4.5 run in cached venvs
created on first use under ``~/.cache/mcm-ldm/bpy/<version>`` (``pip install bpy==<version>``; PyPI must be
reachable the first time). Every process is guarded by a timeout, and the scenario leaves through ``os._exit``
(bpy 4.5 can hang at interpreter exit).
"""

from __future__ import annotations

import json
import os
import subprocess
import venv
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
REPO_ROOT = HERE.parent.parent
SCENARIOS = HERE / "scenarios.py"
VENV_ROOT = Path.home() / ".cache" / "mcm-ldm" / "bpy"
SCENARIO_TIMEOUT_S = 600
OLDER_BLENDERS = {"4.2": "4.2.23", "4.5": "4.5.15"}


def run_scenario(python: str | Path, name: str, *args: str | Path, tmp_path: Path, env: dict | None = None,
                 script: Path = SCENARIOS) -> dict:  # fmt: skip
    """Run one scenario of ``script`` in a fresh process; returns what it wrote (fails the test on an exception or a
    hang)."""
    out = tmp_path / f"{name}.json"
    environment = {**os.environ, "OMP_NUM_THREADS": "1", "BLENDER_USER_RESOURCES": str(tmp_path / "blender-user")}
    environment.update(env or {})
    try:
        done = subprocess.run([str(python), str(script), name, str(out), *map(str, args)], cwd=tmp_path,
                              env=environment, capture_output=True, text=True, timeout=SCENARIO_TIMEOUT_S)  # fmt: skip
    except subprocess.TimeoutExpired as expired:
        pytest.fail(f"scenario {name} did not finish within {SCENARIO_TIMEOUT_S} s: {(expired.stderr or '')[-2000:]}")
    if not out.exists():
        pytest.fail(f"scenario {name} wrote nothing (exit {done.returncode}): {done.stderr[-3000:]}")
    result = json.loads(out.read_text(encoding="utf-8"))
    assert "exception" not in result, result["exception"]
    result["_stderr"] = done.stderr
    return result


def older_blender_python(version: str) -> Path:
    """A cached venv's Python with ``bpy==OLDER_BLENDERS[version]`` (created on first use; skips without PyPI)."""
    full = OLDER_BLENDERS[version]
    folder = VENV_ROOT / full
    python = folder / "bin" / "python"
    if not (folder / ".complete").exists():
        venv.create(folder, with_pip=True, clear=True)
        done = subprocess.run([str(python), "-m", "pip", "install", "-q", f"bpy=={full}", "numpy<2", "onnxruntime",
                               "tqdm"], capture_output=True, text=True, timeout=1800)  # fmt: skip
        if done.returncode != 0:
            pytest.skip(f"could not install bpy=={full}: {done.stderr.strip().splitlines()[-1:]}")
        (folder / ".complete").touch()
    return python
