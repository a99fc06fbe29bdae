"""Issue 18's benchmarks on a tiny run: ``bench/latency.py``'s limits and its accuracy of the
variants on the same samples, ``bench/refine_check.py``'s gates and diagnostics."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "training"))

from synthetic_scenes import write_dataset

import latency as lat
import refine_check as rc
from posevox.training import train


@pytest.fixture(scope="module")
def run_and_data(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    pytest.importorskip("onnxruntime")
    base = tmp_path_factory.mktemp("speed")
    data = write_dataset(base / "data", 20, seed=8)
    return train(data, base / "run", epochs=1, progress=False), data


def test_limits_are_bytes_over_bandwidth_and_flops_over_the_conv_rate(
    run_and_data: tuple[Path, Path],
) -> None:
    from posevox.runtime.backends import export_onnx

    run, _ = run_and_data
    export_onnx(run)
    sizes = {"n_cloud": 1000.0, "n_read": 600.0, "n_box": 500.0, "n_workspace": 100.0,
             "cells_workspace": 50.0, "cells_crop": 40.0, "stage2_rows": 2.0, "passes": 2.0}
    rates = {"copy": {"best_gb_s": 1.0}, "conv_fp32": {"best_gflop_s": 1.0},
             "conv_int8": {"best_gflop_s": 2.0}}
    dense = lat.stage_limits(str(run), sizes, rates, cells=False, int8=False)
    cells = lat.stage_limits(str(run), sizes, rates, cells=True, int8=True)
    assert dense["to_base"]["limit_ms"] == pytest.approx((1000 + 500) * 24 / 1e9 * 1e3)
    # the ray cut reads only the pixels whose rays can meet the box
    rays = lat.stage_limits(str(run), sizes, rates, cells=True, int8=False, rays=True)
    assert rays["to_base"]["limit_ms"] == pytest.approx((600 + 500) * 24 / 1e9 * 1e3)
    assert cells["workspace_voxels"]["bytes"] < dense["workspace_voxels"]["bytes"]
    # the rest graphs hold fewer FLOPs than the whole nets; INT8 at twice the rate here
    assert cells["stage1"]["flops"] < dense["stage1"]["flops"]
    assert cells["stage2"]["limit_ms"] == pytest.approx(cells["stage2"]["limit_fp32_ms"] / 2)
    assert dense["chain"]["limit_ms"] == pytest.approx(
        sum(v["limit_ms"] for k, v in dense.items() if k != "chain"))


def test_the_variants_answer_on_the_same_samples(run_and_data: tuple[Path, Path]) -> None:
    run, data = run_and_data
    acc = lat.accuracy(str(run), data, ["before", "cells", "cells+reuse",
                                        "cells+reuse+ruleout+rays"])
    assert acc["n"] >= 1
    for v in ("before", "cells", "cells+reuse", "cells+reuse+ruleout+rays"):
        assert acc[v]["n"] == acc["n"]
    assert acc["before"]["max_dxy_m_vs_before"] == 0.0
    # the cells' first layers: the same answers to float rounding
    assert acc["cells"]["max_dxy_m_vs_before"] < 1e-4


def test_refine_check_compares_the_gates_on_the_same_samples(
    run_and_data: tuple[Path, Path],
) -> None:
    run, data = run_and_data
    rows = rc.case_samples(run, data, 3)
    assert rows
    s = rc.summarise(rows)
    assert s["n"] == len(rows)
    for v in ("none", "same", "holdout", "from_truth", "dense"):
        assert np.isfinite(s[v]["e_x_cm"]) and np.isfinite(s[v]["yaw_err_deg"])
    for g in ("same", "holdout"):
        assert 0.0 <= s[g]["refined_share"] <= 1.0
        assert 0.0 <= s[g]["worse_share_of_refined"] <= 1.0
    assert rc._err((0.1, 0.2, 359.0), (0.1, 0.19, 1.0)) == pytest.approx((0.0, 1.0, 2.0))
