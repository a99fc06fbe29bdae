"""The same placements seen by the grasp cell and by the lab a run was trained on: why the
cell's estimates are worse than the run's test split, factor by factor.

Placement k is drawn as ``posevox grasp-trials`` draws it (``default_rng([seed, k])``: an
upright pose anywhere on the board, the handle any way), put in the physics cell and left to
settle. The run then estimates the pose from four captures of it, each one factor away from
the next:

* ``cell``: what the trials see: the settled pose, the cell's camera
  (:func:`posevox.grasp.trials.cell_lab_config` of the run), the object unmarked;
* ``cell_marked``: the same, the object with the MoCap markers the training samples wear;
* ``upright``: the cell's camera at the drawn pose, before physics moved it;
* ``lab``: the training lab's own sample at the drawn (x, y, yaw) (``Lab.sample(pose=)``:
  its markers, its randomisation, its distractors): a test-split sample at that pose;
* ``raised``: ``upright`` with the object ``--raise-mm`` higher (a mat under it, a bench a
  little off its plane): how much the run's answers hang on the object's height.

Per capture: the error against the pose it was rendered at, the confidence, whether it is a
flip (yaw more than 90 degrees off) and whether a flip passed the run's threshold; per
placement the settle (lean, sink, drift) and per capture the object's pixels. The summary puts
one line per capture beside the others, and the pairs that differ by one factor (settle,
markers, camera) with the placements whose answer changed between them.

    nice -n 10 .venv/bin/python bench/cell_vs_lab.py /work/cache/zoo/ycb_pitcher_run \\
        --placements 60 --out out/bench/cell_vs_lab_pitcher.json

prints the table and writes one JSON object (``--out``) with every placement's row.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from posevox._io import atomic_write_json
from posevox.errors import PoseVoxError, RunError
from posevox.frames import angle_diff_deg, yaw_deg_from_T

CAPTURES = ("cell", "cell_marked", "upright", "lab", "raised")
# pairs one factor apart: (a, b, the factor b adds to a)
PAIRS = (("upright", "cell", "the settle (physics)"),
         ("cell", "cell_marked", "the markers"),
         ("cell_marked", "lab", "the rest of the training lab (its path, randomisation, "
                                "distractors) and the settle"),
         ("upright", "raised", "the object raised (a mat under it): how much height matters"))
RIGHT_CM, RIGHT_DEG, FLIP_DEG = 1.0, 5.0, 90.0


def settle(T_drawn: np.ndarray, T_settled: np.ndarray) -> dict[str, float]:
    """How physics moved a placement: lean (deg, between the object's z axes), sink (mm, the
    origin's height change, + = up), drift (mm in x, y) and yaw drift (deg)."""
    cos = float(np.clip(T_drawn[:3, 2] @ T_settled[:3, 2], -1.0, 1.0))
    return {"lean_deg": round(math.degrees(math.acos(cos)), 3),
            "rise_mm": round(1000 * float(T_settled[2, 3] - T_drawn[2, 3]), 2),
            "drift_mm": round(1000 * float(np.hypot(*(T_settled[:2, 3] - T_drawn[:2, 3]))), 2),
            "yaw_drift_deg": round(float(angle_diff_deg(yaw_deg_from_T(T_settled),
                                                        yaw_deg_from_T(T_drawn))), 3)}


def score(pred: Any, T_true: np.ndarray, threshold: float) -> dict[str, Any]:
    """One estimate against the pose its capture was rendered at."""
    ok = all(map(math.isfinite, (pred.x_m, pred.y_m, pred.yaw_deg)))
    xy = 100 * math.hypot(pred.x_m - T_true[0, 3], pred.y_m - T_true[1, 3]) if ok else math.inf
    yaw = float(angle_diff_deg(pred.yaw_deg, yaw_deg_from_T(T_true))) if ok else math.inf
    flip = abs(yaw) > FLIP_DEG
    return {"xy_cm": round(xy, 3), "yaw_deg": round(yaw, 2),
            "within": bool(xy <= RIGHT_CM and abs(yaw) <= RIGHT_DEG),
            "flip": bool(flip), "confidence": round(float(pred.confidence), 4),
            "trusted": bool(pred.confidence >= threshold),
            "flip_trusted": bool(flip and pred.confidence >= threshold),
            "yaw_candidates_deg": [[round(a, 1), round(m, 3)] for a, m in
                                   pred.yaw_candidates_deg[:2]],
            "reason": pred.reason, "turn_note": pred.turn_note}


def summarise(rows: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per capture: median errors, shares within and flipped, flips above the threshold."""
    out = {}
    for c in CAPTURES:
        r = [row[c] for row in rows if c in row]
        if not r:
            continue
        xy = np.array([v["xy_cm"] for v in r])
        yaw = np.abs([v["yaw_deg"] for v in r])
        out[c] = {"n": len(r), "median_xy_cm": round(float(np.median(xy)), 3),
                  "median_yaw_deg": round(float(np.median(yaw)), 2),
                  "within_1cm_5deg": round(float(np.mean([v["within"] for v in r])), 4),
                  "flips": int(sum(v["flip"] for v in r)),
                  "flips_trusted": int(sum(v["flip_trusted"] for v in r)),
                  "trusted": int(sum(v["trusted"] for v in r)),
                  "median_confidence": round(float(np.median([v["confidence"] for v in r])), 4),
                  "median_object_px": int(np.median([v["object_px"] for v in r]))}
    return out


def changed(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """For each pair one factor apart: the placements right in one capture and not the other."""
    out = []
    for a, b, factor in PAIRS:
        if not rows or a not in rows[0] or b not in rows[0]:
            continue
        worse = [row["placement"] for row in rows if row[a]["within"] and not row[b]["within"]]
        better = [row["placement"] for row in rows if row[b]["within"] and not row[a]["within"]]
        flips = [row["placement"] for row in rows if row[b]["flip"] != row[a]["flip"]]
        out.append({"from": a, "to": b, "factor": factor, "worse": worse, "better": better,
                    "flip_changed": flips})
    return out


def format_table(summary: dict[str, dict[str, Any]], settles: list[dict[str, float]]) -> str:
    head = (f"{'capture':<13}{'n':>4}{'e_xy cm':>9}{'e_yaw deg':>10}{'within':>8}{'flips':>7}"
            f"{'trusted':>9}{'conf':>7}{'obj px':>8}")
    lines = [head, "-" * len(head)]
    for c, s in summary.items():
        lines.append(f"{c:<13}{s['n']:>4}{s['median_xy_cm']:>9.3f}{s['median_yaw_deg']:>10.2f}"
                     f"{100 * s['within_1cm_5deg']:>7.1f}%{s['flips']:>4}/{s['flips_trusted']:<2}"
                     f"{s['trusted']:>9}{s['median_confidence']:>7.2f}"
                     f"{s['median_object_px']:>8}")
    lines.append("flips: all / above the threshold")
    if settles:
        lean = np.array([s["lean_deg"] for s in settles])
        rise = np.array([s["rise_mm"] for s in settles])
        drift = np.array([s["drift_mm"] for s in settles])
        lines.append(f"settle: lean median {np.median(lean):.2f} deg (max {lean.max():.2f}), "
                     f"rise median {np.median(rise):+.2f} mm (range {rise.min():+.2f} to "
                     f"{rise.max():+.2f}), drift median {np.median(drift):.2f} mm")
    return "\n".join(lines)


def _labs(trained: Any, obj: str) -> tuple[Any, Any, Any]:
    """The cell's camera lab (unmarked), the same marked, and the training lab itself."""
    from posevox.grasp.trials import cell_camera_config
    from posevox.lab import Lab

    cell_cfg = cell_camera_config(trained, obj)
    marked = replace(cell_cfg, markers=trained.markers)
    return (Lab(cell_cfg, nthreads=1), Lab(marked, nthreads=1),
            Lab(replace(trained, object=obj), nthreads=1))


def run(run_dir: Path, *, obj: str | None, placements: int, seed: int, raise_mm: float = 3.0,
        check_turn: bool = False, progress: bool = True) -> dict[str, Any]:
    """The study on ``placements`` placements; the report (see the module's docstring)."""
    from posevox.grasp.planning import upright_pose
    from posevox.grasp.trials import training_lab_config
    from posevox.lab.physics import CellConfig, RobotCell
    from posevox.lab.scene import footprint_xy, sample_upright_pose
    from posevox.runtime import Estimator, InferenceConfig

    est = Estimator.load(run_dir, InferenceConfig(check_turn=check_turn))
    trained, camera_from = training_lab_config(run_dir)
    if trained is None:
        raise RunError(f"{run_dir}: its training data were not made by the lab (or are "
                       "gone), so there is no training lab to compare the cell with")
    obj = obj or trained.object
    lab_cell, lab_marked, lab_train = _labs(trained, obj)
    footprint = footprint_xy(lab_cell.object_mesh)
    rows, settles = [], []
    t0 = time.perf_counter()
    with RobotCell(CellConfig(object=obj)) as cell:
        for k in range(placements):
            rng = np.random.default_rng([seed, k])
            r_place, _, _ = rng.spawn(3)
            x, y, yaw = sample_upright_pose(footprint, r_place, 0.0)
            T_drawn = upright_pose(x, y, yaw, lab_cell.rest_z_m)
            T_settled = cell.place_object(T_drawn)
            row: dict[str, Any] = {"placement": k, "drawn": [round(x, 5), round(y, 5),
                                                              round(yaw, 3)],
                                   "settle": settle(T_drawn, T_settled)}
            settles.append(row["settle"])
            caps = {
                "cell": (lab_cell.capture(T_settled, np.random.default_rng([seed, k, 1])),
                         T_settled),
                "cell_marked": (lab_marked.capture(T_settled, np.random.default_rng([seed, k, 1])),
                                T_settled),
                "upright": (lab_cell.capture(T_drawn, np.random.default_rng([seed, k, 1])),
                            T_drawn),
            }
            T_raised = T_drawn.copy()
            T_raised[2, 3] += raise_mm / 1000.0
            caps["raised"] = (lab_cell.capture(T_raised, np.random.default_rng([seed, k, 1])),
                              T_raised)
            s_lab = lab_train.sample(np.random.default_rng([seed, k, 2]), pose=(x, y, yaw))
            caps["lab"] = (s_lab, s_lab.T_o2b_true)
            for name, (s, T_true) in caps.items():
                pred = est.predict(s.points_c(), s.T_c2b if name == "lab" else lab_cell.T_c2b)
                row[name] = {**score(pred, T_true, est.threshold),
                             "object_px": int(s.n_object_px)}
            rows.append(row)
            if progress:
                marks = " ".join(f"{c} {row[c]['xy_cm']:.1f}cm/{row[c]['yaw_deg']:+.0f}"
                                 for c in CAPTURES)
                print(f"[cell_vs_lab] {k + 1}/{placements} {marks}", file=sys.stderr,
                      flush=True)
    summary = summarise(rows)
    return {"run": str(run_dir), "object": obj, "camera_from": camera_from, "raise_mm": raise_mm,
            "check_turn": check_turn,
            "threshold": est.threshold, "placements": placements, "seed": seed,
            "seconds": round(time.perf_counter() - t0, 1), "summary": summary,
            "pairs": changed(rows), "table": format_table(summary, settles), "rows": rows}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path, help="a trained run whose data the lab generated")
    ap.add_argument("--object", help="the object (default: the one its data were made of)")
    ap.add_argument("--placements", type=int, default=30)
    ap.add_argument("--seed", type=int, default=0, help="as grasp-trials' --seed")
    ap.add_argument("--raise-mm", type=float, default=3.0, help="the raised capture's lift")
    ap.add_argument("--check-turn", action="store_true",
                    help="estimate with the shape check of the yaw (Estimator check_turn)")
    ap.add_argument("--out", type=Path, default=Path("out/bench/cell_vs_lab.json"))
    args = ap.parse_args(argv)
    if args.placements < 1:
        ap.error("--placements must be >= 1")
    try:
        rep = run(args.run, obj=args.object, placements=args.placements, seed=args.seed,
                  raise_mm=args.raise_mm, check_turn=args.check_turn)
    except PoseVoxError as err:
        print(f"cell_vs_lab: {err}", file=sys.stderr)
        return 2
    rep["command"] = " ".join(["bench/cell_vs_lab.py", *(argv or sys.argv[1:])])
    atomic_write_json(args.out, rep)
    print(rep["table"])
    for p in rep["pairs"]:
        print(f"{p['from']} -> {p['to']} ({p['factor']}): worse at {p['worse'] or '-'}, "
              f"better at {p['better'] or '-'}, flip changed at {p['flip_changed'] or '-'}")
    print(f"written {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
