"""Benchmark (issue 7): a run trained on posevox's lab, tested on frames another tool rendered.

Train on the simulated lab at the calibrated viewpoint of ``bench/other_renderer.py``'s
D435-like camera (from the short side of the bench, 0.75 m up, looking at its centre), test on
data that tool writes (it imports nothing from posevox): its own stereo noise, a table whose
height and tilt differ from the calibrated base plane by a few millimetres and degrees, and real
YCB scans standing around as clutter. Reported for the YCB mug, pitcher and drill: e_x, e_y, yaw,
within 1 cm & 5 deg, and the confidence of the wrong answers; and, on scenes without the object,
how often the confidence stays below the run's threshold.

Stages (each reused when its folder is complete, so a killed job resumes):

* ``data``: the lab training sets (``lab_<obj>``): the YCB scan as the object, no markers,
  three distractors, 600 / 200 / 200, the workspace floor at 2 cm (the paper's 5 cm leaves
  4 mm of the drill, which lies on its side), poses the camera sees whole;
* ``train``: ``fast`` runs on them (``--tag`` names the variant; ``--src`` picks the posevox
  sources, e.g. a copy of the code before this issue);
* ``test``: the other tool's test sets and the evaluation.

    nice -n 10 .venv/bin/python bench/sim_to_real.py data --work /work/cache/train/s2r
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import other_renderer as orr
from calib_sweep import moved_label, perturbation

SHARED = Path(__file__).resolve().parents[1] / ".." / "shared"
YCB = SHARED / "assets" / "ycb"

OBJECTS = {"mug": "025_mug", "pitcher": "019_pitcher_base", "drill": "035_power_drill"}
# The calibrated viewpoint: other_renderer.py's D435-like camera from the short side.
EYE_B = (-0.35, 0.25, 0.75)
TARGET_B = (0.5, 0.25, 0.0)
D435_K = (640, 480, 616.4, 616.2, 310.3, 236.6)
WORKSPACE = {"min_m": [0.0, 0.0, 0.02], "max_m": [1.0, 0.5, 0.42]}
COUNTS = {"train": 600, "val": 200, "test": 200}


def _log(msg: str) -> None:
    print(f"[s2r {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def calibrated_T_c2b() -> np.ndarray:
    """(4, 4) the calibrated camera pose both the lab and the other tool start from."""
    return orr.look_at_T_c2b(EYE_B, TARGET_B)


def _complete(root: Path, n: int) -> bool:
    marker = root / "s2r.json"
    return marker.exists() and json.loads(marker.read_text()).get("n") == n


def _in_view(V_o: np.ndarray, T_o2b: np.ndarray, T_c2b: np.ndarray, margin_px: float = 8.0
             ) -> bool:
    """Whether every vertex of the object projects inside the D435 image (with a margin)."""
    w, h, fx, fy, cx, cy = D435_K
    P = (np.linalg.inv(T_c2b) @ T_o2b @ np.c_[V_o, np.ones(len(V_o))].T).T[:, :3]
    if np.any(P[:, 2] < 0.25):
        return False
    u = P[:, 0] / P[:, 2] * fx + cx
    v = P[:, 1] / P[:, 2] * fy + cy
    return bool(np.all((u >= margin_px) & (u < w - margin_px) & (v >= margin_px)
                       & (v < h - margin_px)))


def lab_dataset(root: Path, obj: str, *, seed: int = 0, counts: dict[str, int] | None = None,
                n_distractors: int = 3) -> Path:
    """The lab training set of one object at the calibrated viewpoint (see the module doc).

    Sample i draws from ``default_rng([seed, i])``; poses whose object is not whole in the
    image are redrawn (the lab would label them all the same).
    """
    from posevox.data import DatasetInfo, DatasetWriter
    from posevox.lab.camera import CameraConfig
    from posevox.lab.lab import Lab, LabConfig
    from posevox.lab.scene import footprint_xy, sample_upright_pose
    from posevox.sensing.camera import Intrinsics
    from posevox.workspace import Workspace

    counts = counts or COUNTS
    n = sum(counts.values())
    if _complete(root, n):
        return root
    _log(f"{root}: generating {n} lab samples of {obj}")
    T = calibrated_T_c2b()
    cam = CameraConfig(intrinsics=Intrinsics(*D435_K), T_c2b=tuple(map(tuple, T.tolist())),
                       min_range_m=0.2, max_range_m=3.0)
    cfg = LabConfig(object=str(YCB / f"{OBJECTS[obj]}.ply"), camera=cam, markers=False,
                    n_distractors=n_distractors)
    lab = Lab(cfg, seed=seed, nthreads=1)
    V = np.asarray(lab.object_mesh.vertices)
    fp = footprint_xy(lab.object_mesh)
    info = DatasetInfo(
        object=obj, T_c2b=lab.T_c2b, intrinsics=lab.intrinsics, depth_scale_m=0.001,
        workspace=Workspace(tuple(WORKSPACE["min_m"]), tuple(WORKSPACE["max_m"])),  # type: ignore[arg-type]
        sensor=cfg.describe(),
        extra={"generator": {"tool": "bench/sim_to_real.py lab_dataset", "seed": seed,
                             "object": cfg.object, "n_distractors": n_distractors}},
    )
    splits = [s for s, k in counts.items() for _ in range(k)]
    t0 = time.perf_counter()
    rejected = 0
    with DatasetWriter(root, info, mode="overwrite") as w:
        for i in range(n):
            rng = np.random.default_rng([seed, i])
            r_pose, r_rest = rng.spawn(2)
            for _ in range(1000):
                x, y, yaw = sample_upright_pose(fp, r_pose)
                c, s = np.cos(np.radians(yaw)), np.sin(np.radians(yaw))
                T_o2b = np.array([[c, -s, 0, x], [s, c, 0, y], [0, 0, 1, 0], [0, 0, 0, 1.0]])
                if _in_view(V, T_o2b, lab.T_c2b):
                    break
                rejected += 1
            smp = lab.sample(r_rest, pose=(x, y, yaw))
            w.add_image_pair(smp.rgb, smp.depth_m, smp.x_m, smp.y_m, smp.yaw_deg,
                             split=splits[i])
    (root / "s2r.json").write_text(json.dumps({
        "n": n, "counts": counts, "rejected_out_of_view": rejected,
        "seconds": round(time.perf_counter() - t0, 1)}))
    return root


def lab_dataset_after(root: Path, obj: str, *, seed: int = 0, n: int = 1250,
                      negatives: float = 0.2) -> Path:
    """The lab training set of this issue at the calibrated viewpoint: the D435 preset's
    camera (active stereo) with the ``sim2real`` randomisation (bench height and tilt against
    the base frame, camera jitter, object lean, every depth model and noise level, table looks,
    light), three real YCB scans as distractors (``TRAIN_DISTRACTORS``, none of which is test
    clutter), ``negatives`` of the scenes without the object, the paper's random split.
    ``n`` = 1250 at 0.2 gives about the 600 / 200 / 200 scenes with the object of
    :func:`lab_dataset`."""
    from posevox.lab import GenerateConfig, LabConfig, generate_dataset
    from posevox.lab.randomise import RandomisationConfig
    from posevox.sensing.camera import Intrinsics
    from posevox.workspace import Workspace

    if _complete(root, n):
        return root
    _log(f"{root}: generating {n} lab samples of {obj} (sim2real, real distractors)")
    dis = root.parent / "train_distractors"
    dis.mkdir(parents=True, exist_ok=True)
    for name in TRAIN_DISTRACTORS:
        link = dis / f"{name}.ply"
        if not link.exists():
            link.symlink_to((YCB / f"{name}.ply").resolve())
    lab = LabConfig.for_camera(
        "d435", T_c2b=calibrated_T_c2b(), intrinsics=Intrinsics(*D435_K),
        object=str(YCB / f"{OBJECTS[obj]}.ply"), markers=False, n_distractors=3,
        distractors_from=str(dis), randomise=RandomisationConfig.sim2real(),
        workspace=Workspace(tuple(WORKSPACE["min_m"]), tuple(WORKSPACE["max_m"])),  # type: ignore[arg-type]
    )
    t0 = time.perf_counter()
    generate_dataset(GenerateConfig(lab=lab, n=n, seed=seed, split="paper",
                                    negatives=negatives), root, mode="overwrite",
                     progress=False, nthreads=1)
    (root / "s2r.json").write_text(json.dumps({"n": n, "seconds": round(
        time.perf_counter() - t0, 1)}))
    return root


# ------------------------------------------------------------------------------------------
# test data: written by the other tool's functions, json, csv and plyfile (no posevox)
# ------------------------------------------------------------------------------------------

# Clutter in the test scenes: real YCB scans, never the target. The lab's training distractors,
# where they are real meshes, come from the other YCB scans (TRAIN_DISTRACTORS): disjoint.
TEST_CLUTTER = ("006_mustard_bottle", "021_bleach_cleanser", "025_mug", "019_pitcher_base",
                "035_power_drill")
TRAIN_DISTRACTORS = ("003_cracker_box", "005_tomato_soup_can", "048_hammer")
# The table of a real cell against its calibrated plane: height within +-OFFSET_DZ_M under the
# workspace centre, tilt OFFSET_TILT_DEG (a few millimetres and degrees, issue 7).
OFFSET_DZ_M = 0.008
OFFSET_TILT_DEG = (0.5, 3.0)
TEST_KINDS = ("clean", "offsets", "clutter", "absent")


def table_error(rng: np.random.Generator) -> tuple[np.ndarray, dict[str, float]]:
    """(4, 4) E: the real table's frame -> the calibrated base frame (the table lies raised by
    dz and tilted about the workspace centre), and the drawn values."""
    dz = float(rng.uniform(-OFFSET_DZ_M, OFFSET_DZ_M))
    tilt = float(rng.uniform(*OFFSET_TILT_DEG))
    az = float(rng.uniform(0.0, 360.0))
    return perturbation(dz, tilt, az, (0.5, 0.25)), {"dz_m": dz, "tilt_deg": tilt,
                                                      "azimuth_deg": az}


def composite(bodies: list[tuple[orr.Scan, np.ndarray]], cam: orr.Camera,
              rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact depth (H, W; inf = none), colour (H, W, 3) in [0, 1] and the first body's mask of
    several scans on the other tool's table: each rendered alone by ``orr.render``, the
    nearest surface per pixel kept."""
    def one(scan: orr.Scan, T: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        d, c, m = orr.render(scan, T, cam, rng, noise=None)
        return (np.where(np.isfinite(d), d, np.inf).astype(np.float64),
                c.astype(np.float64) / 255.0, m)

    depth, rgb, mask0 = one(*bodies[0])
    for scan, T in bodies[1:]:
        d, c, m = one(scan, T)
        nearer = m & (d < depth)
        depth = np.where(nearer, d, depth)
        rgb = np.where(nearer[..., None], c, rgb)
        mask0 &= ~nearer
    return depth, rgb, mask0


def structured_light(depth: np.ndarray, rgb: np.ndarray, cam: orr.Camera,
                     rng: np.random.Generator, *, baseline_m: float = 0.075,
                     sigma_px: float = 0.07, step_px: float = 0.125) -> tuple[np.ndarray,
                                                                                np.ndarray]:
    """A structured-light camera's depth (Kinect v1 / Xtion / PrimeSense style) from exact
    depth: the projector ``baseline_m`` to the right casts shadows (a pixel whose projector
    ray hits a nearer surface first gets no return), disparity noise of ``sigma_px`` correlated
    over 3 x 3 blocks, disparity quantised to ``step_px`` (1/8 px: a depth step of
    z^2 step / (f b), 2.7 mm at 1 m), holes at depth edges; per-frame colour gain and noise.
    (Khoshelham and Elberink 2012, Sensors 12: z^2 noise and 1/8 px disparity steps.)"""
    H, W = depth.shape
    fb = cam.fx * baseline_m
    ok = np.isfinite(depth) & (depth > 0.05)
    disp = np.where(ok, fb / np.where(ok, depth, 1.0), 0.0)
    # projector shadows: per row, the projector column u - d sees only its largest disparity
    u = np.broadcast_to(np.arange(W)[None, :], (H, W))
    up = np.round(u - disp).astype(np.int64)
    off = int(np.ceil(disp.max())) + 1
    key = (np.arange(H)[:, None] * (W + off) + up + off)[ok]
    best = np.full(H * (W + off), -np.inf)
    np.maximum.at(best, key, disp[ok])
    shadow = np.zeros((H, W), bool)
    shadow[ok] = disp[ok] < best[key] - 0.5
    # disparity noise, correlated over 3 x 3 blocks, plus a little per pixel
    coarse = rng.normal(0.0, sigma_px, (H // 3 + 1, W // 3 + 1))
    noise = np.repeat(np.repeat(coarse, 3, 0), 3, 1)[:H, :W] + rng.normal(0.0, 0.3 * sigma_px,
                                                                         (H, W))
    dq = np.round((disp + noise) / step_px) * step_px
    z = np.where(ok & (dq > 0), fb / np.where(dq > 0, dq, 1.0), np.nan)
    big = np.where(np.isfinite(z), z, 10.0)
    from scipy import ndimage

    edge = (ndimage.maximum_filter(big, 3) - ndimage.minimum_filter(big, 3)) > 0.02
    z[shadow | (edge & (rng.random((H, W)) < 0.5)) | (rng.random((H, W)) < 0.005)] = np.nan
    gain = 1.0 + rng.uniform(-0.1, 0.1, 3)
    col = np.clip(rgb * gain + rng.uniform(-0.03, 0.03) + rng.normal(0.0, 0.01, rgb.shape),
                  0.0, 1.0)
    z = np.where((z >= cam.min_range_m) & (z <= cam.max_range_m), z, np.nan)
    return z.astype(np.float32), col


def test_dataset(root: Path, obj: str, kind: str, n: int, *, seed: int = 1) -> Path:
    """A test set written by the other tool (see the module doc): ``kind`` "clean" (its
    renderer, structured-light depth, the calibrated table), "offsets" (the table off its
    calibrated plane), "clutter" (offsets and three YCB scans around), "absent" (offsets and
    clutter, no target: every row ``present`` 0)."""
    import csv

    if _complete(root, n):
        return root
    _log(f"{root}: rendering {n} other-tool frames ({obj}, {kind})")
    root.mkdir(parents=True, exist_ok=True)
    (root / "clouds").mkdir(exist_ok=True)
    target = orr.load_scan(YCB / f"{OBJECTS[obj]}.ply", recentre=False)
    others = [orr.load_scan(YCB / f"{c}.ply", recentre=False) for c in TEST_CLUTTER
              if c != OBJECTS[obj]]
    T_cal = calibrated_T_c2b()
    t0 = time.perf_counter()
    rows = []
    for i in range(n):
        rng = np.random.default_rng([seed, TEST_KINDS.index(kind), i])
        E, off = table_error(rng) if kind != "clean" else (np.eye(4), {})
        cam = orr.D435(np.linalg.inv(E) @ T_cal, min_range_m=0.2, max_range_m=3.0,
                       model="D435-like geometry, structured-light depth (sim_to_real.py)")
        bodies: list[tuple[orr.Scan, np.ndarray]] = []
        placed: list[tuple[float, float, float]] = []
        if kind != "absent":
            x, y, yaw = orr.sample_pose(target, cam, rng)
            bodies.append((target, orr.T_o2b_of(x, y, yaw)))
            placed.append((x, y, target.radius_m))
        if kind in ("clutter", "absent"):
            for k in rng.permutation(len(others))[:3]:
                sc = others[int(k)]
                for _ in range(200):
                    cx, cy = rng.uniform([0.05, 0.05], [0.95, 0.45])
                    if all(np.hypot(cx - px, cy - py) > sc.radius_m + pr + 0.01
                           for px, py, pr in placed):
                        bodies.append((sc, orr.T_o2b_of(float(cx), float(cy),
                                                        float(rng.uniform(0, 360)))))
                        placed.append((float(cx), float(cy), sc.radius_m))
                        break
        if not bodies:
            raise RuntimeError("no body to render")
        depth, rgb, _ = composite(bodies, cam, rng)
        z, col = structured_light(depth, rgb, cam, rng)
        xyz, c8 = orr.cloud_from_depth(z, np.clip(np.round(col * 255), 0, 255).astype(np.uint8),
                                       cam)
        name = f"clouds/{i:06d}.ply"
        orr.write_cloud_ply(root / name, xyz, c8)
        if kind == "absent":
            rows.append([name, "", "", "", "test", 0, off.get("dz_m", 0.0),
                         off.get("tilt_deg", 0.0)])
        else:
            lx, ly, lyaw = moved_label(E, x, y, yaw)
            rows.append([name, f"{lx:.6f}", f"{ly:.6f}", f"{lyaw:.4f}", "test", 1,
                         off.get("dz_m", 0.0), off.get("tilt_deg", 0.0)])
    with open(root / "labels.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["cloud", "x_m", "y_m", "yaw_deg", "split", "present", "table_dz_m",
                    "table_tilt_deg"])
        w.writerows(rows)
    cam0 = orr.D435(T_cal)
    info = {
        "format": "posevox-dataset/1", "object": obj, "T_c2b": T_cal.tolist(),
        "intrinsics": cam0.intrinsics_json(), "workspace": WORKSPACE,
        "sensor": {"model": "D435-like geometry, structured-light depth (bench/sim_to_real.py "
                            "on bench/other_renderer.py)"},
        "generator": {"tool": "bench/sim_to_real.py test_dataset", "kind": kind, "seed": seed,
                      "clutter": [c for c in TEST_CLUTTER if c != OBJECTS[obj]],
                      "table_dz_m": OFFSET_DZ_M, "table_tilt_deg": list(OFFSET_TILT_DEG)},
    }
    (root / "dataset.json").write_text(json.dumps(info, indent=2))
    (root / "s2r.json").write_text(json.dumps({"n": n, "seconds": round(
        time.perf_counter() - t0, 1)}))
    return root


# Training recipes (``--recipe``), as overrides of the ``fast`` preset: "before" is the preset
# as it is; "after" adds this augmentations and the null answer.
RECIPES: dict[str, list[str]] = {
    "before": [],
    "after": [
        "augment.plane_dz_m=0.02",
        "augment.plane_tilt_deg=5.0",
        "augment.plane_prob=0.8",
        "augment.bench_band_m=0.03",
        "augment.ray_noise_m=0.003",
        "augment.ray_quant_m=0.003",
        "augment.ray_quant_prob=0.5",
        'negatives={"null_logit": true, "synthetic_share": 0.2}',
    ],
}


def _with(cfg: Any, key: str, value: Any) -> Any:
    """``cfg`` with the (dotted) field ``key`` replaced, e.g. ``augment.plane_dz_m``."""
    from dataclasses import replace

    head, _, rest = key.partition(".")
    if rest:
        return replace(cfg, **{head: _with(getattr(cfg, head), rest, value)})
    return replace(cfg, **{head: value})


def train_variant(work: Path, obj: str, tag: str, sets: list[str], *, epochs: int | None = None,
                  data: str = "lab") -> Path:
    """The ``fast`` run ``run_<obj>_<tag>`` on ``<data>_<obj>`` (``lab``: :func:`lab_dataset`,
    ``lab2``: :func:`lab_dataset_after`), with ``KEY=JSON`` overrides of the config; reused
    when finished, resumed when killed."""
    import posevox
    from posevox.training import preset_config, train

    run = work / f"run_{obj}_{tag}"
    if (run / "stats.json").exists():
        return run
    cfg = preset_config("fast", seed=0, epochs=epochs)
    for kv in sets:
        k, _, v = kv.partition("=")
        val = json.loads(v)
        if isinstance(val, dict):  # a whole sub-config
            from posevox.config import config_from_dict

            val = config_from_dict(type(getattr(cfg, k)), val, where=k)
        cfg = _with(cfg, k, val)
    _log(f"{run}: training ({posevox.__file__}; {sets})")
    t0 = time.perf_counter()
    train(work / f"{data}_{obj}", run, config=cfg, resume=True, progress=False)
    (run / "s2r.json").write_text(json.dumps({
        "posevox": str(Path(posevox.__file__).resolve().parent), "sets": sets, "data": data,
        "wall_seconds": round(time.perf_counter() - t0, 1)}))
    return run


def _estimator(run: Path, level: bool | None) -> Any:
    """The run's Estimator with re-levelling on / off (None: the run's default); None where the
    posevox in use has no re-levelling and ``level`` is True."""
    import inspect
    from dataclasses import replace

    from posevox.runtime import Estimator

    est = Estimator.load(run)
    if "level" not in inspect.signature(Estimator.load).parameters:
        return None if level else est
    if level is not None:
        est.level = replace(est.config.level, enabled=level)
    return est


def evaluate_case(est: Any, data: Path) -> dict[str, Any]:
    """Predictions of one Estimator on every row of a test set, and their figures."""
    from posevox.data import Dataset

    ds = Dataset.open(data)
    T = ds.info.T_c2b
    rows = []
    for i, smp in enumerate(ds.samples):
        p = est.predict(ds.load_cloud(i).points, T)
        lv = getattr(p, "level", None)
        rows.append({"present": smp.present, "x": smp.x_m, "y": smp.y_m, "yaw": smp.yaw_deg,
                     "px": p.x_m, "py": p.y_m, "pyaw": p.yaw_deg, "conf": p.confidence,
                     "reason": p.reason, "level_applied": bool(lv and lv.applied),
                     "level_dz_m": None if not (lv and lv.applied) else lv.dz_m,
                     "level_tilt_deg": None if not (lv and lv.applied) else lv.tilt_deg})
    thr = float(est.threshold)
    pos = [r for r in rows if r["present"]]
    neg = [r for r in rows if not r["present"]]
    out: dict[str, Any] = {"data": str(data), "n": len(rows), "threshold": thr,
                           "level_applied": sum(r["level_applied"] for r in rows)}
    if pos:
        found = np.array([np.isfinite(r["px"]) for r in pos])
        ex = np.array([abs(r["px"] - r["x"]) * 100 if f else np.inf for r, f in zip(pos, found)])
        ey = np.array([abs(r["py"] - r["y"]) * 100 if f else np.inf for r, f in zip(pos, found)])
        eyaw = np.array([abs((r["pyaw"] - r["yaw"] + 180) % 360 - 180) if f else 180.0
                         for r, f in zip(pos, found)])
        conf = np.array([r["conf"] for r in pos])
        dist = np.hypot(ex, ey)
        ok = (dist <= 1.0) & (eyaw <= 5.0)
        wrong = dist > 2.0
        fin = np.isfinite(dist)
        out.update({
            "n_present": len(pos),
            "e_x_cm": float(np.mean(ex[fin])) if fin.any() else None,
            "e_y_cm": float(np.mean(ey[fin])) if fin.any() else None,
            "e_xy_cm_median": float(np.median(dist)),
            "yaw_err_deg": float(np.mean(eyaw)),
            "yaw_err_deg_median": float(np.median(eyaw)),
            "within_1cm_5deg": float(ok.mean()),
            "within_1cm": float((dist <= 1.0).mean()),
            "n_wrong_2cm": int(wrong.sum()),
            "wrong_2cm_confidence_max": float(conf[wrong].max()) if wrong.any() else None,
            "wrong_2cm_confidence_mean": float(conf[wrong].mean()) if wrong.any() else None,
            "n_wrong_2cm_above_threshold": int((conf[wrong] >= thr).sum()),
            "mean_confidence": float(conf.mean()),
            "mean_confidence_within": float(conf[ok].mean()) if ok.any() else None,
            "ok_share_above_threshold": float((conf[ok] >= thr).mean()) if ok.any() else None,
        })
    if neg:
        c = np.array([r["conf"] for r in neg])
        out.update({
            "n_absent": len(neg),
            "absent_below_threshold": float((c < thr).mean()),
            "absent_confidence_max": float(c.max()),
            "absent_confidence_p99": float(np.percentile(c, 99)),
            "absent_confidence_mean": float(c.mean()),
        })
    lv_dz = [r["level_dz_m"] for r in rows if r["level_dz_m"] is not None]
    if lv_dz:
        out["level_dz_mm_mean_abs"] = float(np.mean(np.abs(lv_dz)) * 1e3)
    out["per_sample"] = rows
    return out


def evaluate_variant(work: Path, obj: str, tag: str, levels: list[str]) -> dict[str, Any]:
    """Every test set of ``obj`` through the run ``run_<obj>_<tag>``, re-levelling off / on."""
    import posevox

    run = work / f"run_{obj}_{tag}"
    res: dict[str, Any] = {"run": str(run), "posevox": str(Path(posevox.__file__).parent),
                           "cases": {}}
    for lv in levels:
        est = _estimator(run, {"off": False, "on": True, "run": None}[lv])
        if est is None:
            res["cases"][lv] = "re-levelling not in this posevox"
            continue
        res["cases"][lv] = {}
        for kind in TEST_KINDS:
            data = work / f"test_{obj}_{kind}"
            if not _complete(data, json.loads((data / "s2r.json").read_text())["n"]
                             if (data / "s2r.json").exists() else -1):
                continue
            r = evaluate_case(est, data)
            res["cases"][lv][kind] = r
            summary = {k: (round(v, 3) if isinstance(v, float) else v) for k, v in r.items()
                       if k != "per_sample" and k != "data"}
            _log(f"{obj} {tag} level {lv} {kind}: {summary}")
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("stage", choices=("data", "data_after", "train", "testdata", "eval"))
    ap.add_argument("--work", type=Path, default=Path("out/bench/sim_to_real"))
    ap.add_argument("--objects", nargs="+", default=list(OBJECTS), choices=list(OBJECTS))
    ap.add_argument("--tag", default="after", help="train: the run variant's name")
    ap.add_argument("--recipe", choices=list(RECIPES), default=None,
                    help="train: a named set of overrides (before, after)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=JSON",
                    help="train: a config override, e.g. augment.plane_tilt_deg=4")
    ap.add_argument("--epochs", type=int, default=None, help="train: both stages' epochs")
    ap.add_argument("--data", choices=("lab", "lab2"), default="lab",
                    help="train: lab (the plain lab sets) or lab2 (this issue's lab sets)")
    ap.add_argument("--n-test", type=int, default=50, help="testdata: frames per test set")
    ap.add_argument("--n-absent", type=int, default=100, help="testdata: frames without it")
    ap.add_argument("--level", nargs="+", default=["off", "on"], choices=("off", "on", "run"),
                    help="eval: re-levelling at run time")
    args = ap.parse_args()
    if not YCB.exists():
        raise SystemExit(f"{YCB} not found: this benchmark reads the YCB scans in ../shared")
    out: dict[str, Any] = {}
    for obj in args.objects:
        if args.stage == "data":
            out[obj] = str(lab_dataset(args.work / f"lab_{obj}", obj))
        elif args.stage == "data_after":
            out[obj] = str(lab_dataset_after(args.work / f"lab2_{obj}", obj))
        elif args.stage == "testdata":
            out[obj] = {k: str(test_dataset(args.work / f"test_{obj}_{k}", obj, k,
                                            args.n_absent if k == "absent" else args.n_test))
                        for k in TEST_KINDS}
        elif args.stage == "eval":
            res = evaluate_variant(args.work, obj, args.tag, args.level)
            path = args.work / f"eval_{obj}_{args.tag}.json"
            tmp = path.with_suffix(".tmp")
            tmp.write_text(json.dumps(res, indent=1))
            tmp.replace(path)
            out[obj] = str(path)
        else:
            sets = [*(RECIPES[args.recipe] if args.recipe else []), *args.set]
            out[obj] = str(train_variant(args.work, obj, args.tag, sets, epochs=args.epochs,
                                         data=args.data))
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
