"""Benchmark (issue 7): each sensor model's depth against real captures at the same viewpoint.

For each real capture in ``../shared/real`` (RealSense D4xx tabletop frames, PCL's Kinect v1
frames), the table plane is fitted (``posevox.calibration.calibrate_plane``: T_c2b, and the
intrinsics of the frame or of its organised grid); the lab then renders that viewpoint with each
depth model (Kinect v2 time of flight, Xtion structured light, D435 active stereo: the camera's
range cut where the real frame's depth ends, the depth written in the real file's unit: 0.1 mm
for the RealSense frames, 1 mm for the Kinect ones) with YCB scans on a wooden table reaching
beyond the view, and the same statistics are computed on real and simulated frames:

* ``plane_sigma_mm``: robust sigma (1.4826 MAD) of the table pixels' distance to the fitted plane,
  and ``plane_rms_mm``;
* ``level_mm_per_m2``: the median spacing of the distinct depth values near the table's median
  depth, divided by z^2 (a quantised disparity gives a constant; 1 mm steps give 1 / z^2); and
  ``kinect_levels_mm_per_m2``, the same on the real Kinect v1 frames from 0.6 to 5 m;
* ``neighbour_corr``: correlation of the plane residuals of horizontally adjacent table pixels
  (white noise 0, noise smoothed over a matching window near 1);
* ``step_sigma_mm``: RMS of the difference of horizontally adjacent residuals (those under
  5 mm) over sqrt(2): the pixel-to-pixel part of the noise, without the table's large-scale
  unevenness (a median would say 0 wherever most neighbours share a quantised level);
* ``table_holes``: the share of pixels without depth where the fitted plane is in view and in
  range (shadows, dropout, invalid bands);
* ``hole_left_px`` / ``hole_right_px``: the median width of row runs without depth that have a
  nearer surface on their right / left (holes beside near objects: a second view at +x leaves
  them on the left);
* ``occlusion_baseline_mm``: the median, over the left runs, of width / (fx (1/z_near -
  1/z_far)): the baseline a pure second-view occlusion of that width needs, whatever the scene
  (the run's two bounding depths give it), so real and simulated frames compare without the
  same objects in the same places.

    nice -n 10 .venv/bin/python bench/sensor_realism.py --out out/bench/sensor_realism.json

prints the JSON object (and a table on stderr).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from posevox._io import atomic_write_json
from posevox.calibration import calibrate_plane, intrinsics_from_organised
from posevox.frames import apply_T
from posevox.lab import Lab, LabConfig
from posevox.lab.randomise import RandomisationConfig
from posevox.sensing.camera import Intrinsics, points_from_depth
from posevox.sensing.files import read_cloud
from posevox.sensing.images import read_rgbd_npz
from posevox.workspace import Workspace

SHARED = Path(os.environ.get("POSEVOX_SHARED") or Path(__file__).resolve().parents[1].parent
              / "shared")
REAL = SHARED / "real"
YCB = SHARED / "assets" / "ycb"
MODELS = ("kinect_v2", "xtion", "d435")
# capture: (file, a YCB scan standing in for its object, the file's depth unit in metres)
CAPTURES = {
    "realsense/mustard": ("realsense_tabletop/mustard.npz", "006_mustard_bottle", 0.0001),
    "realsense/cheezit": ("realsense_tabletop/cheezit.npz", "003_cracker_box", 0.0001),
    "realsense/blue_mug": ("realsense_tabletop/blue_mug.npz", "025_mug", 0.0001),
    "realsense/pepper": ("realsense_tabletop/pepper.npz", "006_mustard_bottle", 0.0001),
    "kinect/milk_clorox": ("kinect_pcd/milk_cartoon_all_small_clorox.pcd", "021_bleach_cleanser",
                           0.001),
    "kinect/frame_142255": ("kinect_pcd/frame_20121214T142255.814212.pcd", "025_mug", 0.001),
}
# Organised Kinect v1 frames whose depth levels are measured from 0.6 to 5 m.
LEVEL_FRAMES = ("kinect_pcd/frame_20121214T142255.814212.pcd",
                "kinect_pcd/milk_cartoon_all_small_clorox.pcd", "kinect_pcd/office1.pcd")
LEVEL_DEPTHS_M = (0.6, 0.8, 1.0, 1.3, 1.6, 2.0, 3.0, 4.0, 5.0)


def level_spacing(depth_m: np.ndarray) -> dict[str, float]:
    """Median spacing of the distinct depth values within 3 % of each depth, over z^2
    (mm / m^2), where at least 4 levels are there: a disparity quantum gives a constant."""
    z = depth_m[np.isfinite(depth_m)]
    levels = np.unique(z)
    out = {}
    for z0 in LEVEL_DEPTHS_M:
        sel = levels[np.abs(levels - z0) < 0.03 * z0]
        if len(sel) > 3:
            out[f"{z0:g}"] = round(float(np.median(np.diff(sel))) * 1e3 / z0**2, 3)
    return out


def _depth_of(path: Path) -> tuple[np.ndarray, Intrinsics]:
    """(H, W) depth in metres (NaN = none) and intrinsics of a real capture."""
    if path.suffix == ".npz":
        frame = read_rgbd_npz(path)
        return frame.depth_m, frame.intrinsics
    cloud = read_cloud(path)
    assert cloud.shape is not None
    intr = intrinsics_from_organised(cloud.xyz_m, cloud.shape)
    assert intr is not None, f"{path}: not a pinhole grid"
    return cloud.xyz_m[:, 2].reshape(cloud.shape).astype(np.float32), intr


def _hole_runs(z: np.ndarray, fx: float, jump_m: float = 0.03
               ) -> tuple[float, float, int, int, float]:
    """Median widths (px) of row runs without depth with a nearer surface on their right /
    left, how many of each, and the median occlusion baseline (mm) of the first kind."""
    right: list[int] = []
    left: list[int] = []
    base: list[float] = []
    for row in z:
        nan = ~np.isfinite(row)
        if not nan.any():
            continue
        edges = np.flatnonzero(np.diff(nan.astype(np.int8)))
        starts = edges[nan[edges + 1]] + 1
        ends = edges[~nan[edges + 1]] + 1
        for a in starts:
            after = ends[ends > a]
            if len(after) == 0:
                continue
            b = after[0]
            zl, zr = row[a - 1], row[b]
            if abs(zl - zr) > jump_m:
                (right if zr < zl else left).append(b - a)
                if zr < zl:
                    base.append(1e3 * (b - a) / (fx * (1.0 / zr - 1.0 / zl)))
    def med(v: list[int]) -> float:
        return float(np.median(v)) if v else float("nan")

    return med(right), med(left), len(right), len(left), \
        float(np.median(base)) if base else float("nan")


def frame_stats(depth_m: np.ndarray, intr: Intrinsics, *, max_range_m: float | None = None
                ) -> dict[str, Any]:
    """The statistics of the module docstring for one depth image (camera frame, metres)."""
    pts = points_from_depth(depth_m, intr)[:, :3]
    res = calibrate_plane(pts, intrinsics=intr, max_range_m=max_range_m, where="frame")
    n, d = res.normal_c, res.offset_m
    h, w = depth_m.shape
    r = (pts @ n + d).reshape(h, w)
    table = np.abs(r) < 0.01
    rr = r[table]
    sigma = 1.4826 * float(np.median(np.abs(rr - np.median(rr))))
    # Distinct depth levels near the table's median depth.
    zt = depth_m[table]
    zm = float(np.median(zt))
    near = np.unique(zt[np.abs(zt - zm) < 0.03 * zm])
    steps = np.diff(near)
    level = float(np.median(steps[steps > 1e-6])) * 1e3 / zm**2 if len(steps) else float("nan")
    both = table[:, :-1] & table[:, 1:]
    a, b = r[:, :-1][both], r[:, 1:][both]
    corr = float(np.corrcoef(a, b)[0, 1]) if len(a) > 100 else float("nan")
    dd = (b - a)[np.abs(b - a) < 0.005] / np.sqrt(2.0)
    step_sigma = float(np.sqrt(np.mean(dd**2))) if len(dd) else np.nan
    # Where the plane is in view and in range: the ray through each pixel meets it.
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    rays = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u,
                     dtype=float)], -1)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -d / (rays @ n)
    hits = rays * t[..., None]
    P_b = apply_T(res.T_c2b, hits.reshape(-1, 3)).reshape(h, w, 3)
    inl = table & np.isfinite(depth_m)
    tb = apply_T(res.T_c2b, pts[inl.reshape(-1)])
    lo, hi = np.percentile(tb[:, :2], 2, axis=0), np.percentile(tb[:, :2], 98, axis=0)
    zmax = float(np.nanmax(depth_m)) if max_range_m is None else max_range_m
    seen = (t > 0) & (t <= zmax) & np.all((P_b[..., :2] >= lo) & (P_b[..., :2] <= hi), axis=-1)
    holes = float(np.mean(~np.isfinite(depth_m[seen])))
    hl, hr, nl, nr, baseline = _hole_runs(depth_m, intr.fx)
    return {
        "table_z_m": round(zm, 3),
        "view_tilt_deg": round(res.tilt_deg, 1),
        "plane_sigma_mm": round(1e3 * sigma, 3),
        "plane_rms_mm": round(1e3 * float(np.sqrt(np.mean(rr**2))), 3),
        "level_mm_per_m2": round(level, 3),
        "neighbour_corr": round(corr, 3),
        "step_sigma_mm": round(1e3 * step_sigma, 3),
        "table_holes": round(holes, 3),
        "hole_left_px": hl,
        "hole_right_px": hr,
        "hole_runs_left_right": [nl, nr],
        "occlusion_baseline_mm": round(baseline, 1),
        "T_c2b": res.T_c2b,
    }


def simulate(model: str, T_c2b: np.ndarray, intr: Intrinsics, obj: str, max_range_m: float,
             depth_unit_m: float, n: int, seed: int) -> list[dict[str, Any]]:
    """The same statistics on ``n`` lab frames of that viewpoint through ``model``."""
    # calibrate_plane's default frame centres the paper's 1 x 0.5 m footprint where the camera
    # looks; the floor at 2 cm keeps low objects.
    ws = Workspace(min_m=(0.0, 0.0, 0.02), max_m=(1.0, 0.5, 0.42))
    rc = RandomisationConfig(table_looks=("wood",), table_margin_m=(0.4, 0.8))
    cfg = LabConfig.for_camera(model, T_c2b=T_c2b, intrinsics=intr, object=str(YCB / f"{obj}.ply"),
                               markers=False, n_distractors=2, distractors_from=str(YCB),
                               workspace=ws, randomise=rc, floor_z_m=-0.75)
    cfg = dataclasses.replace(
        cfg, camera=dataclasses.replace(cfg.camera, max_range_m=max_range_m),
        noise=dataclasses.replace(cfg.noise, depth_step_m=depth_unit_m),
        structured_light=dataclasses.replace(cfg.structured_light, depth_step_m=depth_unit_m),
        active_stereo=dataclasses.replace(cfg.active_stereo, depth_step_m=depth_unit_m))
    lab = Lab(cfg, seed=seed, nthreads=1)
    out = []
    for i in range(n):
        s = lab.sample(np.random.default_rng([seed, i]))
        out.append(frame_stats(s.depth_m, intr, max_range_m=max_range_m))
    return out


def _mean(rows: list[dict[str, Any]], key: str) -> float:
    v = np.array([r[key] for r in rows], dtype=float)
    return round(float(np.nanmean(v)), 3) if np.isfinite(v).any() else float("nan")


KEYS = ("plane_sigma_mm", "plane_rms_mm", "level_mm_per_m2", "neighbour_corr", "step_sigma_mm",
        "table_holes",
        "hole_left_px", "hole_right_px", "occlusion_baseline_mm")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("out/bench/sensor_realism.json"))
    ap.add_argument("--captures", nargs="+", default=list(CAPTURES), choices=list(CAPTURES))
    ap.add_argument("--models", nargs="+", default=list(MODELS), choices=list(MODELS))
    ap.add_argument("--n", type=int, default=3, help="simulated frames per model and capture")
    args = ap.parse_args()
    if not REAL.is_dir() or not YCB.is_dir():
        print(json.dumps({"skipped": f"{SHARED}: the real captures or YCB scans are absent"}))
        return
    t0 = time.perf_counter()
    result: dict[str, Any] = {"benchmark": "sensor_realism", "n_sim_frames": args.n,
                              "captures": {}}
    for key in args.captures:
        rel, obj, unit = CAPTURES[key]
        depth, intr = _depth_of(REAL / rel)
        zmax = float(np.nanmax(depth))
        real = frame_stats(depth, intr)
        T = real.pop("T_c2b")
        entry: dict[str, Any] = {"file": rel, "max_depth_m": round(zmax, 3),
                                 "depth_unit_m": unit, "real": real}
        for m in args.models:
            rows = simulate(m, T, intr, obj, zmax, unit, args.n, seed=11)
            for r in rows:
                r.pop("T_c2b")
            entry[m] = {k: _mean(rows, k) for k in KEYS}
            entry[m]["frames"] = rows
        result["captures"][key] = entry
        print(f"[{time.perf_counter() - t0:6.0f} s] {key} done", file=sys.stderr, flush=True)
    result["kinect_levels_mm_per_m2"] = {
        f: level_spacing(_depth_of(REAL / f)[0]) for f in LEVEL_FRAMES if (REAL / f).is_file()}
    result["seconds"] = round(time.perf_counter() - t0, 1)
    atomic_write_json(args.out, result)
    print(json.dumps(result, indent=1, default=float))
    head = f"{'capture':>20} {'source':>10} " + " ".join(f"{k:>16}" for k in KEYS)
    print(head, file=sys.stderr)
    for key, e in result["captures"].items():
        for src in ("real", *args.models):
            row = e[src]
            print(f"{key:>20} {src:>10} " + " ".join(f"{row[k]:>16}" for k in KEYS),
                  file=sys.stderr)


if __name__ == "__main__":
    main()
