"""Where the shipped model lives inside the package, and the error when it is absent."""

from __future__ import annotations

from pathlib import Path

MODELS_DIR = Path(__file__).resolve().parent / "models"
DEFAULT_MODEL_DIR = MODELS_DIR / "default"


class ModelNotFoundError(FileNotFoundError):
    """No trained model at the expected place."""


def find_default_model() -> Path:
    """The folder of the model that ships with the package; raises `ModelNotFoundError` when none does."""
    if not (DEFAULT_MODEL_DIR / "config.toml").exists():
        raise ModelNotFoundError(
            "no trained model is bundled with this installation yet "
            f"(expected {DEFAULT_MODEL_DIR}/config.toml); train one with `mcm-ldm train` once it is available"
        )
    return DEFAULT_MODEL_DIR
