"""Inference runtimes behind one numpy-in, numpy-out `Backend` protocol (onnxruntime or torch).

- :mod:`.backend`: the protocol and `BackendError`, the base both implementations import
- :mod:`.onnx_backend`, :mod:`.torch_backend`: the implementations
- :mod:`.loading`: `load_backend`, which picks one for a model folder
"""

from ..options import BACKENDS
from .backend import Backend, BackendError
from .loading import load_backend

__all__ = ["BACKENDS", "Backend", "BackendError", "load_backend"]
