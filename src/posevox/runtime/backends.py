"""Inference backends of a run's two nets: torch (the nets rewritten for inference,
:mod:`posevox.nets.inference`) and ONNX Runtime (``posevox export RUN --onnx``).

``RUN/onnx/stage1.onnx`` and ``stage2.onnx`` are exported from the inference form of the nets
(batch size free), and beside them, for the fast nets, ``stage1_map.onnx`` and
``stage2_patches.onnx``: the same nets after their first layers, which the runtime computes
from the grids' occupied cells (:mod:`posevox.nets.fronts`, ``forward_cells``).
``RUN/onnx/export.json`` records the SHA-256 of the safetensors files they
came from, so that a run trained again is never served by stale graphs. Both backends give the
same poses on the same clouds (``tests/runtime/test_backends.py``); :data:`BACKENDS` lists
them. ONNX Runtime ran the nets about 1.5-2 times faster than torch on one CPU thread
(``bench/latency.py``), so ``"auto"`` takes it where it is installed (the ``onnx`` extra),
exporting the graphs once into the run folder where they are missing or stale, else torch.
"""

from __future__ import annotations

import json
import os
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from posevox._io import atomic_path, atomic_write_json
from posevox.errors import MissingExtraError, RunError
from posevox.extras import require
from posevox.nets import RotationNet, TranslationNet
from posevox.nets.inference import FusedRotationNet, FusedTranslationNet, for_inference
from posevox.nets.stage import (
    EngineStage1Net,
    EngineStage2Net,
    Outputs,
    Stage1Net,
    Stage2Net,
    StageNet,
)
from posevox.runs import RunFolder
from posevox.runs.weights import weights_sha256
from posevox.runtime.config import BACKENDS
from posevox.voxels.sparse import SparseGrid

__all__ = ["BACKENDS", "INT8_GRAPHS", "OrtEngine", "export_onnx", "int8_current", "int8_served",
           "load_nets", "onnx_current"]


INT8_GRAPHS = {1: "stage1_map.int8.onnx", 2: "stage2_patches.int8.onnx"}
"""The INT8 graph of each stage's rest (after the first layers), in ``RUN/onnx``
(:mod:`posevox.runtime.quantize`)."""

GRAPH_FORMAT = 2
"""The exporter's form of the graphs, in ``export.json``: 2 since stage 2's rest graph does no
shape arithmetic at run time (0.5 ms less a pass on one core, issue 18). Graphs of an older
form still serve; ``auto`` exports a writable run's again, once."""

_OUTPUTS = {1: ("heat", "offset"), 2: ("logits", "offset", "dxy_cm")}


def _outputs(net: TranslationNet | RotationNet) -> tuple[str, ...]:
    """The graph outputs of a stage's net: stage 1 adds its null answer where it has one."""
    if isinstance(net, TranslationNet):
        return (*_OUTPUTS[1], "null") if net.has_null else _OUTPUTS[1]
    return _OUTPUTS[2]


def _weights_digest(run: RunFolder) -> dict[str, str]:
    return weights_sha256(run.root)


def onnx_current(run: RunFolder) -> bool:
    """Whether the run has ONNX graphs exported from its current weights."""
    meta = run.root / "onnx" / "export.json"
    if not meta.is_file() or not all((run.root / "onnx" / f"stage{k}.onnx").is_file()
                                     for k in (1, 2)):
        return False
    try:
        recorded = json.loads(meta.read_text(encoding="utf-8")).get("weights_sha256")
    except (OSError, json.JSONDecodeError):
        return False
    return bool(recorded == _weights_digest(run))


class _Outputs(nn.Module):
    def __init__(self, net: nn.Module, keys: tuple[str, ...], method: str = "forward") -> None:
        super().__init__()
        self.net = net
        self.keys = keys
        self.method = method

    def forward(self, *x: torch.Tensor) -> tuple[torch.Tensor, ...]:
        out = getattr(self.net, self.method)(*x)
        return tuple(out[k] for k in self.keys)


# the graphs of the nets after their first layers (posevox.nets.fronts): file, method, inputs
_REST = {1: ("stage1_map.onnx", "forward_map", ("map",)),
         2: ("stage2_patches.onnx", "forward_patches", ("patches", "top"))}


def _rest_inputs(fused: FusedTranslationNet | FusedRotationNet) -> tuple[torch.Tensor, ...]:
    """Example inputs of a stage's rest graph (batch 1)."""
    _, h, w = fused.dhw
    if isinstance(fused, FusedTranslationNet):
        return (torch.zeros(1, fused.w_col.shape[0], h, w),)
    _, kh, kw = fused.k1
    return (torch.zeros(1, fused.w_patch.shape[0], h // kh, w // kw),
            torch.zeros(1, 1, h // kh, w // kw))


def _export_graph(module: nn.Module, args: tuple[torch.Tensor, ...], target: Path,
                  inputs: tuple[str, ...], keys: tuple[str, ...], opset: int) -> None:
    with atomic_path(target) as tmp, warnings.catch_warnings():
        # the TorchScript exporter warns of its own deprecation and of traced shape checks
        warnings.simplefilter("ignore")
        torch.onnx.export(
            module.eval(),
            args,
            str(tmp),
            input_names=list(inputs),
            output_names=list(keys),
            dynamic_axes={**{i: {0: "batch"} for i in inputs}, **{o: {0: "batch"} for o in keys}},
            opset_version=opset,
            dynamo=False,
        )


def export_onnx(run_dir: str | Path, opset: int = 17) -> list[Path]:
    """Export a run's two nets (their inference form) to ``RUN/onnx/stage{1,2}.onnx``.

    Returns:
        The files written (atomically), and ``RUN/onnx/export.json``.

    Raises:
        RunError: the run cannot be read.
        MissingExtraError: the ``onnx`` package is missing (the ``onnx`` extra).
    """
    require("onnx")
    run = RunFolder.open(run_dir)
    net1, net2 = run.load_nets(torch.device("cpu"))
    out_dir = run.root / "onnx"
    out_dir.mkdir(exist_ok=True)
    written = []
    nets: tuple[tuple[int, TranslationNet | RotationNet], ...] = ((1, net1), (2, net2))
    for k, net in nets:
        fused = for_inference(net)
        keys = _outputs(net)
        d, h, w = fused.dhw
        target = out_dir / f"stage{k}.onnx"
        _export_graph(_Outputs(fused, keys), (torch.zeros(1, 4, d, h, w),), target, ("grid",),
                      keys, opset)
        written.append(target)
        if isinstance(fused, FusedTranslationNet | FusedRotationNet):
            name, method, inputs = _REST[k]
            _export_graph(_Outputs(fused, keys, method), _rest_inputs(fused),
                          out_dir / name, inputs, keys, opset)
            written.append(out_dir / name)
    digest = _weights_digest(run)
    meta: dict[str, Any] = {"weights_sha256": digest, "opset": opset, "torch": torch.__version__,
                            "graph_format": GRAPH_FORMAT}
    old = _export_meta(run)
    if (old.get("int8") or {}).get("weights_sha256") == digest:
        meta["int8"] = old["int8"]  # the INT8 graphs of these weights still serve
    atomic_write_json(out_dir / "export.json", meta)
    return [*written, out_dir / "export.json"]


def _export_meta(run: RunFolder) -> dict[str, Any]:
    """``RUN/onnx/export.json`` ({} where missing or unreadable)."""
    try:
        meta = json.loads((run.root / "onnx" / "export.json").read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return {}
    return meta if isinstance(meta, dict) else {}


def _onnx_ready(run: RunFolder) -> bool:
    """Whether ONNX Runtime can serve the run: installed, and current graphs there or exported
    now (once, where the onnx package is installed and the run folder is writable)."""
    try:
        require("onnxruntime")
    except MissingExtraError:
        return False
    current = onnx_current(run) and _rest_current(run)
    if current and int(_export_meta(run).get("graph_format", 1)) >= GRAPH_FORMAT:
        return True
    try:
        require("onnx")
    except MissingExtraError:
        return onnx_current(run)
    if not os.access(run.root, os.W_OK):
        return onnx_current(run)  # the graphs there serve (the full ones without the cells' path)
    why = "graphs of an older exporter" if current else "once"
    print(f"posevox: exporting {run.root} to ONNX ({why}; see posevox export)", file=sys.stderr)
    export_onnx(run.root)
    return onnx_current(run)


def int8_current(run: RunFolder) -> bool:
    """Whether the run has INT8 graphs quantised from its current weights
    (``posevox export RUN --onnx --int8``)."""
    meta = run.root / "onnx" / "export.json"
    if not onnx_current(run) or not all((run.root / "onnx" / g).is_file()
                                        for g in INT8_GRAPHS.values()):
        return False
    try:
        rec = json.loads(meta.read_text(encoding="utf-8")).get("int8") or {}
    except (OSError, json.JSONDecodeError):
        return False
    return bool(rec.get("weights_sha256") == _weights_digest(run))


def int8_served(run: RunFolder) -> bool:
    """Whether ``auto`` serves the run's INT8 graphs: current ones that passed the check on the
    run's validation split (:func:`posevox.training.int8.check_int8`, made by ``posevox train``
    and ``posevox export --int8``) or were never checked (a user's own choice); never ones
    that failed it."""
    if not int8_current(run):
        return False
    check = (_export_meta(run).get("int8") or {}).get("check")
    return not isinstance(check, dict) or bool(check.get("passed", True))


def _rest_current(run: RunFolder) -> bool:
    """Whether the run's rest graphs (after the first layers) are there, where its nets have
    them (the fast nets)."""
    net_kinds = (run.config.stage1.net, run.config.stage2.net)
    return all((run.root / "onnx" / _REST[k][0]).is_file()
               for k, kind in zip((1, 2), net_kinds) if kind == "fast")


def _session(path: Path, num_threads: int) -> Any:
    ort = require("onnxruntime")
    so = ort.SessionOptions()
    so.intra_op_num_threads = num_threads
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    try:
        return ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])
    except Exception as err:  # a damaged graph file
        raise RunError(f"{path}: not a readable ONNX graph ({err})") from err


class OrtEngine(StageNet):
    """ONNX Runtime's sessions running a stage net exported from ``net`` (its inference form):
    called with a (B, 4, D, H, W) tensor, the full graph (``RUN/onnx/stage{k}.onnx``); where
    ``rest`` gives the graph of the net after its first layers and the inference form that
    computes those layers (a fast net's), :meth:`forward_cells` runs the first layers on the
    grids' occupied cells (``front_cells``) and the rest in ONNX Runtime. The stage's net is
    this engine with ``net``'s decoders (:class:`~posevox.nets.stage.EngineStage1Net`)."""

    def __init__(self, path: Path, net: TranslationNet | RotationNet, keys: tuple[str, ...],
                 num_threads: int,
                 rest: tuple[Path, FusedTranslationNet | FusedRotationNet] | None = None) -> None:
        self.session = _session(path, num_threads)
        self.keys = keys
        self.dhw = net.dhw
        self.takes_cells = rest is not None  # else the runtime takes the dense path
        self.rest: Any = None
        self.fused: FusedTranslationNet | FusedRotationNet | None = None
        if rest is not None:
            self.rest = _session(rest[0], num_threads)
            self.fused = rest[1]
            self.rest_inputs = [i.name for i in self.rest.get_inputs()]

    @property
    def device(self) -> torch.device:
        """ONNX Runtime runs on the CPU here."""
        return torch.device("cpu")

    def __call__(self, x: torch.Tensor) -> Outputs:
        arr = np.ascontiguousarray(x.detach().cpu().numpy(), dtype=np.float32)
        outs = self.session.run(list(self.keys), {"grid": arr})
        return {k: torch.from_numpy(v) for k, v in zip(self.keys, outs)}

    def forward_cells(self, grids: Sequence[SparseGrid]) -> Outputs:
        if self.fused is None:
            raise TypeError("no rest graph: this engine reads dense grids only")
        front = self.fused.front_cells(grids)
        arrs = front if isinstance(front, tuple) else (front,)
        outs = self.rest.run(list(self.keys), dict(zip(self.rest_inputs, arrs)))
        return {k: torch.from_numpy(v) for k, v in zip(self.keys, outs)}


def load_nets(
    run: RunFolder, device: torch.device, backend: str = "auto", num_threads: int = 1
) -> tuple[Stage1Net, Stage2Net, str]:
    """A run's two nets for inference on ``backend`` and the backend chosen.

    ``"torch"``: the inference form of the nets (:func:`posevox.nets.inference.for_inference`)
    on ``device``. ``"onnx"``: ONNX Runtime on the CPU from ``RUN/onnx`` (run
    ``posevox export RUN --onnx`` first). ``"onnx-int8"``: the same with the INT8 rest graphs
    (``posevox export RUN --onnx --int8``, :mod:`posevox.runtime.quantize`) behind the float
    first layers on the grids' cells. ``"auto"``: ONNX Runtime where it is installed and the
    device is the CPU (graphs exported now where missing or stale and the folder is writable),
    its INT8 graphs where the run has current ones that did not fail their check
    (:func:`int8_served`; ``posevox train`` and ``posevox export --int8`` make and check them),
    else torch.

    An ensemble folder (:mod:`posevox.runs.ensemble`): each member on ``backend`` as above
    (``auto`` choosing per member), the stages' outputs averaged
    (:class:`~posevox.runtime.ensemble.MeanNet`); the backend named is the members', e.g.
    ``"onnx-int8+onnx"`` where they differ.

    Raises:
        RunError: ``"onnx"`` (``"onnx-int8"``) asked for and the graphs (INT8 graphs) are
            missing or stale; an ensemble's member is missing or was trained again.
        MissingExtraError: ``"onnx"`` asked for and onnxruntime is missing.
    """
    if backend not in BACKENDS:
        raise RunError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if run.is_ensemble:
        return _load_ensemble(run, device, backend, num_threads)
    net1, net2 = run.load_nets(device)
    if backend == "auto":
        backend = "onnx" if device.type == "cpu" and _onnx_ready(run) else "torch"
        if backend == "onnx" and int8_served(run):
            backend = "onnx-int8"  # made and checked by posevox train or export --int8
    if backend == "onnx-int8" and not int8_current(run):
        raise RunError(
            f"{run.root}: no INT8 graphs of the current weights; run `posevox export "
            f"{run.root} --onnx --int8`"
        )
    if backend in ("onnx", "onnx-int8"):
        if not onnx_current(run):
            raise RunError(
                f"{run.root}: no ONNX graphs of the current weights; run `posevox export "
                f"{run.root} --onnx`"
            )
        e1, e2 = (_ort_engine(run, k, net, backend, num_threads)
                  for k, net in ((1, net1), (2, net2)))
        return EngineStage1Net(e1, net1), EngineStage2Net(e2, net2), backend
    return for_inference(net1), for_inference(net2), "torch"


def _ort_engine(run: RunFolder, k: int, net: TranslationNet | RotationNet, backend: str,
                num_threads: int) -> OrtEngine:
    """Stage ``k``'s :class:`OrtEngine` on the run's graphs (``backend`` ``"onnx"`` or
    ``"onnx-int8"``: the float or the INT8 rest graph)."""
    fused = for_inference(net)
    rest_path = run.root / "onnx" / (INT8_GRAPHS[k] if backend == "onnx-int8" else _REST[k][0])
    rest = None
    if isinstance(fused, FusedTranslationNet | FusedRotationNet) and rest_path.is_file():
        rest = (rest_path, fused)
    return OrtEngine(run.root / "onnx" / f"stage{k}.onnx", net, _outputs(net), num_threads, rest)


def _load_ensemble(
    run: RunFolder, device: torch.device, backend: str, num_threads: int
) -> tuple[Stage1Net, Stage2Net, str]:
    """:func:`load_nets` of an ensemble folder: its members', averaged."""
    from posevox.runs.ensemble import member_folders
    from posevox.runtime.ensemble import MeanNet

    loaded = [load_nets(m, device, backend, num_threads) for m in member_folders(run)]
    names = list(dict.fromkeys(b for _, _, b in loaded))
    s1, s2 = [n1 for n1, _, _ in loaded], [n2 for _, n2, _ in loaded]
    # decoded as the first member: the members share every field decoding reads
    return (EngineStage1Net(MeanNet(s1), s1[0]), EngineStage2Net(MeanNet(s2), s2[0]),
            "+".join(names))
