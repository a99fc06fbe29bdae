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
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

import zoo
from posevox._io import atomic_path, atomic_write_json
from posevox.grasp.strategies import StrategySet, YawDependence, find_strategies, load_strategies
from posevox.grasp.trials import TrialsConfig, run_trials

POSITION_CM = (0.0, 0.5, 1.0, 1.5, 2.0, 3.0, 4.0)
YAW_DEG = (0.0, 5.0, 10.0, 15.0, 20.0, 30.0, 45.0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--objects", nargs="+", default=["detergent", "watering_pot", "ladle"],
                    choices=["detergent", "watering_pot", "ladle", "mug", "ycb_mug",
                             "ycb_pitcher"])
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
            group = StrategySet(strategies.object, (fixed,), strategies.gripper)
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


if __name__ == "__main__":
    main()
