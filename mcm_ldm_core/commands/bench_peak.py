"""How close the sampling loop runs to this machine's limit (``mcm-ldm bench``).

The limit: the matrix-product rate onnxruntime reaches on one large GEMM on the same threads (float32, and int8
through onnxruntime's dynamic quantization), measured in the same run. The work: the floating-point operations of
one sampling step, counted from the sampling graphs' shapes (2 x output elements x inner dimension of every MatMul
and Gemm, with the shapes onnxruntime reports when it runs the graph on the step's batch). The int8 peak needs the
``onnx`` package (the train/test extras); without it the bench leaves these figures out.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np

from ..model_files import ModelFolder
from ..runtime.onnx_backend import SAMPLING_GRAPHS, graph_file, session_options

PEAK_SIZE = 1024  # M = N = K of the measured GEMM
PEAK_REPEATS = 10  # the best of this many products
# The matrix products as onnxruntime runs them (after its fusions); the products inside its fused attention
# (a few MFLOP over 16-28 tokens, against hundreds in the projections) are left out.
PRODUCT_OPS = ("MatMul", "Gemm", "FusedMatMul", "MatMulInteger", "MatMulIntegerToFloat", "DynamicQuantizeMatMul")


def step_gflop(model: ModelFolder, rows: int, precision: str = "float32") -> float:
    """GFLOP of one sampling step on ``rows`` denoiser rows (windows x guidance halves): the matrix products of
    every sampling graph the model has, with the shapes onnxruntime reports for them when run on that batch (its
    node profile), 2 x output elements x inner dimension each."""
    import json
    import tempfile

    import onnxruntime as ort

    assert model.path is not None
    total = 0.0
    for graph in SAMPLING_GRAPHS:
        path = Path(model.path) / graph_file(graph, precision)
        if not path.exists():
            continue  # a guidance-distilled model's denoiser graph holds its content encoder
        with tempfile.TemporaryDirectory() as tmp:
            options = ort.SessionOptions()
            options.enable_profiling = True
            options.profile_file_prefix = str(Path(tmp) / "profile")
            session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
            session.run(None, {i.name: _example_input(i, rows) for i in session.get_inputs()})
            events = json.loads(Path(session.end_profiling()).read_text())
        for event in events:
            args = event.get("args", {})
            if event.get("cat") != "Node" or args.get("op_name") not in PRODUCT_OPS:
                continue
            a = next(iter(args["input_type_shape"][0].values()))
            out = next(iter(args["output_type_shape"][0].values()))
            total += 2.0 * float(np.prod(out)) * a[-1]
    return total / 1e9


def _example_input(spec, rows: int) -> np.ndarray:  # spec: onnxruntime.NodeArg
    """An input of the graph's shape with the free (batch) axis set to ``rows``."""
    shape = [dim if isinstance(dim, int) else rows for dim in spec.shape]
    if spec.type == "tensor(int64)":
        return np.full(shape, 500, dtype=np.int64)  # a timestep
    return np.random.default_rng(0).standard_normal(shape).astype(np.float32)


def gemm_peak_gflops(threads: int, precision: str = "float32") -> float:
    """The best GFLOPS of onnxruntime on a ``PEAK_SIZE`` cube matrix product with ``threads`` intra-op threads
    (``int8``: the product quantized as the int8 sampling graphs are, dynamic uint8 activations, int8 weights)."""
    import onnx
    import onnxruntime as ort
    from onnx import TensorProto, helper, numpy_helper

    size = PEAK_SIZE
    weights = np.random.default_rng(0).standard_normal((size, size)).astype(np.float32)
    graph = helper.make_graph(
        [helper.make_node("MatMul", ["a", "b"], ["y"])], "peak",
        [helper.make_tensor_value_info("a", TensorProto.FLOAT, [size, size])],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, [size, size])],
        initializer=[numpy_helper.from_array(weights, "b")],
    )  # fmt: skip
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    data = model.SerializeToString()
    if precision == "int8":
        import tempfile

        from onnxruntime.quantization import QuantType, quantize_dynamic

        with tempfile.TemporaryDirectory() as tmp:
            source, target = Path(tmp) / "peak.onnx", Path(tmp) / "peak_int8.onnx"
            onnx.save(model, str(source))
            logging.disable(logging.WARNING)  # its advice to pre-process a real model does not apply to one product
            try:
                quantize_dynamic(str(source), str(target), weight_type=QuantType.QInt8)
            finally:
                logging.disable(logging.NOTSET)
            data = target.read_bytes()
    session = ort.InferenceSession(data, session_options(threads, spin=True), providers=["CPUExecutionProvider"])
    a = np.random.default_rng(1).standard_normal((size, size)).astype(np.float32)
    session.run(None, {"a": a})
    best = float("inf")
    for _ in range(PEAK_REPEATS):
        begin = time.perf_counter()
        session.run(None, {"a": a})
        best = min(best, time.perf_counter() - begin)
    return 2.0 * size**3 / best / 1e9
