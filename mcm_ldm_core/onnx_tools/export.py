"""Export a model folder's networks to ONNX graphs whose weights stay in the folder's ``*.safetensors`` files.

Six graphs (opset 17 plus onnxruntime's ``com.microsoft`` operators, traced by the legacy TorchScript exporter from
the modules of :mod:`mcm_ldm_core.onnx_tools.graphs`), one per network call of the transfer pipeline:

======================  ==========================================================  ===================
file                    inputs -> outputs (B = batch, W = ``config.window``)        weights
======================  ==========================================================  ===================
``vae_encoder.onnx``    features (B, W, 263) -> mu, logvar (B, N, L)                ``vae.safetensors``
``vae_decoder.onnx``    z (B, N, L) -> features (B, W, 263)                         ``vae.safetensors``
``style_encoder.onnx``  features (B, W, 263) -> style (B, E)                        ``style.safetensors``
``trajectory_encoder``  trajectory (B, W, 3) -> trajectory_emb (B, D)               ``ldm.safetensors``
``content_encoder``     z_content (B, N, L), t (B,) int64 -> content (B, C, D)      ``ldm.safetensors``
``denoiser.onnx``       z_t, t, content, style, trajectory_emb -> eps (B, N, L)     ``ldm.safetensors``
======================  ==========================================================  ===================

A guidance-distilled model (``denoiser.guidance_input``) has five graphs: its ``denoiser.onnx`` includes the content
encoder (inputs z_t, t, z_content, style, trajectory_emb and ``guidance`` (B,) float32, the guidance scales w; its
``eps`` is the guided noise), since its one pass per step has no guidance halves to share content tokens.

The batch axis is dynamic; the time axis is fixed by the window (64 frames for the shipped model: the learned
positional embeddings have one row per window position), so longer clips are cut into windows by the pipeline.
The content encoder (StyleRemover) gets its own graph because its output depends only on the content latent and
the step, not on the style: the ONNX backend runs it once for both halves of classifier-free guidance.

*Shared initializers*: every weight of a graph is an ONNX external-data tensor whose ``location/offset/length``
point straight into the safetensors file the torch backend reads (safetensors = an 8-byte little-endian header
length, a JSON header, then the raw little-endian tensors), so the ``.onnx`` files hold only the graphs; each graph
records a digest of its safetensors header, and the backend refuses graphs whose weights were re-packed. float16
weights are stored as float16 initializers followed by a ``Cast`` to float32 in the graph: both backends compute
with exactly the same float32 weights. Exporting needs torch and the onnx package; running the graphs needs neither.

The export also writes int8 versions of the sampling graphs (``denoiser_int8.onnx``, ``content_encoder_int8.onnx``;
:mod:`mcm_ldm_core.onnx_tools.int8`), which embed their weights: the ONNX backend's faster ``precision="int8"``.
"""

from __future__ import annotations

import io
import json
import shutil
import struct
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..files import write_atomically
from ..model_files import (
    LDM_WEIGHTS_FILE,
    MODEL_FOLDER_FILES,
    STYLE_WEIGHTS_FILE,
    VAE_WEIGHTS_FILE,
    ModelFolder,
    ModelNotFoundError,
    write_manifest,
)
from ..options import PRECISIONS
from ..runtime.onnx_backend import ONNX_FILES, WEIGHTS_METADATA_KEY, graph_file, safetensors_header_digest
from .int8 import write_int8_graphs

OPSET = 17
_NET_PREFIX = "net."  # the traced modules hold their network as ``self.net``
_SAFETENSORS_DTYPES = {"F32": (np.float32, 1), "F16": (np.float16, 10)}  # safetensors dtype -> (numpy, ONNX enum)


class ExportError(RuntimeError):
    """The export cannot run here (torch or onnx missing) or a graph does not match its weights."""


@dataclass(frozen=True)
class SafetensorsEntry:
    """Where one tensor's bytes are in a safetensors file."""

    dtype: str  # "F16", "F32", ...
    shape: tuple[int, ...]
    offset: int  # from the start of the file, bytes
    length: int  # bytes


def safetensors_index(path: Path) -> dict[str, SafetensorsEntry]:
    """Name -> `SafetensorsEntry` for every tensor of the safetensors file ``path`` (reads only the header)."""
    with path.open("rb") as file:
        (header_length,) = struct.unpack("<Q", file.read(8))
        header = json.loads(file.read(header_length))
    data_start = 8 + header_length
    return {
        name: SafetensorsEntry(
            info["dtype"],
            tuple(info["shape"]),
            data_start + info["data_offsets"][0],
            info["data_offsets"][1] - info["data_offsets"][0],
        )  # fmt: skip
        for name, info in header.items()
        if name != "__metadata__"
    }


def _read_entry(path: Path, entry: SafetensorsEntry) -> np.ndarray:
    dtype = np.dtype(_SAFETENSORS_DTYPES[entry.dtype][0]).newbyteorder("<")
    with path.open("rb") as file:
        file.seek(entry.offset)
        return np.frombuffer(file.read(entry.length), dtype=dtype).reshape(entry.shape).astype(np.float32)


def share_initializers(graph_model, weights_path: Path) -> int:  # graph_model: onnx.ModelProto
    """Point every initializer of ``graph_model`` named like a tensor of ``weights_path`` into that file.

    Initializers are named by the exporter after the wrapped network's parameters (``net.<key>``); each must equal
    its safetensors tensor (checked, as float32). A float16 tensor becomes a float16 external initializer plus a
    ``Cast`` to float32 feeding the original name. Initializers that are not weights (e.g. the timestep
    frequencies) stay inside the graph. Returns how many initializers now live in ``weights_path``.
    """
    import onnx
    from onnx import helper, numpy_helper

    index = safetensors_index(weights_path)
    graph = graph_model.graph
    casts, kept, shared = [], [], 0
    for init in graph.initializer:
        key = init.name[len(_NET_PREFIX) :] if init.name.startswith(_NET_PREFIX) else init.name
        entry = index.get(key)
        if entry is None:
            kept.append(init)
            continue
        if entry.dtype not in _SAFETENSORS_DTYPES:
            raise ExportError(f"{weights_path}: tensor {key} has dtype {entry.dtype} (only F16 and F32 export)")
        value = numpy_helper.to_array(init)
        stored = _read_entry(weights_path, entry)
        if stored.shape != value.shape or not np.array_equal(stored, value.astype(np.float32)):
            raise ExportError(f"{weights_path}: tensor {key} differs from the exported graph's {init.name}")
        onnx_dtype = _SAFETENSORS_DTYPES[entry.dtype][1]
        external_name = init.name if onnx_dtype == onnx.TensorProto.FLOAT else f"{init.name}.{entry.dtype.lower()}"
        external = onnx.TensorProto(name=external_name, data_type=onnx_dtype, dims=list(entry.shape))
        external.data_location = onnx.TensorProto.EXTERNAL
        for k, v in (("location", weights_path.name), ("offset", str(entry.offset)), ("length", str(entry.length))):
            external.external_data.add(key=k, value=v)
        kept.append(external)
        if external_name != init.name:
            casts.append(helper.make_node("Cast", [external_name], [init.name], to=onnx.TensorProto.FLOAT))
        shared += 1
    del graph.initializer[:]
    graph.initializer.extend(kept)
    nodes = casts + list(graph.node)
    del graph.node[:]
    graph.node.extend(nodes)
    return shared


def _example_inputs(folder: ModelFolder, torch) -> dict[str, dict[str, object]]:
    """Graph -> input name -> an example tensor (batch 2), for tracing."""
    cfg = folder.config
    batch, window, tokens, latent = 2, cfg.window, cfg.latent_tokens, cfg.vae.latent_dim
    d_model, embed = cfg.denoiser.d_model, cfg.style.embed_dim
    steps = torch.tensor([999, 0], dtype=torch.int64)
    z_t, style = torch.randn(batch, tokens, latent), torch.randn(batch, embed)
    trajectory_emb = torch.randn(batch, d_model)
    if cfg.denoiser.guidance_input:  # GuidedDenoiserGraph: the graph encodes the content itself
        z_content, guidance = torch.randn(batch, tokens, latent), torch.tensor([2.5, 0.0])
        denoiser = {"z_t": z_t, "t": steps, "z_content": z_content, "style": style, "trajectory_emb": trajectory_emb,
                    "guidance": guidance}  # fmt: skip
    else:
        content = torch.randn(batch, cfg.denoiser.content_tokens, d_model)
        denoiser = {"z_t": z_t, "t": steps, "content": content, "style": style, "trajectory_emb": trajectory_emb}
    return {
        "vae_encoder": {"features": torch.randn(batch, window, cfg.vae.feature_dim)},
        "vae_decoder": {"z": torch.randn(batch, tokens, latent)},
        "style_encoder": {"features": torch.randn(batch, window, cfg.style.feature_dim)},
        "trajectory_encoder": {"trajectory": torch.randn(batch, window, 3)},
        "content_encoder": {"z_content": torch.randn(batch, tokens, latent), "t": steps},
        "denoiser": denoiser,
    }


WEIGHTS_FILES = {
    "vae_encoder": VAE_WEIGHTS_FILE,
    "vae_decoder": VAE_WEIGHTS_FILE,
    "style_encoder": STYLE_WEIGHTS_FILE,
    "trajectory_encoder": LDM_WEIGHTS_FILE,
    "content_encoder": LDM_WEIGHTS_FILE,
    "denoiser": LDM_WEIGHTS_FILE,
}
OUTPUT_NAMES = {
    "vae_encoder": ["mu", "logvar"],
    "vae_decoder": ["features"],
    "style_encoder": ["style"],
    "trajectory_encoder": ["trajectory_emb"],
    "content_encoder": ["content"],
    "denoiser": ["eps"],
}


def _write_checked(graph, path: Path) -> None:  # graph: onnx.ModelProto
    """Write ``graph`` to ``path`` and validate it there (its external weights resolve beside ``path``)."""
    import onnx

    path.write_bytes(graph.SerializeToString())
    onnx.checker.check_model(str(path), full_check=True)


def export_onnx(model: str | Path | None, out_dir: str | Path,
                progress: Callable[[str], None] | None = None) -> list[Path]:  # fmt: skip
    """Export the networks of the model folder ``model`` (None: the shipped model) as ONNX graphs into ``out_dir``.

    ``out_dir`` becomes a complete model folder: when it is not ``model`` itself, the model's files (configuration,
    statistics, presets, weights) are copied there first, since the graphs read their weights from the
    safetensors files beside them. Then the int8 versions of the sampling graphs (:mod:`mcm_ldm_core.onnx_tools.int8`),
    and last the folder's ``MANIFEST.json`` (:func:`~mcm_ldm_core.model_files.write_manifest`). Returns the
    ``.onnx`` files written; ``progress(name)`` is called per graph.
    """
    try:
        import onnx
        import torch
    except ImportError as error:
        raise ExportError(f"ONNX export needs torch and onnx (pip install 'mcm-ldm[train]' onnx): {error}") from None
    from ..runtime.torch_backend import TorchBackend
    from .graphs import CONTRIB_DOMAIN, graph_modules

    folder = ModelFolder.load(model, warn_unverified=False)  # often a training run, which has no manifest
    assert folder.path is not None
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if out_dir.resolve() != folder.path.resolve():
        for name in MODEL_FOLDER_FILES:
            source = folder.path / name
            if not source.is_file():
                raise ModelNotFoundError(f"{source}: missing, cannot copy the model folder")
            write_atomically(out_dir / name, lambda tmp, source=source: shutil.copyfile(source, tmp))
    networks = TorchBackend(folder, device="cpu")
    modules = graph_modules(networks.vae, networks.style, networks.ldm)
    examples = _example_inputs(folder, torch)
    written = []
    for graph_name, module in modules.items():
        if progress is not None:
            progress(graph_name)
        inputs, outputs = examples[graph_name], OUTPUT_NAMES[graph_name]
        buffer = io.BytesIO()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the legacy exporter's deprecation and constant-folding notes
            torch.onnx.export(
                module,
                tuple(inputs.values()),
                buffer,
                dynamo=False,
                opset_version=OPSET,
                input_names=list(inputs),
                output_names=outputs,
                dynamic_axes={name: {0: "batch"} for name in [*inputs, *outputs]},
                do_constant_folding=False,  # keep every weight a named parameter, so it maps into safetensors
                custom_opsets={CONTRIB_DOMAIN: 1},
            )
        graph = onnx.load_from_string(buffer.getvalue())
        graph.producer_name = "mcm-ldm export onnx"
        weights_path = out_dir / WEIGHTS_FILES[graph_name]
        share_initializers(graph, weights_path)
        digest = safetensors_header_digest(weights_path)
        graph.metadata_props.add(key=WEIGHTS_METADATA_KEY, value=f"{weights_path.name}:{digest}")
        path = out_dir / ONNX_FILES[graph_name]
        write_atomically(path, lambda tmp, graph=graph: _write_checked(graph, tmp))
        written.append(path)
    if progress is not None:
        progress("int8 sampling graphs")
    written += write_int8_graphs(out_dir, list(modules))
    for graph_name in set(ONNX_FILES) - set(modules):  # e.g. a content encoder left by an earlier export
        for precision in PRECISIONS:
            (out_dir / graph_file(graph_name, precision)).unlink(missing_ok=True)
    write_manifest(out_dir)  # every change to the folder ends with a new manifest
    return written
