"""The whole paper on the simulated cell, from nothing, through the command line a user runs:

    simulate-session -> calibrate camera -> calibrate robot -> label -> train -> evaluate
    -> grasp-trials --calib (the estimated calibrations)

for the detergent, the watering pot and the ladle (the paper's Table II objects), printing
Table I and Table II beside the paper's rows and the time each step took.

    nice -n 10 .venv/bin/python bench/cell.py --out out/bench/cell

The defaults follow the paper as far as a recording allows (--placements 100, about ten
clouds at rest per placement, 60/20/20 split of the labelled samples, the ``fast`` preset);
``--placements``, ``--downscale``, ``--epochs`` and ``--attempts`` make a shorter run (say so
when quoting it). Prints the tables and one JSON object; ``--out/cell.json`` keeps it.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import shutil
import sys
import time
from pathlib import Path
from typing import Any

from posevox._io import atomic_write_json
from posevox.cli.main import main as cli
from posevox.grasp.trials import PAPER_TABLE2, format_table2

OBJECTS = ("detergent", "watering_pot", "ladle")
# The paper's Table I (real data): training set size, e_x cm, e_y cm, e_psi deg.
PAPER_TABLE1 = {"detergent": (1200, 1.029, 0.975, 3.43), "watering_pot": (600, 1.140, 0.987, 1.75),
                "mug": (600, 1.190, 1.182, 5.98), "ladle": (600, 1.092, 1.123, 3.35)}


def _step(times: dict[str, float], name: str, argv: list[str]) -> str:
    """Run one posevox command, time it, return what it printed."""
    t0 = time.perf_counter()
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = cli(argv)
    times[name] = round(time.perf_counter() - t0, 1)
    print(f"[cell] {name}: {times[name]} s", file=sys.stderr, flush=True)
    if rc != 0:
        raise SystemExit(f"posevox {' '.join(argv)} failed with status {rc}")
    return buf.getvalue()


def one_object(obj: str, root: Path, args: argparse.Namespace) -> dict[str, Any]:
    """The whole chain for one object in ``root`` (made afresh)."""
    shutil.rmtree(root, ignore_errors=True)
    root.mkdir(parents=True)
    s, cal, data, run = root / "session", root / "calib.yaml", root / "data", root / "run"
    times: dict[str, float] = {}
    _step(times, "simulate-session", [
        "simulate-session", "--out", str(s), "--object", obj, "--placements",
        str(args.placements), "--downscale", str(args.downscale), "--seed", str(args.seed)])
    _step(times, "calibrate camera", [
        "calibrate", "camera", "--images", str(s / "chessboard"), "--centroids",
        str(s / "chessboard/centroids.csv"), "--intrinsics", "kinect_v2", "--pattern", "7x5",
        "--out", str(cal), "--json"])
    _step(times, "calibrate robot", [
        "calibrate", "robot", "--robot-points", str(s / "robot/robot_points.csv"),
        "--mocap-points", str(s / "robot/mocap_points.csv"), "--rough", "0.5", "0.7", "0", "0",
        "0", "-90", "--out", str(cal), "--json"])
    _step(times, "label", [
        "label", "--mocap", str(s / "recording/mocap.csv"), "--clouds",
        str(s / "recording/clouds.bag"), "--topic", "/kinect2/sd/points", "--calib", str(cal),
        "--object", obj, "--out", str(data)])
    train = ["train", str(data), "--out", str(run), "--seed", str(args.seed)]
    if args.epochs:
        train += ["--epochs", str(args.epochs)]
    _step(times, "train", train)
    table1 = json.loads(_step(times, "evaluate", ["evaluate", str(run), str(data), "--split",
                                                  "test", "--json"]))
    trials = ["grasp-trials", str(run), "--object", obj, "--calib", str(cal), "--attempts",
              str(args.attempts), "--seed", str(args.seed), "--out", str(root / "grasp"),
              "--json", "--camera-downscale", str(args.downscale)]
    table2 = json.loads(_step(times, "grasp-trials", trials))
    truth_c = json.loads((s / "chessboard/truth.json").read_text())
    truth_r = json.loads((s / "robot/truth.json").read_text())
    from posevox.calibration import load_calibration
    from posevox.frames import transform_error

    c = load_calibration(cal)
    assert c.T_c2b is not None and c.T_b2r is not None
    e_c = transform_error(c.T_c2b, truth_c["T_c2b"])
    e_r = transform_error(c.T_b2r, truth_r["T_b2r"])
    n_data = len((data / "labels.csv").read_text(encoding="utf-8").splitlines()) - 1
    return {"object": obj, "seconds": times, "labelled_samples": n_data,
            "calibration_error": {"T_c2b_mm": round(1000 * e_c[0], 3),
                                  "T_c2b_deg": round(e_c[1], 4),
                                  "T_b2r_mm": round(1000 * e_r[0], 3),
                                  "T_b2r_deg": round(e_r[1], 4)},
            "table1": {k: table1.get(k) for k in ("n", "e_x_cm", "e_y_cm", "e_psi_deg",
                                                   "yaw_err_deg", "within_1cm_5deg")},
            "table2": table2}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--objects", nargs="+", default=list(OBJECTS), choices=OBJECTS)
    ap.add_argument("--placements", type=int, default=100)
    ap.add_argument("--downscale", type=int, default=1)
    ap.add_argument("--epochs", type=int, default=None, help="epochs per stage (preset's)")
    ap.add_argument("--attempts", type=int, default=30)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("out/bench/cell"))
    args = ap.parse_args()
    t0 = time.perf_counter()
    rows = [one_object(o, args.out / o, args) for o in args.objects]
    print("Table I (test split of the labelled recording; the paper's real-data figures in "
          "brackets)")
    print(f"{'object':<14}{'n':>5}{'e_x cm':>16}{'e_y cm':>16}{'e_psi deg':>16}{'within':>9}")
    for r in rows:
        t, p = r["table1"], PAPER_TABLE1[r["object"]]
        print(f"{r['object']:<14}{t['n']:>5}{t['e_x_cm']:>8.3f} ({p[1]:.3f}){t['e_y_cm']:>8.3f} "
              f"({p[2]:.3f}){t['e_psi_deg']:>9.2f} ({p[3]:.2f}){100 * t['within_1cm_5deg']:>8.1f}%")
    print("\nTable II (grasp trials in the cell with the estimated calibrations)")
    print(format_table2([{**r["table2"], "object": r["object"]} for r in rows]))
    print("\nseconds per step")
    steps = list(rows[0]["seconds"])
    print(f"{'object':<14}" + "".join(f"{s:>18}" for s in steps))
    for r in rows:
        print(f"{r['object']:<14}" + "".join(f"{r['seconds'][s]:>18.1f}" for s in steps))
    report = {"command": " ".join(sys.argv), "wall_s": round(time.perf_counter() - t0, 1),
              "paper_table2_successes_of_30": PAPER_TABLE2, "objects": rows}
    atomic_write_json(args.out / "cell.json", report)
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
