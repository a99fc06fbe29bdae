"""bench/baselines.py's bookkeeping: which zoo objects it measures with --no-build (a finished
dataset without a run gets the baselines alone), and its table, targets and plots where an
object has no posevox rows."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))

import baselines as bb


def _record(yaw_err_deg: float, n: int = 8) -> tuple[dict[str, list[Any]], Any]:
    rng = np.random.default_rng(0)
    xy = rng.uniform(0.2, 0.6, (n, 2))
    yaw = rng.uniform(0.0, 360.0, n)
    rec: dict[str, list[Any]] = {
        "x": list(xy[:, 0] + 0.001), "y": list(xy[:, 1]), "yaw": list(yaw + yaw_err_deg),
        "ms": [10.0] * n, "cpu_ms": [5.0] * n, "confidence": [1.0] * n,
        "refined": [False] * n, "refine_ms": [0.0] * n, "refine_cpu_ms": [0.0] * n,
        "note": [""] * n,
    }
    return rec, SimpleNamespace(xy=xy, yaw=yaw)


def test_no_build_takes_finished_runs_and_datasets_only(tmp_path: Path) -> None:
    assert "skipped" in bb.zoo_entry(tmp_path, "mug", build=False)
    (tmp_path / "mug_data").mkdir()
    (tmp_path / "mug_data" / "labels.csv").write_text("")  # unfinished: no zoo.json yet
    assert "not a finished zoo dataset" in bb.zoo_entry(tmp_path, "mug", build=False)["skipped"]
    (tmp_path / "mug_data" / "zoo.json").write_text(json.dumps({"key": "k"}))
    e = bb.zoo_entry(tmp_path, "mug", build=False)
    assert e["run"] is None and "no finished zoo run" in e["run_skipped"]
    (tmp_path / "mug_run").mkdir()
    (tmp_path / "mug_run" / "zoo.json").write_text(json.dumps({"done": False}))
    assert bb.zoo_entry(tmp_path, "mug", build=False)["run"] is None
    (tmp_path / "mug_run" / "zoo.json").write_text(json.dumps({"done": True}))
    assert bb.zoo_entry(tmp_path, "mug", build=False)["run"] == str(tmp_path / "mug_run")


def test_an_object_without_posevox_rows_is_tabled_and_plotted(tmp_path: Path) -> None:
    def summary(err: float) -> dict[str, Any]:
        rec, smp = _record(err)
        return bb.summarise(rec, smp, (0.5, 0.25))

    full = {m: summary(e) for m, e in zip(bb.METHODS, (80.0, 3.0, 9.0, 1.0, 0.5))}
    only = {m: summary(e) for m, e in zip(("pca", "icp", "template"), (70.0, 2.0, 4.0))}
    objects = {"mug": {"table": full}, "ycb_drill": {"table": only}}
    names = list(bb.METHODS)
    rows = bb.table(objects, names).splitlines()[2:]
    assert len(rows) == 5 + 3
    assert not any(r.startswith("| ycb_drill | posevox") for r in rows)
    assert abs(full["icp"]["yaw_err_deg"] - 3.0) < 1e-9 and full["icp"]["flip_share"] == 0.0
    t = bb.targets(objects, names)
    assert t["mug"]["posevox_yaw_below_best_baseline"] and t["mug"]["best_baseline"] == "icp"
    assert "posevox_yaw_below_best_baseline" not in t["ycb_drill"]
    bb.plot_table(tmp_path / "t.png", objects, names)
    conds = [*(f"noise_x{k:g}" for k in bb.NOISE), *(f"occlusion_{round(100 * f)}"
                                                     for f in bb.OCCLUSION),
             *(f"density_{k}" for k in bb.DENSITY[1:])]
    bb.plot_stress(tmp_path / "s.png", {"mug": {c: full for c in conds},
                                        "ycb_drill": {c: only for c in conds}}, names)
    assert (tmp_path / "t.png").stat().st_size > 10_000
    assert (tmp_path / "s.png").stat().st_size > 10_000
