"""The inference forms of the nets compute what the trained nets compute; torch and ONNX
Runtime give the same poses on the same clouds; stale or missing graphs are refused."""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "training"))
from synthetic_scenes import camera_T_c2b, scene_points_c, write_dataset

from posevox.cli.main import main
from posevox.errors import RunError
from posevox.nets.inference import FusedRotationNet, FusedTranslationNet, for_inference
from posevox.runs import RunFolder
from posevox.runtime import Estimator, InferenceConfig


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    base = tmp_path_factory.mktemp("backends")
    data = write_dataset(base / "data", 20, seed=7)
    assert main(["train", str(data), "--out", str(base / "run"), "--epochs", "1", "--no-int8"]) == 0
    return base / "run"


def test_inference_form_equals_the_trained_nets(run_dir: Path) -> None:
    net1, net2 = RunFolder.open(run_dir).load_nets(torch.device("cpu"))
    g = torch.Generator().manual_seed(0)
    for m in [*net1.modules(), *net2.modules()]:  # BatchNorm statistics far from identity
        if isinstance(m, (torch.nn.BatchNorm1d, torch.nn.BatchNorm2d, torch.nn.BatchNorm3d)):
            assert m.running_mean is not None and m.running_var is not None
            m.running_mean.uniform_(-0.5, 0.5, generator=g)
            m.running_var.uniform_(0.5, 2.0, generator=g)
            m.weight.data.uniform_(0.5, 1.5, generator=g)
            m.bias.data.uniform_(-0.3, 0.3, generator=g)
    f1, f2 = for_inference(net1), for_inference(net2)
    assert isinstance(f1, FusedTranslationNet) and isinstance(f2, FusedRotationNet)
    for net, fused in ((net1, f1), (net2, f2)):
        d, h, w = net.dhw
        x = torch.rand(3, 4, d, h, w, generator=g) * (torch.rand(3, 1, d, h, w, generator=g) > 0.9)
        with torch.no_grad():
            a, b = net(x), fused(x)
        assert a.keys() == b.keys()
        for k in a:
            torch.testing.assert_close(b[k], a[k], rtol=1e-5, atol=1e-5)


def test_torch_and_onnx_give_the_same_poses(run_dir: Path) -> None:
    pytest.importorskip("onnxruntime")
    pytest.importorskip("onnx")
    with pytest.raises(RunError, match="posevox export"):
        Estimator.load(run_dir, InferenceConfig(backend="onnx"))
    assert main(["export", str(run_dir), "--onnx"]) == 0
    t = Estimator.load(run_dir, InferenceConfig(backend="torch"))
    o = Estimator.load(run_dir, InferenceConfig(backend="onnx"))
    assert o.backend == "onnx" and Estimator.load(run_dir).backend == "onnx"
    T = camera_T_c2b()
    rng = np.random.default_rng(1)
    for _ in range(4):
        x, y, yaw = rng.uniform(0.3, 0.7), rng.uniform(0.15, 0.35), rng.uniform(0, 360)
        P = scene_points_c(rng, x, y, yaw, T)
        a, b = t.predict(P, T), o.predict(P, T)
        assert abs(a.x_m - b.x_m) < 1e-5 and abs(a.y_m - b.y_m) < 1e-5
        assert abs((a.yaw_deg - b.yaw_deg + 180) % 360 - 180) < 1e-3
        assert abs(a.confidence - b.confidence) < 1e-4
    # new weights make the graphs stale: refused, and auto falls back to torch
    w = run_dir / "stage2.safetensors"
    w.write_bytes(w.read_bytes())  # same bytes: still current
    assert Estimator.load(run_dir).backend == "onnx"
    from safetensors.torch import load_file, save_file

    sd = load_file(str(w))
    key = next(k for k in sd if k.endswith("weight"))
    sd[key] = sd[key] * 1.01
    save_file(sd, str(w))
    with pytest.raises(RunError, match="no ONNX graphs of the current weights"):
        Estimator.load(run_dir, InferenceConfig(backend="onnx"))
    # auto exports the new weights once (a writable run), a read-only run falls back to torch
    run_dir.chmod(0o555)
    try:
        if not os.access(run_dir, os.W_OK):  # root writes anyway
            assert Estimator.load(run_dir).backend == "torch"
    finally:
        run_dir.chmod(0o755)
    fresh = Estimator.load(run_dir)
    assert fresh.backend == "onnx"
    p = fresh.predict(P, T)
    q = Estimator.load(run_dir, InferenceConfig(backend="torch")).predict(P, T)
    assert abs(p.x_m - q.x_m) < 1e-5 and abs(p.confidence - q.confidence) < 1e-4


def test_the_nets_read_the_occupied_cells_as_the_dense_grids(run_dir: Path) -> None:
    """The fast nets' first layers from the grids' cells (posevox.nets.fronts): on torch and on
    ONNX Runtime (its rest graphs) the poses are those of the dense grids."""
    pytest.importorskip("onnxruntime")
    pytest.importorskip("onnx")
    assert main(["export", str(run_dir), "--onnx"]) == 0
    assert (run_dir / "onnx" / "stage1_map.onnx").is_file()
    assert (run_dir / "onnx" / "stage2_patches.onnx").is_file()
    ests = {(b, c): Estimator.load(run_dir, InferenceConfig(backend=b, cells=c))
            for b in ("torch", "onnx") for c in (True, False)}
    assert ests["onnx", True].takes_cells and not ests["onnx", False].takes_cells
    assert ests["torch", True].takes_cells
    T = camera_T_c2b()
    rng = np.random.default_rng(3)
    for _ in range(4):
        x, y, yaw = rng.uniform(0.3, 0.7), rng.uniform(0.15, 0.35), rng.uniform(0, 360)
        P = scene_points_c(rng, x, y, yaw, T)
        ref = ests["torch", False].predict(P, T)
        for e in ests.values():
            p = e.predict(P, T)
            assert abs(p.x_m - ref.x_m) < 1e-5 and abs(p.y_m - ref.y_m) < 1e-5
            assert abs((p.yaw_deg - ref.yaw_deg + 180) % 360 - 180) < 1e-3
            assert abs(p.confidence - ref.confidence) < 1e-4 and p.n_points == ref.n_points


def test_int8_graphs_agree_with_the_float_ones(run_dir: Path,
                                              monkeypatch: pytest.MonkeyPatch) -> None:
    """``posevox export --int8``: INT8 rest graphs calibrated on the run's training samples,
    taken by ``auto``; their outputs stay near the float graphs' and their poses near the float
    poses; new weights make them stale. The fully connected layers (every one here: this tiny
    run's are below the size that gets them in a real run) as dynamically quantised MatMul."""
    onnx = pytest.importorskip("onnx")
    pytest.importorskip("onnxruntime")
    from posevox.runtime import quantize
    from posevox.runtime.backends import INT8_GRAPHS, int8_current

    monkeypatch.setattr(quantize, "FC_INT8_MIN_BYTES", 0)
    assert main(["export", str(run_dir), "--onnx"]) == 0
    with pytest.raises(RunError, match="--int8"):
        Estimator.load(run_dir, InferenceConfig(backend="onnx-int8"))
    # unchecked (auto serves them): a 1-epoch run's answers jump between far peaks, and the
    # check's error medians with them (tests/training/test_int8.py checks the check)
    assert main(["export", str(run_dir), "--onnx", "--int8", "--calib-samples", "8",
                 "--no-check"]) == 0
    assert int8_current(RunFolder.open(run_dir))
    g2 = onnx.load(str(run_dir / "onnx" / INT8_GRAPHS[2])).graph
    ops = {n.op_type for n in g2.node}
    assert "Gemm" not in ops and "MatMulInteger" in ops and "QuantizeLinear" in ops, ops
    # every convolution in 8 bits (the patches quantised at the graph's input)
    assert {"patches", "top"} <= {n.input[0] for n in g2.node if n.op_type == "QuantizeLinear"}
    q = Estimator.load(run_dir)
    assert q.backend == "onnx-int8" and q.takes_cells
    f = Estimator.load(run_dir, InferenceConfig(backend="onnx"))
    T = camera_T_c2b()
    rng = np.random.default_rng(4)
    from posevox.runtime.level import level_box
    from posevox.runtime.pipeline import crop_cells, to_base

    cfg = f.config
    assert cfg.voxel.crop_box_m is not None
    for _ in range(4):
        x, y, yaw = rng.uniform(0.3, 0.7), rng.uniform(0.15, 0.35), rng.uniform(0, 360)
        P = scene_points_c(rng, x, y, yaw, T)
        Pb, _ = f.level_frame(to_base(P, T, *level_box(f.workspace, f.level)))
        grids, _ = f.workspace_input([Pb])
        crops, _ = crop_cells([Pb], np.array([[x, y]]), cfg.voxel.crop_box_m,
                              cfg.workspace.min_m[2], cfg.voxel.crop_shape_xyz,
                              cfg.voxel.count_mode)
        # a 1-epoch run: its answers are not confident, its outputs are what to compare
        pairs: list[tuple[Any, Any, Any]] = [(f.net1, q.net1, grids), (f.net2, q.net2, crops)]
        for fl, i8, cells in pairs:
            a, b = fl.forward_cells(cells), i8.forward_cells(cells)
            assert a.keys() == b.keys()
            for k in a:  # within 5 % of the output's magnitude
                scale = float(a[k].abs().max())
                assert float((a[k] - b[k]).abs().max()) <= 0.05 * scale, k
        assert q.predict(P, T).found
    w8 = run_dir / "stage1.safetensors"
    from safetensors.torch import load_file, save_file

    sd = load_file(str(w8))
    key = next(k for k in sd if k.endswith("weight"))
    sd[key] = sd[key] * 1.01
    save_file(sd, str(w8))
    assert not int8_current(RunFolder.open(run_dir))


def test_auto_exports_graphs_of_an_older_exporter_again(run_dir: Path,
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    """Graphs of the current weights but an older graph form: ``auto`` exports them again once
    (a writable run), keeping the record of the INT8 graphs of the same weights; an explicit
    ``onnx`` backend serves the old ones as they are."""
    import json

    from posevox.runtime.backends import GRAPH_FORMAT

    assert main(["export", str(run_dir), "--onnx"]) == 0
    meta_path = run_dir / "onnx" / "export.json"
    meta = json.loads(meta_path.read_text())
    assert meta["graph_format"] == GRAPH_FORMAT
    old = {k: v for k, v in meta.items() if k != "graph_format"}  # as an older exporter wrote
    old["int8"] = {"weights_sha256": meta["weights_sha256"], "n": 0}
    meta_path.write_text(json.dumps(old))
    capsys.readouterr()
    served = Estimator.load(run_dir, InferenceConfig(backend="onnx")).backend
    assert served == "onnx"  # served as they are
    assert "exporting" not in capsys.readouterr().err
    # onnx-int8 where an earlier test left INT8 graph files: the record says they are current
    assert Estimator.load(run_dir).backend in ("onnx", "onnx-int8")
    assert "graphs of an older exporter" in capsys.readouterr().err
    again = json.loads(meta_path.read_text())
    assert again["graph_format"] == GRAPH_FORMAT and again["int8"] == old["int8"]
    Estimator.load(run_dir)
    assert "exporting" not in capsys.readouterr().err  # once
    meta_path.write_text(json.dumps(meta))  # as the export wrote it (no INT8 record)
