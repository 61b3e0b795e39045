"""Inference runtimes behind one numpy-in, numpy-out `Backend` protocol (onnxruntime or torch)."""

from .backend import BACKENDS, Backend, BackendError, load_backend

__all__ = ["BACKENDS", "Backend", "BackendError", "load_backend"]
