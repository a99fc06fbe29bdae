"""Benchmark (issue 16): where do lab-trained runs lose the object in real camera frames?

Input: folders of real frames with ground truth, one per frame, each holding ``scene.ply`` (the
whole frame as an XYZRGB cloud, camera frame, metres), ``calib.yaml`` (``T_c2b`` and the
intrinsics, as ``posevox calibrate`` writes it) and ``gt_<object>.json`` (the object's pose in
that base frame: ``gt`` with ``x_m``, ``y_m``, ``yaw_deg``, and ``T_ply2b``, the pose of the
object's scan). ``../shared/real/ycbv_dev/`` holds six YCB-Video frames of that layout; the
scans are read from ``../shared/assets/ycb/<object>.ply`` (or ``--scans DIR``).

Frames are grouped into *cases*: one object in one scene (frames whose names share the part
before the last ``_``). Each case gets one lab run, trained at the calibration of its first
frame with a named recipe (:data:`RECIPES`), and every frame of the case is predicted on:

* ``whole``: the real frame as the camera gave it;
* ``object``: the real object's own points (within 1.5 cm of its scan at the ground truth) and
  the table around it, nothing else;
* ``twin``: the lab rendering that frame's calibration with the object at its ground truth (the
  same depth model the run trained on; no clutter);
* ``sim_in_real``: the real frame with the real object's points replaced by the twin's,
  composited with a z-buffer in the real image;
* ``real_in_sim``: the twin with its object's pixels replaced by the real object's points.

Beside the errors it writes what the nets see, real against twin, for the object's points:
the count per 2 cm of height, holes (the share of the object's silhouette without a return),
the distance of the points to the scan's surface, the mean colour and a hue histogram; and one
picture per frame (real and twin from above, each with stage 1's heatmap).

Stages (each reused when its output is complete, so a killed job resumes):

    python bench/real_frames.py data  --work W [--recipe R]      # lab sets per case
    python bench/real_frames.py train --work W [--recipe R] [--seed S]  # fast runs on them
    python bench/real_frames.py eval  --work W [--recipe R] [--seed S]  # W/report_R[_seedS].json
    python bench/real_frames.py table --work W                       # every recipe's report
    python bench/real_frames.py several --work W --runs NAME --refine   # W/several.json

``several`` (issue 32): every object of each frame that has a run named NAME
(``W/runs/NAME/CASE``) answered together in one ``posevox run`` pass (the CLI, each frame read
``--repeats`` times at its own calibration) and each alone: errors, trusted or not, each
object's own milliseconds (its lines' ``total`` less the stages runs share) and the frame's.

``--frames DIR`` (default ``../shared/real/ycbv_dev``) takes any folder of such frames.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

SHARED = Path(__file__).resolve().parents[1] / ".." / "shared"
FRAMES = SHARED / "real" / "ycbv_dev"
SCANS = SHARED / "assets" / "ycb"

# Objects whose yaw is only defined modulo 180 degrees (a box looks the same turned half way).
YAW_PERIOD_DEG = {"003_cracker_box": 180.0, "004_sugar_box": 180.0, "008_pudding_box": 180.0,
                  "009_gelatin_box": 180.0, "036_wood_block": 90.0, "061_foam_brick": 180.0}
OBJECT_TOL_M = 0.015  # a real point within this of the scan at the ground truth is the object's
TABLE_BAND_M = 0.01  # ... and one within this of z = 0 near it is the table's
VARIANTS = ("whole", "object", "twin", "sim_in_real", "real_in_sim")

# A recipe is what a user runs: `posevox generate` options at the frame's calibration, then
# `posevox train` options. Each is measured on the dev frames and documented in
# docs/sim-to-real.md; the README names the one that measured best.
RECIPES: dict[str, dict[str, Any]] = {
    "baseline": {
        "doc": "`posevox generate --camera xtion --calib CALIB --distractors-from SCANS "
               "--distractors 4` (its defaults: MoCap markers on) and `posevox train`, as "
               "the issue measured it",
        "generate": {"camera": "xtion", "n_distractors": 4, "real_distractors": True,
                     "markers": True},
        "train": {},
    },
    "robust": {
        "doc": "the baseline's lab sets; training with the object changed against its scan "
               "(scale +-5 %, lift +-1.2 cm, lean up to 3 deg) and a board in front of it in "
               "30 % of the samples: `posevox train --preset real`",
        "data_from": "baseline",
        "train": {"augment": {"object_scale": 0.05, "object_lift_m": 0.012,
                              "object_tilt_deg": 3.0, "occluder_prob": 0.3}},
    },
    "clutter": {
        "doc": "`generate --no-markers --distractors-from SCANS --distractors 5 "
               "--distractors-near 3` (real scans against the object, as on a real table) and "
               "the robust recipe's training",
        "generate": {"camera": "xtion", "n_distractors": 5, "real_distractors": True,
                     "markers": False, "lab": {"distractors_near": 3}},
        "train": {"augment": {"object_scale": 0.05, "object_lift_m": 0.012,
                              "object_tilt_deg": 3.0, "occluder_prob": 0.3}},
    },
    "backgrounds": {
        "doc": "the baseline's generate options and `--backgrounds CAPTURES` (the object "
               "rendered into real captures, hidden by the real depth; here the frames of the "
               "other dev scene, the case's object cut out, moved into this camera: no frame "
               "of the case's own scene), and the robust recipe's training",
        "generate": {"camera": "xtion", "n_distractors": 4, "real_distractors": True,
                     "markers": True, "backgrounds": "other_scenes"},
        "train": {"augment": {"object_scale": 0.05, "object_lift_m": 0.012,
                              "object_tilt_deg": 3.0, "occluder_prob": 0.3}},
    },
    "backgrounds_plain": {
        "doc": "the backgrounds recipe's lab sets (real captures behind the object) and the "
               "baseline's training: the captures' effect without the robust augmentations",
        "data_from": "backgrounds",
        "train": {},
    },
    "colour": {
        "doc": "the clutter recipe's lab sets and training, with the colours of other cameras "
               "(saturation 1 +- 0.5, per-channel gain 1 +- 0.25)",
        "data_from": "clutter",
        "train": {"augment": {"object_scale": 0.05, "object_lift_m": 0.012,
                              "object_tilt_deg": 3.0, "occluder_prob": 0.3,
                              "colour_saturation": 0.5, "colour_gain": 0.25}},
    },
}


def _log(msg: str) -> None:
    print(f"[real {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


# ---------------------------------------------------------------- frames and cases


@dataclass
class RealFrame:
    """One real frame with the ground truth of one object in it."""

    name: str  # the frame folder's name
    folder: Path
    obj: str  # the object's name, e.g. 006_mustard_bottle
    T_c2b: np.ndarray  # (4, 4)
    intrinsics: Any  # posevox.sensing.Intrinsics
    T_o2b: np.ndarray  # (4, 4) the scan's pose in the base frame (ground truth)
    gt: tuple[float, float, float]  # x_m, y_m, yaw_deg

    @property
    def case(self) -> str:
        scene = self.name.rsplit("_", 1)[0]
        return f"{scene}_{self.obj}"

    @property
    def yaw_period_deg(self) -> float:
        return YAW_PERIOD_DEG.get(self.obj, 360.0)


def find_frames(root: Path) -> list[RealFrame]:
    """Every (frame, object) under ``root`` with ``scene.ply``, ``calib.yaml`` and
    ``gt_<object>.json``, sorted by case and frame."""
    from posevox.calibration.io import load_calibration
    from posevox.errors import InputError

    out = []
    for folder in sorted(p for p in root.iterdir() if (p / "scene.ply").is_file()):
        calib = load_calibration(folder / "calib.yaml")
        if calib.intrinsics is None:
            raise InputError(f"{folder / 'calib.yaml'}: no intrinsics (the twin needs them)")
        for g in sorted(folder.glob("gt_*.json")):
            d = json.loads(g.read_text())
            if "T_ply2b" not in d or "gt" not in d:
                raise InputError(f"{g}: needs 'gt' (x_m, y_m, yaw_deg) and 'T_ply2b'")
            gt = d["gt"]
            out.append(RealFrame(
                name=folder.name, folder=folder, obj=str(d.get("object", g.stem[3:])),
                T_c2b=np.asarray(calib.T_c2b, np.float64), intrinsics=calib.intrinsics,
                T_o2b=np.asarray(d["T_ply2b"], np.float64),
                gt=(float(gt["x_m"]), float(gt["y_m"]), float(gt["yaw_deg"])),
            ))
    if not out:
        raise InputError(f"{root}: no frame folder with scene.ply, calib.yaml and gt_*.json")
    return sorted(out, key=lambda f: (f.case, f.name))


def cases(frames: list[RealFrame]) -> dict[str, list[RealFrame]]:
    """The frames grouped by case (one object in one scene), in order."""
    out: dict[str, list[RealFrame]] = {}
    for f in frames:
        out.setdefault(f.case, []).append(f)
    return out


def scan_path(scans: Path, obj: str) -> Path:
    p = scans / f"{obj}.ply"
    if not p.is_file():
        raise FileNotFoundError(f"{p}: the scan of {obj} is not here (see ../shared/README.md)")
    return p


# ---------------------------------------------------------------- lab data and runs


def _complete(root: Path, n: int) -> bool:
    marker = root / "real_frames.json"
    return marker.exists() and json.loads(marker.read_text()).get("n") == n


def lab_dataset(work: Path, case: str, frame: RealFrame, recipe: str, *, scans: Path,
                n: int = 1000, seed: int = 0, progress: bool = False,
                camera: str | None = None) -> Path:
    """The recipe's lab training set of one case, at the calibration of its first frame
    (reused when complete; resumed when stopped)."""
    from posevox.lab import GenerateConfig, LabConfig, generate_dataset

    if "data_from" in RECIPES[recipe]:  # a training-only recipe: another recipe's lab sets
        return lab_dataset(work, case, frame, RECIPES[recipe]["data_from"], scans=scans, n=n,
                           seed=seed, progress=progress, camera=camera)
    spec = RECIPES[recipe]["generate"]
    root = work / "data" / recipe / case
    if _complete(root, n):
        return root
    obj = scan_path(scans, frame.obj)
    fields: dict[str, Any] = {"object": str(obj), "markers": bool(spec.get("markers", False)),
                              "n_distractors": int(spec.get("n_distractors", 0))}
    if spec.get("real_distractors"):
        fields["distractors_from"] = str(scans)
    for key, value in spec.get("lab", {}).items():
        fields[key] = value
    if spec.get("backgrounds") == "other_scenes":
        fields["backgrounds_from"] = str(other_scene_captures(work, frame, scans=scans))
    lab = LabConfig.for_camera(camera or spec.get("camera", "xtion"), T_c2b=frame.T_c2b,
                               intrinsics=frame.intrinsics, **fields)
    cfg = GenerateConfig(lab=lab, n=n, seed=seed, negatives=float(spec.get("negatives", 0.0)))
    mode = "resume" if (root / "labels.csv").exists() else "new"
    _log(f"data {recipe}/{case}: {n} samples ({mode})")
    generate_dataset(cfg, root, mode=mode, progress=progress)
    (root / "real_frames.json").write_text(json.dumps({"n": n, "recipe": recipe}))
    return root


def other_scene_captures(work: Path, frame: RealFrame, *, scans: Path) -> Path:
    """The frames of every other scene beside ``frame``'s (its folder's siblings with
    ``scene.ply`` and ``calib.yaml``, with or without ground truth: a capture of the cell with
    other things on the table serves as well), each with ``frame``'s object cut out where it
    has a ground truth of it (the points within :data:`OBJECT_TOL_M` of its scan there), moved
    into ``frame``'s camera frame through both calibrations: PLY clouds for ``generate
    --backgrounds``. None of them is of the case's own scene."""
    from posevox.calibration.io import load_calibration
    from posevox.lab.objects import load_mesh
    from posevox.sensing.files import read_cloud, write_ply

    out = work / "backgrounds" / frame.case
    scene = frame.name.rsplit("_", 1)[0]
    folders = sorted(p for p in frame.folder.parent.iterdir()
                     if (p / "scene.ply").is_file() and (p / "calib.yaml").is_file()
                     and p.name.rsplit("_", 1)[0] != scene)
    if not folders:
        raise FileNotFoundError(f"{frame.folder.parent}: no frame of another scene than {scene}")
    truths = [f for f in find_frames(frame.folder.parent) if f.folder in folders]
    out.mkdir(parents=True, exist_ok=True)
    mesh = load_mesh(scan_path(scans, frame.obj))
    T_bg2c = np.linalg.inv(frame.T_c2b)
    for folder in folders:
        target = out / f"{folder.name}.ply"
        if target.is_file():
            continue
        P = read_cloud(folder / "scene.ply").points.astype(np.float32)
        P = P[np.isfinite(P[:, :3]).all(axis=1)]
        for g in (f for f in truths if f.folder == folder and f.obj == frame.obj):
            P = P[~object_mask(P, g, mesh)]
        T = T_bg2c @ np.asarray(load_calibration(folder / "calib.yaml").T_c2b, np.float64)
        P[:, :3] = P[:, :3] @ T[:3, :3].T + T[:3, 3]
        write_ply(target, P)
    return out


def run_name(recipe: str, seed: int = 0, seeds: list[int] | None = None) -> str:
    """The folder and report name of a recipe's runs trained with ``seed`` (the lab sets are
    the same for every seed: only the training's draws change), or of the ensemble of its
    runs of ``seeds`` (``posevox ensemble``)."""
    if seeds:
        return f"{recipe}_ens{'+'.join(str(k) for k in seeds)}"
    return recipe if seed == 0 else f"{recipe}_seed{seed}"


def ensemble_run(work: Path, case: str, recipe: str, runs: list[Path], seeds: list[int]
                 ) -> Path:
    """The ensemble of a case's runs of ``seeds`` (made once; made again where a member was
    trained again)."""
    from posevox.errors import RunError
    from posevox.runs import RunFolder
    from posevox.runs.ensemble import member_folders
    from posevox.training.ensemble import make_ensemble

    root = work / "runs" / run_name(recipe, seeds=seeds) / case
    if (root / "stats.json").exists():
        try:
            member_folders(RunFolder.open(root))
            return root
        except RunError as err:
            _log(f"{root}: made again ({err})")
    _log(f"ensemble {root.parent.name}/{case}")
    make_ensemble(root, runs)
    return root


def train_run(work: Path, case: str, recipe: str, data: Path, *, progress: bool = False,
              epochs: int | None = None, seed: int = 0) -> Path:
    """The recipe's run of one case (reused when finished, resumed when killed)."""
    from dataclasses import replace

    from posevox.training import train
    from posevox.training.config import preset_config

    root = work / "runs" / run_name(recipe, seed) / case
    if (root / "stats.json").exists():
        return root
    cfg = preset_config("fast", seed=seed)
    if epochs is not None:
        cfg = replace(cfg, stage1=replace(cfg.stage1, epochs=epochs),
                      stage2=replace(cfg.stage2, epochs=epochs))
    for section, values in RECIPES[recipe]["train"].items():
        cfg = replace(cfg, **{section: replace(getattr(cfg, section), **values)})
    _log(f"train {run_name(recipe, seed)}/{case}")
    train(data, root, config=cfg, progress=progress, resume=(root / "config.json").exists())
    return root


# ---------------------------------------------------------------- the clouds of each variant


def _to_base(P: np.ndarray, T: np.ndarray) -> np.ndarray:
    ok = np.isfinite(P[:, :3]).all(axis=1)
    Q = P[ok]
    return np.c_[Q[:, :3] @ T[:3, :3].T + T[:3, 3], Q[:, 3:]].astype(np.float32)


def _surface_tree(mesh: Any, T_o2b: np.ndarray, n: int = 60_000) -> Any:
    from scipy.spatial import cKDTree

    pts, _ = __import__("trimesh").sample.sample_surface_even(mesh, n, seed=0)
    return cKDTree(np.asarray(pts) @ T_o2b[:3, :3].T + T_o2b[:3, 3])


def object_mask(points_c: np.ndarray, frame: RealFrame, mesh: Any, tol_m: float = OBJECT_TOL_M
                ) -> np.ndarray:
    """(N,) bool: the camera-frame points within ``tol_m`` of the scan at the ground truth."""
    tree = _surface_tree(mesh, frame.T_o2b)
    ok = np.isfinite(points_c[:, :3]).all(axis=1)
    Pb = points_c[:, :3] @ frame.T_c2b[:3, :3].T + frame.T_c2b[:3, 3]
    d = np.full(len(points_c), np.inf)
    d[ok] = tree.query(Pb[ok], distance_upper_bound=tol_m * 2)[0]
    return d <= tol_m


def near_table_mask(points_c: np.ndarray, frame: RealFrame, radius_m: float = 0.25
                    ) -> np.ndarray:
    """(N,) bool: the points within ``TABLE_BAND_M`` of z = 0 and ``radius_m`` of the object."""
    Pb = points_c[:, :3] @ frame.T_c2b[:3, :3].T + frame.T_c2b[:3, 3]
    x, y, _ = frame.gt
    with np.errstate(invalid="ignore"):
        return (np.abs(Pb[:, 2]) < TABLE_BAND_M) & (np.hypot(Pb[:, 0] - x, Pb[:, 1] - y)
                                                    < radius_m)


def project(points_c: np.ndarray, K: Any) -> tuple[np.ndarray, np.ndarray]:
    """Pixel (row, col) of each finite camera-frame point, and the finite mask."""
    u, v, ok = K.pixels(points_c)
    return np.c_[v, u], ok


def zbuffer(layers: list[np.ndarray], K: Any) -> np.ndarray:
    """Camera-frame clouds composited through one image: per pixel, the nearest point wins."""
    P = np.concatenate(layers)
    px, ok = project(P, K)
    P, px = P[ok], px[ok]
    flat = px[:, 0] * K.width + px[:, 1]
    order = np.lexsort((P[:, 2], flat))
    flat, P = flat[order], P[order]
    first = np.r_[True, flat[1:] != flat[:-1]]
    return P[first]


@dataclass
class Variants:
    """The camera-frame clouds of one frame's variants and the object's points in each."""

    clouds: dict[str, np.ndarray]
    object_points: dict[str, np.ndarray]  # "real", "twin": the object's own points
    twin_silhouette_px: int  # the object's pixels in the twin without sensor effects
    real_on_silhouette_px: int  # of those, the pixels the real frame has an object point on


def build_variants(frame: RealFrame, mesh: Any, lab_cfg: Any) -> Variants:
    """The five clouds of :data:`VARIANTS` for one frame (camera frame, XYZRGB)."""
    from posevox.lab import Lab
    from posevox.sensing.files import read_cloud

    real = read_cloud(frame.folder / "scene.ply").points.astype(np.float32)
    real = real[np.isfinite(real[:, :3]).all(axis=1)]
    is_obj = object_mask(real, frame, mesh)
    table = near_table_mask(real, frame)
    lab = Lab(lab_cfg, seed=0, nthreads=1)
    s = lab.capture(frame.T_o2b, np.random.default_rng(0))
    twin = s.points_c()
    twin_obj = s.object_mask.reshape(-1) & np.isfinite(twin[:, 2])
    exact = lab.render([(mesh, frame.T_o2b)]).body_index.reshape(-1) == 0
    twin_fin = twin[np.isfinite(twin[:, 2])]
    px, ok = project(real[is_obj], frame.intrinsics)
    hit = np.zeros(frame.intrinsics.height * frame.intrinsics.width, bool)
    hit[px[ok, 0] * frame.intrinsics.width + px[ok, 1]] = True
    clouds = {
        "whole": real,
        "object": real[is_obj | table],
        "twin": twin_fin,
        "sim_in_real": zbuffer([real[~is_obj], twin[twin_obj]], frame.intrinsics),
        "real_in_sim": zbuffer([twin[~twin_obj & np.isfinite(twin[:, 2])], real[is_obj]],
                               frame.intrinsics),
    }
    return Variants(clouds, {"real": real[is_obj], "twin": twin[twin_obj]},
                    int(exact.sum()), int((hit & exact).sum()))


def twin_lab_config(frame: RealFrame, recipe: str, scans: Path, camera: str | None = None
                    ) -> Any:
    """The lab of the recipe at this frame's calibration, without distractors (the twin)."""
    from posevox.lab import LabConfig

    src = RECIPES[recipe]
    while "data_from" in src:
        src = RECIPES[src["data_from"]]
    spec = src["generate"]
    fields = {k: v for k, v in spec.get("lab", {}).items()
              if k not in ("randomise", "distractors_near")}
    return LabConfig.for_camera(camera or spec.get("camera", "xtion"), T_c2b=frame.T_c2b,
                                intrinsics=frame.intrinsics,
                                object=str(scan_path(scans, frame.obj)), markers=False,
                                n_distractors=0, **fields)


# ---------------------------------------------------------------- what the nets see


def hue_hist(rgb: np.ndarray, bins: int = 12) -> list[float]:
    """The share of points per hue sector (saturated points only; grey ones in a last bin)."""
    import matplotlib.colors as mc

    if len(rgb) == 0:
        return [0.0] * (bins + 1)
    hsv = mc.rgb_to_hsv(np.clip(rgb, 0, 1))
    sat = (hsv[:, 1] > 0.2) & (hsv[:, 2] > 0.15)
    h = np.histogram(hsv[sat, 0], bins=bins, range=(0, 1))[0]
    return [round(float(v), 4) for v in np.r_[h, (~sat).sum()] / len(rgb)]


def object_stats(points_c: np.ndarray, frame: RealFrame, mesh: Any) -> dict[str, Any]:
    """Height profile, surface distance and colour of one cloud of the object's points."""
    Pb = _to_base(points_c, frame.T_c2b)
    tree = _surface_tree(mesh, frame.T_o2b)
    d = tree.query(Pb[:, :3])[0] if len(Pb) else np.zeros(0)
    top = float(np.max(np.asarray(mesh.vertices)[:, 2]))
    edges = np.arange(0.0, top + 0.02, 0.02)
    return {
        "n": len(Pb),
        "per_2cm_of_height": np.histogram(Pb[:, 2], bins=edges)[0].tolist(),
        "z_m_p1_p50_p99": np.round(np.percentile(Pb[:, 2], [1, 50, 99]), 4).tolist()
        if len(Pb) else [],
        "surface_dist_mm_median_p90": np.round(np.percentile(d, [50, 90]) * 1000, 2).tolist()
        if len(d) else [],
        "rgb_mean": np.round(Pb[:, 3:6].mean(axis=0), 3).tolist() if len(Pb) else [],
        "hue_hist": hue_hist(Pb[:, 3:6]),
    }


def _turn_about_centre(mesh: Any) -> np.ndarray:
    """(4, 4) 180 deg about the vertical through the body's centre, in the object frame."""
    V = np.asarray(mesh.vertices, np.float64)
    lo, hi = np.percentile(V[:, :2], [2, 98], axis=0)
    c = np.r_[0.5 * (lo + hi), 0.0]
    F = np.eye(4)
    F[:3, :3] = np.diag([-1.0, -1.0, 1.0])
    F[:3, 3] = c - F[:3, :3] @ c
    return F


def _chroma(x: np.ndarray) -> np.ndarray:
    return x[:, :2] / (x.sum(axis=1, keepdims=True) + 1e-6)


def surface_fit(points_b: np.ndarray, mesh: Any, T_o2b: np.ndarray) -> dict[str, Any]:
    """How well XYZRGB points (base frame, colours in [0, 1]) fit the scan at ``T_o2b``: the
    median distance to its vertices (mm) and the median chromaticity difference (r, g over
    r + g + b of each point and its nearest vertex: free of the camera's gain) of the points
    within 1 cm."""
    from scipy.spatial import cKDTree

    V = np.asarray(mesh.vertices, np.float64)
    rgb = np.asarray(mesh.visual.vertex_colors, np.float64)[:, :3] / 255.0
    if not len(points_b):
        return {"dist_mm": None, "chroma": None}
    d, i = cKDTree(V @ T_o2b[:3, :3].T + T_o2b[:3, 3]).query(points_b[:, :3])
    near = np.asarray(d) < 0.01
    dc = np.linalg.norm(_chroma(points_b[near, 3:6]) - _chroma(rgb[np.asarray(i)[near]]), axis=1)
    return {"dist_mm": round(float(np.median(d)) * 1000, 2),
            "chroma": round(float(np.median(dc)), 4) if near.any() else None}


def flip_test(points_c: np.ndarray, frame: RealFrame, mesh: Any) -> dict[str, Any]:
    """Can the object's points tell its pose from the pose turned 180 deg about the body's
    vertical axis (a front-back flip)? Against the scan's vertices at each: the median
    distance (mm; biased towards the truth, whose surface chose the points) and the median
    chromaticity difference (:func:`surface_fit`) of the points within 1 cm."""
    Pb = _to_base(points_c, frame.T_c2b)
    F = _turn_about_centre(mesh)
    return {name: surface_fit(Pb, mesh, T)
            for name, T in (("truth", frame.T_o2b), ("flip", frame.T_o2b @ F))}


# ---------------------------------------------------------------- predicting


def _wrap(d: float, period: float) -> float:
    d = abs((d + period / 2) % period - period / 2)
    return float(d)


def score(pred: Any, frame: RealFrame) -> dict[str, Any]:
    """The prediction against the ground truth: errors (cm, degrees modulo the object's
    symmetry), confidence, trusted or not, the reason."""
    x, y, yaw = frame.gt
    out: dict[str, Any] = {"confidence": round(float(pred.confidence), 4), "ok": bool(pred.ok),
                           "reason": pred.reason, "threshold": round(float(pred.threshold), 3)}
    if not math.isfinite(pred.x_m):
        return {**out, "err_xy_cm": None, "err_yaw_deg": None, "within": False}
    dx, dy = 100 * (pred.x_m - x), 100 * (pred.y_m - y)
    e_yaw = _wrap(pred.yaw_deg - yaw, frame.yaw_period_deg)
    exy = math.hypot(dx, dy)
    centre = pred.centre_xy_m
    if centre is not None and pred.centre_offset_o is not None:
        cx, cy = pred.centre_offset_o
        a = math.radians(yaw)
        gx, gy = x + math.cos(a) * cx - math.sin(a) * cy, y + math.sin(a) * cx + math.cos(a) * cy
        out["err_centre_cm"] = round(100 * math.hypot(centre[0] - gx, centre[1] - gy), 2)
    return {**out, "pred": [round(pred.x_m, 4), round(pred.y_m, 4), round(pred.yaw_deg, 2)],
            "err_x_cm": round(dx, 2), "err_y_cm": round(dy, 2), "err_xy_cm": round(exy, 2),
            "err_yaw_deg": round(e_yaw, 2), "within": bool(exy <= 1.0 and e_yaw <= 10.0),
            "level": None if pred.level is None else {
                "applied": bool(pred.level.applied), "dz_mm": round(1000 * pred.level.dz_m, 2),
                "tilt_deg": round(pred.level.tilt_deg, 3)}}


def heatmap(est: Any, points_c: np.ndarray, T_c2b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Stage 1's softmax heatmap (H/4, W/4) and the top view (max count over z, (ny, nx)) of
    the levelled workspace grid of one cloud."""
    import torch

    from posevox.runtime.level import level_box
    from posevox.runtime.pipeline import to_base

    Pb = to_base(points_c.astype(np.float32), T_c2b, *level_box(est.workspace, est.level))
    Pb, _ = est.level_frame(Pb)
    grid, _ = est.workspace_voxels([Pb])
    with torch.no_grad():
        out = est.net1(torch.from_numpy(grid))
    heat = torch.softmax(out["heat"].flatten(1), 1).reshape(out["heat"].shape)[0].numpy()
    return heat, grid[0, 0].max(axis=0)


def picture(path: Path, est: Any, frame: RealFrame, var: Variants,
            results: dict[str, dict[str, Any]]) -> None:
    """Real and twin from above, each with stage 1's heatmap, the truth and the answer."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ws = est.workspace
    ext = (ws.min_m[0], ws.max_m[0], ws.min_m[1], ws.max_m[1])
    fig, axes = plt.subplots(2, 2, figsize=(12, 7))
    for col, name in enumerate(("whole", "twin")):
        heat, top = heatmap(est, var.clouds[name], frame.T_c2b)
        Pb = _to_base(var.clouds[name], frame.T_c2b)
        inside = (Pb[:, 2] > ws.min_m[2]) & (Pb[:, 2] < ws.max_m[2])
        ax = axes[0, col]
        ax.scatter(Pb[inside, 0], Pb[inside, 1], c=np.clip(Pb[inside, 3:6], 0, 1), s=0.2)
        ax.set_title(f"{frame.name} {name}: points above the floor")
        ax2 = axes[1, col]
        ax2.imshow(top, origin="lower", extent=ext, cmap="gray_r", alpha=0.6)
        ax2.imshow(heat, origin="lower", extent=ext, cmap="magma", alpha=0.6)
        ax2.set_title(f"stage-1 heatmap (max {heat.max():.2f})")
        r = results[name]
        for a in (ax, ax2):
            a.plot(*frame.gt[:2], "c+", ms=18, mew=2, label="truth")
            if r.get("pred"):
                a.plot(*r["pred"][:2], "rx", ms=14, mew=2,
                       label=f"answer {r['err_xy_cm']} cm, conf {r['confidence']:.2f}")
            a.set_xlim(ext[0], ext[1])
            a.set_ylim(ext[2], ext[3])
            a.set_aspect("equal")
            a.legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def evaluate_case(work: Path, recipe: str, run: Path, frames: list[RealFrame], *,
                  scans: Path, pictures: Path | None = None, camera: str | None = None,
                  check_turn: bool = False, name: str | None = None,
                  backend: str = "torch", refine: bool = False,
                  refine_shift_cm: float | None = None) -> list[dict[str, Any]]:
    """Every frame of a case through its run, in every variant; stats and pictures.
    ``check_turn``: the yaw's shape check on, as ``posevox predict`` answers; ``name``: the
    rows' and pictures' name (default the recipe's); ``backend``: the Estimator's (torch, the
    figures' default; ``auto`` as ``posevox predict`` serves the run: its INT8 graphs where they
    passed their check); ``refine``: ICP on the run's reference cloud (``predict --refine``),
    its gate on the move ``refine_shift_cm`` (default ``RefineConfig``'s)."""
    name = name or recipe
    from posevox.lab.objects import load_mesh
    from posevox.runtime import Estimator, InferenceConfig, RefineConfig

    gates = RefineConfig() if refine_shift_cm is None else RefineConfig(
        max_shift_m=refine_shift_cm / 100)
    est = Estimator.load(run, InferenceConfig(backend=backend, check_turn=check_turn,
                                              refine=refine, refinement=gates))
    out = []
    for frame in frames:
        mesh = load_mesh(scan_path(scans, frame.obj))
        var = build_variants(frame, mesh, twin_lab_config(frame, recipe, scans, camera))
        results = {name: score(est.predict(var.clouds[name], frame.T_c2b), frame)
                   for name in VARIANTS}
        row = {
            "frame": frame.name, "case": frame.case, "object": frame.obj, "recipe": name,
            "gt": [round(v, 4) for v in frame.gt], "variants": results,
            "seen": {k: object_stats(v, frame, mesh) for k, v in var.object_points.items()},
            "flip_test": {k: flip_test(v, frame, mesh) for k, v in var.object_points.items()},
            "holes": {"twin_silhouette_px": var.twin_silhouette_px,
                      "real_share_with_points": round(var.real_on_silhouette_px
                                                      / max(var.twin_silhouette_px, 1), 3)},
        }
        if pictures is not None:
            pictures.mkdir(parents=True, exist_ok=True)
            png = pictures / f"{name}_{frame.name}_{frame.obj}.png"
            picture(png, est, frame, var, results)
            row["picture"] = str(png)
        _log(f"{name} {frame.name} {frame.obj}: " + ", ".join(
            f"{k} {r['err_xy_cm']} cm {r['err_yaw_deg']} deg c={r['confidence']:.2f}"
            for k, r in results.items()))
        out.append(row)
    return out


# ---------------------------------------------------------------- other real captures

# RealSense captures of ../shared/real/realsense_tabletop whose object is one of the scans
# The captures whose object has a YCB scan in ../shared/assets/ycb (the Cheez-It box is 003).
CAPTURE_OBJECTS = {"cheezit": "003_cracker_box", "mustard": "006_mustard_bottle"}
NPZ_KEYS = ("rgb", "depth_m", "K", "object_points_cam_m")


TURN_TIE = 0.03
"""Registration: fits within this much fitness of the best are told apart by colour."""


def register_upright(mesh: Any, obj_b: np.ndarray, *, step_deg: float = 15.0
                     ) -> tuple[np.ndarray, dict[str, Any]]:
    """(4, 4) the scan's pose in the base frame fitted to segmented real points (base frame,
    XYZ or XYZRGB), and how it was chosen: point-to-point ICP (Open3D) of the real points onto
    the scan's up- and side-facing surface, from a start every ``step_deg`` of yaw at the
    points' centre, scored by fitness less 0.01 per degree of tilt (the object stands). Where
    the points have colours, the best pose and the best one turned 180 deg about the body
    (re-fitted) are told apart by colour when their scores are within :data:`TURN_TIE`: a
    body the same shape both ways round (a bottle) shows its print on one side only (stop 27:
    the RealSense mustard's shape-only registration had its back to the camera)."""
    import open3d as o3d
    import trimesh

    pts, faces = trimesh.sample.sample_surface_even(mesh, 20000, seed=0)
    normals = np.asarray(mesh.face_normals)[faces]
    model = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(
        np.asarray(pts)[normals[:, 2] > -0.5]))
    target = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(obj_b[:, :3].astype(np.float64)))
    target = target.voxel_down_sample(0.003)
    ctr = np.median(obj_b[:, :2], axis=0)
    fit = o3d.pipelines.registration.TransformationEstimationPointToPoint()
    crit = o3d.pipelines.registration.ICPConvergenceCriteria(max_iteration=60)
    def refit(T_start: np.ndarray) -> tuple[np.ndarray, float]:
        reg = o3d.pipelines.registration.registration_icp(target, model, 0.02,
                                                          np.linalg.inv(T_start), fit, crit)
        reg = o3d.pipelines.registration.registration_icp(target, model, 0.006,
                                                          reg.transformation, fit, crit)
        T = np.linalg.inv(reg.transformation)
        tilt = float(np.degrees(np.arccos(np.clip(T[2, 2], -1.0, 1.0))))
        return T, float(reg.fitness) - 0.01 * tilt

    best: np.ndarray = np.eye(4)
    best_score = -np.inf
    for yaw in np.arange(0.0, 360.0, step_deg):
        a = np.radians(yaw)
        T0 = np.eye(4)
        T0[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
        T0[:2, 3] = ctr - T0[:2, :2] @ np.asarray(mesh.centroid)[:2]
        T, score = refit(T0)
        if score > best_score:
            best, best_score = T, score
    info: dict[str, Any] = {"score": round(best_score, 4)}
    if obj_b.shape[1] < 6 or not hasattr(mesh.visual, "vertex_colors"):
        return best, info
    turned, turned_score = refit(best @ _turn_about_centre(mesh))
    fits = {"best": surface_fit(obj_b, mesh, best), "turned": surface_fit(obj_b, mesh, turned)}
    info.update({"turned_score": round(turned_score, 4), "fits": fits})
    c_best, c_turn = fits["best"]["chroma"], fits["turned"]["chroma"]
    if (turned_score >= best_score - TURN_TIE and c_best is not None and c_turn is not None
            and c_turn < c_best):
        info["chosen"] = "turned: the same shape within the tie, the colours fit better"
        return turned, info
    info["chosen"] = "best"
    return best, info


def import_captures(src: Path, out: Path, scans: Path,
                    objects: dict[str, str] | None = None) -> list[Path]:
    """RealSense ``.npz`` captures (``rgb``, ``depth_m``, ``K``, ``object_points_cam_m``) as
    frame folders: the whole frame as ``scene.ply``, ``calib.yaml`` from a table-plane fit
    (``posevox calibrate plane``'s fit; the optical axis meets the table at the workspace's
    centre), and ``gt_<object>.json`` from the scan registered onto the segmented object
    (:func:`register_upright`): a reference, not a measured truth (``"source"`` says so).
    ``objects``: capture stem -> scan name (default :data:`CAPTURE_OBJECTS`). Every other
    capture in ``src`` becomes a frame without ground truth (``scene.ply`` and ``calib.yaml``
    alone): a capture of the same cell with other things on the table, which the
    ``backgrounds`` recipe renders into (the evaluation reads only frames with a truth)."""
    from posevox.calibration.io import Calibration, save_calibration
    from posevox.calibration.plane import calibrate_plane
    from posevox.errors import InputError
    from posevox.lab.objects import load_mesh
    from posevox.sensing.camera import Intrinsics
    from posevox.sensing.files import write_ply

    made = []
    objects = objects or CAPTURE_OBJECTS
    stems = sorted({*objects, *(f.stem for f in src.glob("*.npz"))})
    for stem in stems:
        obj = objects.get(stem)
        f = src / f"{stem}.npz"
        if not f.is_file():
            continue
        try:
            z = np.load(f)
            missing = [k for k in NPZ_KEYS if k not in z.files]
        except (OSError, ValueError) as e:
            raise InputError(f"{f}: not a readable .npz ({e})") from None
        if missing:
            raise InputError(f"{f}: lacks {', '.join(missing)} (a capture holds "
                             f"{', '.join(NPZ_KEYS)})")
        depth, K, rgb = z["depth_m"], z["K"], z["rgb"]
        if depth.ndim != 2 or rgb.shape[:2] != depth.shape or K.shape != (3, 3):
            raise InputError(f"{f}: depth_m {depth.shape}, rgb {rgb.shape} and K {K.shape} "
                             "do not fit (H x W, H x W x 3, 3 x 3)")
        H, W = depth.shape
        intr = Intrinsics(width=W, height=H, fx=float(K[0, 0]), fy=float(K[1, 1]),
                          cx=float(K[0, 2]), cy=float(K[1, 2]))
        u, v = np.meshgrid(np.arange(W), np.arange(H))
        ok = np.isfinite(depth) & (depth > 0)
        d = depth[ok]
        P = np.c_[(u[ok] - intr.cx) / intr.fx * d, (v[ok] - intr.cy) / intr.fy * d, d,
                  rgb[ok] / 255.0].astype(np.float32)
        T_c2b = calibrate_plane(P[:, :3]).T_c2b
        folder = out / f"realsense_{stem}_000000"
        folder.mkdir(parents=True, exist_ok=True)
        write_ply(folder / "scene.ply", P)
        save_calibration(folder / "calib.yaml", Calibration(T_c2b=T_c2b, intrinsics=intr))
        made.append(folder)
        if obj is None:  # a background: no scan of its object
            continue
        obj_c = np.asarray(z["object_points_cam_m"], np.float64)
        obj_b = np.c_[obj_c[:, :3] @ T_c2b[:3, :3].T + T_c2b[:3, 3],
                      _colours_at(obj_c[:, :3], rgb, intr)]
        T, how = register_upright(load_mesh(scan_path(scans, obj)), obj_b)
        gt = {"object": obj, "T_ply2b": T.tolist(), "registration": how,
              "gt": {"x_m": float(T[0, 3]), "y_m": float(T[1, 3]),
                     "yaw_deg": float(np.degrees(np.arctan2(T[1, 0], T[0, 0])) % 360.0)},
              "source": f"{f}: the scan registered onto the capture's segmented object "
                        "(upright multi-start ICP): a reference, not a measured pose"}
        (folder / f"gt_{obj}.json").write_text(json.dumps(gt, indent=1))
    return made


def _colours_at(points_c: np.ndarray, rgb: np.ndarray, intr: Any) -> np.ndarray:
    """(N, 3) colours in [0, 1] of camera-frame points from the image they were seen in
    (nearest pixel, :meth:`Intrinsics.pixels`; a point outside the image gets grey)."""
    u, v, ok = intr.pixels(points_c)
    out = np.full((len(points_c), 3), 0.5)
    out[ok] = rgb[v[ok], u[ok]] / 255.0
    return out


# ---------------------------------------------------------------- tables


def table(reports: list[dict[str, Any]]) -> str:
    """One markdown row per (recipe, frame): each variant's error and confidence."""
    head = "| recipe | frame | object | " + " | ".join(VARIANTS) + " |"
    lines = [head, "|" + "---|" * (3 + len(VARIANTS))]
    for rep in reports:
        for row in rep["frames"]:
            cells = []
            for v in VARIANTS:
                r = row["variants"][v]
                if r["err_xy_cm"] is None:
                    cells.append(f"none ({r['confidence']:.2f})")
                else:
                    mark = "**" if r["within"] else ""
                    centre = (f", centre {r['err_centre_cm']:.1f}"
                              if r.get("err_centre_cm") is not None else "")
                    cells.append(f"{mark}{r['err_xy_cm']:.1f} cm {r['err_yaw_deg']:.0f} deg"
                                 f"{mark} ({r['confidence']:.2f}{', ok' if r['ok'] else ''}"
                                 f"{centre})")
            lines.append(f"| {row['recipe']} | {row['frame']} | {row['object']} | "
                         + " | ".join(cells) + " |")
    return "\n".join(lines)


def lab_check(work: Path, case_names: list[str], recipes: list[str] | None = None,
              refine: bool = False) -> list[dict[str, Any]]:
    """The no-loss check on the lab: every finished run of a case (each recipe's) on the test
    split of every complete lab set of that case (each recipe's), the same samples for every
    run: the paper's metrics, the share within 1 cm and 5 deg, the share right among the answers
    above the run's threshold, and the share declined. ``recipes``: only these recipes' runs
    (and ensembles, by their folder's name; default all); ``refine``: as ``posevox evaluate
    --refine``."""
    from posevox.runtime import InferenceConfig
    from posevox.training.evaluate import evaluate

    rows = []
    for case in case_names:
        runs = sorted(p.parent for p in work.glob(f"runs/*/{case}/stats.json")
                      if recipes is None or p.parent.parent.name in recipes)
        sets = sorted(p.parent for p in work.glob(f"data/*/{case}/real_frames.json"))
        for run in runs:
            for data in sets:
                out = work / "lab" / case / f"{run.parent.name}_on_{data.parent.name}"
                _log(f"lab: {run.parent.name} run on the {data.parent.name} test split of {case}")
                r = evaluate(run, data, "test", out_dir=out, progress=False,
                             config=InferenceConfig(refine=refine))
                rows.append({"case": case, "run": run.parent.name + ("+refine" if refine else ""),
                             "data": data.parent.name,
                             "n": r["n"], "e_x_cm": r["e_x_cm"], "e_y_cm": r["e_y_cm"],
                             "e_psi_deg": r["e_psi_deg"], "within_1cm_5deg": r["within_1cm_5deg"],
                             "threshold": r["threshold"],
                             "right_above": r["share_right_above_threshold"],
                             "declined": r["share_declined"]})
    return rows


def lab_table(rows: list[dict[str, Any]]) -> str:
    """One markdown row per (case, lab set, run)."""
    lines = ["| case | lab test split | run | n | e_x cm | e_y cm | e_psi deg "
             "| within 1 cm & 5 deg | right above threshold | declined |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in sorted(rows, key=lambda r: (r["case"], r["data"], r["run"])):
        lines.append(f"| {r['case']} | {r['data']} | {r['run']} | {r['n']} | {r['e_x_cm']:.3f} | "
                     f"{r['e_y_cm']:.3f} | {r['e_psi_deg']:.2f} | "
                     f"{100 * r['within_1cm_5deg']:.1f} % | {_pct(r['right_above'])} | "
                     f"{_pct(r['declined'])} |")
    return "\n".join(lines)


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.1f} %"


def summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Per variant: frames within 1 cm & 10 deg, answers > 2 cm off above the threshold, and
    the body centre within 1 cm (where the run has a reference cloud)."""
    out = {}
    for v in VARIANTS:
        rs = [r["variants"][v] for r in rows]
        far_ok = [r for r in rs if r["ok"] and (r["err_xy_cm"] is None or r["err_xy_cm"] > 2)]
        out[v] = {"within": sum(r["within"] for r in rs), "of": len(rs),
                  "far_but_trusted": len(far_ok),
                  "centre_within_1cm": sum(1 for r in rs if r.get("err_centre_cm") is not None
                                           and r["err_centre_cm"] <= 1.0)}
    return out


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("stage", choices=("data", "train", "eval", "lab", "table", "import-npz",
                                      "several"))
    ap.add_argument("--work", type=Path, required=True, help="datasets, runs and reports")
    ap.add_argument("--frames", type=Path, default=FRAMES, help="folder of real frames")
    ap.add_argument("--scans", type=Path, default=SCANS, help="folder of the objects' scans")
    ap.add_argument("--recipe", default="baseline", choices=sorted(RECIPES))
    ap.add_argument("--cases", nargs="*", help="only these cases (default all)")
    ap.add_argument("--seed", type=int, default=0,
                    help="train / eval: the training seed (runs and report named RECIPE_seedN "
                    "but for 0; the lab sets are the same), to see a recipe's spread")
    ap.add_argument("--seeds", type=int, nargs="+", metavar="S",
                    help="train: each of these seeds; eval: the ensemble of their runs "
                    "(posevox ensemble; runs and report named RECIPE_ensS+S)")
    ap.add_argument("--refine", action="store_true",
                    help="eval, lab: ICP on the run's reference cloud, as predict --refine "
                    "(report named ...+refine)")
    ap.add_argument("--refine-shift-cm", type=float, metavar="CM",
                    help="eval --refine: the refinement's gate on the move (default "
                    "RefineConfig's, 2.5; 1.5 before stop 27); report named ...+refineCM")
    ap.add_argument("--n", type=int, default=1000, help="lab samples per case")
    ap.add_argument("--camera", help="the lab's camera model instead of the recipe's (xtion), "
                    "e.g. d435 for RealSense frames")
    ap.add_argument("--epochs", type=int, help="both stages' epochs (default the preset's)")
    ap.add_argument("--out", type=Path, help="the eval report (default WORK/report_RECIPE.json)")
    ap.add_argument("--runs", nargs="*",
                    help="lab: only these runs' folders under WORK/runs, e.g. robust or "
                    "robust_ens0+1 (default every finished one)")
    ap.add_argument("--no-pictures", action="store_true")
    ap.add_argument("--check-turn", action="store_true",
                    help="eval: the yaw's shape check on, as posevox predict answers (the "
                    "report is WORK/report_RECIPE+check_turn.json)")
    ap.add_argument("--backend", default="torch",
                    choices=("torch", "onnx", "onnx-int8", "auto"),
                    help="eval: the runs' backend (default torch; auto serves INT8 graphs that "
                    "passed their check, as posevox predict does)")
    ap.add_argument("--progress", action="store_true")
    ap.add_argument("--repeats", type=int, default=6,
                    help="several: each frame read this many times in one posevox run pass "
                         "(the first answer scored, the later ones timed)")
    return ap


# ---------------------------------------------------------------- several objects in one pass


def frame_links(folder: Path, files: list[Path], n: int) -> Path:
    """``folder`` holding ``n`` numbered links to ``files`` in turn (made once; links missing
    after an interrupted run are added): a "recording" of real frames for ``posevox run``."""
    suffix = files[0].suffix
    if not (folder / f"{n - 1:06d}{suffix}").exists():
        folder.mkdir(parents=True, exist_ok=True)
        for k in range(n):
            link = folder / f"{k:06d}{suffix}"
            if not link.exists():
                link.symlink_to(files[k % len(files)].resolve())
    return folder


def score_line(line: dict[str, Any], frame: RealFrame) -> dict[str, Any]:
    """One ``posevox run`` JSON line against the frame's ground truth (as :func:`score`)."""
    out: dict[str, Any] = {"confidence": line.get("confidence"), "ok": bool(line.get("ok")),
                           "threshold": line.get("threshold"),
                           "decided_by": line.get("decided_by", ""),
                           "reason": line.get("reason", "")}
    vals = [v for v in (line.get(k) for k in ("x_m", "y_m", "yaw_deg"))
            if isinstance(v, (int, float)) and math.isfinite(v)]
    if len(vals) < 3:
        return {**out, "err_xy_cm": None, "err_yaw_deg": None, "within": False}
    x, y, yaw = (float(v) for v in vals)
    gx, gy, gyaw = frame.gt
    exy = 100 * math.hypot(x - gx, y - gy)
    e_yaw = _wrap(yaw - gyaw, frame.yaw_period_deg)
    return {**out, "err_xy_cm": round(exy, 2), "err_yaw_deg": round(e_yaw, 2),
            "within": bool(exy <= 1.0 and e_yaw <= 10.0)}


SHARED_STAGES = ("read", "to_base", "level", "workspace_voxels")
"""The stages of a frame that runs of one workspace share (made once a frame, and in each
run's line)."""


def _run_pass(work: Path, folder: Path, runs: list[tuple[str, Path]], *, refine: bool,
              backend: str, repeats: int) -> tuple[list[dict[str, Any]], float]:
    """One ``posevox run`` pass (the CLI, in this process) of ``runs`` (object, run) over a
    folder of ``repeats`` links to one real frame at its own calibration: the JSON lines and
    the pass's wall time (s)."""
    from posevox.cli.main import main as posevox

    links = frame_links(work / "several" / f"{folder.name}_{repeats}", [folder / "scene.ply"],
                        repeats)
    tag = "+".join(o for o, _ in runs)
    out = work / "several" / f"{folder.name}_{tag}.jsonl"
    argv = ["run", "--source", str(links), "--calib", str(folder / "calib.yaml"),
            "--out", str(out), "--backend", backend, "--quiet",
            "--refine" if refine else "--no-refine"]
    for obj, run in runs:
        argv += ["--run", f"{obj}={run}"]
    t0 = time.perf_counter()
    rc = posevox(argv)
    wall = time.perf_counter() - t0
    if rc not in (0, 2):
        raise RuntimeError(f"posevox {' '.join(argv)}: exit status {rc}")
    return [json.loads(s) for s in out.read_text().splitlines() if s.strip()], wall


def several_objects(work: Path, by_case: dict[str, list[RealFrame]], name: str, *,
                    refine: bool, backend: str = "torch", repeats: int = 6
                    ) -> list[dict[str, Any]]:
    """Every object of each real frame that has a finished run named ``name``
    (``WORK/runs/NAME/CASE``: e.g. the ensemble of the README's recipe) answered together in
    one ``posevox run`` pass and
    each alone: a row per (frame, object, together or alone) with its errors, its lines'
    median times after the first (``ms``: the line's stages, its ``total`` the frame's with
    every run; ``own_ms``: the object's own stages, those runs do not share) and the
    pass's."""
    by_frame: dict[Path, list[tuple[RealFrame, Path]]] = {}
    for case, frames in by_case.items():
        run = work / "runs" / name / case
        if not (run / "stats.json").exists():
            _log(f"{run}: no such run, skipped")
            continue
        for f in frames:
            by_frame.setdefault(f.folder, []).append((f, run))
    rows: list[dict[str, Any]] = []
    for folder, items in sorted(by_frame.items()):
        passes = [("together", items)] if len(items) > 1 else []
        passes += [("alone", [it]) for it in items]
        for mode, its in passes:
            lines, wall = _run_pass(work, folder, [(f.obj, run) for f, run in its],
                                    refine=refine, backend=backend, repeats=repeats)
            for f, _run in its:
                mine = [ln for ln in lines if ln.get("object") == f.obj]
                if not mine:
                    continue
                later = mine[1:] or mine
                ms = {k: float(np.median([ln["ms"].get(k, 0.0) for ln in later]))
                      for k in later[0].get("ms", {})}
                own = sum(v for k, v in ms.items() if k not in (*SHARED_STAGES, "total"))
                rows.append({"frame": folder.name, "object": f.obj, "mode": mode,
                             "objects": [g.obj for g, _ in its], "run": name,
                             **score_line(mine[0], f),
                             "ms": {k: round(v, 2) for k, v in ms.items()},
                             "own_ms": round(own, 2),
                             "pass_s": round(wall, 2), "frames": len(mine)})
                r = rows[-1]
                _log(f"{folder.name} {f.obj} {mode}: {r['err_xy_cm']} cm {r['err_yaw_deg']} "
                     f"deg, {'trusted' if r['ok'] else 'declined'}, own {own:.1f} ms")
    return rows


def several_table(rows: list[dict[str, Any]]) -> str:
    """Markdown: each object together and alone, and each frame's time."""
    out = ["| frame | object | together: error | alone: error | trusted together / alone "
           "| own ms together / alone | frame ms together |", "|---|---|---|---|---|---|---|"]

    def err(r: dict[str, Any] | None) -> str:
        if r is None or r["err_xy_cm"] is None:
            return "-"
        s = f"{r['err_xy_cm']:.2f} cm {r['err_yaw_deg']:.1f} deg"
        return f"**{s}**" if r["within"] else s

    for (frame, obj) in sorted({(r["frame"], r["object"]) for r in rows}):
        tog = next((r for r in rows if (r["frame"], r["object"], r["mode"]) ==
                    (frame, obj, "together")), None)
        alone = next((r for r in rows if (r["frame"], r["object"], r["mode"]) ==
                      (frame, obj, "alone")), None)
        total = None if tog is None else tog["ms"].get("total")  # the frame's, every run
        yn = "/".join("-" if r is None else ("yes" if r["ok"] else "no") for r in (tog, alone))
        own = " / ".join("-" if r is None else f"{r['own_ms']:.1f}" for r in (tog, alone))
        out.append(f"| {frame} | {obj} | {err(tog)} | {err(alone)} | {yn} | {own} | "
                   f"{'-' if total is None else f'{total:.1f}'} |")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    a = _parser().parse_args(argv)
    if a.stage == "import-npz":  # --frames: the folder of captures; writes WORK/frames
        made = import_captures(a.frames, a.work / "frames", a.scans)
        print("\n".join(str(m) for m in made))
        return 0 if made else 2
    if a.stage == "table":
        reports = [json.loads(p.read_text()) for p in sorted(a.work.glob("report_*.json"))]
        print(table(reports))
        return 0
    if not a.frames.is_dir():
        print(f"{a.frames}: no real frames here (../shared/real/ycbv_dev holds the dev set)",
              file=sys.stderr)
        return 2
    by_case = cases(find_frames(a.frames))
    if a.cases:
        by_case = {k: v for k, v in by_case.items() if k in a.cases}
    if a.stage == "several":  # every object of each real frame in one posevox run pass
        name = a.runs[0] if a.runs else run_name(
            a.recipe, (a.seeds or [a.seed])[0], a.seeds if a.seeds and len(a.seeds) > 1 else None)
        answered = several_objects(a.work, by_case, name, refine=a.refine,
                                   backend=a.backend, repeats=a.repeats)
        if not answered:
            print(f"{a.work}: no finished run of these cases (train them first)",
                  file=sys.stderr)
            return 2
        _write_json(a.out or a.work / "several.json", {"rows": answered, "commit": _commit()})
        print(several_table(answered))
        return 0
    if a.stage == "lab":  # every finished run on every lab set's test split, per case
        lab_rows = lab_check(a.work, list(by_case), a.runs, refine=a.refine)
        if not lab_rows:
            print(f"{a.work}: no finished run with a complete lab set of the same case "
                  "(run the train stage first)", file=sys.stderr)
            return 2
        _write_json(a.out or a.work / "lab_check.json", {"rows": lab_rows, "commit": _commit()})
        print(lab_table(lab_rows))
        return 0
    rows: list[dict[str, Any]] = []
    for case, frames in by_case.items():
        data = lab_dataset(a.work, case, frames[0], a.recipe, scans=a.scans, n=a.n,
                           progress=a.progress, camera=a.camera)
        if a.stage == "data":
            continue
        runs = [train_run(a.work, case, a.recipe, data, progress=a.progress, epochs=a.epochs,
                          seed=s) for s in (a.seeds or [a.seed])]
        if a.stage == "eval":
            run = ensemble_run(a.work, case, a.recipe, runs, a.seeds) \
                if a.seeds and len(a.seeds) > 1 else runs[0]
            pics = None if a.no_pictures else a.work / "pictures"
            rows += evaluate_case(a.work, a.recipe, run, frames, scans=a.scans,
                                  pictures=None if a.check_turn else pics, camera=a.camera,
                                  check_turn=a.check_turn, name=name_of(a),
                                  backend=a.backend, refine=a.refine,
                                  refine_shift_cm=a.refine_shift_cm)
    if a.stage == "eval":
        name = name_of(a) + ("+check_turn" if a.check_turn else "")
        report = {"recipe": name, "doc": RECIPES[a.recipe]["doc"], "frames": rows,
                  "summary": summary(rows), "commit": _commit()}
        _write_json(a.out or a.work / f"report_{name}.json", report)
        print(table([report]))
        print(json.dumps(report["summary"]))
    return 0


def name_of(a: argparse.Namespace) -> str:
    """The report's (and pictures') name of an eval: the runs' (or ensemble's), +refine."""
    seeds = a.seeds if a.seeds and len(a.seeds) > 1 else None
    base = run_name(a.recipe, (a.seeds or [a.seed])[0], seeds)
    if not a.refine:
        return base
    return base + "+refine" + ("" if a.refine_shift_cm is None else f"{a.refine_shift_cm:g}")


def _write_json(path: Path, obj: Any) -> None:
    """Atomically: a reader never sees half a report."""
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(obj, indent=1))
    tmp.replace(path)


def _commit() -> str | None:
    import subprocess

    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, cwd=Path(__file__).parent, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None


if __name__ == "__main__":
    sys.exit(main())
