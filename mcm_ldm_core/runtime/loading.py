"""`load_backend`: the backend (torch or onnxruntime) for a model folder, as ``--backend``, ``--device``,
``--threads`` and ``--precision`` ask, and what ``auto`` needs to know (whether a CUDA GPU can be there).

A backend's module is imported only once it is chosen (the ONNX backend never imports torch), and choosing imports
torch only where an NVIDIA driver is installed.
"""

from __future__ import annotations

import ctypes.util
import sys
from pathlib import Path

from ..model_files import ModelFolder
from ..options import BACKENDS, DEVICES, PRECISIONS, OptionsError, check_threads
from .backend import Backend, BackendError


def cuda_driver_present() -> bool:
    """Whether an NVIDIA driver is installed (so a CUDA GPU can be there), found without importing torch: the
    kernel driver on Linux, ``nvcuda.dll`` on Windows; never on macOS."""
    if sys.platform == "darwin":
        return False
    if sys.platform.startswith("linux"):
        return Path("/proc/driver/nvidia/version").exists() or any(Path("/dev").glob("nvidia[0-9]*"))
    if sys.platform == "win32":
        return ctypes.util.find_library("nvcuda") is not None
    return True  # another platform: let torch say


def _torch_sees_cuda() -> bool:
    """Whether torch imports here and sees a CUDA GPU (False without torch, and without importing torch when no
    NVIDIA driver is installed: importing torch costs seconds)."""
    if not cuda_driver_present():
        return False
    try:
        import torch
    except (ImportError, OSError):  # OSError: a torch build whose CUDA libraries are missing
        return False
    return bool(torch.cuda.is_available())


def load_backend(model: ModelFolder | str | Path | None = None, backend: str = "auto", device: str = "auto",
                 threads: int | None = None, precision: str = "float32") -> Backend:  # fmt: skip
    """The backend for ``model`` (a `ModelFolder`, a model folder path, or None for the shipped model).

    ``backend``: ``"onnx"`` (onnxruntime, CPU only), ``"torch"``, or ``"auto"``: torch on CUDA when torch imports
    and sees a GPU, else ONNX on the CPU when the model folder has ONNX graphs, else torch on the CPU.
    ``device``: ``"auto"``, ``"cpu"`` or ``"cuda"`` (``"cuda"`` means torch). ``threads``: CPU threads (onnxruntime
    intra-op threads, or torch's thread count); None keeps the runtime's default. ``precision``: ``"float32"``, or
    ``"int8"``, which only the ONNX backend runs (``"auto"`` then means ONNX).
    Raises `ModelNotFoundError` for a missing or broken model, `BackendError` when it cannot run here.
    """
    if backend not in BACKENDS:
        raise BackendError(f"unknown backend {backend!r} (use {', '.join(BACKENDS)})")
    if device not in DEVICES:
        raise BackendError(f"unknown device {device!r} (use {', '.join(DEVICES)})")
    try:
        check_threads(threads)
    except OptionsError as error:
        raise BackendError(str(error)) from None
    if precision not in PRECISIONS:
        raise BackendError(f"unknown precision {precision!r} (use {', '.join(PRECISIONS)})")
    folder = model if isinstance(model, ModelFolder) else ModelFolder.load(model)
    if backend == "onnx" and device == "cuda":
        raise BackendError("the ONNX backend runs on the CPU only; use --backend torch for --device cuda")
    if precision == "int8":
        if backend == "torch" or device == "cuda":
            raise BackendError("int8 runs on the ONNX backend (CPU) only; use --precision float32 with torch or cuda")
        backend = "onnx"
    if backend == "auto":
        from .onnx_backend import has_onnx_files

        if device != "cpu" and _torch_sees_cuda():
            backend, device = "torch", "cuda"
        elif device == "cuda":
            raise BackendError("--device cuda was asked for, but torch is not installed or sees no CUDA GPU here")
        elif has_onnx_files(folder):
            backend = "onnx"
        else:
            backend, device = "torch", "cpu"
    if backend == "onnx":
        from .onnx_backend import OnnxBackend

        return OnnxBackend(folder, threads=threads, precision=precision)
    try:
        from .torch_backend import TorchBackend
    except BackendError as error:
        hint = "" if backend == "torch" else " (and this model folder has no ONNX graphs: run `mcm-ldm export onnx`)"
        raise BackendError(f"{error}{hint}") from None
    return TorchBackend(folder, device=device, threads=threads)
