"""Inference runtimes behind one numpy-in, numpy-out `Backend` protocol (torch now; onnxruntime later)."""

from .backend import Backend, BackendError, load_backend

__all__ = ["Backend", "BackendError", "load_backend"]
