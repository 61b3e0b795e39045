"""The shipped model's transfer of the built-in walk against a golden file: refactors must not change results.

The golden file is regenerated only in the commit that ships a retrained model (or changes the result on purpose,
saying so): ``python -m tests.mcm_ldm_core.test_golden``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mcm_ldm_core.demo_clip import demo_walk
from mcm_ldm_core.model_files import ModelFolder
from mcm_ldm_core.pipeline import transfer

GOLDEN = Path(__file__).resolve().parents[1] / "fixtures" / "golden_transfer.npy"
TOLERANCE_M = 1e-4  # 0.1 mm


def golden_transfer() -> np.ndarray:
    """The built-in walk styled by the shipped model's first preset: defaults, seed 0, ONNX on one thread."""
    model = ModelFolder.load(None)
    preset = sorted(model.style_presets)[0]
    return transfer(demo_walk(), preset, model=model, backend="onnx", threads=1, seed=0).joints


def test_the_shipped_transfer_matches_the_golden_file() -> None:
    np.testing.assert_allclose(golden_transfer(), np.load(GOLDEN), atol=TOLERANCE_M)


if __name__ == "__main__":
    np.save(GOLDEN, golden_transfer())
    print(f"wrote {GOLDEN}")
