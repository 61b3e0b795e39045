"""int8 versions of the sampling graphs (``denoiser_int8.onnx``, and ``content_encoder_int8.onnx`` for a model with
a content encoder graph): what the ONNX backend runs with ``precision="int8"``.

This is onnxruntime's dynamic quantization. Every matrix product with a constant weight (MatMul, Gemm) runs in
integers: the weight as int8 with one scale per tensor, the activations as uint8 with a scale and zero point taken
from each call's own range. Everything else (attention, normalisation, embeddings, biases) stays float32. The graph
embeds its weights (3.8 MB for the shipped denoiser), and records the same weights digest as the float32 graph
it was made from, so the backend refuses it once the weights change.

int8 results are not the torch backend's: on the shipped model the joints differ from float32 by 1-2 mm on average
and up to a few centimetres, with the same evaluation scores (docs/evaluation.md). float32 stays the default. The
speed-up (1.6x per sampling step here) was measured on a CPU with AVX-512 VNNI and AMX; other CPUs may gain less.
Needs onnx and onnxruntime's quantization tools (export only).
"""

from __future__ import annotations

import logging
import tempfile
from pathlib import Path

import numpy as np

from ..files import write_atomically
from ..runtime.onnx_backend import SAMPLING_GRAPHS, graph_file


# What stands between a weight and its matrix product in our graphs (Unsqueeze: of a Slice's constant bounds).
FOLDED_OPS = ("Cast", "Transpose", "Slice", "Unsqueeze")


def fold_constant_weights(model) -> int:  # model: onnx.ModelProto
    """Replace every `FOLDED_OPS` node whose inputs are all constant by its result, an initializer of the node's
    output name: the float16 weights' casts to float32, the exporter's transposes of linear weights, the last
    block's slices of the attention's input projection. Quantization only takes a matrix product's weight when it
    is an initializer. ``Constant`` nodes left unread are dropped. Returns how many nodes were folded."""
    import onnx
    from onnx import numpy_helper

    graph = model.graph
    values = {init.name: numpy_helper.to_array(init) for init in graph.initializer}
    for node in graph.node:
        if node.op_type == "Constant" and node.attribute[0].name == "value":
            values[node.output[0]] = numpy_helper.to_array(node.attribute[0].t)
    kept, folded = [], 0
    for node in graph.node:  # topological order: a fold's inputs are folded before it is read
        if node.op_type not in FOLDED_OPS or not all(name in values for name in node.input if name):
            kept.append(node)
            continue
        attributes = {attribute.name: onnx.helper.get_attribute_value(attribute) for attribute in node.attribute}
        value = _fold(node.op_type, [values[name] for name in node.input if name], attributes)
        values[node.output[0]] = value
        graph.initializer.append(numpy_helper.from_array(value, node.output[0]))
        folded += 1
    read = {name for node in kept for name in node.input} | {output.name for output in graph.output}
    kept = [node for node in kept if node.op_type != "Constant" or node.output[0] in read]
    del graph.node[:]
    graph.node.extend(kept)
    initializers = [init for init in graph.initializer if init.name in read]
    del graph.initializer[:]
    graph.initializer.extend(initializers)
    return folded


def _fold(op_type: str, inputs: list[np.ndarray], attributes: dict) -> np.ndarray:
    """The result of one `FOLDED_OPS` node on constant inputs (ONNX semantics, opset 17)."""
    import onnx

    if op_type == "Cast":
        return inputs[0].astype(onnx.helper.tensor_dtype_to_np_dtype(attributes["to"]))
    if op_type == "Transpose":
        return np.ascontiguousarray(np.transpose(inputs[0], attributes.get("perm")))
    if op_type == "Unsqueeze":
        data, axes = inputs
        rank = data.ndim + len(axes)
        return np.expand_dims(data, tuple(sorted(int(a) % rank for a in axes)))
    data, starts, ends = inputs[:3]  # Slice
    axes = inputs[3] if len(inputs) > 3 else np.arange(len(starts))
    steps = inputs[4] if len(inputs) > 4 else np.ones(len(starts), dtype=np.int64)
    index = [slice(None)] * data.ndim
    for axis, start, end, step in zip(axes, starts, ends, steps):
        index[int(axis)] = slice(int(start), int(end), int(step))
    return np.ascontiguousarray(data[tuple(index)])


def int8_graph(path: Path):  # -> onnx.ModelProto
    """The float32 graph at ``path`` (its external weights read from beside it) with its matrix products in int8."""
    import onnx
    from onnxruntime.quantization import QuantType, quantize_dynamic

    model = onnx.load(str(path))
    fold_constant_weights(model)
    with tempfile.TemporaryDirectory() as tmp:
        float32_path, int8_path = Path(tmp) / "float32.onnx", Path(tmp) / "int8.onnx"
        onnx.save(model, str(float32_path))
        logging.disable(logging.WARNING)  # the quantizer's advice to pre-process (shape inference) first
        try:
            quantize_dynamic(float32_path, int8_path, weight_type=QuantType.QInt8,
                             op_types_to_quantize=["MatMul", "Gemm"])  # fmt: skip
        finally:
            logging.disable(logging.NOTSET)
        return onnx.load(str(int8_path))


def write_int8_graphs(folder: Path, graphs: list[str]) -> list[Path]:
    """Write the int8 version of each sampling graph among ``graphs`` (graph names) of the model folder ``folder``,
    after its float32 graph; returns the files written."""
    import onnx

    written = []
    for graph in (name for name in graphs if name in SAMPLING_GRAPHS):
        model = int8_graph(folder / graph_file(graph, "float32"))
        path = folder / graph_file(graph, "int8")

        def write(tmp: Path, model=model) -> None:
            tmp.write_bytes(model.SerializeToString())
            onnx.checker.check_model(str(tmp), full_check=True)

        write_atomically(path, write)
        written.append(path)
    return written
