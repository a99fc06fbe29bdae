"""Calibrate and label a simulated session through the CLI; print the errors against the truth.

    .venv/bin/python bench/calibration_labelling.py --out out/bench/session [--downscale 1]

Prints one JSON object: T_c2b error (mm, deg), T_b2r error (mm, deg), clock offset error (ms),
label errors over the kept samples (max and mean, mm and deg), kept and dropped counts, timings.
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from pathlib import Path

import numpy as np

from posevox.calibration import load_calibration
from posevox.cli.main import main
from posevox.frames import angle_diff_deg, transform_error, yaw_deg_from_T
from posevox.labelling import LabelConfig, label_recording


def _err(T_est: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    t_m, r_deg = transform_error(T_est, T_true)
    return round(t_m * 1000, 4), round(r_deg, 4)


def run() -> dict:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="out/bench/session")
    ap.add_argument("--downscale", type=int, default=1)
    ap.add_argument("--object", default="detergent")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    out = Path(args.out)
    shutil.rmtree(out, ignore_errors=True)
    t0 = time.perf_counter()
    assert (
        main(
            [
                "simulate-session",
                "--out",
                str(out),
                "--object",
                args.object,
                "--downscale",
                str(args.downscale),
                "--seed",
                str(args.seed),
            ]
        )
        == 0
    )
    t_sim = time.perf_counter() - t0
    cal = out / "calib.yaml"
    t0 = time.perf_counter()
    truth_board = json.loads((out / "chessboard/truth.json").read_text())
    assert (
        main(
            [
                "calibrate",
                "camera",
                "--images",
                str(out / "chessboard"),
                "--centroids",
                str(out / "chessboard/centroids.csv"),
                "--intrinsics",
                "kinect_v2",
                "--pattern",
                "7x5",
                "--out",
                str(cal),
                "--json",
            ]
        )
        == 0
    )
    assert (
        main(
            [
                "calibrate",
                "robot",
                "--robot-points",
                str(out / "robot/robot_points.csv"),
                "--mocap-points",
                str(out / "robot/mocap_points.csv"),
                "--rough",
                "0.5",
                "0.7",
                "0",
                "0",
                "0",
                "-90",
                "--out",
                str(cal),
                "--json",
            ]
        )
        == 0
    )
    t_cal = time.perf_counter() - t0
    calib = load_calibration(cal)
    assert calib.T_c2b is not None and calib.T_b2r is not None
    truth_robot = json.loads((out / "robot/truth.json").read_text())
    truth = json.loads((out / "recording/truth.json").read_text())
    t0 = time.perf_counter()
    summary = label_recording(
        truth["mocap"],
        truth["recording"],
        truth["topic"],
        calib.T_c2b,
        args.object,
        out / "dataset",
        cfg=LabelConfig(),
    )
    t_label = time.perf_counter() - t0
    L = summary.labels
    e_mm, e_deg = [], []
    for k in np.nonzero(L.kept)[0].tolist():
        T = np.array(truth["frames"][k]["T_o2b"])
        e_mm.append(float(np.linalg.norm(L.T_o2b[k][:2, 3] - T[:2, 3]) * 1000))
        e_deg.append(abs(float(angle_diff_deg(yaw_deg_from_T(L.T_o2b[k]), yaw_deg_from_T(T)))))
    return {
        "object": args.object,
        "downscale": args.downscale,
        "T_c2b_err_mm_deg": _err(calib.T_c2b, np.array(truth_board["T_c2b"])),
        "T_b2r_err_mm_deg": _err(calib.T_b2r, np.array(truth_robot["T_b2r"])),
        "clock_offset_err_ms": round(
            abs(summary.clock.offset_ns - truth["clock_offset_ns"]) / 1e6, 3
        ),
        "label_err_mm_max_mean": [round(max(e_mm), 4), round(float(np.mean(e_mm)), 4)],
        "label_err_deg_max_mean": [round(max(e_deg), 4), round(float(np.mean(e_deg)), 4)],
        "kept": summary.kept,
        "dropped": summary.dropped,
        "n_clouds": summary.n_clouds,
        "seconds": {
            "simulate": round(t_sim, 2),
            "calibrate": round(t_cal, 2),
            "label": round(t_label, 2),
        },
    }


if __name__ == "__main__":
    print(json.dumps(run()))
