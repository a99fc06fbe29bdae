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

import numpy as np

from posevox._io import atomic_write_json
from posevox.data import DatasetWriter
from posevox.lab.generate import GenerateConfig, dataset_info
from posevox.lab.lab import Lab, LabConfig
from posevox.training import evaluate, preset_config, train
from posevox.training.evaluate import PAPER_TABLE1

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


if __name__ == "__main__":
    main()
