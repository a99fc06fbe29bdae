"""What the planner's trust rules let through, and whether it was right to.

For a trained run and its object, ``--n`` unmarked objects are placed at random on the bench and
seen by the grasp cell's camera (the lab's sensor model, as ``posevox grasp-trials`` sees them);
each prediction goes through :func:`posevox.grasp.decide.decide_grasp` with the object's
strategies and is scored against the truth:

* ``yaw_free``: the estimates a yaw-free strategy (``symmetry: any``) was allowed on, and how far
  its axis was from the true axis (``axis_error_cm``: what such a grasp depends on; the yaw
  itself does not matter to it);
* ``yaw_tolerance``: for each ``--candidate-mass`` M (the rule's ``min_candidate_mass``), the
  estimates an order-n strategy was allowed on because its candidates fold within its
  tolerance, and of them ``outside_tolerance``: the true yaw was further from the planned yaw
  than the strategy's tolerance (the grasp would have been planned wrong). M = 0 is the rule
  without the mass condition;
* the declines, by rule.

    nice -n 10 .venv/bin/python bench/grasp_trust.py --object ycb_mug \\
        --run /work/cache/zoo/ycb_mug_run \\
        --strategies out/bench/table2_work/strategies/ycb_mug.yaml \\
        --n 300 --out out/bench/grasp_trust_ycb_mug.json

prints a table and writes the JSON (per prediction too).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import zoo
from posevox._io import atomic_write_json
from posevox.frames import angle_diff_deg
from posevox.grasp.decide import DecisionConfig, decide_grasp
from posevox.grasp.planning import upright_pose
from posevox.grasp.strategies import find_strategies, load_strategies


def _axis_b(x: float, y: float, yaw_deg: float, axis: tuple[float, float]) -> np.ndarray:
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    return np.array([x + c * axis[0] - s * axis[1], y + s * axis[0] + c * axis[1]])


def main() -> None:
    from posevox.lab import Lab, LabConfig
    from posevox.lab.scene import footprint_xy, sample_upright_pose
    from posevox.runtime import Estimator

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--object", required=True, help="a zoo key (ycb_mug) or a built-in name")
    ap.add_argument("--run", type=Path, required=True)
    ap.add_argument("--strategies", type=Path, help="default: the built-in object's")
    ap.add_argument("--n", type=int, default=300)
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--candidate-mass", type=float, nargs="+", default=[0.0, 0.5, 0.8])
    ap.add_argument("--out", type=Path, default=Path("out/bench/grasp_trust.json"))
    args = ap.parse_args()
    obj = zoo.object_source(args.object)
    strategies = load_strategies(args.strategies) if args.strategies else find_strategies(obj)
    est = Estimator.load(args.run)
    lab = Lab(LabConfig(object=obj, markers=False), seed=args.seed, nthreads=1)
    fp = footprint_xy(lab.object_mesh)
    t0 = time.perf_counter()
    rows: list[dict[str, Any]] = []
    for k in range(args.n):
        r_place, r_cap = np.random.default_rng([args.seed, k]).spawn(2)
        x, y, yaw = sample_upright_pose(fp, r_place, 0.0)
        pred = est.predict(lab.capture(upright_pose(x, y, yaw), r_cap).points_c(), lab.T_c2b)
        row: dict[str, Any] = {"truth": [round(x, 5), round(y, 5), round(yaw, 3)],
                               "prediction": pred.to_json(), "by_mass": {}}
        for mass in args.candidate_mass:
            d = decide_grasp(pred, strategies, DecisionConfig(min_candidate_mass=mass))
            checks = {}
            for s in d.strategies:
                rule = d.rules[s.name]
                if rule == "yaw_free":
                    err = _axis_b(pred.x_m, pred.y_m, pred.yaw_deg, s.yaw.axis_xy_m) - \
                        _axis_b(x, y, yaw, s.yaw.axis_xy_m)
                    checks[s.name] = {"rule": rule,
                                      "axis_error_cm": round(100 * float(np.hypot(*err)), 3)}
                elif rule == "yaw_tolerance":
                    base = next(b for b in strategies.strategies if b.name == s.name)
                    period = base.yaw.period_deg()
                    off = float(angle_diff_deg(d.yaw_deg[s.name], yaw))
                    off = (off + period / 2) % period - period / 2
                    checks[s.name] = {"rule": rule, "yaw_error_deg": round(off, 2),
                                      "outside_tolerance": abs(off) > base.yaw.tolerance_deg}
            row["by_mass"][f"{mass:g}"] = {"rule": d.rule, "allowed": checks}
        if pred.found:
            row["e_xy_cm"] = round(100 * math.hypot(pred.x_m - x, pred.y_m - y), 3)
            row["e_yaw_deg"] = round(float(angle_diff_deg(pred.yaw_deg, yaw)), 2)
        rows.append(row)
        if (k + 1) % 50 == 0:
            print(f"[trust] {k + 1}/{args.n}", file=sys.stderr, flush=True)
    summary = _summarise(rows, args.candidate_mass)
    report = {"command": " ".join(sys.argv), "object": args.object, "run": str(args.run),
              "strategies": {s.name: s.yaw.describe() for s in strategies.strategies},
              "threshold": est.threshold, "n": args.n,
              "wall_s": round(time.perf_counter() - t0, 1), "summary": summary,
              "predictions": rows}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(args.out, report)
    print(json.dumps({k: v for k, v in report.items() if k != "predictions"}, indent=1))


def _summarise(rows: list[dict[str, Any]], masses: list[float]) -> dict[str, Any]:
    out: dict[str, Any] = {"confident": sum(r["prediction"]["ok"] for r in rows),
                           "not_confident": sum(not r["prediction"]["ok"] for r in rows)}
    pc = [r["prediction"]["position_confidence"] for r in rows]
    out["position_confidence_min"] = round(min(pc), 3) if pc else None
    for mass in masses:
        key = f"{mass:g}"
        rules: dict[str, int] = {}
        axis: list[float] = []
        tol_n = tol_bad = 0
        for r in rows:
            b = r["by_mass"][key]
            rules[b["rule"]] = rules.get(b["rule"], 0) + 1
            for c in b["allowed"].values():
                if c["rule"] == "yaw_free":
                    axis.append(c["axis_error_cm"])
                elif c["rule"] == "yaw_tolerance":
                    tol_n += 1
                    tol_bad += int(c["outside_tolerance"])
        out[f"min_candidate_mass={key}"] = {
            "rules": rules,
            "yaw_free_axis_error_cm": {"max": round(max(axis), 3), "median":
                                       round(float(np.median(axis)), 3)} if axis else None,
            "yaw_tolerance_allowed": tol_n, "yaw_tolerance_outside_tolerance": tol_bad}
    return out


if __name__ == "__main__":
    main()
