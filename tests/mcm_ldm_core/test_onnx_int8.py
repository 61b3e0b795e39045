"""int8 sampling graphs: what the export writes, the ONNX backend at int8, and the errors around them."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from mcm_ldm_core.commands.cli import EXIT_USER_ERROR, main
from mcm_ldm_core.demo_clip import demo_walk
from mcm_ldm_core.model_files import DEFAULT_MODEL_DIR, ModelFolder, write_manifest
from mcm_ldm_core.pipeline import StyleTransferSession
from mcm_ldm_core.runtime import BackendError, load_backend
from mcm_ldm_core.runtime.onnx_backend import SAMPLING_GRAPHS, WEIGHTS_METADATA_KEY, graph_file, graph_names
from tests.mcm_ldm_core.test_onnx import _live_tiny_model

onnx = pytest.importorskip("onnx", reason="the ONNX export needs the onnx package")

QUANTIZED_OPS = {"DynamicQuantizeMatMul", "MatMulInteger", "MatMulIntegerToFloat", "DynamicQuantizeLinear"}


@pytest.fixture(scope="module")
def tiny_int8(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A live tiny model (a content encoder graph of its own, unlike the shipped student) with its ONNX graphs."""
    folder = _live_tiny_model(tmp_path_factory.mktemp("tiny"))
    assert main(["export", "onnx", "--model", str(folder)]) == 0
    return folder


def _transfer(folder: Path, precision: str) -> np.ndarray:
    session = StyleTransferSession(folder, backend="onnx", precision=precision)
    assert session.backend.precision == precision
    session.prepare(demo_walk(duration_s=3.0), demo_walk(duration_s=2.0)[::-1].copy())
    return session.run(seed=5, steps=10).joints


def test_export_writes_an_int8_graph_of_each_sampling_graph(tiny_int8: Path) -> None:
    sampling = [g for g in graph_names(ModelFolder.load(tiny_int8).config) if g in SAMPLING_GRAPHS]
    assert sorted(sampling) == ["content_encoder", "denoiser"]
    for graph in sampling:
        model = onnx.load(str(tiny_int8 / graph_file(graph, "int8")))
        ops = {node.op_type for node in model.graph.node}
        assert ops & QUANTIZED_OPS and not ops & {"MatMul", "Gemm"}, graph  # every matrix product in integers
        assert all(init.data_location != onnx.TensorProto.EXTERNAL for init in model.graph.initializer)
        float32 = onnx.load(str(tiny_int8 / graph_file(graph, "float32")), load_external_data=False)
        metadata = {p.key: p.value for p in model.metadata_props}
        assert metadata[WEIGHTS_METADATA_KEY] == {p.key: p.value for p in float32.metadata_props}[WEIGHTS_METADATA_KEY]


def test_int8_transfer_is_close_to_float32_but_not_the_same(tiny_int8: Path) -> None:
    float32, int8 = _transfer(tiny_int8, "float32"), _transfer(tiny_int8, "int8")
    assert int8.shape == float32.shape and np.all(np.isfinite(int8))
    difference_m = np.linalg.norm(int8 - float32, axis=-1)
    assert difference_m.max() > 1e-6  # the int8 graphs did run
    assert difference_m.mean() < 0.05


def test_int8_needs_the_onnx_backend_and_its_graphs(tiny_int8: Path, tmp_path: Path) -> None:
    assert load_backend(tiny_int8, precision="int8").name == "onnx"  # auto: int8 means ONNX
    with pytest.raises(BackendError, match="ONNX backend"):
        load_backend(tiny_int8, backend="torch", precision="int8")
    with pytest.raises(BackendError, match="unknown precision"):
        load_backend(tiny_int8, precision="int4")
    folder = tmp_path / "float32_only"
    shutil.copytree(tiny_int8, folder)
    for graph in SAMPLING_GRAPHS:
        (folder / graph_file(graph, "int8")).unlink()
    write_manifest(folder)  # exported without int8 graphs
    assert load_backend(folder, backend="onnx").precision == "float32"
    with pytest.raises(BackendError, match="no int8 graphs"):
        load_backend(folder, precision="int8")


def test_fold_constant_weights_keeps_what_the_graph_computes() -> None:
    ort = pytest.importorskip("onnxruntime")
    from onnx import TensorProto, helper, numpy_helper

    from mcm_ldm_core.onnx_tools.int8 import fold_constant_weights

    weight = np.random.default_rng(0).standard_normal((5, 3)).astype(np.float16)  # (out, in), as torch stores it
    nodes = [helper.make_node("Cast", ["w16"], ["w32"], to=TensorProto.FLOAT),
             helper.make_node("Transpose", ["w32"], ["wt"], perm=[1, 0]),
             helper.make_node("MatMul", ["x", "wt"], ["y"])]  # fmt: skip
    graph = helper.make_graph(nodes, "g", [helper.make_tensor_value_info("x", TensorProto.FLOAT, [2, 3])],
                              [helper.make_tensor_value_info("y", TensorProto.FLOAT, [2, 5])],
                              [numpy_helper.from_array(weight, "w16")])  # fmt: skip
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    x = np.random.default_rng(1).standard_normal((2, 3)).astype(np.float32)

    def run(m) -> np.ndarray:
        return ort.InferenceSession(m.SerializeToString(), providers=["CPUExecutionProvider"]).run(None, {"x": x})[0]

    expected = run(model)
    assert fold_constant_weights(model) == 2
    assert [node.op_type for node in model.graph.node] == ["MatMul"]
    assert [init.name for init in model.graph.initializer] == ["wt"]
    np.testing.assert_array_equal(run(model), expected)


def test_transfer_command_runs_at_int8(tiny_int8: Path, tmp_path: Path, capsys) -> None:
    content = tmp_path / "walk.npy"
    np.save(content, demo_walk(duration_s=2.0))
    args = ["transfer", "--content", str(content), "--style-preset", "elderly", "-o", str(tmp_path / "out.npy"),
            "--model", str(tiny_int8), "--steps", "3", "--precision", "int8", "--threads", "1"]  # fmt: skip
    assert main(args) == 0
    assert "backend: onnx on cpu, 1 threads, int8" in capsys.readouterr().err
    assert main([*args, "--backend", "torch"]) == EXIT_USER_ERROR
    assert capsys.readouterr().err.count("\n") == 1


@pytest.mark.skipif(not (DEFAULT_MODEL_DIR / graph_file("denoiser", "int8")).is_file(), reason="no shipped int8 graph")
def test_shipped_int8_graph_is_current_and_close_to_float32() -> None:
    """The shipped int8 denoiser reads as made from the shipped weights, and moves the joints little (measured on
    100 validation pairs: the same evaluation scores as float32, docs/evaluation.md)."""
    float32, int8 = _transfer(DEFAULT_MODEL_DIR, "float32"), _transfer(DEFAULT_MODEL_DIR, "int8")
    assert np.linalg.norm(int8 - float32, axis=-1).mean() < 0.01


def test_evaluation_adds_an_int8_row_that_runs_on_onnx(tiny_int8: Path) -> None:
    from mcm_ldm_core.evaluation.evaluator import INT8_ROW, Evaluator, full_rows

    assert INT8_ROW in full_rows([], int8=True) and INT8_ROW not in full_rows([])
    evaluator = Evaluator(None, None, None, {"ours": tiny_int8}, backend="torch")  # clips and networks unused here
    int8 = evaluator._session(("ours", INT8_ROW.precision)).backend
    assert (int8.name, int8.precision) == ("onnx", "int8")
    assert evaluator._session(("ours", "float32")).backend.name == "torch"
    assert evaluator.backends() == {"ours int8": "onnx", "ours": "torch"}
