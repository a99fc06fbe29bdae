"""Can the confidence be trusted? Threshold on validation, calibration on test, per run.

For each object of a zoo (``bench/zoo.py``: ``WORK/<object>_run`` trained on
``WORK/<object>_data``), this computes what training now writes into a run at its end, without
retraining: the confidence threshold and the verdict, from the run's validation split with the
function training uses (:func:`posevox.training.verdict.judge_run`); then it evaluates the test
split at that threshold (:func:`posevox.training.evaluate`): the share right (within 1 cm and 5
degrees) among the answers above the threshold (target: >= 99 %), the share declined, the
expected calibration error, and the reliability diagram. Nothing is written into the runs: the
figures and pictures go to ``--out-dir``.

    nice -n 10 .venv/bin/python bench/calibration.py --work /work/cache/zoo \
        --objects detergent watering_pot mug ladle --out out/bench/calibration.json

prints a table on stderr and one JSON object (also written to ``--out``).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from posevox._io import atomic_write_json
from posevox.data import Dataset
from posevox.runtime import Estimator
from posevox.training.evaluate import evaluate
from posevox.training.verdict import TARGET_PRECISION, THRESHOLD_FLOOR, judge_run


def one(work: Path, obj: str, out_dir: Path) -> dict[str, Any]:
    run, data = work / f"{obj}_run", work / f"{obj}_data"
    if not (run / "stats.json").is_file():
        return {"object": obj, "skipped": f"{run}: no finished run"}
    t0 = time.perf_counter()
    est = Estimator.load(run)
    ds = Dataset.open(data)
    tr = np.asarray(ds.split_indices("train"), np.int64)
    va = np.asarray(ds.split_indices("val"), np.int64)
    judged = judge_run(est, [ds], [tr], [va])
    t = judged["confidence_threshold"]
    res = evaluate(run, data, "test", out_dir=out_dir / obj, progress=False, min_confidence=t)
    cal = res["calibration"]
    # the same test answers at the old fixed threshold 0.5, for comparison
    conf = np.asarray(res["per_sample"]["confidence"])
    right = (np.hypot(res["per_sample"]["e_x_cm"], res["per_sample"]["e_y_cm"]) <= 1.0) & (
        np.asarray(res["per_sample"]["yaw_err_deg"]) <= 5.0
    )
    at_half = conf >= 0.5
    return {
        "object": obj,
        "run": str(run),
        "data": str(data),
        "backend": est.backend,
        "n_val": len(va),
        "n_test": res["n"],
        "threshold": t,
        "threshold_on_val": judged["threshold"],
        "verdict": judged["verdict"],
        "test": {
            "within_1cm_5deg": res["within_1cm_5deg"],
            "ece": cal["ece"],
            "share_right_above_threshold": cal["share_right_above"],
            "n_above": cal["n_above"],
            "share_declined": cal["share_declined"],
            "share_right_declined": cal["share_right_declined"],
            "mean_confidence": res["mean_confidence"],
            "at_0.5": {
                "share_right_above": float(right[at_half].mean()) if at_half.any() else None,
                "share_declined": float((~at_half).mean()),
            },
            "bins": cal["bins"],
        },
        "files": res["files"],
        "seconds": round(time.perf_counter() - t0, 1),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--work", type=Path, required=True, help="the zoo folder (bench/zoo.py)")
    ap.add_argument("--objects", nargs="+", default=["detergent", "watering_pot", "mug", "ladle"])
    ap.add_argument("--out", type=Path, default=None, help="write the JSON here too")
    ap.add_argument("--out-dir", type=Path, default=Path("out/bench/calibration"),
                    help="evaluation JSON and pictures (default out/bench/calibration)")
    args = ap.parse_args()
    rows = [one(args.work, obj, args.out_dir) for obj in args.objects]
    result = {
        "target_share_right_above": TARGET_PRECISION,
        "threshold_floor": THRESHOLD_FLOOR,
        "objects": rows,
    }
    head = (f"{'object':<14}{'thresh':>7}{'val right':>10}{'test within':>12}"
            f"{'right above':>12}{'declined':>9}{'ECE':>7}{'@0.5 right':>11}{'@0.5 decl':>10}")
    print(head, file=sys.stderr)
    for r in rows:
        if "skipped" in r:
            print(f"{r['object']:<14}skipped: {r['skipped']}", file=sys.stderr)
            continue
        t = r["test"]
        v = r["threshold_on_val"]["share_right"]

        def pc(x: float | None) -> str:
            return "-" if x is None else f"{100 * x:.1f}%"

        print(f"{r['object']:<14}{r['threshold']:>7.3f}{pc(v):>10}{pc(t['within_1cm_5deg']):>12}"
              f"{pc(t['share_right_above_threshold']):>12}{pc(t['share_declined']):>9}"
              f"{t['ece']:>7.3f}{pc(t['at_0.5']['share_right_above']):>11}"
              f"{pc(t['at_0.5']['share_declined']):>10}", file=sys.stderr)
    if args.out is not None:
        atomic_write_json(args.out, result)
    json.dump(result, sys.stdout)
    print()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
