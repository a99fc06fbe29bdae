"""INT8 graphs of a run's nets: ONNX Runtime static quantisation calibrated on training crops
(issue 18).

``posevox export RUN --onnx --int8`` writes ``RUN/onnx/stage1_map.int8.onnx`` and
``stage2_patches.int8.onnx``: the nets after their first layers (which the runtime computes from
the grids' occupied cells in float, :mod:`posevox.nets.fronts`) with 8-bit weights (per output
channel) and 8-bit activations, in the QDQ format; their large fully connected layer with
8-bit weights and its activations quantised on each call (dynamic), the heads in float. The
activations' ranges come from what the nets see on ``n`` training samples of the run's own
datasets: each cloud through the chain's
``to_base`` and re-levelling, its workspace grid and its crop at the label (the crops stage 2
trains on). ``export.json`` records the samples and the weights' SHA-256 under ``int8``, and
the ``onnx-int8`` backend (:func:`posevox.runtime.backends.load_nets`) refuses stale graphs.

On one AVX2 core these graphs ran 1.6x (stage 1) and 1.9x (stage 2) faster than the float ones
(``bench/latency.py --levers``); whether the poses stay is measured per run, on its test split
(``bench/latency.py --accuracy``), not assumed.
"""

from __future__ import annotations

import contextlib
import io
import json
import logging
import tempfile
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from posevox._io import atomic_path, atomic_write_json
from posevox.data import Dataset
from posevox.errors import ConfigError, RunError
from posevox.extras import require
from posevox.nets.inference import FusedRotationNet, FusedTranslationNet, for_inference
from posevox.runs import RunFolder
from posevox.runtime.backends import (
    _REST,
    INT8_GRAPHS,
    _weights_digest,
    export_onnx,
    onnx_current,
)
from posevox.runtime.level import level_box, level_frame
from posevox.voxels import crop_grid, points_to_base_in_box, workspace_grid
from posevox.voxels.sparse import voxelise_sparse

__all__ = ["CALIBRATION_METHODS", "calibration_inputs", "front_nodes", "quantize_run",
           "rest_layers", "training_datasets"]

CALIBRATION_METHODS = ("minmax", "percentile", "entropy")
"""How :func:`quantize_run` takes the activations' ranges from the calibration samples."""


def training_datasets(run: RunFolder, data: list[str | Path] | None = None) -> list[Path]:
    """``data`` where given, else the run's training datasets as ``stats.json`` names them.

    Raises:
        RunError: neither.
    """
    if data:
        return [Path(d) for d in data]
    sets = run.stats.get("datasets")
    roots = [Path(s["root"]) for s in sets if isinstance(s, dict) and "root" in s] \
        if isinstance(sets, list) else []
    if not roots:
        raise RunError(f"{run.root}: stats.json names no dataset; give the training data")
    return roots


def calibration_inputs(
    run: RunFolder, data: list[str | Path] | None = None, n: int = 64
) -> tuple[list[dict[str, NDArray[np.float32]]], list[dict[str, NDArray[np.float32]]], list[str]]:
    """What the rest graphs see on ``n`` training samples (evenly over the datasets' train
    splits): stage 1's collapsed maps and stage 2's patch layers on the crops at the labels, as
    the graphs' input dicts; and the samples used (``dataset#index``).

    Raises:
        RunError: no dataset to read, or no training sample in them.
    """
    cfg = run.config
    net1, net2 = run.load_nets(torch.device("cpu"))
    f1, f2 = for_inference(net1), for_inference(net2)
    if not (isinstance(f1, FusedTranslationNet) and isinstance(f2, FusedRotationNet)):
        raise RunError(f"{run.root}: only the fast nets have INT8 graphs")
    assert cfg.voxel.crop_box_m is not None
    spec = workspace_grid(cfg.workspace, cfg.voxel.workspace_shape_xyz)
    lo, hi = level_box(cfg.workspace, cfg.level)
    pool: list[tuple[Dataset, int]] = []
    for root in training_datasets(run, data):
        ds = Dataset.open(root)
        pool += [(ds, int(i)) for i in ds.split_indices("train")]
    if not pool:
        raise RunError(f"{run.root}: no training sample to calibrate on")
    pick = np.linspace(0, len(pool) - 1, min(n, len(pool))).astype(np.int64)
    maps, crops, used = [], [], []
    for j in pick:
        ds, i = pool[int(j)]
        x, y, yaw = (float(v) for v in ds.labels()[i][:3])
        Pb = points_to_base_in_box(ds.load_cloud(i).points, ds.info.T_c2b, lo, hi)
        L, corr = level_frame(Pb, cfg.workspace, cfg.level)
        xl, yl, _ = corr.from_base(x, y, yaw)
        maps.append({"map": f1.front_cells([voxelise_sparse(L, spec, cfg.voxel.count_mode)])})
        cs = crop_grid((xl, yl), cfg.voxel.crop_box_m, cfg.workspace.min_m[2],
                       cfg.voxel.crop_shape_xyz)
        pat, top = f2.front_cells([voxelise_sparse(L, cs, cfg.voxel.count_mode)])
        crops.append({"patches": pat, "top": top})
        used.append(f"{ds.root}#{i}")
    return maps, crops, used


def rest_layers(run_dir: str | Path) -> dict[int, list[str]]:
    """Per stage (1, 2), the convolutions of the run's float rest graph by node name, in graph
    order: what :func:`quantize_run`'s ``float_nodes`` may keep in float."""
    onnx = require("onnx")
    run = RunFolder.open(run_dir)
    if not (onnx_current(run) and all((run.root / "onnx" / _REST[k][0]).is_file()
                                      for k in (1, 2))):
        export_onnx(run.root)
    return {k: [n.name for n in onnx.load(str(run.root / "onnx" / _REST[k][0])).graph.node
                if n.op_type == "Conv"] for k in (1, 2)}


def front_nodes(graph: Any, top: str = "top") -> list[str]:
    """The nodes of a stage-2 rest graph (in graph order, which ONNX keeps topological) up to
    and including the first convolution that reads the concatenation with its ``top`` input
    (the crop's top map joining the patch layers): the patches' path into the net. Empty for a
    graph without that input (stage 1's)."""
    joins = {o for n in graph.node if n.op_type == "Concat" and top in n.input for o in n.output}
    out = []
    for n in graph.node:
        out.append(n.name)
        if n.op_type == "Conv" and joins & set(n.input):
            return out
    return []


FC_INT8_MIN_BYTES = 1 << 20
"""A fully connected layer with at least this many bytes of float weights gets INT8 weights
(:func:`_dynamic_fc`); smaller ones (the heads) stay in float."""


def _dynamic_fc(src: Path, dst: Path, scratch: Path) -> None:
    """``src`` with its large fully connected layers (Gemm, weights of at least
    :data:`FC_INT8_MIN_BYTES`) as MatMul + Add, the MatMul quantised dynamically (per-channel
    QInt8 weights; the activations' range taken on each call, not calibrated), to ``dst``.

    Stage 2's 8192 x 256 layer reads 8 MB of float weights a call: 0.35 of the 1.5 ms of its
    INT8 graph on one core, 0.11 ms so; statically quantised, the same layer cost the
    detergent run's yaw (above), dynamically its test split is unchanged (issue 18's note).
    """
    onnx = require("onnx")
    from onnx import helper, numpy_helper
    from onnxruntime.quantization import QuantType, quantize_dynamic

    model = onnx.load(str(src))
    g = model.graph
    inits = {i.name: i for i in g.initializer}
    big = []
    for node in list(g.node):
        w = inits.get(node.input[1]) if node.op_type == "Gemm" and len(node.input) > 1 else None
        attrs = {a.name: helper.get_attribute_value(a) for a in node.attribute}
        if w is None or attrs.get("transA", 0) or attrs.get("alpha", 1.0) != 1.0 \
                or attrs.get("beta", 1.0) != 1.0 or 4 * int(np.prod(w.dims)) < FC_INT8_MIN_BYTES:
            continue
        W = numpy_helper.to_array(w)
        wt = numpy_helper.from_array(np.ascontiguousarray(W.T if attrs.get("transB", 0) else W),
                                     f"{node.input[1]}_matmul")
        g.initializer.append(wt)
        name = f"{node.name}_matmul"
        new = [helper.make_node("MatMul", [node.input[0], wt.name],
                                [node.output[0] if len(node.input) < 3 else f"{name}_out"],
                                name=name)]
        if len(node.input) > 2:
            new.append(helper.make_node("Add", [new[0].output[0], node.input[2]],
                                        [node.output[0]], name=f"{node.name}_bias"))
        at = list(g.node).index(node)
        g.node.remove(node)
        for j, n in enumerate(new):
            g.node.insert(at + j, n)
        big.append(name)
    used = {x for n in g.node for x in n.input}
    for init in [i for i in g.initializer if i.name not in used]:
        g.initializer.remove(init)
    if not big:
        onnx.save(model, str(dst))
        return
    onnx.save(model, str(scratch))
    root = logging.getLogger()
    level = root.level
    root.setLevel(logging.ERROR)  # its warning that the graph holds QDQ nodes already: it does
    try:
        quantize_dynamic(str(scratch), str(dst), nodes_to_quantize=big,
                         op_types_to_quantize=["MatMul"], per_channel=True,
                         weight_type=QuantType.QInt8)
    finally:
        root.setLevel(level)


class _Reader:
    """onnxruntime.quantization's CalibrationDataReader over a list of input dicts."""

    def __init__(self, inputs: list[dict[str, NDArray[np.float32]]]) -> None:
        self.inputs = iter(inputs)

    def get_next(self) -> dict[str, NDArray[np.float32]] | None:
        return next(self.inputs, None)


def quantize_run(
    run_dir: str | Path, data: list[str | Path] | None = None, n: int = 64, *,
    float_nodes: Mapping[int, Sequence[str]] | None = None, method: str = "minmax",
    dynamic_fc: bool = True, float_front: bool = False,
) -> list[Path]:
    """Write the run's INT8 rest graphs (see the module docstring) beside its float graphs
    (``posevox export RUN --onnx`` first; they are exported here where missing or stale).

    Args:
        run_dir: a run with the fast nets.
        data: the datasets to calibrate on (default: the run's training datasets).
        n: training samples to calibrate on.
        float_nodes: per stage (1, 2), names of nodes of its rest graph kept in float (its
            convolutions as :func:`rest_layers` lists them, or any other node, e.g. a Concat
            whose inputs would share one 8-bit scale): where the 8-bit form costs the pose
            (issue 30's check; ``bench/int8_variants.py`` measures which).
        method: how the activations' ranges are taken from the calibration samples:
            :data:`CALIBRATION_METHODS` (ONNX Runtime's MinMax, Percentile at 99.999 % or
            Entropy).
        dynamic_fc: the large fully connected layers as dynamically quantised MatMul
            (:func:`_dynamic_fc`); False keeps them in float.
        float_front: stage 2's graph in float up to its first convolution after the crop's
            top map joins the patches (:func:`front_nodes`); False: every convolution in 8
            bits. :func:`posevox.training.int8.make_int8` makes these where the all-8-bit
            graphs fail their check. On the README's real-cell runs (two seeds of the
            mustard at a real Xtion's calibration) 8-bit patches and first layers moved the
            median x, y error on validation from 0.242 to 0.375 cm and from 0.186 to 0.277 cm
            (the patches' one 8-bit scale for 80 channels); with this front in float 0.234
            and 0.189 cm (``bench/int8_variants.py``, docs/live.md).

    Returns:
        The files written, and ``RUN/onnx/export.json``.

    Raises:
        RunError: the run cannot be read, has other nets, or no data to calibrate on; a node
            of ``float_nodes`` that is not a layer of its graph.
        ConfigError: an unknown ``method``.
        MissingExtraError: onnx or onnxruntime is missing (the ``onnx`` extra).
    """
    if method not in CALIBRATION_METHODS:
        raise ConfigError(f"int8: method must be one of {CALIBRATION_METHODS}, got {method!r}")
    onnx = require("onnx")
    require("onnxruntime")
    from onnxruntime.quantization import (
        CalibrationMethod,
        QuantFormat,
        QuantType,
        quantize_static,
    )
    from onnxruntime.quantization.shape_inference import quant_pre_process

    calib = {"minmax": (CalibrationMethod.MinMax, {}),
             "percentile": (CalibrationMethod.Percentile, {"percentile": 99.999}),
             "entropy": (CalibrationMethod.Entropy, {})}[method]
    float_nodes = {k: list(v) for k, v in (float_nodes or {}).items()}

    run = RunFolder.open(run_dir)
    out_dir = run.root / "onnx"
    if not (onnx_current(run) and all((out_dir / _REST[k][0]).is_file() for k in (1, 2))):
        export_onnx(run.root)
    maps, crops, used = calibration_inputs(run, data, n)
    written = []
    with tempfile.TemporaryDirectory() as tmp_dir, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for k, inputs in ((1, maps), (2, crops)):
            pre = Path(tmp_dir) / f"stage{k}_pre.onnx"
            quant_pre_process(str(out_dir / _REST[k][0]), str(pre))
            target = out_dir / INT8_GRAPHS[k]
            # the fully connected layers and heads are not quantised statically: so, they cost
            # the detergent run's yaw (80 test samples: within 1 cm & 5 deg 98.8 -> 97.5 %,
            # e_psi 1.12 -> 1.31 deg; with them in float 98.8 % and 1.00 deg)
            graph = onnx.load(str(pre)).graph
            keep_float = [n.name for n in graph.node if n.op_type in ("Gemm", "MatMul")]
            front = front_nodes(graph) if float_front and k == 2 else []
            unknown = sorted(set(float_nodes.get(k, [])) - {n.name for n in graph.node})
            if unknown:
                layers = [n.name for n in graph.node if n.op_type == "Conv"]
                raise RunError(f"{run.root}: stage {k}'s rest graph has no node "
                               f"{', '.join(unknown)} (its layers: {', '.join(layers)})")
            static = Path(tmp_dir) / f"stage{k}_static.onnx"
            with contextlib.redirect_stdout(io.StringIO()):  # the histograms' progress
                quantize_static(str(pre), str(static), _Reader(inputs),
                                quant_format=QuantFormat.QDQ, per_channel=True,
                                activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8,
                                nodes_to_exclude=keep_float + front + float_nodes.get(k, []),
                                calibrate_method=calib[0],
                                extra_options={"CalibPercentile": calib[1]["percentile"]}
                                if "percentile" in calib[1] else None)
            with atomic_path(target) as tmp:
                if dynamic_fc:
                    _dynamic_fc(static, tmp, Path(tmp_dir) / f"stage{k}_matmul.onnx")
                else:
                    tmp.write_bytes(static.read_bytes())
            written.append(target)
    meta_path = out_dir / "export.json"
    meta: dict[str, Any] = json.loads(meta_path.read_text(encoding="utf-8"))
    meta["int8"] = {"weights_sha256": _weights_digest(run), "samples": used, "n": len(used),
                    "method": method,
                    "float_nodes": {str(k): v for k, v in float_nodes.items() if v},
                    "dynamic_fc": dynamic_fc, "float_front": float_front,
                    "format": f"QDQ, per-channel QInt8 weights, QUInt8 activations ({method}); "
                              + (f"fully connected layers of at least {FC_INT8_MIN_BYTES} bytes "
                                 "of weights as dynamically quantised MatMul (per-channel QInt8 "
                                 "weights), the others (the heads) in float" if dynamic_fc else
                                 "fully connected layers in float")
                              + ("; stage 2's front (the patches up to the first convolution "
                                 "after the top map joins) in float" if float_front else "")
                              + ("; in float: " + ", ".join(
                                  f"stage {k} {n}" for k, v in sorted(float_nodes.items())
                                  for n in v) if any(float_nodes.values()) else "")}
    atomic_write_json(meta_path, meta)
    return [*written, meta_path]

