"""Table I: the paper's protocol on the four simulated objects with the ``fast`` preset.

For each object: a marked dataset from the lab (600 train, 200 validation, 200 test; 1200 train
for the detergent bottle, whose markers sit opposite its handle as in the paper), training of both
stages, evaluation on the test split, and the marker experiment: the same run evaluated on 200
samples of the unmarked object. Prints a table beside the paper's Table I and writes JSON.

    .venv/bin/python bench/table1.py --out out/bench/table1.json            # the full protocol
    .venv/bin/python bench/table1.py --quick --objects mug   # 200/50/50 samples, a few minutes

Targets (issue 3): e_x, e_y <= 0.5 cm; e_psi <= 2 deg; continuous yaw error <= 2.5 deg; >= 95 %
within 1 cm and 5 deg; training of both stages <= 10 min on 2 CPU cores; median cloud-to-pose
latency <= 30 ms for a full Kinect v2 cloud (512 x 424 = 217,088 points).

``calibration --work ZOO``: whether the confidence of the zoo's runs of these objects can be
trusted (their threshold from validation, the share right above it on test; no training;
:data:`CALIBRATION_DOC`).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from posevox._io import atomic_write_json
from posevox.data import Dataset, DatasetWriter
from posevox.lab.generate import GenerateConfig, dataset_info
from posevox.lab.lab import Lab, LabConfig
from posevox.runtime import Estimator, InferenceConfig
from posevox.training import evaluate, preset_config, train
from posevox.training.evaluate import PAPER_TABLE1
from posevox.training.verdict import TARGET_PRECISION, THRESHOLD_FLOOR, judge_run

OBJECTS = ("detergent", "watering_pot", "mug", "ladle")
TARGETS = {
    "e_x_cm": 0.5,
    "e_y_cm": 0.5,
    "e_psi_deg": 2.0,
    "yaw_err_deg": 2.5,
    "within_1cm_5deg": 0.95,
    "train_seconds": 600.0,
    "ms_per_sample_median": 30.0,
}


def write_split_dataset(root: Path, lab_cfg: LabConfig, counts: dict[str, int], seed: int) -> float:
    """Generate sum(counts) lab samples into ``root`` with the split column filled in order
    (train, then val, then test); returns seconds. Sample i uses default_rng([seed, i])."""
    t0 = time.perf_counter()
    n = sum(counts.values())
    lab = Lab(lab_cfg, seed=seed, nthreads=1)
    info = dataset_info(GenerateConfig(lab=lab_cfg, n=n, seed=seed), lab)
    splits = [s for s, k in counts.items() for _ in range(k)]
    with DatasetWriter(root, info, mode="new") as w:
        for i in range(n):
            s = lab.sample(np.random.default_rng([seed, i]))
            w.add_image_pair(s.rgb, s.depth_m, s.x_m, s.y_m, s.yaw_deg, split=splits[i])
    return time.perf_counter() - t0


def slim(res: dict) -> dict:
    return {k: v for k, v in res.items() if k not in ("per_sample", "files")}


def main() -> None:
    if sys.argv[1:2] == ["calibration"]:  # the Table I objects' zoo runs, none trained here
        raise SystemExit(calibration_main(sys.argv[2:]))
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--objects", nargs="+", default=list(OBJECTS), choices=OBJECTS)
    ap.add_argument("--quick", action="store_true", help="200/50/50 samples (same epochs)")
    ap.add_argument("--out", type=Path, default=Path("out/bench/table1.json"))
    ap.add_argument(
        "--work", type=Path, default=None, help="datasets and runs (default: beside --out)"
    )
    ap.add_argument("--keep", action="store_true", help="reuse datasets already in --work")
    args = ap.parse_args()
    work = args.work or args.out.with_suffix("").parent / (args.out.stem + "_work")
    work.mkdir(parents=True, exist_ok=True)
    results: dict = {
        "command": "python bench/table1.py " + " ".join(sys.argv[1:]),
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version()},
        "quick": args.quick,
        "targets": TARGETS,
        "objects": {},
    }
    for k, obj in enumerate(args.objects):
        n_train = (1200 if obj == "detergent" else 600) if not args.quick else 200
        n_eval = 200 if not args.quick else 50
        layout = "back" if obj == "detergent" else "spread"
        marked = LabConfig(object=obj, markers=True, marker_layout=layout)
        seed = 100 + k
        d_marked = work / f"{obj}_marked"
        d_unmarked = work / f"{obj}_unmarked"
        run = work / f"{obj}_run"
        gen_s = 0.0
        if not (args.keep and (d_marked / "labels.csv").exists()):
            shutil.rmtree(d_marked, ignore_errors=True)
            gen_s += write_split_dataset(
                d_marked, marked, {"train": n_train, "val": n_eval, "test": n_eval}, seed
            )
        if not (args.keep and (d_unmarked / "labels.csv").exists()):
            shutil.rmtree(d_unmarked, ignore_errors=True)
            gen_s += write_split_dataset(
                d_unmarked, replace(marked, markers=False), {"test": n_eval}, seed + 50
            )
        shutil.rmtree(run, ignore_errors=True)
        cfg = preset_config("fast", seed=0, epochs=None)
        t0 = time.perf_counter()
        train(d_marked, run, config=cfg, progress=True)
        wall = time.perf_counter() - t0
        stats = json.loads((run / "stats.json").read_text())
        test = evaluate(run, d_marked, "test", progress=False)
        unmarked = evaluate(run, d_unmarked, "test", progress=False)
        paper = PAPER_TABLE1[obj]
        row = {
            "n_train": n_train,
            "n_val": n_eval,
            "n_test": n_eval,
            "marker_layout": layout,
            "crop_box_m": json.loads((run / "config.json").read_text())["voxel"]["crop_box_m"],
            "refine_passes": json.loads((run / "config.json").read_text())["refine_passes"],
            "generate_seconds": round(gen_s, 1),
            "train_seconds": stats["train_seconds"],
            "train_wall_seconds": round(wall, 1),
            "test_marked": slim(test),
            "test_unmarked": slim(unmarked),
            "paper": {
                "e_x_cm": paper[0],
                "e_y_cm": paper[1],
                "e_psi_deg": paper[2],
                "n_train": paper[3],
            },
            "marker_effect": {
                key: unmarked[key] - test[key]
                for key in ("e_x_cm", "e_y_cm", "e_psi_deg", "yaw_err_deg", "within_1cm_5deg")
            },
        }
        got = {
            **{key: test[key] for key in TARGETS if key in test},
            "train_seconds": stats["train_seconds"],
        }
        row["targets_met"] = {
            key: (got[key] >= lim if key == "within_1cm_5deg" else got[key] <= lim)
            for key, lim in TARGETS.items()
        }
        results["objects"][obj] = row
        atomic_write_json(args.out, results)
        print(f"{obj}: done ({wall:.0f} s training wall time)", flush=True)
    print_table(results)


def print_table(results: dict) -> None:
    head = (
        f"{'object':<13}{'n':>5} | {'e_x cm':>7}{'paper':>7} | {'e_y cm':>7}{'paper':>7} | "
        f"{'e_psi':>6}{'paper':>6} | {'yaw':>5} {'<=1cm5d':>8} {'ms':>6} {'train s':>8} | "
        f"{'unmarked e_psi':>14} {'yaw':>6} {'<=1cm5d':>8}"
    )
    print(head)
    print("-" * len(head))
    for obj, r in results["objects"].items():
        t, u, p = r["test_marked"], r["test_unmarked"], r["paper"]
        print(
            f"{obj:<13}{r['n_train']:>5} | {t['e_x_cm']:>7.3f}{p['e_x_cm']:>7.3f} | "
            f"{t['e_y_cm']:>7.3f}{p['e_y_cm']:>7.3f} | "
            f"{t['e_psi_deg']:>6.2f}{p['e_psi_deg']:>6.2f} | "
            f"{t['yaw_err_deg']:>5.2f} {100 * t['within_1cm_5deg']:>7.1f}% "
            f"{t['ms_per_sample_median']:>6.1f} {r['train_seconds']:>8.0f} | "
            f"{u['e_psi_deg']:>14.2f} {u['yaw_err_deg']:>6.2f} {100 * u['within_1cm_5deg']:>7.1f}%"
        )
    missed = {
        o: [k for k, ok in r["targets_met"].items() if not ok]
        for o, r in results["objects"].items()
    }
    print("targets missed:", json.dumps(missed))


# --------------------------------------------- calibration: can the confidence be trusted?

CALIBRATION_DOC = """Can the confidence be trusted? Its threshold from validation, checked on test.

For each object of a zoo (``bench/zoo.py``: ``WORK/<object>_run`` trained on
``WORK/<object>_data``), this computes what training now writes into a run at its end, without
retraining: the confidence threshold and the verdict, from the run's validation split with the
function training uses (:func:`posevox.training.verdict.judge_run`); then it evaluates the test
split at that threshold (:func:`posevox.training.evaluate`): the share right (within 1 cm and 5
degrees) among the answers above the threshold (target: >= 99 %), the share declined, the
expected calibration error, and the reliability diagram. Nothing is written into the runs: the
figures and pictures go to ``--out-dir``.

    nice -n 10 .venv/bin/python bench/table1.py calibration --work /work/cache/zoo \
        --objects detergent watering_pot mug ladle --out out/bench/calibration.json

prints a table on stderr and one JSON object (also written to ``--out``).
"""


def calibration_of(work: Path, obj: str, out_dir: Path) -> dict[str, Any]:
    """One zoo run's threshold (from validation, as training chooses it) and its test
    evaluation at that threshold and at 0.5 (see :data:`CALIBRATION_DOC`)."""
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
    res = evaluate(run, data, "test", out_dir=out_dir / obj, progress=False,
                   config=InferenceConfig(min_confidence=t))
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


def calibration_main(argv: list[str]) -> int:
    """``table1.py calibration --work ZOO``: can the confidence be trusted?"""
    ap = argparse.ArgumentParser(prog="table1.py calibration",
                                 description=CALIBRATION_DOC.split("\n\n")[0])
    ap.add_argument("--work", type=Path, required=True, help="the zoo folder (bench/zoo.py)")
    ap.add_argument("--objects", nargs="+", default=["detergent", "watering_pot", "mug", "ladle"])
    ap.add_argument("--out", type=Path, default=None, help="write the JSON here too")
    ap.add_argument("--out-dir", type=Path, default=Path("out/bench/calibration"),
                    help="evaluation JSON and pictures (default out/bench/calibration)")
    args = ap.parse_args(argv)
    rows = [calibration_of(args.work, obj, args.out_dir) for obj in args.objects]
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
    main()
