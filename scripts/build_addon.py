"""Build the Blender extension: ``python scripts/build_addon.py --out DIR [--split-platforms]``.

The extension is ``addon/`` (its package root, without benchmarks: ``bench_*.py``), the manifest, and
``./wheels/``: this repository's pure-Python wheel (both packages, the model's weights and ONNX graphs) and
onnxruntime's wheels for every target platform and Python with their pure-Python dependencies; never numpy (Blender
ships it). Downloaded wheels are cached in ``build/extension-wheels/`` (git-ignored). The zip is written by, and
then validated with, Blender's own ``blender_ext.py`` (shipped inside the ``bpy`` wheel, run with this Python).

``--platforms`` / ``--pythons`` narrow the targets (tests build a light linux-x64 / cp311 zip); the defaults build
the real extension.
"""

from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import sys
import tempfile
import tomllib
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parent.parent
MANIFEST = REPO_ROOT / "blender_manifest.toml"
CACHE_DIR = REPO_ROOT / "build" / "extension-wheels"
SETUPTOOLS_BUILD_LIB = REPO_ROOT / "build" / "lib"  # setuptools' copy of the packages (git-ignored, like all of build/)
EXCLUDED_PREFIXES = ("bench_",)  # benchmarks, not part of the extension

ONNXRUNTIME = "onnxruntime==1.32.0"
PURE_DEPENDENCIES = ("flatbuffers", "packaging", "protobuf", "tqdm")  # onnxruntime's and ours, numpy excepted
# Blender platform name -> pip --platform tags (newest first: pip takes the first that has a wheel).
PLATFORMS = {
    "linux-x64": ("manylinux_2_28_x86_64", "manylinux_2_27_x86_64", "manylinux_2_17_x86_64"),
    "windows-x64": ("win_amd64",),
    "macos-arm64": ("macosx_14_0_arm64", "macosx_13_0_arm64", "macosx_11_0_arm64"),
}
PYTHONS = ("3.11", "3.13")  # Blender 4.2-5.0 and 5.1+


class BuildError(RuntimeError):
    """The extension cannot be built (a download, the wheel build or Blender's validation failed)."""


def _run(command: list[str], what: str) -> str:
    done = subprocess.run(command, capture_output=True, text=True)
    if done.returncode != 0:
        tail = (done.stderr or done.stdout).strip().splitlines()[-5:]
        raise BuildError(f"{what} failed: " + " | ".join(tail))
    return done.stdout


def blender_ext_script() -> Path:
    """``blender_ext.py`` from the installed ``bpy`` wheel."""
    import importlib.util

    spec = importlib.util.find_spec("bpy")
    if spec is None or not spec.submodule_search_locations:
        raise BuildError("the bpy module is not installed here: pip install bpy (it ships blender_ext.py)")
    matches = sorted(
        Path(next(iter(spec.submodule_search_locations))).glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py")
    )
    if not matches:
        raise BuildError("blender_ext.py not found inside the installed bpy module")
    return matches[-1]


def own_wheel(out_dir: Path) -> Path:
    """This repository's pure-Python wheel, freshly built: from an emptied ``build/lib``, since setuptools packs
    whatever an earlier build left there (a module since moved or deleted would ship again)."""
    for old in out_dir.glob("mcm_ldm-*.whl"):
        old.unlink()
    shutil.rmtree(SETUPTOOLS_BUILD_LIB, ignore_errors=True)
    _run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(out_dir), str(REPO_ROOT)], "pip wheel")
    (wheel,) = out_dir.glob("mcm_ldm-*-py3-none-any.whl")
    return wheel


def _download(requirement: str, dest: Path, platform_tags: tuple[str, ...], python: str | None) -> list[Path]:
    """Wheels of ``requirement`` (no dependencies) for one platform and Python, from the cache or PyPI."""
    dest.mkdir(parents=True, exist_ok=True)
    name = re.split(r"[=<>!~ ]", requirement)[0].replace("-", "_").lower()
    cached = [p for p in dest.glob("*.whl") if p.name.lower().startswith(name + "-")]
    if cached:
        return cached
    command = [sys.executable, "-m", "pip", "download", "-q", "--no-deps", "--only-binary=:all:", "-d", str(dest)]
    for tag in platform_tags:
        command += ["--platform", tag]
    if python is not None:
        command += ["--python-version", python, "--implementation", "cp"]
    _run(command + [requirement], f"downloading {requirement} for {', '.join(platform_tags)}")
    return [p for p in dest.glob("*.whl") if p.name.lower().startswith(name + "-")]


def third_party_wheels(platforms: list[str], pythons: list[str]) -> list[Path]:
    """onnxruntime for each platform and Python, plus the pure-Python dependencies (cached in `CACHE_DIR`)."""
    wheels: list[Path] = []
    for platform in platforms:
        for python in pythons:
            folder = CACHE_DIR / f"{platform}-cp{python.replace('.', '')}"
            wheels += _download(ONNXRUNTIME, folder, PLATFORMS[platform], python)
    for requirement in PURE_DEPENDENCIES:
        wheels += _download(requirement, CACHE_DIR / "pure", ("any",), None)
    if any(w.name.lower().startswith("numpy-") for w in wheels):
        raise BuildError("numpy must not be bundled (Blender ships it)")
    return wheels


def _manifest_text(wheel_names: list[str], platforms: list[str]) -> str:
    """The manifest with its ``wheels`` and ``platforms`` lists filled in."""
    text = MANIFEST.read_text(encoding="utf-8")
    wheels = ",\n".join(f'  "./wheels/{name}"' for name in sorted(wheel_names))
    listed = ", ".join(f'"{p}"' for p in platforms)
    head, table, tail = text.partition("\n[")  # top-level keys must precede the first table
    return f"{head.rstrip()}\nplatforms = [{listed}]\nwheels = [\n{wheels},\n]\n{table}{tail}"


def stage(folder: Path, wheels: list[Path], platforms: list[str]) -> None:
    """Lay out the extension's source folder: the add-on package, the manifest and ``wheels/``."""
    for source in sorted((REPO_ROOT / "addon").glob("*.py")):
        if not source.name.startswith(EXCLUDED_PREFIXES):
            shutil.copy2(source, folder / source.name)
    (folder / "wheels").mkdir()
    for wheel in wheels:
        shutil.copy2(wheel, folder / "wheels" / wheel.name)
    (folder / "blender_manifest.toml").write_text(_manifest_text([w.name for w in wheels], platforms), "utf-8")


def build(out_dir: Path, *, platforms: list[str], pythons: list[str], split_platforms: bool = False) -> list[Path]:
    """Build (and validate) the extension zip(s) into ``out_dir``; returns their paths."""
    unknown = [p for p in platforms if p not in PLATFORMS]
    if unknown:
        raise BuildError(f"unknown platform(s) {', '.join(unknown)} (use {', '.join(PLATFORMS)})")
    out_dir.mkdir(parents=True, exist_ok=True)
    script = blender_ext_script()
    CACHE_DIR.mkdir(parents=True, exist_ok=True)
    print("building our wheel ...", file=sys.stderr, flush=True)
    wheels = [own_wheel(CACHE_DIR)]
    print(f"fetching onnxruntime for {', '.join(platforms)} / Python {', '.join(pythons)} ...", file=sys.stderr,
          flush=True)  # fmt: skip
    wheels += third_party_wheels(platforms, pythons)
    manifest = tomllib.loads(MANIFEST.read_text(encoding="utf-8"))
    pattern = f"{manifest['id']}-{manifest['version']}*.zip"
    for stale in out_dir.glob(pattern):
        stale.unlink()
    with tempfile.TemporaryDirectory() as temporary:
        source = Path(temporary) / manifest["id"]
        source.mkdir()
        stage(source, wheels, platforms)
        command = [sys.executable, str(script), "build", "--source-dir", str(source), "--output-dir", str(out_dir)]
        print("packing with blender_ext.py ...", file=sys.stderr, flush=True)
        _run(command, "blender_ext.py build")
        if split_platforms:
            _run(command + ["--split-platforms"], "blender_ext.py build --split-platforms")
    built = sorted(out_dir.glob(pattern))
    for archive in built:
        _run([sys.executable, str(script), "validate", str(archive)], f"blender_ext.py validate {archive.name}")
        print(f"wrote {archive} ({archive.stat().st_size / 1e6:.1f} MB, validated)", file=sys.stderr)
    return built


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python scripts/build_addon.py",
                                     description="Build the Blender extension zip.")  # fmt: skip
    parser.add_argument("--out", required=True, type=Path, help="output folder")
    parser.add_argument("--split-platforms", action="store_true", help="one zip per platform")
    parser.add_argument("--platforms", default=",".join(PLATFORMS), help="comma-separated Blender platforms")
    parser.add_argument("--pythons", default=",".join(PYTHONS), help="comma-separated Python versions")
    args = parser.parse_args(argv)
    try:
        build(args.out, platforms=args.platforms.split(","), pythons=args.pythons.split(","),
              split_platforms=args.split_platforms)  # fmt: skip
    except BuildError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
