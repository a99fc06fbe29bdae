"""What a user would run instead of posevox, side by side (issue 10).

Methods, all model-free (the reference clouds are fused from the labelled training views):

* ``pca``: centroid + principal axis of the points above the bench (posevox.baselines.CentroidPCA)
* ``icp``: point-to-plane ICP from 12 yaws at the centroid, best fitness (MultiStartICP)
* ``template``: FPFH + RANSAC global registration, point-to-plane ICP (TemplateRegistration)
* ``posevox``: the two networks (Estimator)
* ``posevox_refine``: the networks refined by upright ICP on the run's reference
  (Estimator(..., refine=True))

Data: the zoo's lab sets (bench/zoo.py: the Table I objects and the YCB scans, default Kinect v2
camera, paper's splits) and their ``fast`` runs; a run without ``reference.ply`` gets one with
:func:`posevox.training.fuse_reference` (no retraining); with ``--no-build`` an object whose
dataset is finished but whose run is not gets the baselines alone. Table: the first
``--n-test`` test samples of each object. Stress (``--stress-objects``): the first
``--n-stress`` test poses re-rendered by the same lab with depth noise x1 / x2 / x4, with a box
in front hiding 10 / 30 / 50 % of the object's visible pixels, and the x1 clouds thinned to 1/4
and 1/16 of the pixels (every 2nd / 4th row and column).

Every method runs on one core (OMP / BLAS / numba / torch threads set to 1 before any import);
``ms`` is wall time of ``predict`` on the camera-frame cloud, ``cpu_ms`` the thread's CPU time
(steadier on a shared machine). Per-object results are kept in OUT/parts and reused (the run's
weights, reference and data are in the key), so a killed run resumes.

    nice -n 10 .venv/bin/python bench/baselines.py --work /work/cache/zoo --out out/bench/baselines

writes OUT/baselines.json (everything), OUT/baselines.png (errors and time per object),
OUT/stress.png (the stress curves) and prints the table.
"""

# ruff: noqa: E402  (the thread counts must be set before numpy, numba and torch load)
from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse
import hashlib
import json
import math
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import trimesh
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parent))
import zoo
from posevox._io import atomic_write_json
from posevox.baselines import (
    CentroidPCA,
    MultiStartICP,
    PoseMethod,
    TemplateRegistration,
    reference_from_views,
    training_views,
)
from posevox.data import Dataset, DatasetInfo, DatasetWriter
from posevox.frames import T_from_xyz_yaw, angle_diff_deg
from posevox.geometry import read_reference, write_reference
from posevox.lab import DistractorLayout, Lab, LabConfig, NoiseConfig
from posevox.lab.render import Body
from posevox.runs import RunFolder
from posevox.runtime import Estimator, InferenceConfig
from posevox.training import fuse_reference
from posevox.training.evaluate import metrics
from posevox.voxels import points_to_base_in_box

VERSION = 1
SRC = Path(__file__).resolve().parents[1] / "src" / "posevox"


def code_key(*parts: str) -> str:
    """A hash of the sources a method runs (files or folders under src/posevox): a cached
    result is reused only while they are unchanged."""
    h = hashlib.sha1()
    for part in parts:
        p = SRC / part
        for f in sorted(p.rglob("*.py")) if p.is_dir() else [p]:
            h.update(f.read_bytes())
    return h.hexdigest()[:12]


CODE = {
    "fusion": code_key("geometry"),
    "baselines": code_key("geometry", "baselines"),
    "posevox": code_key("runtime", "nets", "voxels"),
    "refine": code_key("runtime", "nets", "voxels", "geometry"),
}
METHODS = ("pca", "icp", "template", "posevox", "posevox_refine")
NEED_RUN = ("posevox", "posevox_refine")
LABEL = {
    "pca": "centroid + PCA",
    "icp": "ICP, 12 starts",
    "template": "FPFH + RANSAC + ICP",
    "posevox": "posevox",
    "posevox_refine": "posevox + refinement",
}
OBJECTS = ("detergent", "watering_pot", "mug", "ladle",
           "ycb_mug", "ycb_pitcher", "ycb_drill", "ycb_mustard")
DISTINCT = ("detergent", "watering_pot", "ycb_drill", "ycb_pitcher")
STRESS_OBJECTS = ("detergent", "mug", "ycb_drill", "ycb_mustard")
NOISE = (1.0, 2.0, 4.0)
OCCLUSION = (0.1, 0.3, 0.5)
DENSITY = (1, 2, 4)  # keep every k-th row and column: 1, 1/4, 1/16 of the pixels
TARGETS = {
    "posevox_yaw_below_best_baseline": True,
    "speedup_vs_template_min": 50.0,
    "refine_e_xy_cm_max": 0.1,
    "refine_yaw_deg_max": 0.5,
    "refine_added_cpu_ms_max": 10.0,
}


def _log(msg: str) -> None:
    print(f"[baselines {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def _stamp(path: Path) -> list[Any]:
    st = path.stat()
    return [str(path.resolve()), st.st_size, st.st_mtime_ns]


def _key(obj: Any) -> str:
    return hashlib.sha1(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:12]


# ------------------------------------------------------------------------------ data and runs


def zoo_entry(work: Path, key: str, build: bool) -> dict[str, Any]:
    """The zoo's dataset and run of an object (built where missing, unless ``build`` is off).

    With ``build`` off, a finished dataset without a finished run gives ``run`` None (the
    baselines alone are measured on it: they need no training) and ``run_skipped`` says why.
    """
    if not build:
        data, run = work / f"{key}_data", work / f"{key}_run"
        marker = run / "zoo.json"
        if marker.exists() and json.loads(marker.read_text()).get("done"):
            return {"data": str(data), "run": str(run)}
        why = f"{run}: no finished zoo run (--no-build)"
        if (data / "zoo.json").exists():  # lab_dataset writes it once the set is complete
            return {"data": str(data), "run": None, "run_skipped": why}
        return {"skipped": f"{why}, and {data} is not a finished zoo dataset"}
    try:
        return zoo.object_entry(work, key)
    except FileNotFoundError as err:
        return {"skipped": str(err)}


def ensure_reference(out: Path, key: str, run: Path, data: Path) -> dict[str, Any]:
    """Add the fused reference to a run trained before it existed (no retraining). A reference
    this benchmark added is fused again when the fusion's code changed; one that training
    wrote is the run's own and kept."""
    folder = RunFolder.open(run)
    marker = out / "fits" / key / "run_reference.json"
    path = folder.reference_path
    mine = marker.exists() and path.exists() and json.loads(marker.read_text()).get(
        "stamp") == _stamp(path)
    if not path.exists() or (mine and json.loads(marker.read_text()).get("code")
                             != CODE["fusion"]):
        _log(f"{run}: fusing reference.ply from the training views")
        fuse_reference(run, data)
        atomic_write_json(marker, {"stamp": _stamp(path), "code": CODE["fusion"]})
        mine = True
    ref = read_reference(path)
    return {"path": str(path), "points": len(ref), "added_by_this_benchmark": mine,
            "n_views": ref.info.get("n_views")}


def fit_baselines(out: Path, key: str, data: Path, n_views: int) -> tuple[dict[str, PoseMethod],
                                                                         dict[str, Any]]:
    """The three baselines fitted on up to ``n_views`` training views (cached in OUT/fits)."""
    ds_key = _stamp(data / "labels.csv")
    fit_dir = out / "fits" / key
    marker = fit_dir / "fit.json"
    want = _key({"data": ds_key, "n_views": n_views, "code": CODE["baselines"]})
    views = None
    if marker.exists() and json.loads(marker.read_text()).get("key") == want:
        info = json.loads(marker.read_text())
        ref = read_reference(fit_dir / "reference.ply")
    else:
        t0 = time.perf_counter()
        views = training_views(data, "train", max_views=n_views)
        ref = reference_from_views(views)
        pca = CentroidPCA.fit(views)
        write_reference(fit_dir / "reference.ply", ref)
        info = {"key": want, "n_views": len(views), "offset_xy_m": pca.offset_xy_m.tolist(),
                "axis_offset_deg": pca.axis_offset_deg, "side_agreement": pca.side_agreement,
                "reference_points": len(ref), "seconds": round(time.perf_counter() - t0, 1)}
        atomic_write_json(marker, info)
    ws = Dataset.open(data).info.workspace
    assert ws is not None
    from posevox.geometry import SegmentConfig

    seg = SegmentConfig()
    pca = CentroidPCA(np.asarray(info["offset_xy_m"]), float(info["axis_offset_deg"]),
                      float(info["side_agreement"]), ws, seg)
    methods: dict[str, PoseMethod] = {
        "pca": pca,
        "icp": MultiStartICP(ref, ws, seg),
        "template": TemplateRegistration(ref, ws, seg),
    }
    return methods, {k: v for k, v in info.items() if k != "key"}


# ------------------------------------------------------------------------------ evaluation


class Samples:
    """The first ``n`` samples of a split, read one at a time (a full Kinect cloud is 5 MB):
    labels up front, the organised camera-frame cloud on :meth:`cloud`, thinned to every
    ``thin``-th row and column (1/thin^2 of the pixels)."""

    def __init__(self, data: Path, n: int, thin: int = 1, split: str = "test") -> None:
        self.ds = Dataset.open(data)
        self.idx = [int(i) for i in self.ds.split_indices(split, seed=0)[:n]]
        self.thin = thin
        self.T_c2b = self.ds.info.T_c2b
        self.xy = np.array([[self.ds.samples[i].x_m, self.ds.samples[i].y_m] for i in self.idx])
        self.yaw = np.array([self.ds.samples[i].yaw_deg for i in self.idx])

    def __len__(self) -> int:
        return len(self.idx)

    def cloud(self, j: int) -> np.ndarray:
        c = self.ds.load_cloud(self.idx[j])
        if self.thin == 1 or c.shape is None:
            return c.points
        h, w = c.shape
        P = c.points.reshape(h, w, -1)[:: self.thin, :: self.thin]
        return np.ascontiguousarray(P.reshape(-1, P.shape[-1]))


def run_methods(methods: dict[str, Any], samples: Samples, names: list[str],
                desc: str) -> dict[str, dict[str, list[Any]]]:
    """Per-sample predictions, errors and times of each method (the same clouds for all).

    ``posevox_refine`` also records the refinement alone: the CPU time of the run's refiner on
    the workspace points from the networks' pose, which is the work ``Estimator`` adds.
    """
    rec: dict[str, dict[str, list[Any]]] = {
        m: {k: [] for k in ("x", "y", "yaw", "ms", "cpu_ms", "confidence", "refined",
                            "refine_ms", "refine_cpu_ms", "note")}
        for m in names
    }
    T = samples.T_c2b
    first = samples.cloud(0)
    for m in names:  # warm-up: numba, torch and Open3D first calls
        methods[m].predict(first, T)
    net_pose: tuple[float, float, float] | None = None
    for j in tqdm(range(len(samples)), desc=desc, leave=False):
        P = samples.cloud(j)
        for m in names:
            w0, c0 = time.perf_counter(), time.thread_time()
            p = methods[m].predict(P, T)
            w1, c1 = time.perf_counter(), time.thread_time()
            r = rec[m]
            r["x"].append(p.x_m)
            r["y"].append(p.y_m)
            r["yaw"].append(p.yaw_deg)
            r["ms"].append((w1 - w0) * 1e3)
            r["cpu_ms"].append((c1 - c0) * 1e3)
            r["confidence"].append(p.confidence)
            r["refined"].append(p.refined)
            r["note"].append(p.refine_note or p.reason)
            r["refine_ms"].append(p.ms.get("refine", 0.0))
            r["refine_cpu_ms"].append(0.0)
            if m == "posevox":
                net_pose = (p.x_m, p.y_m, p.yaw_deg)
            if m == "posevox_refine" and net_pose is not None and p.found:
                est = methods[m]
                ws = est.workspace
                Pb = points_to_base_in_box(P, T, ws.min_m, ws.max_m)
                c2 = time.thread_time()
                est.refiner.refine(Pb, *net_pose, camera_b=np.asarray(T)[:3, 3])
                r["refine_cpu_ms"][-1] = (time.thread_time() - c2) * 1e3
    return rec


def summarise(rec: dict[str, list[Any]], samples: Samples,
              centre: tuple[float, float]) -> dict[str, Any]:
    """Table I metrics (a sample without answer counts as the workspace centre, yaw 0), flips,
    times."""
    xy_t, yaw_t = samples.xy, samples.yaw
    xy_p = np.column_stack([rec["x"], rec["y"]]).astype(np.float64)
    yaw_p = np.asarray(rec["yaw"], np.float64)
    none = ~np.isfinite(xy_p).all(axis=1) | ~np.isfinite(yaw_p)
    xy_p[none] = centre
    yaw_p[none] = 0.0
    m = metrics(xy_t, yaw_t, xy_p, yaw_p)
    err = np.abs(angle_diff_deg(yaw_p, yaw_t))
    m.update(
        flip_share=float((err > 90.0).mean()),
        n_no_prediction=int(none.sum()),
        ms_median=float(np.median(rec["ms"])),
        ms_mean=float(np.mean(rec["ms"])),
        cpu_ms_median=float(np.median(rec["cpu_ms"])),
        refined_share=float(np.mean(rec["refined"])),
        refine_ms_median=float(np.median(rec["refine_ms"])),
        refine_cpu_ms_median=float(np.median(rec["refine_cpu_ms"])),
    )
    return m


def evaluate_condition(out: Path, key: str, cond: str, methods: dict[str, Any],
                       samples: Samples, names: list[str], stamps: dict[str, Any],
                       centre: tuple[float, float]) -> dict[str, Any]:
    """The methods on one object and condition: per-sample records cached in OUT/parts, each
    method under its own key (its inputs and code, ``stamps``)."""
    part = out / "parts" / key / f"{cond}.json"
    data = _stamp(Path(samples.ds.root) / "labels.csv")
    want = {m: _key({"stamp": stamps[m], "cond": cond, "n": len(samples), "thin": samples.thin,
                     "data": data, "version": VERSION}) for m in names}
    have: dict[str, Any] = {}
    keys: dict[str, str] = {}
    if part.exists():
        old = json.loads(part.read_text())
        for m, rec in old.get("records", {}).items():
            if old.get("keys", {}).get(m) == want.get(m):
                have[m], keys[m] = rec, want[m]
    todo = [m for m in names if m not in have]
    if todo:
        # posevox_refine needs the networks' pose of the same sample to time the refinement
        if "posevox_refine" in todo and "posevox" not in todo:
            todo = [*todo, "posevox"]
        todo = [m for m in names if m in todo]
        have.update(run_methods(methods, samples, todo, f"{key} {cond}"))
        keys.update({m: want[m] for m in todo})
        atomic_write_json(part, {"keys": keys, "records": have})
    return {m: summarise(have[m], samples, centre) for m in names}


# ------------------------------------------------------------------------------ stress sets


def occluder(lab: Lab, T_o2b: np.ndarray, fraction: float, side: float,
             ) -> tuple[trimesh.Trimesh, np.ndarray, float]:
    """A box standing between the camera and the object, slid sideways until it hides
    ``fraction`` of the object's visible pixels (bisection on exact renders).

    Returns the box mesh (its own frame), its pose in the base frame and the hidden share.
    """
    mesh = lab.object_mesh
    r = lab.object_radius_m
    top = float(mesh.bounds[1, 2])
    cam = lab.T_c2b[:3, 3]
    o = T_o2b[:2, 3]
    u = (cam[:2] - o) / np.linalg.norm(cam[:2] - o)
    v = np.array([-u[1], u[0]]) * side
    gap = r + 0.04
    width, depth = 2 * r + 0.02, 0.03
    height = top + gap + 0.03  # over the line of sight to the object's top (camera at ~45 deg)
    box = trimesh.creation.box((width, depth, height))
    box.apply_translation((0.0, 0.0, height / 2))
    box = trimesh.Trimesh(box.vertices, box.faces,
                          face_colors=np.tile([150, 120, 90, 255], (len(box.faces), 1)),
                          process=False)
    yaw = math.atan2(v[1], v[0])

    def pose(s: float) -> np.ndarray:
        c = o + u * gap + v * s
        return T_from_xyz_yaw(float(c[0]), float(c[1]), 0.0, yaw)

    def visible(T_box: np.ndarray | None) -> int:
        meshes = [(mesh, T_o2b)] + ([(box, T_box)] if T_box is not None else [])
        return int((lab.render(meshes).body_index == 0).sum())

    full = visible(None)
    lo, hi = 0.0, width / 2 + r + 0.02  # s = lo hides all (the box is wider), s = hi none
    hidden = 1.0
    for _ in range(12):
        mid = 0.5 * (lo + hi)
        hidden = 1.0 - visible(pose(mid)) / max(full, 1)
        if abs(hidden - fraction) < 0.01:
            break
        if hidden > fraction:
            lo = mid
        else:
            hi = mid
    return box, pose(0.5 * (lo + hi)), hidden


def stress_sets(out: Path, key: str, data: Path, n: int) -> dict[str, Path]:
    """Lab datasets at the first ``n`` test poses: noise x1/x2/x4 and occlusion 10/30/50 %
    (written once into OUT/stress/<object>/; ``occlusion.json`` gives the hidden shares)."""
    ds = Dataset.open(data)
    idx = ds.split_indices("test", seed=0)[:n]
    poses = [(ds.samples[int(i)].x_m, ds.samples[int(i)].y_m, ds.samples[int(i)].yaw_deg)
             for i in idx]
    base_cfg = LabConfig(object=zoo.object_source(key))
    sets: dict[str, Path] = {}
    conds: list[tuple[str, float, float]] = [(f"noise_x{k:g}", k, 0.0) for k in NOISE]
    conds += [(f"occlusion_{round(100 * f)}", 1.0, f) for f in OCCLUSION]
    for name, scale, frac in conds:
        root = out / "stress" / key / name
        sets[name] = root
        want = _key({"data": _stamp(data / "labels.csv"), "n": n, "version": VERSION})
        marker = root / "stress.json"
        if marker.exists() and json.loads(marker.read_text()).get("key") == want:
            continue
        if root.exists():
            import shutil

            shutil.rmtree(root)
        cfg = replace(base_cfg, noise=replace(NoiseConfig(), axial_scale=scale))
        lab = Lab(cfg, seed=0, nthreads=1)
        info = DatasetInfo(object=key, T_c2b=lab.T_c2b, intrinsics=lab.intrinsics,
                           workspace=ds.info.workspace)
        hidden = []
        with DatasetWriter(root, info) as w:
            for k, (x, y, yaw) in enumerate(tqdm(poses, desc=f"{key} {name}", leave=False)):
                rng = np.random.default_rng([7, k])
                T_o2b = T_from_xyz_yaw(x, y, 0.0, math.radians(yaw))
                layout = DistractorLayout()
                if frac > 0:
                    side = 1.0 if k % 2 == 0 else -1.0
                    box, T_box, h = occluder(lab, T_o2b, frac, side)
                    hidden.append(h)
                    layout = DistractorLayout((Body(box, name="occluder"),), (T_box,), (0.1,))
                s = lab.capture(T_o2b, rng, distractors=layout)
                w.add_image_pair(s.rgb, s.depth_m, s.x_m, s.y_m, s.yaw_deg, split="test")
        atomic_write_json(marker, {"key": want, "noise_scale": scale, "occlusion": frac,
                                   "hidden_share": hidden})
    return sets


# ------------------------------------------------------------------------------ report


def _fmt(v: Any, nd: int = 3) -> str:
    return "-" if v is None else (f"{v:.{nd}f}" if isinstance(v, float) else str(v))


def table(objects: dict[str, Any], names: list[str]) -> str:
    """The main table (markdown)."""
    lines = ["| object | method | e_x cm | e_y cm | e_psi deg | yaw deg (median) | "
             "within 1 cm & 5 deg | flips | ms (cpu ms) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for key, o in objects.items():
        if "table" not in o:
            continue
        for m in names:
            if m not in o["table"]:
                continue
            r = o["table"][m]
            extra = f" ({100 * r['refined_share']:.0f} % refined)" if m == "posevox_refine" else ""
            lines.append(
                f"| {key} | {LABEL[m]}{extra} | {r['e_x_cm']:.3f} | {r['e_y_cm']:.3f} | "
                f"{r['e_psi_deg']:.2f} | {r['yaw_err_deg']:.2f} ({r['yaw_err_median_deg']:.2f}) | "
                f"{100 * r['within_1cm_5deg']:.1f} % | {100 * r['flip_share']:.0f} % | "
                f"{r['ms_median']:.1f} ({r['cpu_ms_median']:.1f}) |"
            )
    return "\n".join(lines)


def targets(objects: dict[str, Any], names: list[str]) -> dict[str, Any]:
    """The issue's targets, object by object (True = met)."""
    out: dict[str, Any] = {}
    base = [m for m in ("pca", "icp", "template") if m in names]
    for key, o in objects.items():
        if "table" not in o:
            continue
        t = o["table"]
        res: dict[str, Any] = {}
        if "posevox" in t and base:
            best = min(base, key=lambda m: t[m]["yaw_err_deg"])
            res["best_baseline"] = best
            res["posevox_yaw_below_best_baseline"] = t["posevox"]["yaw_err_deg"] < t[best][
                "yaw_err_deg"]
        if "posevox" in t and "template" in t:
            res["speedup_vs_template_wall"] = t["template"]["ms_median"] / t["posevox"]["ms_median"]
            res["speedup_vs_template_cpu"] = (t["template"]["cpu_ms_median"]
                                              / t["posevox"]["cpu_ms_median"])
            res["speedup_met"] = res["speedup_vs_template_cpu"] >= 50.0
        if "posevox_refine" in t and "posevox" in t:
            a, b = t["posevox"], t["posevox_refine"]
            res["refine_not_worse"] = bool(
                b["e_x_cm"] <= a["e_x_cm"] and b["e_y_cm"] <= a["e_y_cm"]
                and b["yaw_err_deg"] <= a["yaw_err_deg"]
                and b["within_1cm_5deg"] >= a["within_1cm_5deg"]
            )
            res["refine_added_cpu_ms_median"] = b["refine_cpu_ms_median"]
            res["refine_added_ms_median"] = b["refine_ms_median"]
            res["refine_budget_met"] = b["refine_cpu_ms_median"] <= 10.0
            if key in DISTINCT:
                res["refine_accuracy_met"] = bool(
                    b["e_x_cm"] <= 0.1 and b["e_y_cm"] <= 0.1 and b["yaw_err_deg"] <= 0.5
                )
        out[key] = res
    return out


def plot_table(path: Path, objects: dict[str, Any], names: list[str]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = [k for k, o in objects.items() if "table" in o]
    fig, axes = plt.subplots(1, 3, figsize=(17, 4.6))
    x = np.arange(len(keys))
    wbar = 0.8 / len(names)
    nan = {"yaw_err_deg": math.nan, "within_1cm_5deg": math.nan, "ms_median": math.nan}
    for j, m in enumerate(names):
        t = [objects[k]["table"].get(m, nan) for k in keys]  # no bar: not measured (no run)
        off = x + (j - (len(names) - 1) / 2) * wbar
        axes[0].bar(off, [max(r["yaw_err_deg"], 1e-2) if math.isfinite(r["yaw_err_deg"])
                          else math.nan for r in t], wbar, label=LABEL[m])
        axes[1].bar(off, [100 * r["within_1cm_5deg"] for r in t], wbar)
        axes[2].bar(off, [r["ms_median"] for r in t], wbar)
    axes[0].set_yscale("log")
    axes[0].set_ylabel("mean yaw error (deg, log)")
    axes[1].set_ylabel("within 1 cm and 5 deg (%)")
    axes[2].set_yscale("log")
    axes[2].set_ylabel("ms per sample (median, one core, log)")
    for ax in axes:
        ax.set_xticks(x)
        ax.set_xticklabels(keys, rotation=30, ha="right", fontsize=8)
        ax.grid(axis="y", alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle("Baselines against posevox on the zoo's lab test sets", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def plot_stress(path: Path, stress: dict[str, Any], names: list[str]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = [("depth noise (x Kinect model)", [f"noise_x{k:g}" for k in NOISE],
               [f"x{k:g}" for k in NOISE]),
              ("occluded share of the visible object", ["noise_x1"] +
               [f"occlusion_{round(100 * f)}" for f in OCCLUSION],
               ["0 %"] + [f"{round(100 * f)} %" for f in OCCLUSION]),
              ("cloud density", [f"density_{k}" if k > 1 else "noise_x1" for k in DENSITY],
               ["full", "1/4", "1/16"])]
    rows = [("within_1cm_5deg", "within 1 cm and 5 deg (%)", 100.0, False),
            ("yaw_err_deg", "mean yaw error (deg, log)", 1.0, True),
            ("ms_median", "ms per sample (median, log)", 1.0, True)]
    keys = list(stress)
    fig, axes = plt.subplots(3, 3, figsize=(15, 11))
    for c, (title, conds, ticks) in enumerate(groups):
        for r, (metric, ylabel, scale, log) in enumerate(rows):
            ax = axes[r, c]
            for m in names:
                have = [k for k in keys if m in stress[k][conds[0]]]
                if not have:
                    continue
                ys = [scale * float(np.mean([stress[k][cd][m][metric] for k in have]))
                      for cd in conds]
                ax.plot(range(len(conds)), [max(y, 1e-2) for y in ys], "o-", label=LABEL[m])
            ax.set_xticks(range(len(conds)))
            ax.set_xticklabels(ticks)
            if log:
                ax.set_yscale("log")
            ax.grid(alpha=0.3)
            if c == 0:
                ax.set_ylabel(ylabel)
            if r == 0:
                ax.set_title(title, fontsize=10)
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(f"Stress, mean over {', '.join(keys)}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


# ------------------------------------------------------------------------------ main


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, default=Path("out/bench/zoo"),
                    help="the zoo's folder (datasets and runs, bench/zoo.py)")
    ap.add_argument("--out", type=Path, default=Path("out/bench/baselines"))
    ap.add_argument("--objects", nargs="+", default=list(OBJECTS), choices=OBJECTS)
    ap.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS)
    ap.add_argument("--n-test", type=int, default=100, help="test samples per object")
    ap.add_argument("--fit-views", type=int, default=300,
                    help="training views the baselines are fitted on (evenly spread)")
    ap.add_argument("--stress-objects", nargs="*", default=list(STRESS_OBJECTS),
                    choices=OBJECTS)
    ap.add_argument("--n-stress", type=int, default=30, help="samples per stress condition")
    ap.add_argument("--no-build", action="store_true",
                    help="use finished zoo runs only (do not generate or train)")
    args = ap.parse_args()
    import open3d as o3d

    # RANSAC warns on every sparse view ("too few correspondences"): the table says enough
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    names = [m for m in METHODS if m in args.methods]
    result: dict[str, Any] = {
        "command": "python bench/baselines.py " + " ".join(sys.argv[1:]),
        "threads": {v: os.environ.get(v) for v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS")},
        "n_test": args.n_test, "n_stress": args.n_stress, "fit_views": args.fit_views,
        "methods": {m: LABEL[m] for m in names}, "targets": TARGETS,
        "objects": {}, "stress": {},
    }
    stress_keys = [k for k in args.stress_objects if k in args.objects]
    for key in args.objects:
        entry = zoo_entry(args.work, key, not args.no_build)
        if "skipped" in entry:
            _log(f"{key}: skipped: {entry['skipped']}")
            result["objects"][key] = entry
            continue
        data = Path(entry["data"])
        run = Path(entry["run"]) if entry["run"] is not None else None
        obj: dict[str, Any] = {"data": str(data), "run": None if run is None else str(run)}
        obj_names = [m for m in names if run is not None or m not in NEED_RUN]
        if run is None:
            obj["posevox_skipped"] = entry["run_skipped"]
            _log(f"{key}: baselines only: {entry['run_skipped']}")
            if not obj_names:
                result["objects"][key] = obj
                continue
        methods: dict[str, Any] = {}
        if {"pca", "icp", "template"} & set(obj_names):
            bl, obj["fit"] = fit_baselines(out, key, data, args.fit_views)
            methods.update(bl)
        fit = [_stamp(out / "fits" / key / "fit.json")] if "fit" in obj else []
        stamps: dict[str, Any] = {m: [*fit, CODE["baselines"]]
                                  for m in ("pca", "icp", "template")}
        if run is not None:
            obj["reference"] = ensure_reference(out, key, run, data)
            if set(NEED_RUN) & set(names):
                methods["posevox"] = Estimator.load(run)
                methods["posevox_refine"] = Estimator.load(run, InferenceConfig(refine=True))
            folder = RunFolder.open(run)
            nets = [_stamp(run / "stage1.safetensors"), _stamp(run / "stage2.safetensors"),
                    _stamp(data / "labels.csv")]
            stamps["posevox"] = [*nets, CODE["posevox"]]
            stamps["posevox_refine"] = [*nets, _stamp(folder.reference_path), CODE["refine"]]
        ws = Dataset.open(data).info.workspace
        assert ws is not None
        centre = ((ws.min_m[0] + ws.max_m[0]) / 2, (ws.min_m[1] + ws.max_m[1]) / 2)
        _log(f"{key}: table on {args.n_test} test samples")
        samples = Samples(data, args.n_test)
        obj["table"] = evaluate_condition(out, key, "table", methods, samples, obj_names,
                                          stamps, centre)
        result["objects"][key] = obj
        if key in stress_keys:
            _log(f"{key}: stress sets ({args.n_stress} samples each)")
            sets = stress_sets(out, key, data, args.n_stress)
            st: dict[str, Any] = {}
            for cond, root in sets.items():
                smp = Samples(root, args.n_stress)
                st[cond] = evaluate_condition(out, key, cond, methods, smp, obj_names, stamps,
                                              centre)
                st[cond]["hidden_share"] = json.loads((root / "stress.json").read_text())[
                    "hidden_share"]
            for k in DENSITY[1:]:
                smp = Samples(sets["noise_x1"], args.n_stress, thin=k)
                st[f"density_{k}"] = evaluate_condition(out, key, f"density_{k}", methods, smp,
                                                        obj_names, stamps, centre)
            result["stress"][key] = st
        atomic_write_json(out / "baselines.json", result)  # progress: what is done so far
    result["target_check"] = targets(result["objects"], names)
    if any("table" in o for o in result["objects"].values()):
        plot_table(out / "baselines.png", result["objects"], names)
        result["table_png"] = str(out / "baselines.png")
    if result["stress"]:
        plot_stress(out / "stress.png", result["stress"], names)
        result["stress_png"] = str(out / "stress.png")
    atomic_write_json(out / "baselines.json", result)
    print(table(result["objects"], names))
    print(json.dumps({k: result[k] for k in ("target_check",)}, indent=1))


if __name__ == "__main__":
    main()
