"""The torch implementation of the `Backend` protocol: MotionVAE, StyleEncoder and MCMLDM from safetensors.

torch is imported only here, so the rest of the package (and the Blender add-on) runs without it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..model_files import (
    LDM_WEIGHTS_FILE,
    STYLE_WEIGHTS_FILE,
    VAE_WEIGHTS_FILE,
    ModelFolder,
    ModelNotFoundError,
)
from .backend import BackendError, check_guidance_argument

try:
    import torch
    from safetensors import SafetensorError
    from safetensors.torch import load_file
except ImportError as error:  # pragma: no cover - depends on the installation
    raise BackendError(f"the torch backend needs torch and safetensors ({error})") from None


def resolve_device(device: str) -> torch.device:
    """``"auto"`` -> CUDA when available, else CPU; ``"cuda"`` without a GPU is a `BackendError`."""
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if device == "cuda" and not torch.cuda.is_available():
        raise BackendError("--device cuda was asked for, but torch sees no CUDA GPU here")
    if device not in ("cpu", "cuda"):
        raise BackendError(f"unknown device {device!r} (use auto, cpu or cuda)")
    return torch.device(device)


def _load_weights(module: torch.nn.Module, path: Path, device: torch.device) -> torch.nn.Module:
    """Load a safetensors state dict into ``module`` (strict), move it to ``device``, eval mode."""
    try:
        state = load_file(str(path), device=str(device))
        module.load_state_dict(state, strict=True)
    except (SafetensorError, OSError, RuntimeError, ValueError) as error:
        first_line = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        raise ModelNotFoundError(f"{path}: unreadable or mismatched weights ({first_line})") from None
    return module.to(device).eval()


class TorchBackend:
    """Runs the three networks of a model folder with torch (``inference_mode``, eval, float32)."""

    name = "torch"
    precision = "float32"

    def __init__(self, model: ModelFolder | str | Path, device: str = "cpu", threads: int | None = None):
        """``threads``: torch's CPU thread count (process-wide, ``torch.set_num_threads``); None keeps it."""
        from ..networks import MCMLDM, MotionVAE, StyleEncoder

        if threads is not None:
            torch.set_num_threads(threads)

        folder = model if isinstance(model, ModelFolder) else ModelFolder.load(model)
        cfg = folder.config
        self.device = resolve_device(device)
        self.vae = _load_weights(MotionVAE(cfg.vae, window=cfg.window), folder.weight_path(VAE_WEIGHTS_FILE),
                                 self.device)  # fmt: skip
        self.style = _load_weights(StyleEncoder(cfg.style, window=cfg.window),
                                   folder.weight_path(STYLE_WEIGHTS_FILE), self.device)  # fmt: skip
        self.ldm = _load_weights(MCMLDM(cfg), folder.weight_path(LDM_WEIGHTS_FILE), self.device)
        self.guidance_input = cfg.denoiser.guidance_input
        self.threads = torch.get_num_threads() if self.device.type == "cpu" else None

    def _tensor(self, array: np.ndarray, dtype: torch.dtype = torch.float32) -> torch.Tensor:
        return torch.as_tensor(np.ascontiguousarray(array), dtype=dtype, device=self.device)

    @staticmethod
    def _numpy(tensor: torch.Tensor) -> np.ndarray:
        return tensor.detach().to("cpu", torch.float32).numpy()

    def encode_motion(self, feats: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        with torch.inference_mode():
            mu, logvar = self.vae.encode(self._tensor(feats))
        return self._numpy(mu), self._numpy(logvar)

    def decode_latent(self, z: np.ndarray) -> np.ndarray:
        with torch.inference_mode():
            return self._numpy(self.vae.decode(self._tensor(z)))

    def embed_style(self, feats: np.ndarray) -> np.ndarray:
        with torch.inference_mode():
            return self._numpy(self.style(self._tensor(feats)))

    def encode_trajectory(self, trajectory: np.ndarray) -> np.ndarray:
        with torch.inference_mode():
            return self._numpy(self.ldm.encode_trajectory(self._tensor(trajectory)))

    def predict_noise(
        self,
        z_t: np.ndarray,
        t: np.ndarray,
        z_content: np.ndarray,
        style: np.ndarray,
        trajectory_emb: np.ndarray,
        guidance: np.ndarray | None = None,
        *,
        shared_halves: bool = False,  # the network runs the whole batch in one pass either way
    ) -> np.ndarray:
        check_guidance_argument(self.guidance_input, guidance)
        with torch.inference_mode():
            eps = self.ldm.predict_noise(
                self._tensor(z_t),
                self._tensor(t, torch.int64),
                self._tensor(z_content),
                self._tensor(style),
                self._tensor(trajectory_emb),
                None if guidance is None else self._tensor(guidance),
            )
        return self._numpy(eps)
