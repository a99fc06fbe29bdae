"""INT8 graphs made and checked at the end of ``posevox train``: the check answers the
validation split on both graph kinds, ``auto`` serves INT8 graphs that passed and not ones
that failed, and ``export --int8 --no-check`` leaves them unchecked (served)."""

from __future__ import annotations

import contextlib
import io
import json
import sys
from pathlib import Path
from typing import Any

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from synthetic_scenes import write_dataset

from posevox.cli.main import main
from posevox.runs import RunFolder
from posevox.runtime import Estimator, InferenceConfig
from posevox.training import int8


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    pytest.importorskip("onnx")
    pytest.importorskip("onnxruntime")
    base = tmp_path_factory.mktemp("int8")
    data = write_dataset(base / "data", 20, seed=3)
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(["train", str(data), "--out", str(base / "run"), "--epochs", "1"]) == 0
    return base / "run", buf.getvalue()


def _check(run: Path) -> Any:
    return json.loads((run / "onnx" / "export.json").read_text())["int8"].get("check")


def test_train_makes_and_checks_int8_graphs(trained: tuple[Path, str]) -> None:
    run, printed = trained
    check = _check(run)
    assert check is not None and "INT8 graphs made and checked" in printed, printed
    ds = RunFolder.open(run).stats["datasets"][0]["root"]
    from posevox.data import Dataset

    n_val = len(Dataset.open(ds).split_indices("val", seed=0))
    assert check["float"]["n"] == check["int8"]["n"] == n_val > 0
    ok, rule, decided = int8.int8_passes(check["float"], check["int8"])
    assert ok == check["passed"] and rule == check["rule"] and decided == check["decided"]
    for k in ("float", "int8"):  # the errors on the samples both answered
        assert check[k]["n_errors"] == check["float"]["n_errors"] <= n_val
        assert check[k]["median_e_xy_cm"] is not None and check[k]["mean_yaw_err_deg"] >= 0
    assert decided.split(";")[0].split(" ")[0] in printed
    served = Estimator.load(run).backend
    assert served == ("onnx-int8" if check["passed"] else "onnx")
    assert ("passed" if check["passed"] else "failed") in printed


def test_a_failed_check_is_not_served(trained: tuple[Path, str],
                                      monkeypatch: pytest.MonkeyPatch) -> None:
    run, _ = trained
    # a rule no graphs can pass: the INT8 answers would have to be right more often
    monkeypatch.setattr(int8, "MAX_RIGHT_LOSS", -1.0)
    monkeypatch.setattr(int8, "MAX_RIGHT_LOSS_SAMPLES", -1)
    res = int8.make_int8(run, n=8)
    assert res["check"]["passed"] is False and "failed" in res["line"]
    # the all-8-bit graphs failed, so graphs with stage 2's front in float were tried too:
    # the patches and the crop's top map never quantised, its first body layer reads float
    assert res["check"]["first"]["passed"] is False
    assert "with stage 2's front in float" in res["line"]
    import onnx

    g2 = onnx.load(str(run / "onnx" / "stage2_patches.int8.onnx")).graph
    assert not {"patches", "top"} & {n.input[0] for n in g2.node if n.op_type == "QuantizeLinear"}
    conv_in = {n.name: n.input[0] for n in g2.node if n.op_type == "Conv"}
    assert "DequantizeLinear" not in conv_in["/body/body.0/conv/Conv"]
    assert "DequantizeLinear" in conv_in["/body/body.1/conv/Conv"]
    meta = json.loads((run / "onnx" / "export.json").read_text())["int8"]
    assert meta["float_front"] is True and meta["check"]["first"]["float_front"] is False
    assert Estimator.load(run).backend == "onnx"
    forced = Estimator.load(run, InferenceConfig(backend="onnx-int8"))
    assert forced.backend == "onnx-int8"  # forced: served
    monkeypatch.undo()
    assert main(["export", str(run), "--onnx", "--int8", "--calib-samples", "8",
                 "--no-check"]) == 0
    assert _check(run) is None
    assert Estimator.load(run).backend == "onnx-int8"  # unchecked: the user's choice


def test_the_rule() -> None:
    f: dict[str, Any] = {"n": 100, "right": 80, "trusted_wrong": 2}
    assert int8.int8_passes(f, {"n": 100, "right": 78, "trusted_wrong": 3})[0]
    assert not int8.int8_passes(f, {"n": 100, "right": 77, "trusted_wrong": 2})[0]
    assert not int8.int8_passes(f, {"n": 100, "right": 80, "trusted_wrong": 4})[0]
    small = {"n": 20, "right": 10, "trusted_wrong": 0}
    assert int8.int8_passes(small, {"n": 20, "right": 8, "trusted_wrong": 1})[0]
    assert not int8.int8_passes(small, {"n": 20, "right": 7, "trusted_wrong": 0})[0]


def test_no_validation_split_no_int8_graphs(trained: tuple[Path, str],
                                            monkeypatch: pytest.MonkeyPatch) -> None:
    """A run whose datasets hold no validation sample (a fine-tuning on a few labels) gets no
    INT8 graphs from train: nothing to check them on."""
    import numpy as np

    run, _ = trained
    before = (run / "onnx" / "export.json").read_text()
    sets, _ = int8._val_sets(RunFolder.open(run))
    monkeypatch.setattr(int8, "_val_sets", lambda r: (sets, [np.zeros(0, np.int64)]))
    res = int8.make_int8(run)
    assert res["written"] == [] and res["check"] is None
    assert "no validation split" in res["line"]
    assert (run / "onnx" / "export.json").read_text() == before


def test_evaluate_on_either_graph(trained: tuple[Path, str]) -> None:
    """``posevox evaluate --backend``: the same samples on the float and the INT8 graphs, the
    backend named in the result."""
    run, _ = trained
    data = RunFolder.open(run).stats["datasets"][0]["root"]
    for backend in ("onnx", "onnx-int8"):
        buf = io.StringIO()
        with contextlib.redirect_stdout(buf):
            assert main(["evaluate", str(run), data, "--split", "val", "--json",
                         "--backend", backend]) == 0
        res = json.loads(buf.getvalue().strip().splitlines()[-1])
        assert res["backend"] == backend and res["n"] > 0


def test_the_rule_on_the_errors() -> None:
    """Issue 30: the within share held (89.5 -> 87.5 %) while the position error tripled."""
    f = {"n": 200, "right": 179, "trusted_wrong": 1, "median_e_xy_cm": 0.124,
         "mean_e_xy_cm": 0.20, "median_yaw_err_deg": 1.5, "mean_yaw_err_deg": 3.0}
    q = {**f, "right": 175, "median_e_xy_cm": 0.374}
    ok, _, decided = int8.int8_passes(f, q)
    assert not ok and decided.startswith("failed on median position error 0.374 cm")
    # within 10 %, or within the slack of a small error: passed
    assert int8.int8_passes(f, {**f, "median_e_xy_cm": 0.136, "mean_yaw_err_deg": 3.3})[0]
    tiny = {**f, "median_e_xy_cm": 0.05}
    assert int8.int8_passes(tiny, {**tiny, "median_e_xy_cm": 0.069})[0]
    assert not int8.int8_passes(tiny, {**tiny, "median_e_xy_cm": 0.071})[0]
    ok, _, decided = int8.int8_passes(f, {**f, "mean_yaw_err_deg": 3.4})
    assert not ok and "mean yaw error 3.400 deg" in decided
    ok, _, decided = int8.int8_passes(f, {**f, "median_yaw_err_deg": 1.5})
    assert ok and decided.startswith("passed; the closest to its bound")
    # a check recorded before the errors were: the counts alone
    old = {"n": 200, "right": 179, "trusted_wrong": 1}
    assert int8.int8_passes(old, {**old, "right": 176})[0]
