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
* ``test``: the other tool's test sets and the evaluation;
* ``peaks RUN DATA [DATA ...]``: where stage 1 puts its heatmap peaks on any run and datasets,
  and whether stage 2 picks the object among them (what ``Estimator(stage1_peaks=K)`` relies
  on; :data:`PEAKS_DOC`); ``--latency`` times the chain with 1 and K peaks.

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
                n_distractors: int = 3, real_distractors: bool = False) -> Path:
    """The lab training set of one object at the calibrated viewpoint (see the module doc);
    ``real_distractors``: the distractors are the real YCB scans ``TRAIN_DISTRACTORS`` (none of
    them test clutter) instead of the lab's coloured primitives.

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
    dis = _train_distractors(root.parent) if real_distractors else None
    cfg = LabConfig(object=str(YCB / f"{OBJECTS[obj]}.ply"), camera=cam, markers=False,
                    n_distractors=n_distractors, distractors_from=dis)
    lab = Lab(cfg, seed=seed, nthreads=1)
    V = np.asarray(lab.object_mesh.vertices)
    fp = footprint_xy(lab.object_mesh)
    info = DatasetInfo(
        object=obj, T_c2b=lab.T_c2b, intrinsics=lab.intrinsics, depth_scale_m=0.001,
        workspace=Workspace(tuple(WORKSPACE["min_m"]), tuple(WORKSPACE["max_m"])),  # type: ignore[arg-type]
        sensor=cfg.describe(),
        extra={"generator": {"tool": "bench/sim_to_real.py lab_dataset", "seed": seed,
                             "object": cfg.object, "n_distractors": n_distractors,
                             "distractors_from": dis}},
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


def _train_distractors(work: Path) -> str:
    """A folder of links to the real scans the lab's training sets take as distractors."""
    dis = work / "train_distractors"
    dis.mkdir(parents=True, exist_ok=True)
    for name in TRAIN_DISTRACTORS:
        link = dis / f"{name}.ply"
        if not link.exists():
            link.symlink_to((YCB / f"{name}.ply").resolve())
    return str(dis)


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
    dis = _train_distractors(root.parent)
    lab = LabConfig.for_camera(
        "d435", T_c2b=calibrated_T_c2b(), intrinsics=Intrinsics(*D435_K),
        object=str(YCB / f"{OBJECTS[obj]}.ply"), markers=False, n_distractors=3,
        distractors_from=dis, randomise=RandomisationConfig.sim2real(),
        workspace=Workspace(tuple(WORKSPACE["min_m"]), tuple(WORKSPACE["max_m"])),  # type: ignore[arg-type]
    )
    t0 = time.perf_counter()
    # a killed job continues where it stopped (the samples are drawn from the seed)
    from posevox.errors import DatasetError

    gen = GenerateConfig(lab=lab, n=n, seed=seed, split="paper", negatives=negatives)
    try:
        generate_dataset(gen, root, mode="resume" if (root / "dataset.json").is_file()
                         else "new", progress=False, nthreads=1)
    except DatasetError as exc:  # made by other code: start again
        _log(f"{root}: not resumable ({exc}); generating it again")
        generate_dataset(gen, root, mode="overwrite", progress=False, nthreads=1)
    (root / "s2r.json").write_text(json.dumps({"n": n, "seconds": round(
        time.perf_counter() - t0, 1)}))
    return root


# ------------------------------------------------------------------------------------------
# test data: written by the other tool's functions, json, csv and plyfile (no posevox)
# ------------------------------------------------------------------------------------------

# Clutter in the test scenes: real YCB scans, never the target. The lab's training distractors
# (real meshes) are the other YCB scans (TRAIN_DISTRACTORS): the two sets are disjoint.
TEST_CLUTTER = ("006_mustard_bottle", "021_bleach_cleanser", "025_mug", "019_pitcher_base",
                "035_power_drill")
TRAIN_DISTRACTORS = ("003_cracker_box", "005_tomato_soup_can", "048_hammer")
# The real table against its calibrated plane: height within +-OFFSET_DZ_M under the workspace
# centre, tilted OFFSET_TILT_DEG about a horizontal axis of any direction (a few millimetres
# and degrees, issue 7); each test set of offsets is N_TABLES tables of as many frames.
OFFSET_DZ_M = 0.008
OFFSET_TILT_DEG = (0.5, 3.0)
N_TABLES = 5
TEST_KINDS = ("clean", "offsets", "clutter", "absent")


def test_tables(kind: str, seed: int) -> list[orr.Table]:
    """The tables of a test set: the calibrated plane for "clean", else N_TABLES drawn ones."""
    if kind == "clean":
        return [orr.Table()]
    rng = np.random.default_rng([seed, 99, TEST_KINDS.index(kind)])
    return [orr.Table(height_m=float(rng.uniform(-OFFSET_DZ_M, OFFSET_DZ_M)),
                      tilt_deg=float(rng.uniform(*OFFSET_TILT_DEG)),
                      tilt_axis_deg=float(rng.uniform(0.0, 360.0))) for _ in range(N_TABLES)]


def _scan_folder(root: Path, names: tuple[str, ...], skip: str) -> Path:
    """A folder of links to the YCB scans ``names`` but ``skip`` (for ``--clutter``)."""
    root.mkdir(parents=True, exist_ok=True)
    for name in names:
        link = root / f"{name}.ply"
        if name != skip and not link.exists():
            link.symlink_to((YCB / f"{name}.ply").resolve())
    return root


def test_dataset(root: Path, obj: str, kind: str, n: int, *, seed: int = 1) -> Path:
    """A test set written by ``bench/other_renderer.py`` (which imports nothing from posevox):
    its splatting renderer and its structured-light depth (a Kinect v1 / Xtion: 1/8 px
    disparity, window-correlated noise, projector shadows, edge and dark holes) through the
    D435-like camera at the calibrated viewpoint, and by ``kind``: "clean" (the calibrated
    table), "offsets" (N_TABLES tables off the calibrated plane), "clutter" (those tables and
    three real YCB scans standing around), "absent" (the same, without the object: labels.csv
    ``present`` 0). The sub-folders ``t0``, ``t1``, ... are one table each (of ``n`` frames in
    all)."""
    tables = test_tables(kind, seed)
    subs = [root / f"t{k}" for k in range(len(tables))]
    per = [n // len(tables) + (k < n % len(tables)) for k in range(len(tables))]
    if all(_complete(d, m) for d, m in zip(subs, per)):
        return root
    target = orr.load_scan(YCB / f"{OBJECTS[obj]}.ply", recentre=False)  # the lab's origin
    clutter = None
    if kind in ("clutter", "absent"):
        clutter = orr.load_clutter(_scan_folder(root.parent / f"test_clutter_{obj}",
                                                TEST_CLUTTER, OBJECTS[obj]))
    cam = orr.D435(calibrated_T_c2b(), min_range_m=0.2, max_range_m=3.0,
                   model="D435-like camera, structured-light depth (other renderer)")
    for k, (d, table, m) in enumerate(zip(subs, tables, per)):
        if _complete(d, m):
            continue
        _log(f"{d}: rendering {m} other-tool frames ({obj}, {kind}, table "
             f"{table.height_m * 1e3:+.1f} mm, {table.tilt_deg:.1f} deg)")
        if d.exists():
            import shutil

            shutil.rmtree(d)
        t0 = time.perf_counter()
        orr.write_dataset(d, target, cam, m, seed=seed * 100 + TEST_KINDS.index(kind) * 10 + k,
                          split="test", noise=orr.StructuredLight(), table=table,
                          clutter=clutter, n_clutter=3 if clutter else 0,
                          negatives=1.0 if kind == "absent" else 0.0, workspace=WORKSPACE)
        (d / "s2r.json").write_text(json.dumps({"n": m, "seconds": round(
            time.perf_counter() - t0, 1)}))
    return root


def test_parts(root: Path) -> list[Path]:
    """The sub-folders (one table each) of a test set that are complete."""
    out = []
    for d in sorted(root.glob("t*")):
        if (d / "s2r.json").exists() and _complete(d, json.loads((d / "s2r.json").read_text())
                                                   ["n"]):
            out.append(d)
    return out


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


def _estimator(run: Path, level: bool | None, peaks: int | None = None,
               refine: bool = False) -> Any:
    """The run's Estimator with re-levelling on / off (None: the run's default), ``peaks``
    stage-1 candidates (None: the posevox's default) and ICP on its reference (``refine``)."""
    from dataclasses import replace

    from posevox.runtime import Estimator, InferenceConfig

    cfg = InferenceConfig(refine=refine)
    if peaks is not None:
        cfg = replace(cfg, stage1_peaks=peaks)
    if level is not None:
        cfg = replace(cfg, level="on" if level else "off")
    return Estimator.load(run, cfg)


def evaluate_case(est: Any, parts: list[Path]) -> dict[str, Any]:
    """Predictions of one Estimator on every row of a test set (its tables' folders), and
    their figures."""
    from posevox.data import Dataset

    rows = []
    for data in parts:
        ds = Dataset.open(data)
        T = ds.info.T_c2b
        for i, smp in enumerate(ds.samples):
            p = est.predict(ds.load_cloud(i).points, T)
            lv = getattr(p, "level", None)
            rows.append({"table": data.name, "present": smp.present, "x": smp.x_m,
                         "y": smp.y_m, "yaw": smp.yaw_deg, "px": p.x_m, "py": p.y_m,
                         "pyaw": p.yaw_deg, "conf": p.confidence, "reason": p.reason,
                         "level_applied": bool(lv and lv.applied),
                         "level_dz_m": None if not (lv and lv.applied) else lv.dz_m,
                         "level_tilt_deg": None if not (lv and lv.applied) else lv.tilt_deg})
    data = parts[0].parent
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


def evaluate_variant(work: Path, obj: str, tag: str, levels: list[str],
                     peaks: int | None = None, refine: bool = False) -> dict[str, Any]:
    """Every test set of ``obj`` through the run ``run_<obj>_<tag>`` (a run or an ensemble,
    ``posevox ensemble``), re-levelling off / on, refined or not."""
    import posevox

    run = work / f"run_{obj}_{tag}"
    res: dict[str, Any] = {"run": str(run), "posevox": str(Path(posevox.__file__).parent),
                           "peaks": peaks, "refine": refine, "cases": {}}
    for lv in levels:
        est = _estimator(run, {"off": False, "on": True, "run": None}[lv], peaks, refine)
        res["cases"][lv] = {}
        for kind in TEST_KINDS:
            parts = test_parts(work / f"test_{obj}_{kind}")
            if not parts:
                continue
            r = evaluate_case(est, parts)
            res["cases"][lv][kind] = r
            summary = {k: (round(v, 3) if isinstance(v, float) else v) for k, v in r.items()
                       if k != "per_sample" and k != "data"}
            _log(f"{obj} {tag} level {lv} {kind}: {summary}")
    return res


TABLE_KINDS = ("clean", "offsets", "clutter")


def results_table(work: Path, objects: list[str], variants: list[str] | None) -> str:
    """The before / after table (markdown) from the ``eval_<obj>_<name>.json`` files in
    ``work``: per object and variant (``name:level``), within 1 cm & 5 deg on each test set,
    mean e_x / e_y and yaw error on the offsets set, the wrong answers (> 2 cm) above the
    threshold, and the scenes without the object below it."""
    head = ("| object | variant | " + " | ".join(f"within 1 cm & 5 deg, {k}" for k in TABLE_KINDS)
            + " | offsets: e_x / e_y cm, yaw deg (median) | > 2 cm off above threshold "
            "(all sets) | absent below threshold | threshold |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for obj in objects:
        picks: list[tuple[str, str]] = []
        if variants:
            for v in variants:
                name, _, lv = v.partition(":")
                picks.append((name, lv or "off"))
        else:
            for f in sorted(work.glob(f"eval_{obj}_*.json")):
                name = f.stem[len(f"eval_{obj}_"):]
                for lv in json.loads(f.read_text())["cases"]:
                    picks.append((name, lv))
        for name, lv in picks:
            f = work / f"eval_{obj}_{name}.json"
            if not f.exists():
                continue
            case = json.loads(f.read_text())["cases"].get(lv)
            if not isinstance(case, dict):
                continue
            cells = [f"{100 * case[k]['within_1cm_5deg']:.0f} %" if k in case else "-"
                     for k in TABLE_KINDS]
            o = case.get("offsets", {})
            err = (f"{o['e_x_cm']:.2f} / {o['e_y_cm']:.2f}, {o['yaw_err_deg']:.1f} "
                   f"({o['yaw_err_deg_median']:.1f})") if o else "-"
            wrong = sum(case[k].get("n_wrong_2cm_above_threshold", 0) for k in TABLE_KINDS
                        if k in case)
            n_wrong = sum(case[k].get("n_wrong_2cm", 0) for k in TABLE_KINDS if k in case)
            a = case.get("absent", {})
            absent = f"{100 * a['absent_below_threshold']:.0f} %" if a else "-"
            thr = next((case[k]["threshold"] for k in case if "threshold" in case[k]), None)
            lines.append(f"| {obj} | {name}, level {lv} | " + " | ".join(cells)
                         + f" | {err} | {wrong} of {n_wrong} | {absent} | "
                         + (f"{thr:.2f}" if thr is not None else "-") + " |")
    return "\n".join(lines)


# ------------------------------------------------------------------ peaks: where stage 1 peaks

PEAKS_DOC = """Where stage 1 puts its heatmap peaks, and whether stage 2 could pick among them.

For each sample with the object: the run's chain as :meth:`Estimator.predict` runs it (to the
base frame, re-levelled, voxelised), then stage 1's heatmap; its K highest local maxima (3 x 3
cells; each at its cell centre plus offset) with their 3 x 3 softmax mass; which of them lies
within 2 cm of the labelled position (its rank, or none); and stage 2 run at each peak (its
confidence there), to say whether choosing the peak as ``run_nets(peaks=K)`` does
(sqrt(peak confidence) x stage-2 confidence; here every peak is checked, without the runtime's
``PEAK_FLOOR``) finds the object where the highest peak does not.

    .venv/bin/python bench/sim_to_real.py peaks RUN DATA [DATA ...] --k 3 --out out/bench/peaks.json

Reports the shares by rank, the "re-ranked" share, and the confidences of each kind of peak.
``--latency``: also the median ``Estimator.predict`` time (and its crop + stage-2 part) on the
same frames with ``stage1_peaks`` 1 and K, the two interleaved, twice over (default backend).
It measures what ``Estimator(stage1_peaks=K)`` relies on: that stage 2 is sure on the object
and unsure elsewhere.
"""

PEAK_NEAR_M = 0.02  # a peak within this of the labelled position found the object


def peaks_analyse(run: Path, datas: list[Path], split: str, k: int) -> dict[str, Any]:
    """Stage 1's ``k`` highest peaks on every sample with the object of ``datas``' ``split``,
    stage 2 run at each, and where the object was found (see :func:`peaks_main`)."""
    import torch

    from posevox.data import Dataset
    from posevox.nets.stage import arrays
    from posevox.runtime import Estimator, InferenceConfig
    from posevox.runtime.level import level_box
    from posevox.runtime.pipeline import run_nets, to_base

    est = Estimator.load(run, InferenceConfig(backend="torch"))
    cfg = est.config
    box = cfg.voxel.crop_box_m
    assert box is not None  # a trained run's config has its crop box
    rows: list[dict[str, Any]] = []
    for data in datas:
        ds = Dataset.open(data)
        T = ds.info.T_c2b
        for i in ds.split_indices(split, seed=0):
            s = ds.samples[int(i)]
            if not s.present:
                continue
            P = ds.load_cloud(int(i)).points
            Pb = to_base(P, T, *level_box(est.workspace, est.level))
            Pb, corr = est.level_frame(Pb)
            grid, n_ws = est.workspace_voxels([Pb])
            with torch.no_grad():
                xy_k, mass_k = est.net1.decode_peaks_np(
                    arrays(est.net1(torch.from_numpy(grid))), k)
            xy, mass = xy_k[0].astype(np.float64), mass_k[0].astype(np.float64)
            truth = np.array([s.x_m, s.y_m])
            res = run_nets(est.net1, est.net2, np.repeat(grid, len(xy), 0),
                           np.repeat(n_ws, len(xy)), [Pb] * len(xy), workspace=cfg.workspace,
                           crop_box_m=box,
                           crop_shape_xyz=cfg.voxel.crop_shape_xyz,
                           count_mode=cfg.voxel.count_mode, refine_passes=cfg.refine_passes,
                           device=torch.device("cpu"), xy1_m=xy)
            # the answers found in the levelled frame, in the labels' base frame
            xy_b = np.array([corr.to_base(float(x), float(y), 0.0)[:2] for x, y in res.xy_m])
            d = np.hypot(*(xy_b - truth).T)
            near = [j for j in range(len(xy)) if d[j] <= PEAK_NEAR_M]
            score = np.sqrt(mass) * res.conf2  # what run_nets(peaks=k) chooses by
            rows.append({
                "data": str(data), "index": int(i), "masses": mass.tolist(),
                "dist_m": d.tolist(), "conf2": res.conf2.tolist(),
                "rank_found": near[0] if near else None, "reranked": int(np.argmax(score)),
            })
    n = len(rows)
    by_rank = {str(r): sum(1 for x in rows if x["rank_found"] == r) / n for r in range(k)}
    by_rank["none"] = sum(1 for x in rows if x["rank_found"] is None) / n
    rerank_ok = sum(1 for x in rows if x["dist_m"][x["reranked"]] <= PEAK_NEAR_M) / n

    def conf_of(sel: str) -> list[float]:
        out = []
        for x in rows:
            for j, dj in enumerate(x["dist_m"]):
                if (sel == "object") == (dj <= PEAK_NEAR_M):
                    out.append(x["conf2"][j])
        return out

    c_obj, c_other = conf_of("object"), conf_of("other")
    return {
        "run": str(run), "data": [str(d) for d in datas], "n": n, "k": k,
        "found_at_rank": by_rank, "found_by_rerank": rerank_ok,
        "stage2_conf_on_object_median": float(np.median(c_obj)) if c_obj else None,
        "stage2_conf_elsewhere_median": float(np.median(c_other)) if c_other else None,
        "per_sample": rows,
    }


def peaks_latency(run: Path, datas: list[Path], k: int, reps: int = 2) -> dict[str, Any]:
    """Median predict times (ms) with 1 and ``k`` stage-1 peaks on the frames of ``datas``."""
    import time

    from posevox.data import Dataset
    from posevox.runtime import Estimator, InferenceConfig

    ests = {n: Estimator.load(run, InferenceConfig(stage1_peaks=n)) for n in (1, k)}
    frames = []
    for data in datas:
        ds = Dataset.open(data)
        frames += [(ds.load_cloud(i).points, ds.info.T_c2b) for i in range(len(ds.samples))]
    out: dict[str, Any] = {"backend": ests[1].backend, "frames": len(frames)}
    for r in range(reps):
        for n, est in ests.items():
            est.predict(*frames[0])  # warm-up
            tot, s2 = [], []
            for P, T in frames:
                t0 = time.perf_counter()
                p = est.predict(P, T)
                tot.append((time.perf_counter() - t0) * 1e3)
                s2.append(p.ms.get("crop_voxels", 0.0) + p.ms.get("stage2", 0.0))
            out[f"peaks_{n}_rep_{r}"] = {"chain_ms_median": float(np.median(tot)),
                                         "crop_stage2_ms_median": float(np.median(s2))}
    return out


def peaks_main(argv: list[str]) -> None:
    """``sim_to_real.py peaks RUN DATA [DATA ...]``: where stage 1 peaks (see below)."""
    ap = argparse.ArgumentParser(prog="sim_to_real.py peaks",
                                 description=PEAKS_DOC.strip().splitlines()[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("data", type=Path, nargs="+")
    ap.add_argument("--split", default="test")
    ap.add_argument("--k", type=int, default=3, help="peaks per sample")
    ap.add_argument("--out", type=Path, default=Path("out/bench/stage1_peaks.json"))
    ap.add_argument("--latency", action="store_true",
                    help="also time the chain with 1 and K peaks on the same frames")
    args = ap.parse_args(argv)
    from posevox.errors import PoseVoxError

    try:
        r = peaks_analyse(args.run, args.data, args.split, args.k)
        if args.latency:
            r["latency"] = peaks_latency(args.run, args.data, args.k)
    except PoseVoxError as e:  # a run or dataset folder that cannot be read: one line
        raise SystemExit(f"sim_to_real.py peaks: {e}") from None
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_suffix(".tmp")
    tmp.write_text(json.dumps(r, indent=1))
    tmp.replace(args.out)
    summary = {k: v for k, v in r.items() if k != "per_sample"}
    json.dump(summary, sys.stdout, indent=1)
    print()



def main() -> None:
    if sys.argv[1:2] == ["peaks"]:  # any run and datasets: no ../shared needed
        peaks_main(sys.argv[2:])
        return
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("stage", choices=("data", "data_real", "data_after", "train", "testdata",
                                      "eval", "table"))
    ap.add_argument("--work", type=Path, default=Path("out/bench/sim_to_real"))
    ap.add_argument("--objects", nargs="+", default=list(OBJECTS), choices=list(OBJECTS))
    ap.add_argument("--tag", default="after", help="train: the run variant's name")
    ap.add_argument("--recipe", choices=list(RECIPES), default=None,
                    help="train: a named set of overrides (before, after)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=JSON",
                    help="train: a config override, e.g. augment.plane_tilt_deg=4")
    ap.add_argument("--epochs", type=int, default=None, help="train: both stages' epochs")
    ap.add_argument("--data", choices=("lab", "lab2", "lab3"), default="lab",
                    help="train: lab (the plain lab sets), lab2 (this issue's randomised lab "
                         "sets) or lab3 (the plain lab with real-scan distractors)")
    ap.add_argument("--n-test", type=int, default=50, help="testdata: frames per test set")
    ap.add_argument("--n-absent", type=int, default=100, help="testdata: frames without it")
    ap.add_argument("--name", default=None,
                    help="eval: the result's name (eval_<obj>_<name>.json; default the tag), "
                         "e.g. to keep the same run evaluated by another posevox apart")
    ap.add_argument("--variants", nargs="+", default=None, metavar="NAME[:LEVEL]",
                    help="table: eval names and re-levelling case to show, e.g. before:off "
                         "before_newrt:on now:on (default: every eval_*.json, every case)")
    ap.add_argument("--level", nargs="+", default=["off", "on"], choices=("off", "on", "run"),
                    help="eval: re-levelling at run time")
    ap.add_argument("--peaks", type=int, default=None,
                    help="eval: stage-1 candidates stage 2 checks (Estimator stage1_peaks; "
                         "default the posevox's own)")
    ap.add_argument("--refine", action="store_true",
                    help="eval: ICP on the run's reference cloud (predict --refine); name the "
                         "result apart with --name")
    args = ap.parse_args()
    if not YCB.exists():
        raise SystemExit(f"{YCB} not found: this benchmark reads the YCB scans in ../shared")
    out: dict[str, Any] = {}
    if args.stage == "table":
        print(results_table(args.work, args.objects, args.variants))
        return
    for obj in args.objects:
        if args.stage == "data":
            out[obj] = str(lab_dataset(args.work / f"lab_{obj}", obj))
        elif args.stage == "data_real":
            out[obj] = str(lab_dataset(args.work / f"lab3_{obj}", obj, real_distractors=True))
        elif args.stage == "data_after":
            out[obj] = str(lab_dataset_after(args.work / f"lab2_{obj}", obj))
        elif args.stage == "testdata":
            out[obj] = {k: str(test_dataset(args.work / f"test_{obj}_{k}", obj, k,
                                            args.n_absent if k == "absent" else args.n_test))
                        for k in TEST_KINDS}
        elif args.stage == "eval":
            res = evaluate_variant(args.work, obj, args.tag, args.level, args.peaks,
                                   args.refine)
            path = args.work / f"eval_{obj}_{args.name or args.tag}.json"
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
