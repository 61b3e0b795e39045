"""Start-up: choosing the backend does not import torch where no CUDA GPU can be (no NVIDIA driver)."""

from __future__ import annotations

import subprocess
import sys

import pytest

from mcm_ldm_core.runtime.loading import cuda_driver_present


@pytest.mark.skipif(cuda_driver_present(), reason="an NVIDIA driver is installed here: auto may rightly ask torch")
def test_auto_backend_choice_does_not_import_torch_without_a_driver() -> None:
    pytest.importorskip("torch")  # torch installed: the case where importing it would cost seconds
    code = ("import sys; from mcm_ldm_core.runtime import load_backend; backend = load_backend(); "
            "print(backend.name, 'torch' in sys.modules)")  # fmt: skip
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.split() == ["onnx", "False"]
