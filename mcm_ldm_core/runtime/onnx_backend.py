"""The onnxruntime implementation of the `Backend` protocol (CPU; numpy and onnxruntime only, never torch).

A model folder runs on this backend once ``mcm-ldm export onnx`` has written its graphs (`ONNX_FILES`) beside the
safetensors weights they read (see :mod:`mcm_ldm_core.onnx_export`). The time axis of every graph is fixed by the
model's window; the batch axis is free.
"""

from __future__ import annotations

import hashlib
import struct
from pathlib import Path

import numpy as np

from ..config import ModelConfig
from ..model_files import ModelFolder, ModelNotFoundError
from .backend import BackendError, check_guidance_argument

ONNX_FILES = {
    "vae_encoder": "vae_encoder.onnx",
    "vae_decoder": "vae_decoder.onnx",
    "style_encoder": "style_encoder.onnx",
    "trajectory_encoder": "trajectory_encoder.onnx",
    "content_encoder": "content_encoder.onnx",
    "denoiser": "denoiser.onnx",
}


WEIGHTS_METADATA_KEY = "mcm_ldm.weights"  # graph metadata: "<safetensors file>:<sha256 of its header>"


def safetensors_header_digest(path: Path) -> str:
    """SHA-256 of a safetensors file's header (names, dtypes, shapes and byte offsets of every tensor)."""
    with path.open("rb") as file:
        (length,) = struct.unpack("<Q", file.read(8))
        return hashlib.sha256(file.read(length)).hexdigest()


def graph_names(config: ModelConfig) -> list[str]:
    """The graphs of a model (keys of `ONNX_FILES`): all six, except for a guidance-input model, whose one pass per
    step has no guidance halves to share a content encoding between: its denoiser graph includes the content
    encoder (one call per step instead of two)."""
    return [name for name in ONNX_FILES if not (config.denoiser.guidance_input and name == "content_encoder")]


def has_onnx_files(folder: ModelFolder) -> bool:
    """Whether ``folder`` holds every exported graph of its model."""
    return folder.path is not None and all(
        (folder.path / ONNX_FILES[name]).is_file() for name in graph_names(folder.config)
    )


def session_options(threads: int | None):  # -> onnxruntime.SessionOptions
    """Full graph optimisation, sequential execution, ``threads`` intra-op threads (None: onnxruntime's default,
    one per physical core), and no spin-waiting between kernels: spinning threads burn the cores that Blender, other
    processes or the next call need (measured on a loaded 2-core machine: 2x slower per call with spinning)."""
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    options.inter_op_num_threads = 1
    options.add_session_config_entry("session.intra_op.allow_spinning", "0")
    if threads is not None:
        options.intra_op_num_threads = threads
    options.log_severity_level = 3  # errors only: no notes about unused initializers
    return options


class OnnxBackend:
    """Runs a model folder's exported graphs with onnxruntime on the CPU."""

    name = "onnx"
    device = "cpu"

    def __init__(self, model: ModelFolder | str | Path, threads: int | None = None):
        try:
            import onnxruntime as ort
        except ImportError as error:  # pragma: no cover - a dependency of the package
            raise BackendError(f"the ONNX backend needs onnxruntime ({error})") from None
        if threads is not None and threads < 1:
            raise BackendError(f"threads must be at least 1, got {threads}")
        folder = model if isinstance(model, ModelFolder) else ModelFolder.load(model)
        if not has_onnx_files(folder):
            raise BackendError(
                f"the model at {folder.path} has no ONNX graphs; write them with "
                f"`mcm-ldm export onnx --model {folder.path}`, or use --backend torch"
            )
        assert folder.path is not None
        options = session_options(threads)
        self.guidance_input = folder.config.denoiser.guidance_input
        self._sessions = {}
        for graph in graph_names(folder.config):
            path = folder.path / ONNX_FILES[graph]
            try:
                self._sessions[graph] = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
            except Exception as error:  # onnxruntime raises its own exception types for broken graphs or weights
                first_line = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
                raise ModelNotFoundError(f"{path}: unreadable ONNX graph or weights ({first_line})") from None
            _check_weights(self._sessions[graph], path)

    def _run(self, graph: str, **inputs: np.ndarray) -> list[np.ndarray]:
        return self._sessions[graph].run(None, inputs)

    def encode_motion(self, feats: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        mu, logvar = self._run("vae_encoder", features=_float32(feats))
        return mu, logvar

    def decode_latent(self, z: np.ndarray) -> np.ndarray:
        return self._run("vae_decoder", z=_float32(z))[0]

    def embed_style(self, feats: np.ndarray) -> np.ndarray:
        return self._run("style_encoder", features=_float32(feats))[0]

    def encode_trajectory(self, trajectory: np.ndarray) -> np.ndarray:
        return self._run("trajectory_encoder", trajectory=_float32(trajectory))[0]

    def content_tokens(self, z_content: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Content tokens (B, C, D) of z_content (B, N, L) at steps t (B,); a batch made of two equal halves (both
        halves of classifier-free guidance) is encoded once."""
        z_content, t = _float32(z_content), np.ascontiguousarray(t, dtype=np.int64)
        half = len(z_content) // 2
        if (
            len(z_content) % 2 == 0
            and np.array_equal(z_content[:half], z_content[half:])
            and np.array_equal(t[:half], t[half:])
        ):
            tokens = self._run("content_encoder", z_content=z_content[:half], t=t[:half])[0]
            return np.concatenate([tokens, tokens])
        return self._run("content_encoder", z_content=z_content, t=t)[0]

    def predict_noise(
        self,
        z_t: np.ndarray,
        t: np.ndarray,
        z_content: np.ndarray,
        style: np.ndarray,
        trajectory_emb: np.ndarray,
        guidance: np.ndarray | None = None,
    ) -> np.ndarray:
        check_guidance_argument(self.guidance_input, guidance)
        t = np.ascontiguousarray(t, dtype=np.int64)
        inputs = {"z_t": _float32(z_t), "t": t, "style": _float32(style), "trajectory_emb": _float32(trajectory_emb)}
        if guidance is None:
            inputs["content"] = self.content_tokens(z_content, t)
        else:  # the guided denoiser graph encodes the content itself
            inputs.update(z_content=_float32(z_content), guidance=_float32(guidance))
        return self._run("denoiser", **inputs)[0]


def _check_weights(session, path: Path) -> None:  # session: onnxruntime.InferenceSession
    """`BackendError` unless the safetensors file that graph ``path`` reads is the one it was exported against (the
    graph points at byte offsets inside it: re-packed weights would be read as garbage)."""
    reference = session.get_modelmeta().custom_metadata_map.get(WEIGHTS_METADATA_KEY, "")
    file_name, _, digest = reference.partition(":")
    weights = path.parent / file_name
    if not file_name or not weights.is_file() or safetensors_header_digest(weights) != digest:
        raise BackendError(
            f"{path} was exported for other weights than {weights.name} holds now; re-export the graphs with "
            f"`mcm-ldm export onnx --model {path.parent}`, or use --backend torch"
        )


def _float32(array: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(array, dtype=np.float32)
