"""The onnxruntime implementation of the `Backend` protocol (CPU; numpy and onnxruntime only, never torch).

A model folder runs on this backend once ``mcm-ldm export onnx`` has written its graphs (`ONNX_FILES`) beside the
safetensors weights they read (see :mod:`mcm_ldm_core.onnx_tools.export`). The time axis of every graph is fixed by
the model's window; the batch axis is free.
"""

from __future__ import annotations

import hashlib
import struct
from pathlib import Path

import numpy as np

from ..config import ModelConfig
from ..cpu_load import idle_cores
from ..model_files import ModelFolder, ModelNotFoundError
from ..options import PRECISIONS
from .backend import BackendError, check_guidance_argument

ONNX_FILES = {
    "vae_encoder": "vae_encoder.onnx",
    "vae_decoder": "vae_decoder.onnx",
    "style_encoder": "style_encoder.onnx",
    "trajectory_encoder": "trajectory_encoder.onnx",
    "content_encoder": "content_encoder.onnx",
    "denoiser": "denoiser.onnx",
}


SAMPLING_GRAPHS = ("content_encoder", "denoiser")  # the graphs run at every sampling step
# The most rows one graph call takes: larger batches (a long clip's windows, many pairs) run in chunks of this
# many. onnxruntime keeps the memory of its largest call (a 10-minute clip's 250 windows at once: about 600 MB).
MAX_BATCH_ROWS = 64
# Precisions (options.PRECISIONS): float32, every graph as exported (agrees with the torch backend); int8, the
# sampling graphs' matrix products in integers (mcm_ldm_core.onnx_tools.int8: faster, not the torch backend's
# numbers).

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


def graph_file(graph: str, precision: str) -> str:
    """The file name of ``graph`` (a key of `ONNX_FILES`) at ``precision``: ``<graph>_int8.onnx`` for a sampling
    graph at int8, else the float32 graph's."""
    name = ONNX_FILES[graph]
    return name.replace(".onnx", "_int8.onnx") if precision == "int8" and graph in SAMPLING_GRAPHS else name


def has_onnx_files(folder: ModelFolder, precision: str = "float32") -> bool:
    """Whether ``folder`` holds every exported graph of its model at ``precision``."""
    return folder.path is not None and all(
        (folder.path / graph_file(name, precision)).is_file() for name in graph_names(folder.config)
    )


# Thread plan (measured on the 2-core development machine, the student's denoiser, 4 windows per call):
# 2 threads spinning between kernels 2.5 ms per call, 1 thread 3.8 ms, 2 threads without spinning 4.1 ms; with one
# core busy elsewhere, 2 spinning threads take 7.8 ms and 1 thread 3.7 ms. So: spin with as many threads as there
# are idle cores, else one thread.
IDLE_CORE_MARGIN = 0.5  # a core counts as idle when at least half of it is (the sample is coarse: 10 ms ticks)
MAX_AUTO_THREADS = 4  # the networks' matrices are small: more threads mostly add synchronisation (not measured > 2)


def thread_plan(threads: int | None) -> tuple[int, bool]:
    """(intra-op threads, spin-wait between kernels): ``threads`` or, for None, one per idle core (at most
    ``MAX_AUTO_THREADS``, at least one); several threads spin only while that many cores are idle."""
    idle = idle_cores()
    if threads is None:
        threads = max(1, min(MAX_AUTO_THREADS, int(idle + IDLE_CORE_MARGIN)))
    return threads, threads > 1 and idle + IDLE_CORE_MARGIN >= threads


def session_options(threads: int, spin: bool):  # -> onnxruntime.SessionOptions
    """Extended graph optimisation, sequential execution, ``threads`` intra-op threads, spinning between kernels or
    not (see :func:`thread_plan`).

    Extended, not all: the layout optimisations that "all" adds cost a session 10-14 ms of creation per graph on the
    2-core CPU (the four graphs run once per transfer: 80 ms against 36) and gain nothing at these sizes (the
    denoiser's step 6.8 ms extended, 8.1 all; the encoders and decoder within a millisecond either way)."""
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_EXTENDED
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    options.inter_op_num_threads = 1
    options.intra_op_num_threads = threads
    options.add_session_config_entry("session.intra_op.allow_spinning", "1" if spin else "0")
    options.log_severity_level = 3  # errors only: no notes about unused initializers
    return options


class OnnxBackend:
    """Runs a model folder's exported graphs with onnxruntime on the CPU."""

    name = "onnx"
    device = "cpu"

    def __init__(self, model: ModelFolder | str | Path, threads: int | None = None, precision: str = "float32"):
        """``precision``: one of `PRECISIONS` (float32 by default)."""
        try:
            import onnxruntime as ort
        except ImportError as error:  # pragma: no cover - a dependency of the package
            raise BackendError(f"the ONNX backend needs onnxruntime ({error})") from None
        if threads is not None and threads < 1:
            raise BackendError(f"threads must be at least 1, got {threads}")
        if precision not in PRECISIONS:
            raise BackendError(f"unknown precision {precision!r} (use {', '.join(PRECISIONS)})")
        folder = model if isinstance(model, ModelFolder) else ModelFolder.load(model)
        if not has_onnx_files(folder):
            raise BackendError(
                f"the model at {folder.path} has no ONNX graphs; write them with "
                f"`mcm-ldm export onnx --model {folder.path}`, or use --backend torch"
            )
        if not has_onnx_files(folder, precision):
            raise BackendError(
                f"the model at {folder.path} has no {precision} graphs; write them with "
                f"`mcm-ldm export onnx --model {folder.path}`, or use --precision float32"
            )
        self.precision = precision
        assert folder.path is not None
        self.threads, spin = thread_plan(threads)
        # Only the graphs called back to back in the sampling loop spin: a spinning pool left behind by the
        # encoders or the decoder would compete with the numpy work that follows them.
        looped = session_options(self.threads, spin)
        once = session_options(self.threads, False)
        self.guidance_input = folder.config.denoiser.guidance_input
        self._sessions = {}
        for graph in graph_names(folder.config):
            path = folder.path / graph_file(graph, precision)
            options = looped if graph in SAMPLING_GRAPHS else once
            # Folding the float16 -> float32 weight casts into constants is most of a session's creation time
            # (about 75 of 120 ms for the five graphs on the 2-core CPU). It pays for the sampling graphs, run at
            # every step; a graph run once per transfer casts its weights as it runs (the same numbers, no slower).
            not_folded = [] if graph in SAMPLING_GRAPHS else ["ConstantFolding"]
            try:
                self._sessions[graph] = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"],
                                                             disabled_optimizers=not_folded)
            except Exception as error:  # onnxruntime raises its own exception types for broken graphs or weights
                first_line = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
                raise ModelNotFoundError(f"{path}: unreadable ONNX graph or weights ({first_line})") from None
            _check_weights(self._sessions[graph], path)

    def _run(self, graph: str, **inputs: np.ndarray) -> list[np.ndarray]:
        """Run a graph; batches over `MAX_BATCH_ROWS` rows run in chunks of that many (every input and output is
        batch-first and rows are computed independently, so the result is the same), which bounds the memory
        onnxruntime keeps for a long clip's hundreds of windows."""
        rows = len(next(iter(inputs.values())))
        if rows <= MAX_BATCH_ROWS:
            return self._sessions[graph].run(None, inputs)
        chunks = [self._sessions[graph].run(None, {name: value[start : start + MAX_BATCH_ROWS]
                                                   for name, value in inputs.items()})
                  for start in range(0, rows, MAX_BATCH_ROWS)]  # fmt: skip
        return [np.concatenate(parts) for parts in zip(*chunks)]

    def encode_motion(self, feats: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        mu, logvar = self._run("vae_encoder", features=_float32(feats))
        return mu, logvar

    def decode_latent(self, z: np.ndarray) -> np.ndarray:
        return self._run("vae_decoder", z=_float32(z))[0]

    def embed_style(self, feats: np.ndarray) -> np.ndarray:
        return self._run("style_encoder", features=_float32(feats))[0]

    def encode_trajectory(self, trajectory: np.ndarray) -> np.ndarray:
        return self._run("trajectory_encoder", trajectory=_float32(trajectory))[0]

    def content_tokens(self, z_content: np.ndarray, t: np.ndarray, shared_halves: bool = False) -> np.ndarray:
        """Content tokens (B, C, D) of z_content (B, N, L) at steps t (B,); with ``shared_halves`` (the two halves
        of classifier-free guidance, `Backend.predict_noise`) the first half is encoded and used for both."""
        z_content, t = _float32(z_content), np.ascontiguousarray(t, dtype=np.int64)
        if shared_halves:
            half = len(z_content) // 2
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
        *,
        shared_halves: bool = False,
    ) -> np.ndarray:
        check_guidance_argument(self.guidance_input, guidance)
        t = np.ascontiguousarray(t, dtype=np.int64)
        inputs = {"z_t": _float32(z_t), "t": t, "style": _float32(style), "trajectory_emb": _float32(trajectory_emb)}
        if guidance is None:
            inputs["content"] = self.content_tokens(z_content, t, shared_halves)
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
