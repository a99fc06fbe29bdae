"""What a stage must at least cost: the arithmetic of a graph and the bytes a stage moves, and
the machine's rates that turn them into milliseconds (issue 18's limits).

* :func:`graph_flops`: the multiply-adds of an ONNX graph's convolutions and matrix products
  (2 FLOPs each) at a given batch, read from its shapes (``onnx.shape_inference``): the nets'
  arithmetic; elementwise operations are left out (a lower bound).
* :func:`measure_bandwidth`: one core copying a large array: bytes read and written per second.
* :func:`measure_conv_gflops`: one core running a plain 3 x 3 convolution in ONNX Runtime
  (float, or QDQ INT8): what the nets' layers can reach on it.

``bench/latency.py`` puts each stage's time beside its limit: bytes over the bandwidth for
``to_base``, ``level`` and the voxelisers, FLOPs over the conv rate for the nets.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from posevox.errors import RunError
from posevox.extras import require

__all__ = ["graph_flops", "measure_bandwidth", "measure_conv_gflops"]


def _dims(vi: Any) -> list[int] | None:
    d = [x.dim_value if x.HasField("dim_value") else -1 for x in vi.type.tensor_type.shape.dim]
    return None if any(v <= 0 for v in d) else d


def graph_flops(graph: str | Path | Any, batch: int = 1) -> dict[str, int]:
    """FLOPs (2 per multiply-add) of an ONNX graph's Conv, ConvInteger, QLinearConv, MatMul,
    MatMulInteger, QLinearMatMul and Gemm nodes for inputs of batch ``batch`` (their other
    dimensions as the graph declares them).

    Args:
        graph: a ``.onnx`` file or an ``onnx.ModelProto``.

    Returns:
        ``{"total": ..., "<op type>": ...}``.

    Raises:
        RunError: the graph cannot be read, or an op's shapes cannot be inferred.
    """
    onnx = require("onnx")
    try:
        model = onnx.load(str(graph)) if isinstance(graph, (str, Path)) else graph
    except Exception as err:
        raise RunError(f"{graph}: not a readable ONNX graph ({err})") from err
    model = onnx.ModelProto.FromString(model.SerializeToString())
    name = str(graph) if isinstance(graph, (str, Path)) else f"graph {model.graph.name!r}"
    inits = {t.name for t in model.graph.initializer}
    for inp in model.graph.input:
        if inp.name in inits:
            continue
        dims = inp.type.tensor_type.shape.dim
        if dims:
            dims[0].Clear()
            dims[0].dim_value = int(batch)
    model = onnx.shape_inference.infer_shapes(model, data_prop=True)
    shapes: dict[str, list[int] | None] = {}
    for vi in [*model.graph.input, *model.graph.value_info, *model.graph.output]:
        shapes[vi.name] = _dims(vi)
    for t in model.graph.initializer:
        shapes[t.name] = list(t.dims)
    wanted = {x for n in model.graph.node if n.op_type in _COUNTED for x in n.output}
    if any(shapes.get(x) is None for x in wanted):
        # shape inference cannot follow every graph (a Pad whose pads are computed, then a
        # reshape to -1): run it once on zeros and read the shapes it made
        try:
            shapes.update(_run_shapes(model, sorted(wanted)))
        except Exception as err:  # onnxruntime's own errors: say which graph, in one line
            raise RunError(f"{name}: shapes neither inferred nor run ({err})") from err

    def shape(value: str, node: Any) -> list[int]:
        s = shapes.get(value)
        if s is None:
            raise RunError(f"{name}: no shape for {value!r} of {node.op_type} {node.name!r}")
        return s

    out: dict[str, int] = {"total": 0}
    for node in model.graph.node:
        op = node.op_type
        if op in _COUNTED[:3]:
            w_name = node.input[3] if op == "QLinearConv" else node.input[1]
            w = shape(w_name, node)
            y = shape(node.output[0], node)
            n = 2 * math.prod(y) * math.prod(w[1:])
        elif op in _COUNTED[3:]:
            a_name = node.input[0]
            a = shape(a_name, node)
            y = shape(node.output[0], node)
            trans_a = any(at.name == "transA" and at.i for at in node.attribute)
            k = a[-2] if (op == "Gemm" and trans_a) else a[-1]
            n = 2 * math.prod(y) * k
        else:
            continue
        out[op] = out.get(op, 0) + n
        out["total"] += n
    return out


_COUNTED = ("Conv", "ConvInteger", "QLinearConv", "MatMul", "MatMulInteger", "QLinearMatMul",
            "Gemm")


def _run_shapes(model: Any, names: list[str]) -> dict[str, list[int] | None]:
    """The shapes of the values ``names`` when ONNX Runtime runs ``model`` (its inputs' batch
    already fixed) once on zeros."""
    onnx = require("onnx")
    ort = require("onnxruntime")
    m = onnx.ModelProto.FromString(model.SerializeToString())
    have = {o.name for o in m.graph.output}
    for name in names:
        if name not in have:
            m.graph.output.append(onnx.ValueInfoProto(name=name))
    so = ort.SessionOptions()
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_DISABLE_ALL
    sess = ort.InferenceSession(m.SerializeToString(), so, providers=["CPUExecutionProvider"])
    types = {"tensor(float)": np.float32, "tensor(int64)": np.int64, "tensor(uint8)": np.uint8,
             "tensor(int8)": np.int8}
    feeds = {i.name: np.zeros([d if isinstance(d, int) else 1 for d in i.shape],
                              types.get(i.type, np.float32)) for i in sess.get_inputs()}
    outs = sess.run(names, feeds)
    return {n: list(o.shape) for n, o in zip(names, outs)}


def measure_bandwidth(mib: int = 256, repeats: int = 7) -> dict[str, float]:
    """One core copying a ``mib`` MiB float32 array (numpy ``copyto``): the best and the median
    rate over ``repeats`` copies, counting the bytes read and written (GB/s)."""
    a = np.ones(mib * 2**20 // 4, np.float32)
    b = np.empty_like(a)
    np.copyto(b, a)
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        np.copyto(b, a)
        ts.append(time.perf_counter() - t0)
    moved = 2 * a.nbytes
    return {"best_gb_s": moved / min(ts) / 1e9, "median_gb_s": moved / float(np.median(ts)) / 1e9,
            "mib": float(mib)}


def _conv_model(c: int, hw: int, int8: bool) -> Any:
    require("onnx")
    from onnx import TensorProto, helper, numpy_helper

    rng = np.random.default_rng(0)
    w = rng.standard_normal((c, c, 3, 3)).astype(np.float32) * 0.1
    nodes = []
    inits = [numpy_helper.from_array(w, "W"), numpy_helper.from_array(np.zeros(c, np.float32), "B")]
    x = "x"
    if int8:
        inits += [numpy_helper.from_array(np.array(0.02, np.float32), "s"),
                  numpy_helper.from_array(np.array(128, np.uint8), "z"),
                  numpy_helper.from_array(np.array(0.001, np.float32), "sw"),
                  numpy_helper.from_array(np.array(0, np.int8), "zw")]
        nodes += [helper.make_node("QuantizeLinear", ["x", "s", "z"], ["xq"]),
                  helper.make_node("DequantizeLinear", ["xq", "s", "z"], ["xd"]),
                  helper.make_node("QuantizeLinear", ["W", "sw", "zw"], ["wq"]),
                  helper.make_node("DequantizeLinear", ["wq", "sw", "zw"], ["wd"])]
        x, wname = "xd", "wd"
    else:
        wname = "W"
    nodes.append(helper.make_node("Conv", [x, wname, "B"], ["y0"], pads=[1, 1, 1, 1]))
    if int8:
        nodes += [helper.make_node("QuantizeLinear", ["y0", "s", "z"], ["yq"]),
                  helper.make_node("DequantizeLinear", ["yq", "s", "z"], ["y"])]
    else:
        nodes.append(helper.make_node("Identity", ["y0"], ["y"]))
    g = helper.make_graph(
        nodes, "conv", [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, c, hw, hw])],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, c, hw, hw])], inits)
    return helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)])


def measure_conv_gflops(c: int = 64, hw: int = 32, repeats: int = 30,
                        int8: bool = False) -> dict[str, float]:
    """One ONNX Runtime thread running a plain ``c`` -> ``c`` 3 x 3 convolution on a
    ``c`` x ``hw`` x ``hw`` input (float, or with ``int8`` the QDQ form ONNX Runtime runs as an
    8-bit convolution): the best and the median GFLOP/s (2 per multiply-add) over ``repeats``."""
    ort = require("onnxruntime")
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    sess = ort.InferenceSession(_conv_model(c, hw, int8).SerializeToString(), so,
                                providers=["CPUExecutionProvider"])
    x = np.random.default_rng(1).standard_normal((1, c, hw, hw)).astype(np.float32)
    sess.run(None, {"x": x})
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        sess.run(None, {"x": x})
        ts.append(time.perf_counter() - t0)
    flops = 2.0 * c * c * 9 * hw * hw
    return {"best_gflop_s": flops / min(ts) / 1e9,
            "median_gflop_s": flops / float(np.median(ts)) / 1e9,
            "shape": float(c), "hw": float(hw), "int8": float(int8)}
