"""The wheel: pure Python, both packages with their data files, and the console script."""

from __future__ import annotations

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("retarget", "mcm_ldm_core")


def source_modules() -> set[str]:
    """Every module of the packages in this checkout, as wheel paths (``mcm_ldm_core/commands/cli.py``)."""
    return {
        path.relative_to(REPO_ROOT).as_posix()
        for package in PACKAGES
        for path in (REPO_ROOT / package).rglob("*.py")
        if "__pycache__" not in path.parts
    }


def test_wheel_is_pure_python_with_presets_and_entry_point(tmp_path: Path) -> None:
    shutil.rmtree(REPO_ROOT / "build" / "lib", ignore_errors=True)  # as scripts/build_addon.py: no stale module
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(tmp_path), str(REPO_ROOT)],
                   check=True, timeout=300, capture_output=True)  # fmt: skip
    (wheel,) = tmp_path.glob("*.whl")
    assert wheel.name.endswith("-py3-none-any.whl")
    with zipfile.ZipFile(wheel) as archive:
        names = set(archive.namelist())
        entry_points = next(archive.read(n).decode() for n in names if n.endswith("entry_points.txt"))
    presets = {Path(n).stem for n in names if n.startswith("retarget/presets/")}
    assert {"bandai_namco", "cmu", "mixamo", "rigify", "unreal_mannequin", "smpl_addon", "rokoko"} <= presets
    assert {"retarget/smpl_clip.py", "mcm_ldm_core/commands/cli.py", "mcm_ldm_core/onnx_tools/export.py"} <= names
    assert {n for n in names if n.endswith(".py")} == source_modules()  # every subpackage, nothing else
    assert not any(n.startswith(("tests/", "addon/")) for n in names)
    assert "mcm-ldm = mcm_ldm_core.commands.cli:main" in entry_points
