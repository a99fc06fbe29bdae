"""The accuracy budget of a grasp: success rate against position and yaw error of the pose.

``posevox grasp-trials --pose-noise X_CM YAW_DEG`` grasps from the true pose moved X_CM in a
random direction and turned YAW_DEG in a random sense (no estimator); this sweeps position
errors at zero yaw error and yaw errors at zero position error, for each object, on the same
placements, and plots success rate against each: how accurate an estimator must be for these
strategies, this gripper and these objects.

    nice -n 10 .venv/bin/python bench/grasp_budget.py --attempts 20 \
        --out out/bench/grasp_budget.json --plot out/bench/grasp_budget.png

prints one JSON object: per object, per error, the success rate and outcomes.
``--per-strategy`` sweeps each strategy alone (``object/strategy``): the measurement behind a
strategy's declared ``yaw: tolerance_deg`` (grasp-strategies/1), e.g.

    nice -n 10 .venv/bin/python bench/grasp_budget.py --per-strategy --attempts 10 \
        --position-cm 0 --yaw-deg 10 20 30 --objects detergent watering_pot ladle mug \
        ycb_mug ycb_pitcher --out out/bench/grasp_budget_strategies.json \
        --plot out/bench/grasp_budget_strategies.png

``--turns A B ...`` grasps each strategy (of ``--strategy NAME`` or all) from the true pose but
turned about its declared yaw axis by each angle (the object turned under the hand): whether a
rim grasp holds at every turn (``symmetry: any``) or how far from its taught turn it holds, e.g.

    nice -n 10 .venv/bin/python bench/grasp_budget.py --objects ycb_mug --strategy rim \
        --turns 0 15 30 60 90 120 180 240 300 330 345 --attempts 3 \
        --out out/bench/grasp_turns_ycb_mug.json

``trust --object OBJ --run RUN``: whether the planner's trust rules keep the estimates they let
through within that budget (:data:`TRUST_DOC`).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import zoo
from posevox._io import atomic_path, atomic_write_json
from posevox.frames import angle_diff_deg
from posevox.grasp.decide import DecisionConfig, decide_grasp
from posevox.grasp.planning import upright_pose
from posevox.grasp.strategies import StrategySet, YawDependence, find_strategies, load_strategies
from posevox.grasp.trials import TrialsConfig, run_trials

POSITION_CM = (0.0, 0.5, 1.0, 1.5, 2.0, 3.0, 4.0)
YAW_DEG = (0.0, 5.0, 10.0, 15.0, 20.0, 30.0, 45.0)


def main() -> None:
    if sys.argv[1:2] == ["trust"]:
        trust_main(sys.argv[2:])
        return
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--objects", nargs="+", default=["detergent", "watering_pot", "ladle"],
                    choices=["detergent", "watering_pot", "ladle", "mug", *zoo.YCB_OBJECTS])
    ap.add_argument("--attempts", type=int, default=20)
    ap.add_argument("--position-cm", type=float, nargs="+", default=list(POSITION_CM))
    ap.add_argument("--yaw-deg", type=float, nargs="+", default=list(YAW_DEG))
    ap.add_argument("--strategies-dir", type=Path, default=Path("out/bench/table2_work/strategies"),
                    help="where bench/table2.py wrote the YCB scans' taught strategies")
    ap.add_argument("--work", type=Path, default=Path("out/bench/grasp_budget_work"))
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--turns", type=float, nargs="+", metavar="DEG",
                    help="grasp each strategy turned about its yaw axis by these angles, from "
                    "the true pose (no position or yaw sweep)")
    ap.add_argument("--strategy", nargs="+", metavar="NAME", help="only these strategies")
    ap.add_argument("--per-strategy", action="store_true",
                    help="sweep each strategy alone (those that hold at any yaw: position only)")
    ap.add_argument("--out", type=Path, default=Path("out/bench/grasp_budget.json"))
    ap.add_argument("--plot", type=Path, default=Path("out/bench/grasp_budget.png"))
    args = ap.parse_args()
    res: dict[str, Any] = {}
    t0 = time.perf_counter()
    for key in args.objects:
        obj = zoo.object_source(key)
        strategies = (load_strategies(args.strategies_dir / f"{key}.yaml") if key.startswith("ycb")
                      else find_strategies(obj))
        strategies = strategies.select(args.strategy)
        if args.turns:
            res.update(_turns(key, obj, strategies, args))
            continue
        groups = ([(f"{key}/{n}", strategies.select([n])) for n in strategies.names()]
                  if args.per_strategy else [(key, strategies)])
        for label, group in groups:
            free = all(st.yaw.free for st in group.strategies)
            sweep = [(p, 0.0) for p in args.position_cm] + [
                (0.0, y) for y in args.yaw_deg if y > 0 and not (args.per_strategy and free)]
            res[label] = []
            for cm, deg in sweep:
                cfg = TrialsConfig(object=obj, attempts=args.attempts, seed=args.seed,
                                   control=False, pose_noise=(cm, deg), pictures=False)
                s = run_trials(cfg, args.work / label / f"{cm:g}cm_{deg:g}deg", group,
                               mode="overwrite", progress=False)
                res[label].append({"position_cm": cm, "yaw_deg": deg,
                                   "success_rate": s["success_rate"],
                                   "outcomes": s["outcomes"], "attempts": s["attempts"],
                                   "replaced": s["replaced"]})
                print(f"[budget] {label} {cm:g} cm {deg:g} deg: {s['success_rate']:.2f}",
                      file=sys.stderr, flush=True)
    report = {"command": " ".join(sys.argv), "attempts": args.attempts,
              "wall_s": round(time.perf_counter() - t0, 1), "objects": res,
              "plot": str(args.plot)}
    if not args.turns:
        _plot(res, args.plot)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(args.out, report)
    print(json.dumps(report, indent=1))


def _turns(key: str, obj: str, strategies: StrategySet,
           args: argparse.Namespace) -> dict[str, Any]:
    """Each strategy alone, turned about its yaw axis by each of ``args.turns`` (its declared
    symmetry set aside, so the planner tries that turn only), from the true pose."""
    out: dict[str, Any] = {}
    for st in strategies.strategies:
        label = f"{key}/{st.name}"
        out[label] = []
        for turn in args.turns:
            fixed = replace(st.turned(turn), name=f"{st.name}_turned_{turn:g}",
                            yaw=YawDependence(1, st.yaw.axis_xy_m))
            group = replace(strategies, strategies=(fixed,))
            cfg = TrialsConfig(object=obj, attempts=args.attempts, seed=args.seed + int(turn),
                               control=False, pose_noise=(0.0, 0.0), pictures=False)
            s = run_trials(cfg, args.work / label / f"turn_{turn:g}", group, mode="overwrite",
                           progress=False)
            out[label].append({"turn_deg": turn, "axis_xy_m": list(st.yaw.axis_xy_m),
                               "success_rate": s["success_rate"], "outcomes": s["outcomes"],
                               "attempts": s["attempts"], "replaced": s["replaced"]})
            print(f"[budget] {label} turned {turn:g} deg: {s['success_rate']:.2f}",
                  file=sys.stderr, flush=True)
    return out


def _plot(res: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    for key, rows in res.items():
        pos = [r for r in rows if r["yaw_deg"] == 0.0]
        yaw = [r for r in rows if r["position_cm"] == 0.0]
        a.plot([r["position_cm"] for r in pos], [100 * r["success_rate"] for r in pos], "o-",
               label=key)
        b.plot([r["yaw_deg"] for r in yaw], [100 * r["success_rate"] for r in yaw], "o-",
               label=key)
    a.set_xlabel("position error of the pose, cm (yaw exact)")
    b.set_xlabel("yaw error of the pose, degrees (position exact)")
    a.set_ylabel("grasp success, %")
    for ax in (a, b):
        ax.grid(alpha=0.3)
        ax.set_ylim(-5, 105)
        ax.axhline(95, color="grey", ls=":", lw=1)
    a.legend(fontsize=8)
    fig.suptitle("The accuracy a grasp needs (simulated cell, taught strategies, Panda hand)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=100)
    plt.close(fig)


# ------------------------------------------------------- trust: what the rules let through

TRUST_DOC = """What the planner's trust rules let through, and whether it was right to: are the
estimates they allow within the budget?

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

    nice -n 10 .venv/bin/python bench/grasp_budget.py trust --object ycb_mug \\
        --run /work/cache/zoo/ycb_mug_run \\
        --strategies out/bench/table2_work/strategies/ycb_mug.yaml \\
        --n 300 --out out/bench/grasp_trust_ycb_mug.json

prints a table and writes the JSON (per prediction too).
"""


def _axis_b(x: float, y: float, yaw_deg: float, axis: tuple[float, float]) -> np.ndarray:
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    return np.array([x + c * axis[0] - s * axis[1], y + s * axis[0] + c * axis[1]])


def trust_main(argv: list[str]) -> None:
    """``grasp_budget.py trust``: what the trust rules let through (:data:`TRUST_DOC`)."""
    from posevox.lab import Lab, LabConfig
    from posevox.lab.scene import footprint_xy, sample_upright_pose
    from posevox.runtime import Estimator

    ap = argparse.ArgumentParser(prog="grasp_budget.py trust",
                                 description=TRUST_DOC.strip().splitlines()[0])
    ap.add_argument("--object", required=True, help="a zoo key (ycb_mug) or a built-in name")
    ap.add_argument("--run", type=Path, required=True)
    ap.add_argument("--strategies", type=Path, help="default: the built-in object's")
    ap.add_argument("--n", type=int, default=300)
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--candidate-mass", type=float, nargs="+", default=[0.0, 0.5, 0.8])
    ap.add_argument("--out", type=Path, default=Path("out/bench/grasp_trust.json"))
    args = ap.parse_args(argv)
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
        capture = lab.capture(upright_pose(x, y, yaw, lab.rest_z_m), r_cap)
        pred = est.predict(capture.points_c(), lab.T_c2b)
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
    summary = _trust_summary(rows, args.candidate_mass)
    report = {"command": " ".join(sys.argv), "object": args.object, "run": str(args.run),
              "strategies": {s.name: s.yaw.describe() for s in strategies.strategies},
              "threshold": est.threshold, "n": args.n,
              "wall_s": round(time.perf_counter() - t0, 1), "summary": summary,
              "predictions": rows}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(args.out, report)
    print(json.dumps({k: v for k, v in report.items() if k != "predictions"}, indent=1))


def _trust_summary(rows: list[dict[str, Any]], masses: list[float]) -> dict[str, Any]:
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
