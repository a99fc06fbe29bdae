"""Benchmark: how posevox generalises beyond the simulator it was trained in.

For each object (a YCB real scan, recentred so that its origin is its footprint centre):

(A) train the ``fast`` preset on a posevox lab dataset (Kinect v2, default placement) and
    evaluate on shifted lab domains: another camera (RealSense-like intrinsics from the short
    side), another placement, noise off, heavier noise, unmarked object, clutter, and the same
    clouds re-written as sparser PLY files by another tool;
(B) train and test on datasets written by an independent tool (``bench/other_renderer.py``:
    surface-splatting z-buffer renderer, RealSense-D435-like camera, its own noise, plyfile PLY
    clouds, json + csv written by hand) with the camera placed as in the real RealSense captures;
(C) cross: the lab-trained run on the other tool's data (the lab's own camera pose, the short
    side, the real-capture pose), and the other-tool run on the lab's test split;
(R) real captures (../shared/real/realsense_tabletop): table plane fitted with Open3D, a base
    frame on it, and the other-tool run's prediction (x, y, confidence) compared with the
    segmented real object: the centre of its visible footprint and the pose of the mesh fitted
    to it by ICP. There are no pose labels: yaw is not measured (the ICP yaw is shown only as an
    indication, the scans being nearly symmetric).

(X) with --ablate: the other-tool run retrained with point dropout up to 90% (is the dense ->
    sparse failure a density problem?), and a run on a mixed training set of both cameras (half
    lab, half other tool; clouds re-expressed in one camera frame, which the format allows), tested
    on both and on cameras neither saw.

Every case reports the Table I metrics of ``posevox.training.evaluate.evaluate`` plus the yaw
error modulo 180 degrees (a front/back flip) and the mean confidence.

    nice -n 5 .venv/bin/python bench/generalise.py --out out/bench/generalise.json \
        [--quick] [--objects mustard,cracker] [--n 500] [--n-test 80] [--epochs1 10] [--epochs2 0] \
        [--work out/bench/generalise_work] [--fresh]

Datasets, runs and evaluations are kept in --work (several GB) and reused when present and
trained as asked (delete them with --fresh). Training is fast-preset with stage-1 epochs cut to 10
by default (the preset's 30 do not fit the 5-minute budget on 2 shared cores); stage 2 keeps 40.
"""

from __future__ import annotations

import argparse
import csv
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

sys.path.insert(0, str(Path(__file__).resolve().parent))

import other_renderer as orr

SHARED = Path(__file__).resolve().parents[1] / ".." / "shared"
YCB = SHARED / "assets" / "ycb"
REAL = SHARED / "real" / "realsense_tabletop"

# object key -> (YCB scan, real capture of the same kind of object or None)
OBJECTS = {
    "mustard": ("006_mustard_bottle", "mustard"),
    "cracker": ("003_cracker_box", "cheezit"),
    "mug": ("025_mug", "red_mug"),
    "bleach": ("021_bleach_cleanser", None),
}

D435_K = (640, 480, 616.4, 616.2, 310.3, 236.6)  # the intrinsics of the real captures
KINECT_K = (512, 424, 365.456, 365.456, 254.878, 205.395)


def _log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


# ------------------------------------------------------------------------------------------
# real captures: plane fit and base frame
# ------------------------------------------------------------------------------------------


def back_project(depth_m: np.ndarray, K: np.ndarray, rgb: np.ndarray | None = None) -> np.ndarray:
    """(N, 6) float32 camera-frame XYZRGB of the valid pixels (rgb in [0, 1], grey if None)."""
    H, W = depth_m.shape
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    ok = np.isfinite(depth_m) & (depth_m > 0)
    d = depth_m[ok]
    xyz = np.stack([(u[ok] - K[0, 2]) / K[0, 0] * d, (v[ok] - K[1, 2]) / K[1, 1] * d, d], 1)
    col = np.full((len(d), 3), 0.5) if rgb is None else rgb[ok] / 255.0
    return np.hstack([xyz, col]).astype(np.float32)


def table_frame(depth_m: np.ndarray, K: np.ndarray, *, ahead_m: float = 0.10,
                seed: int = 0) -> tuple[np.ndarray, dict[str, Any]]:
    """T_c2b of a base frame on the table plane fitted to a real depth image.

    z up along the plane normal (towards the camera), x along the optical axis projected on the
    plane, y = z x x (to the camera's left); the camera's foot on the plane is at base
    (-ahead_m, 0.25, 0), so the 1.0 x 0.5 m workspace starts ``ahead_m`` in front of the camera
    foot and is centred across the view.
    """
    import open3d as o3d

    P = back_project(depth_m, K)[:, :3].astype(np.float64)
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(P))
    o3d.utility.random.seed(seed)
    (a, b, c, d), inliers = pc.segment_plane(0.005, 3, 2000)
    n = np.array([a, b, c])
    s = np.linalg.norm(n)
    n, d = n / s, d / s
    if d < 0:  # orient the normal towards the camera (the camera, at the origin, is above)
        n, d = -n, -d
    x = np.array([0.0, 0.0, 1.0]) - n[2] * n
    x /= np.linalg.norm(x)
    y = np.cross(n, x)
    foot = -d * n
    origin = foot + ahead_m * x - 0.25 * y
    T_b2c = np.eye(4)
    T_b2c[:3, 0], T_b2c[:3, 1], T_b2c[:3, 2], T_b2c[:3, 3] = x, y, n, origin
    T_c2b = np.linalg.inv(T_b2c)
    res = np.abs(P[inliers] @ n + d)
    info = {
        "plane_normal_c": n.round(5).tolist(),
        "camera_height_m": round(float(d), 4),
        "optical_axis_below_horizontal_deg": round(float(np.degrees(np.arcsin(-n[2]))), 2),
        "inlier_share": round(len(inliers) / len(P), 4),
        "inlier_residual_mm_median": round(float(np.median(res)) * 1e3, 3),
    }
    return T_c2b, info


def _to_base(P: np.ndarray, T_c2b: np.ndarray) -> np.ndarray:
    return P[:, :3] @ T_c2b[:3, :3].T + T_c2b[:3, 3]


def icp_reference(scan: orr.Scan, obj_b: np.ndarray, seed: int = 0) -> dict[str, Any]:
    """Fit the upright mesh to segmented real points (base frame) over yaw starts, Open3D ICP.

    Returns the best fit's x, y, yaw (of the recentred mesh origin), fitness and RMSE. Only the
    model's points facing up or sideways are used (the bottom is never seen).
    """
    import open3d as o3d

    rng = np.random.default_rng(seed)
    Pm, _, Nm = orr._sample_surface(scan, 20000, rng)
    keep = Nm[:, 2] > -0.5
    model = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(Pm[keep]))
    target = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(obj_b.astype(np.float64)))
    target = target.voxel_down_sample(0.003)
    centre = np.r_[np.median(obj_b[:, :2], axis=0), 0.0]
    best: dict[str, Any] | None = None
    for yaw0 in range(0, 360, 20):
        T0 = orr.T_o2b_of(float(centre[0]), float(centre[1]), float(yaw0))
        # target -> model direction: the visible half has no points behind, so fit the real
        # points onto the model (each real point finds its model neighbour)
        reg = o3d.pipelines.registration.registration_icp(
            target, model, 0.02, np.linalg.inv(T0),
            o3d.pipelines.registration.TransformationEstimationPointToPoint(),
            o3d.pipelines.registration.ICPConvergenceCriteria(max_iteration=60),
        )
        reg = o3d.pipelines.registration.registration_icp(
            target, model, 0.006, reg.transformation,
            o3d.pipelines.registration.TransformationEstimationPointToPoint(),
            o3d.pipelines.registration.ICPConvergenceCriteria(max_iteration=60),
        )
        T = np.linalg.inv(reg.transformation)  # model (object) frame -> base
        tilt = float(np.degrees(np.arccos(np.clip(T[2, 2], -1, 1))))
        cand = {"x_m": float(T[0, 3]), "y_m": float(T[1, 3]),
                "yaw_deg": float(np.degrees(np.arctan2(T[1, 0], T[0, 0])) % 360),
                "z_m": float(T[2, 3]), "tilt_deg": tilt, "fitness": float(reg.fitness),
                "rmse_mm": float(reg.inlier_rmse) * 1e3}
        score = cand["fitness"] - 0.01 * tilt
        if best is None or score > best["_score"]:
            best = {**cand, "_score": score}
    assert best is not None
    best.pop("_score")
    return {k: round(v, 5) for k, v in best.items()}


# ------------------------------------------------------------------------------------------
# datasets
# ------------------------------------------------------------------------------------------


def _exists(root: Path) -> bool:
    return (root / "dataset.json").exists() and (root / "labels.csv").exists()


def lab_dataset(root: Path, mesh: Path, n: int, seed: int, split: str, **lab_kw: Any) -> Path:
    from posevox.lab import GenerateConfig, LabConfig, generate_dataset

    if not _exists(root):
        _log(f"lab dataset {root.name} ({n})")
        cfg = GenerateConfig(lab=LabConfig(object=str(mesh), **lab_kw), n=n, seed=seed,
                             split=split)
        generate_dataset(cfg, root, mode="overwrite", progress=False, nthreads=2)
    return root


def resampled_ply(src: Path, root: Path, keep_every: int, split: str = "test") -> Path:
    """Another tool's copy of a dataset: every cloud as an unorganised PLY (plyfile) keeping
    every ``keep_every``-th valid point, dataset.json and labels.csv written by hand."""
    from posevox.data import Dataset

    if _exists(root):
        return root
    _log(f"PLY copy {root.name} (1/{keep_every} of the points)")
    ds = Dataset.open(src)
    (root / "clouds").mkdir(parents=True, exist_ok=True)
    idx = ds.split_indices(split, seed=0)
    with open(root / "labels.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["cloud", "x_m", "y_m", "yaw_deg", "split"])
        for k, i in enumerate(idx):
            P = ds.load_cloud(int(i)).points
            P = P[np.isfinite(P[:, :3]).all(1)][::keep_every]
            name = f"clouds/{k:06d}.ply"
            orr.write_cloud_ply(root / name, P[:, :3],
                                np.clip(np.round(P[:, 3:] * 255), 0, 255).astype(np.uint8))
            s = ds.samples[int(i)]
            w.writerow([name, s.x_m, s.y_m, s.yaw_deg, "test"])
    info = json.loads((src / "dataset.json").read_text())
    info = {k: info[k] for k in ("format", "object", "T_c2b", "workspace")}
    info["sensor"] = {"model": f"lab clouds re-written as PLY, every {keep_every}th point"}
    (root / "dataset.json").write_text(json.dumps(info, indent=2))
    return root


def mixed_dataset(root: Path, sources: list[Path], T_c2b: np.ndarray, per_source: int) -> Path:
    """One dataset from several cameras, in the format as it is: every cloud is re-expressed in
    one common camera frame (``T_c2b``) from its own camera's pose, so that the base-frame
    points are unchanged. Takes the first ``per_source`` samples of each source, keeping each
    sample's split (the source's split column, or its seeded random split)."""
    from posevox.data import Dataset

    if _exists(root):
        return root
    _log(f"mixed dataset {root.name} from {[s.name for s in sources]}")
    (root / "clouds").mkdir(parents=True, exist_ok=True)
    T_b2common = np.linalg.inv(T_c2b)
    k = 0
    with open(root / "labels.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["cloud", "x_m", "y_m", "yaw_deg", "split", "source"])
        for src in sources:
            ds = Dataset.open(src)
            split_of = {int(i): name for name in ("train", "val", "test")
                        for i in ds.split_indices(name, seed=0)}
            M = T_b2common @ ds.info.T_c2b
            for i in range(min(per_source, len(ds))):
                P = ds.load_cloud(i).points
                P = P[np.isfinite(P[:, :3]).all(1)]
                xyz = (P[:, :3] @ M[:3, :3].T + M[:3, 3]).astype(np.float32)
                name = f"clouds/{k:06d}.ply"
                orr.write_cloud_ply(root / name, xyz,
                                    np.clip(np.round(P[:, 3:] * 255), 0, 255).astype(np.uint8))
                s = ds.samples[i]
                w.writerow([name, s.x_m, s.y_m, s.yaw_deg, split_of[i], src.name])
                k += 1
    info = {"format": "posevox-dataset/1", "object": Dataset.open(sources[0]).info.object,
            "T_c2b": np.asarray(T_c2b).tolist(),
            "workspace": {"min_m": [0.0, 0.0, 0.05], "max_m": [1.0, 0.5, 0.45]},
            "sensor": {"model": "several cameras, clouds re-expressed in one camera frame",
                       "sources": [s.name for s in sources]}}
    (root / "dataset.json").write_text(json.dumps(info, indent=2))
    return root


def other_dataset(root: Path, scan: orr.Scan, cam: orr.Camera, n: int, seed: int,
                  split: str, **kw: Any) -> Path:
    if not _exists(root):
        _log(f"other-tool dataset {root.name} ({n})")
        if root.exists():
            shutil.rmtree(root)
        orr.write_dataset(root, scan, cam, n, seed=seed, split=split, **kw)
    return root


# ------------------------------------------------------------------------------------------
# training and evaluation
# ------------------------------------------------------------------------------------------


def train_run(data: Path, run: Path, epochs: tuple[int | None, int | None],
              augment: dict[str, Any] | None = None) -> dict[str, Any]:
    """Train the fast preset (stage epochs and augmentations overridden where given) unless
    ``run`` holds a finished run trained so."""
    from posevox.training.config import preset_config
    from posevox.training.train import train

    cfg = preset_config("fast", seed=0)
    e1, e2 = epochs
    cfg = replace(cfg, stage1=replace(cfg.stage1, epochs=e1 or cfg.stage1.epochs),
                  stage2=replace(cfg.stage2, epochs=e2 or cfg.stage2.epochs),
                  augment=replace(cfg.augment, **(augment or {})))
    done = (run / "stats.json").exists()
    if done:  # reuse a finished run only if it was trained as asked
        saved = json.loads((run / "config.json").read_text())
        done = [saved["stage1"]["epochs"], saved["stage2"]["epochs"]] == [
            cfg.stage1.epochs, cfg.stage2.epochs] and all(
            saved["augment"][k] == v for k, v in (augment or {}).items())
    if not done:
        if run.exists():
            shutil.rmtree(run)
        _log(f"training {run.name} on {data.name} (fast, epochs {cfg.stage1.epochs}, "
             f"{cfg.stage2.epochs})")
        t0 = time.perf_counter()
        train(data, run, config=cfg, progress=False)
        _log(f"  trained in {time.perf_counter() - t0:.0f} s")
    stats = json.loads((run / "stats.json").read_text())
    cfg = json.loads((run / "config.json").read_text())
    return {
        "run": str(run),
        "train_seconds": stats.get("train_seconds"),
        "n_train": stats["dataset"]["n_train"],
        "n_val": stats["dataset"]["n_val"],
        "epochs": [cfg["stage1"]["epochs"], cfg["stage2"]["epochs"]],
        "crop_box_m": cfg["voxel"]["crop_box_m"],
        "refine_passes": cfg["refine_passes"],
        "augment": cfg["augment"],
        "val_stage2": stats.get("stage2"),
    }


def eval_case(name: str, run: Path, data: Path, what: str, out_dir: Path) -> dict[str, Any]:
    from posevox.training.evaluate import evaluate

    cached = out_dir / name / f"eval_{data.name}_test.json"
    if cached.exists() and cached.stat().st_mtime > (run / "stats.json").stat().st_mtime:
        r = json.loads(cached.read_text())  # evaluated after this run was trained: reuse
    else:
        r = evaluate(run, data, "test", out_dir=out_dir / name, progress=False)
    ps = r["per_sample"]
    e = np.asarray(ps["yaw_err_deg"])
    exy = np.hypot(ps["e_x_cm"], ps["e_y_cm"])
    e180 = np.minimum(e, 180.0 - e)
    conf = np.asarray(ps["confidence"])
    return {
        "case": name,
        "what": what,
        "run": run.name,
        "test_data": data.name,
        "n": r["n"],
        "e_x_cm": r["e_x_cm"],
        "e_y_cm": r["e_y_cm"],
        "e_psi_deg": r["e_psi_deg"],
        "yaw_err_deg": r["yaw_err_deg"],
        "yaw_err_median_deg": r["yaw_err_median_deg"],
        "yaw_err_mod180_deg": float(e180.mean()),
        "flip_share": float((e > 90).mean()),
        "e_xy_median_cm": r["e_xy_median_cm"],
        "within_1cm_5deg": r["within_1cm_5deg"],
        "within_1cm": r["within_1cm"],
        "within_5deg": r["within_5deg"],
        "n_no_prediction": r["n_no_prediction"],
        "mean_confidence": r["mean_confidence"],
        # does the confidence flag the front/back flips? (equal means it does not)
        "mean_confidence_flipped": float(conf[e > 90].mean()) if (e > 90).any() else None,
        "mean_confidence_not_flipped": float(conf[e <= 90].mean()) if (e <= 90).any() else None,
        "confidence_xy_err_corr": float(np.corrcoef(conf, exy)[0, 1])
        if conf.std() > 0 and exy.std() > 0 else None,
        "ms_per_sample_median": r["ms_per_sample_median"],
    }


# ------------------------------------------------------------------------------------------
# one object
# ------------------------------------------------------------------------------------------


def ablation_cases(w: Path, runs: dict[str, Any], lab_train: Path, other_train: Path,
                   other_short: Path, T_lab: np.ndarray, n: int, n_test: int,
                   epochs: tuple[int | None, int | None]) -> list[tuple[str, Path, Path, str]]:
    """The ablations' runs (trained into ``w``, recorded in ``runs``) and their cases."""
    # The other-tool run again, with point dropout up to 90% instead of the preset's 40%:
    # does density augmentation fix the dense -> sparse direction (C_other_to_lab)?
    run_d = w / "run_other_dropout09"
    runs["other_dropout09"] = train_run(other_train, run_d, epochs, {"dropout_max": 0.9})
    cases: list[tuple[str, Path, Path, str]] = [
        ("X_other_drop09_in_domain", run_d, other_train,
         "ablation: other-tool run trained with dropout_max 0.9 -> its test split"),
        ("X_other_drop09_short_side", run_d, other_short,
         "ablation: dropout_max 0.9 run -> other tool, D435 from the short side"),
        ("X_other_drop09_to_lab", run_d, lab_train,
         "ablation: dropout_max 0.9 run -> lab test split (sparse Kinect clouds)"),
    ]
    # Two viewpoints in one training set (lab Kinect at 45 deg / 1 m, other tool's D435 at
    # 28 deg / 0.45 m), half of each: does viewpoint variety remove the cross-domain bias?
    mixed = mixed_dataset(w / f"mixed_lab_other_{n}", [lab_train, other_train], T_lab,
                          n // 2)
    run_m = w / "run_mixed"
    runs["mixed"] = train_run(mixed, run_m, epochs)
    cases += [
        ("X_mixed_to_lab", run_m, lab_train, "ablation: mixed-camera run -> lab test split"),
        ("X_mixed_to_other_realpose", run_m, other_train,
         "ablation: mixed-camera run -> other tool at the real pose, test split"),
        ("X_mixed_to_lab_short_side", run_m, w / f"lab_cam_d435_short_side_{n_test}",
         "ablation: mixed-camera run -> lab, D435 from the short side (unseen camera)"),
        ("X_mixed_to_other_short_side", run_m, other_short,
         "ablation: mixed-camera run -> other tool, D435 from the short side (unseen)"),
        ("X_mixed_to_lab_low_oblique", run_m, w / f"lab_cam_low_oblique_{n_test}",
         "ablation: mixed-camera run -> lab, 30 deg oblique placement (unseen)"),
    ]
    return cases


def run_object(key: str, work: Path, n: int, n_test: int,
               epochs: tuple[int | None, int | None], real: bool,
               ablate: bool = False) -> dict[str, Any]:
    from posevox.lab.camera import CameraConfig
    from posevox.lab.sensor import NoiseConfig
    from posevox.sensing.camera import Intrinsics

    ycb, capture = OBJECTS[key]
    scan = orr.load_scan(YCB / f"{ycb}.ply")
    w = work / key
    mesh = orr.write_scan_ply(scan, w / "mesh" / f"{ycb}.ply")
    ev = w / "eval"
    out: dict[str, Any] = {"ycb": ycb, "real_capture": capture, "cases": []}

    # ---------------- datasets: lab
    lab_train = lab_dataset(w / f"lab_train_{n}", mesh, n, 0, "none")
    d435 = Intrinsics(*D435_K)
    lab_sets: dict[str, tuple[dict[str, Any], str]] = {
        "lab_same": ({}, "lab, same config, new seed (reference)"),
        "lab_cam_d435_short_side": (
            {"camera": CameraConfig(intrinsics=d435, distance_m=1.25, elevation_deg=60.0,
                                    azimuth_deg=0.0, min_range_m=0.2)},
            "lab, D435-like intrinsics, from the short side (1.25 m, 60 deg down, azimuth 0)"),
        "lab_cam_low_oblique": (
            {"camera": CameraConfig(distance_m=0.9, elevation_deg=30.0, azimuth_deg=60.0)},
            "lab, Kinect intrinsics, lower oblique placement (0.9 m, 30 deg down, azimuth 60)"),
        "lab_noise_off": ({"noise": NoiseConfig.off()}, "lab, every sensor effect off"),
        "lab_noise_heavy": (
            {"noise": NoiseConfig(axial_scale=3.0, flying_prob=1.0, dark_max_prob=0.9,
                                  gain_range=(0.6, 1.4), offset_range=(-30.0, 30.0),
                                  white_balance=0.15, colour_sigma=8.0)},
            "lab, heavier noise (3x axial, all flying pixels, strong colour changes)"),
        "lab_unmarked": ({"markers": False}, "lab, unmarked object (no marker voids)"),
        "lab_clutter": ({"n_distractors": 3}, "lab, 3 distractor objects on the bench"),
    }
    for name, (kw, _) in lab_sets.items():
        lab_dataset(w / f"{name}_{n_test}", mesh, n_test, 1, "test", **kw)
    sparse = resampled_ply(w / f"lab_same_{n_test}", w / f"lab_ply_sparse4_{n_test}", 4)

    # ---------------- datasets: other tool
    T_lab = np.asarray(json.loads((lab_train / "dataset.json").read_text())["T_c2b"])
    cam_kinect = orr.Camera(*KINECT_K, T_c2b=tuple(map(tuple, T_lab.tolist())), min_range_m=0.5,
                            max_range_m=4.5, model="Kinect-v2-like intrinsics (other renderer)")
    cam_short = orr.D435(orr.look_at_T_c2b([-0.35, 0.25, 0.75], [0.5, 0.25, 0.0]))
    real_info: dict[str, Any] = {}
    cap_file = REAL / f"{capture or 'mustard'}.npz"
    if cap_file.exists():
        z = np.load(cap_file)
        T_real, real_info = table_frame(z["depth_m"], z["K"])
    else:  # no real data here: a camera of the same kind (0.3 m up, 28 degrees down)
        T_real = orr.look_at_T_c2b([-0.1, 0.25, 0.30], [0.46, 0.25, 0.0])
        real = False
    # the capture's depth stops at 0.9 m; mirror that cut-off
    cam_real = orr.D435(T_real, max_range_m=0.9,
                        model="D435-like at the real captures' pose (other renderer)")
    other_train = other_dataset(w / f"other_realpose_train_{n}", scan, cam_real, n, 0, "paper")
    other_kinect = other_dataset(w / f"other_kinectpose_{n_test}", scan, cam_kinect, n_test, 1,
                                 "test")
    other_short = other_dataset(w / f"other_d435_short_side_{n_test}", scan, cam_short, n_test, 2,
                                "test")

    # ---------------- runs
    run_lab = w / "run_lab"
    run_other = w / "run_other"
    out["runs"] = {"lab": train_run(lab_train, run_lab, epochs),
                   "other": train_run(other_train, run_other, epochs)}

    # ---------------- cases
    cases = [("A0_lab_in_domain", run_lab, lab_train, "lab -> lab test split (in domain)")]
    for name, (_, what) in lab_sets.items():
        cases.append((f"A_{name}", run_lab, w / f"{name}_{n_test}", what))
    cases.append(("A_lab_ply_sparse4", run_lab, sparse,
                  "lab clouds re-written as PLY by another tool, 1/4 of the points"))
    cases += [
        ("B0_other_in_domain", run_other, other_train,
         "other tool -> other tool test split (D435 at the real captures' pose)"),
        ("B_other_short_side", run_other, other_short,
         "other tool -> other tool, D435 from the short side (other camera pose)"),
        ("C_lab_to_other_kinectpose", run_lab, other_kinect,
         "lab-trained -> other renderer, lab's Kinect intrinsics and pose (renderer only)"),
        ("C_lab_to_other_short_side", run_lab, other_short,
         "lab-trained -> other renderer, D435 from the short side"),
        ("C_lab_to_other_realpose", run_lab, other_train,
         "lab-trained -> other renderer at the real captures' pose (its test split)"),
        ("C_other_to_lab", run_other, lab_train,
         "other-tool-trained -> lab test split (Kinect, default pose)"),
    ]
    if ablate:
        cases += ablation_cases(w, out["runs"], lab_train, other_train, other_short, T_lab, n,
                                n_test, epochs)
    for name, run, data, what in cases:
        c = eval_case(name, run, data, what, ev)
        out["cases"].append(c)
        _log(f"  {name}: e_x {c['e_x_cm']:.2f} e_y {c['e_y_cm']:.2f} cm, yaw "
             f"{c['yaw_err_deg']:.1f} deg, within {100 * c['within_1cm_5deg']:.0f}%")

    if real:
        out["real"] = real_check(scan, capture, T_real, real_info, {"other": run_other,
                                                                     "lab": run_lab})
    return out


def icp_check(scan: orr.Scan, T_c2b: np.ndarray, n: int = 6) -> dict[str, Any]:
    """How good the ICP reference is where the truth is known: renders of the scan by the other
    tool at the real captures' camera pose (noise on), object pixels only."""
    cam = orr.D435(T_c2b, max_range_m=0.9)
    e_xy, e_vis, e_yaw = [], [], []
    for i in range(n):
        rng = np.random.default_rng([5, i])
        x, y, yaw = orr.sample_pose(scan, cam, rng)
        d, rgb, m = orr.render(scan, orr.T_o2b_of(x, y, yaw), cam, rng, noise=orr.Noise())
        xyz, _ = orr.cloud_from_depth(np.where(m, d, np.nan).astype(np.float32), rgb, cam)
        ob = _to_base(xyz, T_c2b)
        ob = ob[ob[:, 2] > 0.005]
        ref = icp_reference(scan, ob)
        lo, hi = ob[:, :2].min(0), ob[:, :2].max(0)
        e_xy.append(float(np.hypot(ref["x_m"] - x, ref["y_m"] - y)) * 100)
        e_vis.append(float(np.linalg.norm((lo + hi) / 2 - [x, y])) * 100)
        e_yaw.append(abs((ref["yaw_deg"] - yaw + 180) % 360 - 180))
    return {"n": n, "icp_xy_err_cm_mean": round(float(np.mean(e_xy)), 3),
            "icp_xy_err_cm_max": round(float(np.max(e_xy)), 3),
            "icp_yaw_err_deg_mean": round(float(np.mean(e_yaw)), 2),
            "visible_centre_xy_err_cm_mean": round(float(np.mean(e_vis)), 3)}


def real_check(scan: orr.Scan, capture: str | None, T_c2b: np.ndarray, plane: dict[str, Any],
               runs: dict[str, Path]) -> dict[str, Any]:
    """Predictions on the real captures with the runs trained for this object."""
    from posevox.runtime import Estimator

    res: dict[str, Any] = {"T_c2b": np.round(T_c2b, 6).tolist(), "plane": plane,
                           "icp_reference_check": icp_check(scan, T_c2b), "captures": {}}
    ests = {k: Estimator.load(r) for k, r in runs.items()}
    for f in sorted(REAL.glob("*.npz")):
        z = np.load(f)
        P = back_project(z["depth_m"], z["K"], z["rgb"])
        # The camera moved between some captures: each gets its own table frame (the same
        # construction); the training data used this object's capture's frame, T_c2b.
        T_f, plane_f = table_frame(z["depth_m"], z["K"])
        obj_b = _to_base(z["object_points_cam_m"], T_f)
        lo, hi = obj_b[:, :2].min(0), obj_b[:, :2].max(0)
        entry: dict[str, Any] = {
            "is_this_object": f.stem == capture,
            "camera_height_m": plane_f["camera_height_m"],
            "camera_moved_from_training_pose_cm": round(
                float(np.linalg.norm(T_f[:3, 3] - T_c2b[:3, 3])) * 100, 2),
            "visible_footprint_centre_m": ((lo + hi) / 2).round(4).tolist(),
            "object_height_m": round(float(np.percentile(obj_b[:, 2], 99)), 4),
            "inside_workspace": bool(np.all(lo >= 0) and hi[0] <= 1.0 and hi[1] <= 0.5),
        }
        for k, est in ests.items():
            p = est.predict(P, T_f)
            entry[f"pred_{k}"] = p.to_json()
        if f.stem == capture:
            ref = icp_reference(scan, obj_b)
            entry["icp_reference"] = ref
            for k in ests:
                p = entry[f"pred_{k}"]
                if p["x_m"] is None:
                    continue
                pxy = np.array([p["x_m"], p["y_m"]])
                entry[f"{k}_dist_to_visible_footprint_centre_cm"] = round(
                    float(np.linalg.norm(pxy - (lo + hi) / 2)) * 100, 2)
                entry[f"{k}_dist_to_icp_cm"] = round(
                    float(np.linalg.norm(pxy - [ref["x_m"], ref["y_m"]])) * 100, 2)
                d = abs((p["yaw_deg"] - ref["yaw_deg"] + 180) % 360 - 180)
                entry[f"{k}_yaw_vs_icp_deg_indicative"] = round(d, 1)
        res["captures"][f.stem] = entry
    return res


# ------------------------------------------------------------------------------------------


def _table(objs: dict[str, Any]) -> str:
    head = (f"{'object':<8}{'case':<30}{'n':>4}{'e_x cm':>8}{'e_y cm':>8}{'e_psi':>7}"
            f"{'yaw':>7}{'yaw180':>7}{'flip%':>6}{'<=1cm5d':>8}{'conf':>6}")
    lines = [head, "-" * len(head)]
    for key, o in objs.items():
        for c in o["cases"]:
            lines.append(
                f"{key:<8}{c['case']:<30}{c['n']:>4}{c['e_x_cm']:>8.2f}{c['e_y_cm']:>8.2f}"
                f"{c['e_psi_deg']:>7.1f}{c['yaw_err_deg']:>7.1f}{c['yaw_err_mod180_deg']:>7.1f}"
                f"{100 * c['flip_share']:>6.0f}{100 * c['within_1cm_5deg']:>7.0f}%"
                f"{c['mean_confidence']:>6.2f}")
        for k, r in o.get("runs", {}).items():
            lines.append(f"  run {k}: {r['n_train']} train, epochs {r['epochs']}, "
                         f"{r['train_seconds']} s, crop box {r['crop_box_m']}")
        real = o.get("real")
        if real:
            lines.append(f"  real captures (plane: {real['plane']}):")
            for name, e in real["captures"].items():
                preds = "  ".join(
                    f"{k}: ({e[f'pred_{k}']['x_m']}, {e[f'pred_{k}']['y_m']}) conf "
                    f"{e[f'pred_{k}']['confidence']}" for k in ("other", "lab"))
                extra = ""
                if e["is_this_object"]:
                    vis = e.get("other_dist_to_visible_footprint_centre_cm")
                    extra = (f"  | visible-centre dist other {vis}"
                             f" cm, lab {e.get('lab_dist_to_visible_footprint_centre_cm')} cm;"
                             f" ICP dist other {e.get('other_dist_to_icp_cm')} cm, lab "
                             f"{e.get('lab_dist_to_icp_cm')} cm")
                lines.append(f"    {'*' if e['is_this_object'] else ' '} {name:<11} visible "
                             f"centre {e['visible_footprint_centre_m']}  {preds}{extra}")
    return "\n".join(lines)


def _posevox_version() -> dict[str, Any]:
    """Which posevox was measured: its source path and git commit (and whether src was dirty)."""
    import subprocess

    import posevox

    src = Path(posevox.__file__).resolve().parents[1]
    info: dict[str, Any] = {"src": str(src), "commit": os.environ.get("POSEVOX_COMMIT")}
    if info["commit"] is None:
        try:
            info["commit"] = subprocess.run(["git", "-C", str(src), "rev-parse", "HEAD"],
                                            capture_output=True, text=True).stdout.strip()
            info["src_dirty"] = bool(subprocess.run(
                ["git", "-C", str(src), "status", "--porcelain", "."],
                capture_output=True, text=True).stdout.strip())
        except OSError:
            pass
    return info


def main() -> None:
    ap = argparse.ArgumentParser(description="posevox generalisation benchmark (JSON out)")
    ap.add_argument("--out", default="out/bench/generalise.json")
    ap.add_argument("--objects", default="mustard", help=f"comma list of {list(OBJECTS)}")
    ap.add_argument("--quick", action="store_true",
                    help="smoke test: 200 samples, 5 epochs, 30 per test (too short to learn)")
    ap.add_argument("--n", type=int, default=500, help="samples of each training dataset")
    ap.add_argument("--n-test", type=int, default=80, help="samples of each shifted test set")
    ap.add_argument("--epochs1", type=int, default=10, help="stage-1 epochs (0 = preset's 30)")
    ap.add_argument("--epochs2", type=int, default=0, help="stage-2 epochs (0 = preset's 40)")
    ap.add_argument("--work", default=None, help="datasets and runs (default beside --out)")
    ap.add_argument("--no-real", action="store_true", help="skip the real-capture check")
    ap.add_argument("--ablate", action="store_true",
                    help="also train the other-tool run with dropout_max 0.9, and a run on a "
                    "mixed lab + other-tool training set, and evaluate them")
    ap.add_argument("--fresh", action="store_true", help="delete --work first")
    args = ap.parse_args()
    if args.quick:
        args.n, args.n_test, args.epochs1, args.epochs2 = 200, 30, 5, 5
    out = Path(args.out)
    work = Path(args.work) if args.work else out.parent / (out.stem + "_work")
    if args.fresh and work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True, exist_ok=True)
    if not YCB.exists():
        raise SystemExit(f"{YCB} not found: this benchmark reads the YCB scans in ../shared")
    import torch

    torch.set_num_threads(2)
    t0 = time.perf_counter()
    objs = {}
    for key in [k.strip() for k in args.objects.split(",") if k.strip()]:
        if key not in OBJECTS:
            raise SystemExit(f"unknown object {key!r}: one of {list(OBJECTS)}")
        objs[key] = run_object(key, work, args.n, args.n_test,
                               (args.epochs1 or None, args.epochs2 or None), not args.no_real,
                               args.ablate)
    result = {
        "benchmark": "generalise",
        "command": " ".join(sys.argv),
        "n_train_dataset": args.n,
        "n_test": args.n_test,
        "epochs": [args.epochs1 or "preset", args.epochs2 or "preset"],
        "seconds": round(time.perf_counter() - t0, 1),
        "host": {"python": platform.python_version(), "cpus": os.cpu_count(),
                 "torch": torch.__version__},
        "posevox": _posevox_version(),
        "objects": objs,
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".tmp")
    tmp.write_text(json.dumps(result, indent=1))
    tmp.replace(out)
    print(_table(objs))
    print(f"JSON: {out}")


if __name__ == "__main__":
    main()
