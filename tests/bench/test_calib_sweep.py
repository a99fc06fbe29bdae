"""bench/calib_sweep.py: with re-levelling, a run's answer stays put under a wrongly calibrated
T_c2b (the correction recovers the perturbation); the sweep writes its table and JSON."""

from __future__ import annotations

import json
import math
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "training"))

from synthetic_scenes import camera_T_c2b, scene_points_c, write_dataset

import calib_sweep as cs
from posevox.frames import angle_diff_deg
from posevox.runtime import Estimator
from posevox.training import train


@pytest.fixture(scope="module")
def run_and_data(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    base = tmp_path_factory.mktemp("sweep")
    data = write_dataset(base / "data", 16, seed=4)
    return train(data, base / "run", epochs=1, progress=False), data


@pytest.mark.parametrize(("dz", "tilt", "az"), [(0.01, 0.0, 0.0), (0.0, 4.0, 90.0),
                                                (0.012, 3.0, 210.0)])
def test_relevelled_answer_stays_put_under_a_wrong_calibration(
    run_and_data: tuple[Path, Path], dz: float, tilt: float, az: float
) -> None:
    run, _ = run_and_data
    est = Estimator.load(run)
    assert est.level.enabled  # the fast preset re-levels by default
    T = camera_T_c2b()
    P = scene_points_c(np.random.default_rng(3), 0.45, 0.3, 60.0, T)
    ref = est.predict(P, T)
    E = cs.perturbation(dz, tilt, az, (0.5, 0.25))
    p = est.predict(P, E @ T)
    # the correction found is the perturbation ...
    assert p.level is not None and p.level.applied
    assert p.level.dz_m == pytest.approx(dz, abs=5e-4)
    assert p.level.tilt_deg == pytest.approx(tilt, abs=0.1)
    # ... and the answer is the unperturbed one, seen in the perturbed frame
    x, y, yaw = cs.moved_label(E, ref.x_m, ref.y_m, ref.yaw_deg)
    assert (p.x_m, p.y_m) == pytest.approx((x, y), abs=2e-3)
    assert abs(float(angle_diff_deg(p.yaw_deg, yaw))) < 1.0
    assert p.confidence == pytest.approx(ref.confidence, abs=0.05)
    # without re-levelling the run sees another scene: its slice above the floor moved
    q = est.with_options(level=replace(est.level, enabled=False)).predict(P, E @ T)
    assert q.level is not None and not q.level.applied and q.level.reason == "off"


def test_sweep_writes_table_and_json(run_and_data: tuple[Path, Path], tmp_path: Path,
                                     capsys: pytest.CaptureFixture[str]) -> None:
    run, data = run_and_data
    out = tmp_path / "sweep.json"
    assert cs.main([str(run), str(data), "--n", "2", "--out", str(out)]) == 0
    res = json.loads(out.read_text())
    assert res["n"] == 2 and len(res["cases"]) == 2 * (len(cs.CASES) + len(cs.ORIGIN_CASES))
    on = [r for r in res["cases"] if r["level"]]
    names = {c[0] for c in cs.CASES}
    assert all(r["level_applied"] == 2 for r in on if r["case"] in names)
    turned = [r for r in res["cases"] if r["case"] not in names]
    assert turned and all(0 <= r["refused_calibration"] <= 2 for r in turned)
    assert all(r["within_or_refused"] >= r["within_1cm_5deg"] for r in res["cases"])
    tilted = next(r for r in on if r["case"] == "tilted 4 deg (about x)")
    assert tilted["level_tilt_deg_mean"] == pytest.approx(4.0, abs=0.1)
    assert math.isfinite(tilted["ms_median"])
    assert "tilted 4 deg (about x)" in capsys.readouterr().out  # the table


def test_a_turn_at_the_origin_is_a_rotation_about_the_base_axes() -> None:
    E = cs.turned_at_origin(8.0, 0.0)
    p = E[:3, :3] @ [0.5, 0.25, 0.0] + E[:3, 3]
    # about y: the bench under the workspace centre drops by 0.5 sin(8 deg), y stays
    assert p == pytest.approx([0.5 * math.cos(math.radians(8)), 0.25,
                               -0.5 * math.sin(math.radians(8))])
    assert np.allclose(E[:3, 3], 0.0) and np.allclose(E[:3, :3] @ E[:3, :3].T, np.eye(3))
    q = cs.turned_at_origin(0.0, 8.0)[:3, :3] @ [0.5, 0.25, 0.0]
    assert q[0] == pytest.approx(0.5) and q[2] == pytest.approx(0.25 * math.sin(math.radians(8)))
