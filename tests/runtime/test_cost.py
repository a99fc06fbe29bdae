"""The limits' arithmetic (posevox.runtime.cost): a graph's FLOPs counted from its shapes, at
any batch; the machine's rates are positive numbers (measured by bench/latency.py, not here)."""

from __future__ import annotations

import numpy as np
import pytest

from posevox.errors import RunError


def _model():  # type: ignore[no-untyped-def]
    onnx = pytest.importorskip("onnx")
    from onnx import TensorProto, helper, numpy_helper

    w = numpy_helper.from_array(np.ones((6, 2, 3, 3), np.float32), "W")  # 2 -> 6, 3 x 3
    g = numpy_helper.from_array(np.ones((6 * 5 * 7, 4), np.float32), "G")
    m = numpy_helper.from_array(np.ones((4, 3), np.float32), "M")
    shape = numpy_helper.from_array(np.array([-1, 6 * 5 * 7], np.int64), "S")
    nodes = [
        helper.make_node("Conv", ["x", "W"], ["c"], pads=[1, 1, 1, 1]),  # (B, 6, 5, 7)
        helper.make_node("Reshape", ["c", "S"], ["f"]),
        helper.make_node("Gemm", ["f", "G"], ["h"]),  # (B, 4)
        helper.make_node("MatMul", ["h", "M"], ["y"]),  # (B, 3)
    ]
    graph = helper.make_graph(
        nodes, "t", [helper.make_tensor_value_info("x", TensorProto.FLOAT, ["batch", 2, 5, 7])],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, ["batch", 3])], [w, g, m, shape])
    return onnx, helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])


def test_graph_flops_counts_convs_and_products(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from posevox.runtime.cost import graph_flops

    onnx, model = _model()
    conv = 2 * (6 * 5 * 7) * (2 * 9)
    gemm = 2 * 4 * (6 * 5 * 7)
    mm = 2 * 3 * 4
    one = graph_flops(model)
    assert one == {"total": conv + gemm + mm, "Conv": conv, "Gemm": gemm, "MatMul": mm}
    assert graph_flops(model, batch=3)["total"] == 3 * one["total"]
    path = tmp_path / "t.onnx"
    onnx.save(model, str(path))
    assert graph_flops(path) == one
    (tmp_path / "bad.onnx").write_bytes(b"not a graph")
    with pytest.raises(RunError, match=r"bad\.onnx"):
        graph_flops(tmp_path / "bad.onnx")


def test_the_rates_are_measured() -> None:
    pytest.importorskip("onnxruntime")
    from posevox.runtime.cost import measure_bandwidth, measure_conv_gflops

    bw = measure_bandwidth(mib=8, repeats=2)
    assert bw["best_gb_s"] >= bw["median_gb_s"] > 0
    for int8 in (False, True):
        r = measure_conv_gflops(c=16, hw=16, repeats=2, int8=int8)
        assert r["best_gflop_s"] >= r["median_gflop_s"] > 0


def test_graph_flops_runs_a_graph_that_shape_inference_cannot_follow() -> None:
    """A Conv behind a reshape to -1 of a tensor whose size depends on computed pads: the
    shapes come from one ONNX Runtime run on zeros, the count is the same."""
    pytest.importorskip("onnx")
    pytest.importorskip("onnxruntime")
    from onnx import TensorProto, helper, numpy_helper

    from posevox.runtime.cost import graph_flops

    w = numpy_helper.from_array(np.ones((6, 4, 3, 3), np.float32), "W")  # 4 -> 6, 3 x 3
    one = numpy_helper.from_array(np.array([1], np.int64), "one")
    shape = numpy_helper.from_array(np.array([-1, 4, 5, 7], np.int64), "S")
    nodes = [
        # the pads (0, 2, 0, 0, 0, 2, 0, 0) computed from the input's shape: channels 2 -> 6
        helper.make_node("Shape", ["x"], ["xs"]),
        helper.make_node("Gather", ["xs", "one"], ["c"], axis=0),  # [2]
        helper.make_node("Mul", ["c", "one"], ["p"]),
        helper.make_node("Sub", ["p", "one"], ["q"]),  # [1]
        helper.make_node("Add", ["q", "q"], ["r"]),  # [2]
        helper.make_node("Concat", ["q", "r", "q", "q", "q", "r", "q", "q"], ["pads0"], axis=0),
        helper.make_node("Sub", ["pads0", "one"], ["pads"]),  # [0, 1, 0, 0, 0, 1, 0, 0]
        helper.make_node("Pad", ["x", "pads"], ["xp"]),  # (B, 4, 5, 7)
        helper.make_node("Reshape", ["xp", "S"], ["xr"]),
        helper.make_node("Conv", ["xr", "W"], ["y"], pads=[1, 1, 1, 1]),  # (B, 6, 5, 7)
    ]
    graph = helper.make_graph(
        nodes, "t", [helper.make_tensor_value_info("x", TensorProto.FLOAT, ["batch", 2, 5, 7])],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, None)], [w, one, shape])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    conv = 2 * (6 * 5 * 7) * (4 * 9)
    assert graph_flops(model) == {"total": conv, "Conv": conv}
    assert graph_flops(model, batch=2)["total"] == 2 * conv


def test_a_graph_neither_inferred_nor_runnable_is_named_in_one_line() -> None:
    pytest.importorskip("onnx")
    pytest.importorskip("onnxruntime")
    from onnx import TensorProto, helper, numpy_helper

    from posevox.runtime.cost import graph_flops

    w = numpy_helper.from_array(np.ones((6, 5, 3, 3), np.float32), "W")
    one = numpy_helper.from_array(np.array([1], np.int64), "one")
    shape = numpy_helper.from_array(np.array([-1, 5, 5, 7], np.int64), "S")  # 2 x 5 x 7 won't
    nodes = [
        helper.make_node("Shape", ["x"], ["xs"]),
        helper.make_node("Gather", ["xs", "one"], ["c"], axis=0),
        helper.make_node("Sub", ["c", "c"], ["z"]),
        helper.make_node("Concat", ["z"] * 8, ["pads"], axis=0),
        helper.make_node("Pad", ["x", "pads"], ["xp"]),
        helper.make_node("Reshape", ["xp", "S"], ["xr"]),
        helper.make_node("Conv", ["xr", "W"], ["y"], pads=[1, 1, 1, 1]),
    ]
    graph = helper.make_graph(
        nodes, "bad_reshape",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, ["batch", 2, 5, 7])],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, None)], [w, one, shape])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    with pytest.raises(RunError, match=r"^graph 'bad_reshape': shapes neither inferred nor run"):
        graph_flops(model)
