"""Benchmark: learning a new cell from few real labels (the learning curve of issue 12).

"Real" data here is what posevox did not render: ``bench/other_renderer.py`` (surface splatting,
its own D435-like stereo noise, a wooden table; it imports nothing from posevox) with its camera
at the pose of the real RealSense captures in ``../shared/real/realsense_tabletop`` (a table-plane
fit of ``mustard.npz``: 0.30 m above the table, 28 degrees down, depth cut at 0.9 m). The
simulation is posevox's lab at that same calibrated viewpoint (the intrinsics and ``T_c2b`` of
the real camera), as a user would generate it for their cell.

For each object (YCB scans, recentred on their footprint as the other tool labels them):

* ``sim``: 600 + 200 (train / val) lab samples at the viewpoint; objects placed where the camera
  sees them whole (the other tool's placement rule, so both draw from one distribution);
* ``real``: a pool of 600 labelled samples of the other tool (nested: the first K are the K-shot
  set) and 200 held-out test samples;
* runs, each tested on the 200 real test samples:
  - K = 0: trained on the simulation only;
  - "real only": trained from scratch on the K real labels (75 % train, 25 % val: those are
    labels too);
  - "sim + real": ``train(SIM, REAL_K, finetune=SIM_RUN, weights=...)`` (see
    ``posevox.training.fewshot``): the K = 0 run adapted on the K real labels, every one of them
    trained on.

Everything is cached under ``--work`` (datasets keyed by what made them, runs resumed or reused)
so that an interrupted benchmark continues where it stopped.

    nice -n 10 .venv/bin/python bench/few_shot.py --work /work/cache/fewshot \
        --objects mug,pitcher,drill --ks 0,10,30,100,600 --out out/bench/few_shot.json

prints a table, writes the JSON (``--out``) and the learning-curve PNG beside it.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import json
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

OBJECTS = {
    "mug": "025_mug",
    "pitcher": "019_pitcher_base",
    "drill": "035_power_drill",
    "mustard": "006_mustard_bottle",
}
D435_K = (640, 480, 616.4, 616.2, 310.3, 236.6)  # the intrinsics of the real captures
MAX_RANGE_M = 0.9  # the captures' depth stops there
# The power drill lies on its side, 5.7 cm high: the paper's 5 cm floor would keep its top 7 mm.
WORKSPACE = {"min_m": [0.0, 0.0, 0.015], "max_m": [1.0, 0.5, 0.415]}
N_SIM = {"train": 600, "val": 200}
N_POOL, N_TEST = 600, 200
# The mustard bottle is here for its yaw (bench/yaw_ambiguity.py), not for the learning curve.
POOL = {"mustard": 100}
# The viewpoints. "captures": the real RealSense captures' camera, 0.30 m above the table. The
# 24 cm pitcher does not fit in that view (bench/other_renderer.py finds 2 poses in 4000 fully
# in the image), so it has a cell of its own: "high", a D435 0.60 m above the table looking
# 47 degrees down at the bench's middle (a camera on a pole; 33 % of the poses over the area
# fully in view), its depth cut at 1.2 m. Each object's folders under --work are keyed on it
# (``<object>`` at "captures", ``<object>_<viewpoint>`` elsewhere).
VIEWPOINTS: dict[str, dict[str, Any]] = {
    "captures": {"max_range_m": MAX_RANGE_M},
    "high": {"eye_m": [-0.1, 0.25, 0.60], "target_m": [0.45, 0.25, 0.0], "max_range_m": 1.2},
}
OBJECT_VIEWPOINT = {"pitcher": "high"}


def _log(msg: str) -> None:
    print(f"[few_shot {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def _key(obj: Any) -> str:
    return hashlib.sha1(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:12]


def _source_hash(*paths: Path) -> str:
    h = hashlib.sha1()
    for p in paths:
        for f in sorted(p.rglob("*.py")) if p.is_dir() else [p]:
            h.update(f.read_bytes())
    return h.hexdigest()[:12]


def _done(root: Path, key: str) -> bool:
    m = root / "few_shot.json"
    return m.exists() and json.loads(m.read_text()).get("key") == key


def _mark(root: Path, key: str, **info: Any) -> None:
    tmp = root / "few_shot.json.tmp"
    tmp.write_text(json.dumps({"key": key, **info}, indent=1))
    tmp.replace(root / "few_shot.json")


def _set_workspace(root: Path) -> None:
    """The cell's workspace into dataset.json (what a user writes for their bench)."""
    info = json.loads((root / "dataset.json").read_text())
    info["workspace"] = WORKSPACE
    (root / "dataset.json").write_text(json.dumps(info, indent=2))


# ------------------------------------------------------------------------------------------
# the viewpoint
# ------------------------------------------------------------------------------------------


def viewpoint(name: str = "captures") -> tuple[np.ndarray, dict[str, Any]]:
    """T_c2b of the viewpoint ``name`` (:data:`VIEWPOINTS`) and its description (with
    ``max_range_m``). "captures": the real captures' camera (table-plane fit of mustard.npz);
    without ../shared/real a camera of the same kind (0.3 m up, 28 degrees down)."""
    vp = VIEWPOINTS[name]
    if "eye_m" in vp:
        return orr.look_at_T_c2b(vp["eye_m"], vp["target_m"]), {"name": name, **vp}
    from generalise import table_frame

    cap = REAL / "mustard.npz"
    if cap.exists():
        z = np.load(cap)
        T, info = table_frame(z["depth_m"], z["K"])
        return T, {"name": name, "from": str(cap), **info, **vp}
    T = orr.look_at_T_c2b([-0.1, 0.25, 0.30], [0.46, 0.25, 0.0])
    return T, {"name": name, "from": "look-at (no real capture here)", **vp}


def other_camera(T_c2b: np.ndarray, max_range_m: float = MAX_RANGE_M) -> orr.Camera:
    model = ("D435-like at the real captures' pose (other renderer)" if max_range_m == MAX_RANGE_M
             else "D435-like (other renderer)")
    return orr.D435(T_c2b, max_range_m=max_range_m, model=model)


# ------------------------------------------------------------------------------------------
# datasets
# ------------------------------------------------------------------------------------------


# The simulation's styles. "d435_rand": the lab's D435 model at the calibrated pose with the
# randomisation that does not move the scenery (each sample draws its depth model among the
# three and its noise level, and the object leans up to 3 degrees): the other renderer's table
# is flat and at z = 0, so the bench, camera, table-look and light draws of `--randomise
# sim2real` change nothing it tests, and they cost 7x the generation time (the renderer's scene
# is rebuilt per sample: 5.4 s against 0.73 s a sample measured here under load). Ablations:
# "d435_sim2real" (all of issue 7's randomisation), "d435" (none), "kinect" (the Kinect v2
# time-of-flight noise with the D435's intrinsics: the lab before issue 7).
SIM_STYLES = ("d435_rand", "d435_sim2real", "d435", "kinect")


def _lab_config(style: str, mesh: Path, T_c2b: np.ndarray,
                max_range_m: float = MAX_RANGE_M) -> Any:
    from posevox.lab.camera import CameraConfig
    from posevox.lab.lab import LabConfig
    from posevox.lab.randomise import RandomisationConfig
    from posevox.sensing.camera import DEPTH_PRINCIPLES, Intrinsics
    from posevox.workspace import Workspace

    lo, hi = WORKSPACE["min_m"], WORKSPACE["max_m"]
    ws = Workspace((lo[0], lo[1], lo[2]), (hi[0], hi[1], hi[2]))
    if style == "kinect":
        cam = CameraConfig(intrinsics=Intrinsics(*D435_K),
                           T_c2b=tuple(tuple(float(v) for v in r) for r in T_c2b),
                           min_range_m=0.2, max_range_m=max_range_m)
        return LabConfig(object=str(mesh), camera=cam, markers=False, workspace=ws)
    rnd = {
        "d435_sim2real": RandomisationConfig.sim2real(),
        "d435_rand": replace(RandomisationConfig(), object_tilt_deg=3.0,
                             depth_models=DEPTH_PRINCIPLES, noise_scale=(0.7, 1.5)),
    }.get(style, RandomisationConfig())
    cfg = LabConfig.for_camera("d435", T_c2b=T_c2b, intrinsics=Intrinsics(*D435_K),
                               object=str(mesh), markers=False, workspace=ws, randomise=rnd)
    return replace(cfg, camera=replace(cfg.camera, max_range_m=max_range_m))


def _write_sim(root: Path, lab_cfg: Any, seed: int, n: int) -> None:
    """The first ``n`` samples of the sim dataset (sample i from ``default_rng([seed, i])``, the
    lab's own placement: wholly in view; the first N_SIM["train"] train, the rest val)."""
    from posevox.data import DatasetWriter
    from posevox.lab.generate import GenerateConfig, dataset_info
    from posevox.lab.lab import Lab

    gen = GenerateConfig(lab=lab_cfg, n=sum(N_SIM.values()), seed=seed)
    lab = Lab(lab_cfg, seed=seed, nthreads=1)
    splits = [s for s, k in N_SIM.items() for _ in range(k)]
    with DatasetWriter(root, dataset_info(gen, lab), mode="new") as w:
        for i in range(n):
            smp = lab.sample(np.random.default_rng([seed, i]))
            w.add_image_pair(smp.rgb, smp.depth_m, smp.x_m, smp.y_m, smp.yaw_deg, split=splits[i])
            if (i + 1) % 100 == 0:
                _log(f"  {root.name}: {i + 1}/{n}")


def _first_sample(root: Path) -> tuple[list[str], list[bytes]]:
    """The first labels.csv row (label columns) and the bytes of its files."""
    with open(root / "labels.csv", newline="") as f:
        r = csv.DictReader(f)
        row = next(r)
    files = [row[c] for c in ("cloud", "rgb", "depth") if row.get(c)]
    label = [row[c] for c in ("x_m", "y_m", "yaw_deg")]
    return label, [(root / p).read_bytes() for p in files]


def _cached(root: Path, key: str, n: int, build: Any) -> Path:
    """``build(folder, n_samples)`` once: a finished folder with ``key`` is reused; one with
    another key (other code, new config fields) is reused too where a fresh sample 0 is byte for
    byte its sample 0 and it holds ``n`` rows, else rebuilt."""
    if _done(root, key):
        return root
    m = root / "few_shot.json"
    rows = -1
    if m.exists() and (root / "labels.csv").exists():
        with open(root / "labels.csv", newline="") as f:
            rows = sum(1 for _ in f) - 1
    if KEEP["data"] and rows == n:
        _log(f"{root.name}: kept (made by other code: --keep-data)")
        return root
    if rows >= 0:
        tmp = root.parent / f".{root.name}.probe"
        shutil.rmtree(tmp, ignore_errors=True)
        build(tmp, 1)
        same = rows == n and _first_sample(tmp) == _first_sample(root)
        shutil.rmtree(tmp)
        if same:
            _log(f"{root.name}: another key, but sample 0 is the same: reused")
            old = json.loads(m.read_text())
            _mark(root, key, **{k: v for k, v in old.items() if k != "key"})
            return root
    if root.exists():
        shutil.rmtree(root)
    _log(f"{root.name}: building {n} samples")
    t0 = time.perf_counter()
    build(root, n)
    _mark(root, key, seconds=round(time.perf_counter() - t0, 1))
    return root


def sim_dataset(root: Path, style: str, mesh: Path, T_c2b: np.ndarray, seed: int,
                max_range_m: float = MAX_RANGE_M) -> Path:
    """The lab at the real camera's viewpoint (``style``: :data:`SIM_STYLES`): N_SIM train / val
    samples, split column filled."""
    from posevox.config import config_to_dict

    lab_cfg = _lab_config(style, mesh, T_c2b, max_range_m)
    n = sum(N_SIM.values())
    key = _key({"lab": config_to_dict(lab_cfg), "seed": seed, "counts": N_SIM,
                "lab_src": _source_hash(Path(str(sys.modules["posevox.lab"].__file__)).parent)})
    return _cached(root, key, n, lambda r, k: _write_sim(r, lab_cfg, seed, k))


def real_dataset(root: Path, scan: orr.Scan, T_c2b: np.ndarray, n: int, seed: int,
                 split: str, max_range_m: float = MAX_RANGE_M) -> Path:
    """``n`` samples of the other tool at the camera pose ``T_c2b``, every row in ``split``."""
    spec = {"scan": scan.name, "T_c2b": np.round(T_c2b, 9).tolist(), "n": n, "seed": seed,
            "split": split, "workspace": WORKSPACE, "tool": _source_hash(Path(orr.__file__))}
    if max_range_m != MAX_RANGE_M:  # the captures' folders keep the key they were built with
        spec["max_range_m"] = max_range_m
    key = _key(spec)

    def build(r: Path, k: int) -> None:
        orr.write_dataset(r, scan, other_camera(T_c2b, max_range_m), k, seed=seed, split=split)
        _set_workspace(r)

    return _cached(root, key, n, build)


def subset_dataset(root: Path, pool: Path, k: int, val_share: float = 0.0) -> Path:
    """The first ``k`` samples of ``pool`` as a dataset of their own (clouds linked, not copied);
    the last ``round(val_share * k)`` of them (at least 1 where val_share > 0) in split val."""
    n_val = 0 if val_share <= 0 else max(1, round(val_share * k))
    key = _key({"pool": json.loads((pool / "few_shot.json").read_text())["key"], "k": k,
                "n_val": n_val})
    if _done(root, key):
        return root
    if root.exists():
        shutil.rmtree(root)
    root.mkdir(parents=True)
    (root / "clouds").symlink_to((pool / "clouds").resolve(), target_is_directory=True)
    shutil.copy(pool / "dataset.json", root / "dataset.json")
    with open(pool / "labels.csv", newline="") as f:
        rows = list(csv.reader(f))
    head, body = rows[0], rows[1 : k + 1]
    if len(body) < k:
        raise SystemExit(f"{pool}: has {len(body)} samples, {k} asked")
    col = head.index("split")
    for j, r in enumerate(body):
        r[col] = "val" if j >= k - n_val else "train"
    with open(root / "labels.csv", "w", newline="") as f:
        csv.writer(f).writerows([head, *body])
    _mark(root, key)
    return root


def object_folder(work: Path, key: str, vp_name: str) -> Path:
    """Where one object's datasets, runs and evaluations at one viewpoint live."""
    return work / (key if vp_name == "captures" else f"{key}_{vp_name}")


def object_data(key: str, work: Path, vp_name: str = "captures", style: str = SIM_STYLES[0]
                ) -> dict[str, Path]:
    """The sim and real datasets of one object at the viewpoint ``vp_name`` (built once)."""
    T_c2b, vp = viewpoint(vp_name)
    r_m = float(vp["max_range_m"])
    scan = orr.load_scan(YCB / f"{OBJECTS[key]}.ply")
    w = object_folder(work, key, vp_name)
    mesh = w / "mesh" / f"{OBJECTS[key]}.ply"
    if not mesh.exists():
        orr.write_scan_ply(scan, mesh)
    return {
        "sim": sim_dataset(w / f"sim_{style}", style, mesh, T_c2b, seed=100, max_range_m=r_m),
        "real_pool": real_dataset(w / "real_pool", scan, T_c2b, POOL.get(key, N_POOL), seed=200,
                                  split="train", max_range_m=r_m),
        "real_test": real_dataset(w / "real_test", scan, T_c2b, N_TEST, seed=300, split="test",
                                  max_range_m=r_m),
    }


# ------------------------------------------------------------------------------------------
# runs
# ------------------------------------------------------------------------------------------

# Each variant of a K-shot run: which data, weights, parent and recipe. "sim" is K = 0;
# "real" is what `posevox train REAL_K` gives: the fast preset from scratch on the K labels
# (75 / 25 train / val); "joint" trains from scratch on sim + real; the others adapt the sim
# run on every one of the K labels (posevox.training.fewshot), with or without the sim data.
VARIANTS: dict[str, dict[str, Any]] = {
    "real": {"what": "real labels only, from scratch", "sim_data": False, "finetune": False},
    "ft": {"what": "sim run fine-tuned on sim + real (real share 1/2)", "sim_data": True,
           "finetune": True, "real_weight": 1.0},
    "ft_real": {"what": "sim run fine-tuned on the real labels only", "sim_data": False,
                "finetune": True},
    "ft_norm_head": {"what": "as ft, BatchNorm and heads only", "sim_data": True,
                     "finetune": True, "real_weight": 1.0, "trainable": "norm_head"},
    "ft_head": {"what": "as ft, output heads only", "sim_data": True, "finetune": True,
                "real_weight": 1.0, "trainable": "head"},
    "ft_stage2": {"what": "as ft, stage 2 only (stage 1 kept)", "sim_data": True,
                  "finetune": True, "real_weight": 1.0, "stages": (2,)},
    "ft_w025": {"what": "as ft, real share 1/5", "sim_data": True, "finetune": True,
                "real_weight": 0.25},
    "ft_real_val": {"what": "as ft_real, 1/4 of the labels held out, best epoch on them",
                    "sim_data": False, "finetune": True, "keep": "best", "val_share": 0.25},
    "joint": {"what": "from scratch on sim + real (real share 1/2)", "sim_data": True,
              "finetune": False, "real_weight": 1.0},
    # with --parent (another object's K = 0 run, where this object's was not trained): its
    # weights as the start at the preset's learning rate, the fine-tuning schedule
    "xfer": {"what": "another object's sim run adapted on sim + real at the full learning "
             "rate (real share 1/2)", "sim_data": True, "finetune": True, "real_weight": 1.0,
             "lr_scale": 1.0},
}


# --strict: a run trained by other code (another hash of the sources its weights depend on) is
# retrained; without it a finished run with the same data and config is reused (ablations).
STRICT = {"on": False}
# --keep-runs: every finished run is reused whatever config and code trained it (its
# few_shot.json says which commit did; the report lists it), e.g. runs trained before the
# config gained fields that are no-ops at their defaults. Datasets stay keyed.
KEEP = {"on": False, "data": False}


def _trained(run: Path, key: str, make: Any) -> Path:
    """``make(run)`` once per key: a finished run with this key (and, with ``--strict``, this
    code) is reused, an unfinished one resumed, another trained afresh."""
    src = _training_source()
    m = run / "few_shot.json"
    if m.exists():
        info = json.loads(m.read_text())
        same = info.get("key") == key and (info.get("src") == src or not STRICT["on"])
        if info.get("done") and KEEP["on"] and not same:
            _log(f"{run.name}: kept (trained by commit {info.get('commit')}, another key)")
            return run
        if same and info.get("done"):
            return run
        if not same:
            shutil.rmtree(run)
    elif run.exists():
        shutil.rmtree(run)
    run.mkdir(parents=True, exist_ok=True)
    _mark(run, key, src=src, done=False)
    _log(f"training {run}")
    t0 = time.perf_counter()
    make(run)
    _mark(run, key, src=src, done=True, wall_seconds=round(time.perf_counter() - t0, 1),
          commit=_commit())
    return run


def _commit() -> str | None:
    import subprocess

    try:
        return subprocess.run(["git", "-C", str(Path(__file__).parent), "rev-parse", "HEAD"],
                              capture_output=True, text=True).stdout.strip() or None
    except OSError:
        return None


def _data_key(root: Path) -> str:
    return str(json.loads((root / "few_shot.json").read_text())["key"])


def _training_source() -> str:
    """A hash of the code a run's weights depend on (nets, grids, the chain, training), so that
    a run trained by other code is retrained (fewshot.py and evaluate.py excluded: they do not
    change an ordinary run)."""
    import posevox

    src = Path(str(posevox.__file__)).parent
    files = [f for d in ("nets", "voxels", "runtime", "runs", "training")
             for f in sorted((src / d).rglob("*.py"))
             if f.name not in ("fewshot.py", "evaluate.py")]
    return _source_hash(*files)


def sim_run(w: Path, sim: Path) -> Path:
    """K = 0: the fast preset on the simulation at the viewpoint."""
    from posevox.config import config_to_dict
    from posevox.training import preset_config, train

    cfg = preset_config("fast", seed=0)
    key = _key({"data": _data_key(sim), "cfg": config_to_dict(cfg)})
    return _trained(w / f"run_{sim.name}", key,
                    lambda run: train(sim, run, config=cfg, resume=True, progress=False))


def k_shot_run(w: Path, variant: str, k: int, data: dict[str, Path], parent: Path) -> Path:
    """The run of ``variant`` on the first ``k`` real labels."""
    from posevox.config import config_to_dict
    from posevox.runs import RunFolder
    from posevox.runs.config import FewShotConfig
    from posevox.training import fewshot, preset_config, train

    v = VARIANTS[variant]
    if not v["finetune"]:
        real = subset_dataset(w / f"real_{k}_val25", data["real_pool"], k, val_share=0.25)
        dirs = [data["sim"], real] if v["sim_data"] else [real]
        cfg = preset_config("fast", seed=0)
        weights = (1.0, float(v["real_weight"])) if v["sim_data"] else None
        cfg = replace(cfg, fewshot=FewShotConfig(weights=weights))
        parent_key = None
    else:
        vs = float(v.get("val_share", 0.0))
        if k == 0:  # another object's run adapted on this one's simulation alone (--parent)
            if not v["sim_data"]:
                raise SystemExit(f"variant {variant}: K = 0 needs the simulated data")
            dirs = [data["sim"]]
        else:
            real = subset_dataset(w / (f"real_{k}_val25" if vs else f"real_{k}"),
                                  data["real_pool"], k, val_share=vs)
            dirs = [data["sim"], real] if v["sim_data"] else [real]
        pc = RunFolder.open(parent).config
        e1, e2 = fewshot.FINETUNE_EPOCHS
        s = float(v.get("lr_scale", fewshot.FINETUNE_LR_SCALE))
        fs = replace(fewshot.FINETUNE, parent_run=str(parent),
                     trainable=v.get("trainable", fewshot.FINETUNE.trainable),
                     stages=v.get("stages", fewshot.FINETUNE.stages),
                     keep=v.get("keep", fewshot.FINETUNE.keep),
                     weights=(1.0, v["real_weight"]) if v["sim_data"] and k else None)
        cfg = replace(pc, seed=0, fewshot=fs,
                      stage1=replace(pc.stage1, epochs=e1, lr=pc.stage1.lr * s),
                      stage2=replace(pc.stage2, epochs=e2, lr=pc.stage2.lr * s))
        parent_key = json.loads((parent / "few_shot.json").read_text())["key"]
    key = _key({"data": [_data_key(d) for d in dirs], "cfg": config_to_dict(cfg),
                "parent": parent_key})
    return _trained(w / f"run_{variant}_{k}", key,
                    lambda run: train(dirs, run, config=cfg, resume=True, progress=False))


def evaluate_on(run: Path, test: Path, w: Path) -> dict[str, Any]:
    """Table I metrics of ``run`` on the real test set (cached beside the run's key)."""
    from posevox.training.evaluate import evaluate

    out = w / "eval" / run.name
    f = out / f"eval_{test.name}_test.json"
    run_key = json.loads((run / "few_shot.json").read_text())["key"]
    mark = out / "key.json"
    # the runtime's code is in the key: a run evaluated by another chain is evaluated again
    want = {"run": run_key, "test": _data_key(test), "src": _training_source()}
    if f.exists() and mark.exists() and all(
            json.loads(mark.read_text()).get(k) == v for k, v in want.items()):
        r = json.loads(f.read_text())
        evaluated_by = json.loads(mark.read_text()).get("commit")
    else:
        r = evaluate(run, test, "test", out_dir=out, progress=False)
        evaluated_by = _commit()
        mark.write_text(json.dumps({**want, "commit": evaluated_by}))
    ps = r["per_sample"]
    e = np.asarray(ps["yaw_err_deg"])
    conf = np.asarray(ps["confidence"])
    st = json.loads((run / "stats.json").read_text())
    thr = float(st.get("confidence_threshold", 0.5))
    exy = np.hypot(ps["e_x_cm"], ps["e_y_cm"])
    ok = (exy <= 1.0) & (e <= 5.0)
    return {
        "n": r["n"], "e_x_cm": r["e_x_cm"], "e_y_cm": r["e_y_cm"], "e_psi_deg": r["e_psi_deg"],
        "yaw_err_deg": r["yaw_err_deg"], "yaw_err_median_deg": r["yaw_err_median_deg"],
        "within_1cm_5deg": r["within_1cm_5deg"], "within_1cm": r["within_1cm"],
        "within_5deg": r["within_5deg"], "flip_share": float((e > 90).mean()),
        "mean_confidence": r["mean_confidence"], "threshold": thr,
        "above_threshold": float((conf >= thr).mean()),
        "wrong_above_threshold": int((~ok & (conf >= thr)).sum()),
        "train_seconds": st.get("train_seconds"),
        "trained_by_commit": json.loads((run / "few_shot.json").read_text()).get("commit"),
        "evaluated_by_commit": evaluated_by,
    }


# ------------------------------------------------------------------------------------------
# report
# ------------------------------------------------------------------------------------------


def table(objs: dict[str, Any]) -> str:
    """The learning curve as a terminal table: within 1 cm and 5 degrees (%) per K."""
    ks = sorted({c["k"] for o in objs.values() for c in o["cells"]})
    head = f"{'object':<9}{'variant':<14}" + "".join(f"{'K=' + str(k):>9}" for k in ks)
    lines = [head, "-" * len(head)]
    for key, o in objs.items():
        by: dict[str, dict[int, dict[str, Any]]] = {}
        for c in o["cells"]:
            by.setdefault(c["variant"], {})[c["k"]] = c
        sim0 = by.get("sim", {}).get(0)
        for v, row in by.items():
            if v == "sim":
                continue
            cells = []
            uses_sim = VARIANTS[v]["finetune"] or VARIANTS[v].get("sim_data")
            for k in ks:
                c = row.get(k) or (sim0 if k == 0 and uses_sim else None)
                cells.append(f"{100 * c['within_1cm_5deg']:>8.1f}%" if c else f"{'-':>9}")
            lines.append(f"{key:<9}{v:<14}" + "".join(cells))
        if sim0 and len(by) == 1:
            lines.append(f"{key:<9}{'sim':<14}{100 * sim0['within_1cm_5deg']:>8.1f}%")
    return "\n".join(lines)


def plot(objs: dict[str, Any], path: Path) -> None:
    """The learning curve: within 1 cm and 5 degrees on the real test set against K, one panel
    per object, one line per variant (K = 0, the simulation alone, on every line)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(objs), figsize=(5 * len(objs), 5.5), squeeze=False)
    for ax, (key, o) in zip(axes[0], objs.items()):
        sim0 = next((c for c in o["cells"] if c["variant"] == "sim"), None)
        for v in dict.fromkeys(c["variant"] for c in o["cells"] if c["variant"] != "sim"):
            cells = sorted((c for c in o["cells"] if c["variant"] == v), key=lambda c: c["k"])
            if (sim0 is not None and (VARIANTS[v]["finetune"] or VARIANTS[v].get("sim_data"))
                    and not any(c["k"] == 0 for c in cells)):
                cells = [sim0, *cells]
            ks = [max(c["k"], 1) for c in cells]
            ax.plot(ks, [100 * c["within_1cm_5deg"] for c in cells], "o-",
                    color=f"C{list(VARIANTS).index(v) % 10}", label=VARIANTS[v]["what"])
        if sim0 is not None:
            ax.axhline(100 * sim0["within_1cm_5deg"], color="0.6", ls=":", lw=1,
                       label="K = 0 (simulation only)")
        for t in (80, 95):
            ax.axhline(t, color="C3", lw=0.6, ls="--")
        ax.set_xscale("log")
        ax.set_xlabel("real labelled samples K (K = 0 drawn at 1)")
        ax.set_ylabel("within 1 cm and 5 deg on 200 real test samples (%)")
        ax.set_ylim(-4, 104)
        ax.set_title(key)
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.16))
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def merge(paths: list[Path]) -> dict[str, Any]:
    """The objects of several reports as one (``--merge``): per object its cells from every
    file, a later file's (variant, K) cell replacing an earlier one's; each cell names its file."""
    objs: dict[str, Any] = {}
    for path in paths:
        try:
            rep = json.loads(path.read_text())
            items = rep["objects"].items()
        except (OSError, ValueError, KeyError, TypeError, AttributeError) as e:
            raise SystemExit(f"{path}: not a bench/few_shot.py report ({e!r})") from None
        for key, o in items:
            m = objs.setdefault(key, {"cells": {}, "yaw": {}, "viewpoint": o.get("viewpoint")})
            for c in o.get("cells", []):
                m["cells"][(c["variant"], c["k"])] = {**c, "report": str(path)}
            m["yaw"].update(o.get("yaw", {}))
    for m in objs.values():
        m["cells"] = sorted(m["cells"].values(), key=lambda c: (c["variant"], c["k"]))
        if not m["yaw"]:
            del m["yaw"]
    return objs


# ------------------------------------------------------------------------------------------


def parser() -> argparse.ArgumentParser:
    """The benchmark's options."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, default=Path("out/bench/few_shot_work"))
    ap.add_argument("--objects", default="mug,pitcher,drill", help=f"comma list of {list(OBJECTS)}")
    ap.add_argument("--data-only", action="store_true", help="build the datasets and stop")
    ap.add_argument("--ks", default="0,10,30,100,600", help="comma list of K (0 = sim only)")
    ap.add_argument("--variants", default="real,ft", help=f"comma list of {list(VARIANTS)}")
    ap.add_argument("--out", type=Path, default=Path("out/bench/few_shot.json"))
    ap.add_argument("--yaw", action="store_true",
                    help="also score yaw ambiguity (bench/yaw_ambiguity.py) of the K = 0 run and "
                    "the K-shot runs of --yaw-k on the real test set, and of the K = 0 run on "
                    "its own simulation's val split")
    ap.add_argument("--yaw-k", default="30", help="comma list of K for --yaw")
    ap.add_argument("--strict", action="store_true",
                    help="retrain runs trained by other code (the figures to report)")
    ap.add_argument("--pool", type=int, default=None, metavar="N",
                    help=f"real labelled samples to draw the K-shot sets from (default {N_POOL}; "
                    "the largest K needs at most N)")
    ap.add_argument("--parent", type=Path, default=None, metavar="RUN",
                    help="start the K-shot runs from this finished run (another object's K = 0 "
                    "run) instead of training this object's own (no K = 0 cell then)")
    ap.add_argument("--keep-runs", action="store_true",
                    help="reuse every finished run whatever config or code trained it (the "
                    "report names the commit that trained each); without it a run whose config "
                    "key changed is trained again")
    ap.add_argument("--viewpoint", choices=["auto", *VIEWPOINTS], default="auto",
                    help="the cell's camera: auto = each object's own (the pitcher 'high', the "
                    f"others 'captures'; {OBJECT_VIEWPOINT}), or one for every object")
    ap.add_argument("--keep-data", action="store_true",
                    help="reuse every finished dataset folder with the asked sample count "
                    "whatever code made it (without it one whose key changed is rebuilt unless "
                    "its sample 0 is byte for byte what the code makes now)")
    ap.add_argument("--merge", type=Path, nargs="+", default=None, metavar="JSON",
                    help="train nothing: merge these reports (e.g. one per object) into one "
                    "table, JSON (--out) and learning-curve PNG")
    return ap


def write_merged(args: argparse.Namespace) -> None:
    """``--merge``: several reports in one table, JSON (``--out``) and learning-curve PNG."""
    objs = merge(args.merge)
    merged = {"objects": objs, "merged_from": [str(p) for p in args.merge],
              "commit": _commit(), "command": " ".join(sys.argv)}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_suffix(".tmp")
    tmp.write_text(json.dumps(merged, indent=1))
    tmp.replace(args.out)
    plot(objs, args.out.with_suffix(".png"))
    print(table(objs))
    print(f"JSON: {args.out}  PNG: {args.out.with_suffix('.png')}")


def main() -> None:
    args = parser().parse_args()
    if args.merge:
        write_merged(args)
        return
    STRICT["on"] = args.strict
    KEEP["on"] = args.keep_runs
    KEEP["data"] = args.keep_data
    if not YCB.exists():
        raise SystemExit(f"{YCB} not found: this benchmark reads the YCB scans in ../shared")
    import posevox.lab  # noqa: F401  (its source hash keys the lab datasets)

    out: dict[str, Any] = {"objects": {}}
    for key in [k.strip() for k in args.objects.split(",") if k.strip()]:
        if key not in OBJECTS:
            raise SystemExit(f"unknown object {key!r}: one of {list(OBJECTS)}")
        if args.pool is not None:
            POOL[key] = args.pool
        vp_name = (OBJECT_VIEWPOINT.get(key, "captures") if args.viewpoint == "auto"
                   else args.viewpoint)
        vp = viewpoint(vp_name)[1]
        _log(f"{key}: viewpoint {vp}")
        data = object_data(key, args.work, vp_name)
        o: dict[str, Any] = {"viewpoint": vp, "data": {k: str(v) for k, v in data.items()},
                             "cells": []}
        out["objects"][key] = o
        if args.data_only:
            continue
        w = object_folder(args.work, key, vp_name)
        parent = args.parent if args.parent is not None else sim_run(w, data["sim"])
        ks = [int(k) for k in args.ks.split(",") if k.strip()]
        if 0 in ks and args.parent is None:
            res = evaluate_on(parent, data["real_test"], w)
            o["cells"].append({"variant": "sim", "k": 0, **res})
            _log(f"{key} K=0: {o['cells'][-1]}")
        variants = [v.strip() for v in args.variants.split(",") if v.strip()]
        # with --parent, K = 0 is the parent adapted on this object's simulation alone
        for k in [k for k in ks if k > 0 or args.parent is not None]:
            for v in variants:
                if k == 0 and not (VARIANTS[v]["finetune"] and VARIANTS[v]["sim_data"]):
                    continue
                run = k_shot_run(w, v, k, data, parent)
                o["cells"].append({"variant": v, "k": k, **evaluate_on(run, data["real_test"], w)})
                _log(f"{key} {v} K={k}: {o['cells'][-1]}")
        if args.yaw:
            import yaw_ambiguity as ya

            cases = {} if args.parent is not None else {
                f"{key} K=0 on sim val": (parent, data["sim"], "val"),
                f"{key} K=0 on real": (parent, data["real_test"], "test")}
            for k in [int(k) for k in args.yaw_k.split(",") if k.strip()]:
                for v in [v for v in variants if VARIANTS[v]["finetune"]]:
                    cases[f"{key} {v} K={k} on real"] = (
                        k_shot_run(w, v, k, data, parent), data["real_test"], "test")
            o["yaw"] = {name: ya.analyse(r, d, sp) for name, (r, d, sp) in cases.items()}
            for name, c in o["yaw"].items():
                _log(f"{name}: " + ", ".join(f"{k}={v}" for k, v in c.items()
                                             if k not in ("per_sample", "run", "data")))
        args.out.parent.mkdir(parents=True, exist_ok=True)
        tmp = args.out.with_suffix(".tmp")
        tmp.write_text(json.dumps(out, indent=1))
        tmp.replace(args.out)
    if args.data_only:
        print(json.dumps(out, indent=1))
        return
    out["commit"] = _commit()
    out["command"] = " ".join(sys.argv)
    tmp = args.out.with_suffix(".tmp")
    tmp.write_text(json.dumps(out, indent=1))
    tmp.replace(args.out)
    plot(out["objects"], args.out.with_suffix(".png"))
    print(table(out["objects"]))
    yaw = {n: c for o in out["objects"].values() for n, c in o.get("yaw", {}).items()}
    if yaw:
        import yaw_ambiguity as ya

        ya.plot(yaw, args.out.with_name(args.out.stem + "_yaw.png"))
        print(ya.table(yaw))
    print(f"JSON: {args.out}  PNG: {args.out.with_suffix('.png')}")


if __name__ == "__main__":
    main()
