"""The datasets and trained runs that several benchmarks share, built once and reused.

Benchmarks (Table I, Table II, the baselines, latency) need the same lab datasets of the same
objects and the ``fast`` runs trained on them; training one takes minutes on these CPUs, so they
are built here, once, into a work folder, and reused while what made them is unchanged:

* a dataset folder holds ``zoo.json`` with the key of its :class:`GenerateConfig` and split
  counts; a different key (another object, camera, noise, code default) builds a new folder;
* a run folder holds ``zoo.json`` with the key of its datasets and :class:`TrainConfig`; a run
  killed half way resumes (``train(..., resume=True)``), a finished one is reused.

Object keys: the built-in objects (``detergent``, ``watering_pot``, ``mug``, ``ladle``) and the
YCB scans in ``../shared/assets/ycb`` as ``ycb_mug``, ``ycb_pitcher``, ``ycb_drill``,
``ycb_mustard``, ``ycb_cracker``, ``ycb_bleach``, ``ycb_soup`` (skipped with a reason where
``../shared`` is absent).

    nice -n 10 .venv/bin/python bench/zoo.py --work /work/cache/zoo \
        --objects detergent watering_pot mug ladle ycb_mug ycb_pitcher ycb_drill ycb_mustard

prints one JSON object: for each object its dataset and run folders and the seconds spent.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import shutil
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from posevox._io import atomic_write_json
from posevox.config import config_to_dict
from posevox.data import DatasetWriter
from posevox.lab.generate import GenerateConfig, dataset_info
from posevox.lab.lab import Lab, LabConfig
from posevox.training import preset_config, train
from posevox.training.config import TrainConfig

SHARED = Path(__file__).resolve().parents[1] / ".." / "shared"
YCB = SHARED / "assets" / "ycb"

YCB_OBJECTS = {
    "ycb_mug": "025_mug",
    "ycb_pitcher": "019_pitcher_base",
    "ycb_drill": "035_power_drill",
    "ycb_mustard": "006_mustard_bottle",
    "ycb_cracker": "003_cracker_box",
    "ycb_bleach": "021_bleach_cleanser",
    "ycb_soup": "005_tomato_soup_can",
}
BUILT_IN = ("detergent", "watering_pot", "mug", "ladle")
# The paper's protocol: 600 / 200 / 200, 1200 train for the detergent bottle.
PAPER_COUNTS = {"train": 600, "val": 200, "test": 200}


def object_source(key: str) -> str:
    """The lab ``object`` of a zoo key: a built-in name or the YCB scan's path.

    Raises:
        FileNotFoundError: a YCB key where ``../shared`` is absent (benchmarks skip it).
        KeyError: an unknown key.
    """
    if key in BUILT_IN:
        return key
    if key in YCB_OBJECTS:
        path = YCB / f"{YCB_OBJECTS[key]}.ply"
        if not path.exists():
            raise FileNotFoundError(f"{path}: the YCB scans are not here (../shared is absent)")
        return str(path.resolve())
    raise KeyError(f"unknown zoo object {key!r}: one of {(*BUILT_IN, *YCB_OBJECTS)}")


def paper_counts(key: str) -> dict[str, int]:
    """The paper's split sizes for an object (1200 train samples for the detergent)."""
    return {**PAPER_COUNTS, "train": 1200} if key == "detergent" else dict(PAPER_COUNTS)


def _key(obj: Any) -> str:
    return hashlib.sha1(json.dumps(obj, sort_keys=True).encode()).hexdigest()[:12]


# Generate / lab / camera fields added after the first zoo caches were built: left out of a
# dataset's key while they hold their defaults (which make the same samples as before they
# existed), so that those caches stay valid.
_LATER_FIELDS = {
    "generate": ("negatives",),
    "lab": ("depth_model", "structured_light", "active_stereo", "distractors_from", "workspace",
            "randomise", "max_redraws", "distractors_near"),
    "camera": ("model",),
}


def _generate_key_dict(gen: GenerateConfig) -> dict[str, Any]:
    d = config_to_dict(gen)
    ref = config_to_dict(GenerateConfig(lab=LabConfig(object=gen.lab.object)))
    for name in _LATER_FIELDS["generate"]:
        if d.get(name) == ref[name]:
            d.pop(name)
    for name in _LATER_FIELDS["lab"]:
        if d["lab"].get(name) == ref["lab"][name]:
            d["lab"].pop(name)
    for name in _LATER_FIELDS["camera"]:
        if d["lab"]["camera"].get(name) == ref["lab"]["camera"][name]:
            d["lab"]["camera"].pop(name)
    # Since the lab stands an upright object on its lowest vertex (a scan whose frame is not on
    # its resting face was drawn up to 3 mm into the bench before), a mesh with its lowest
    # point off z = 0 makes other samples: its key says so. The built-in objects are on z = 0.
    from posevox.lab.objects import make_object

    zmin = float(make_object(gen.lab.object).vertices[:, 2].min())
    if zmin != 0.0:
        d["rest_z_m"] = round(-zmin, 6)
    # A mesh given as a file is in the key by its bytes, not only its path: the YCB scans of 003,
    # 005, 006 and 035 were re-sampled in place (their colours, 2026-12-18), and a key of the path
    # alone kept serving the sets and runs of the old colours. The built-in objects have no file.
    mesh = Path(str(gen.lab.object))
    if mesh.is_file():
        d["object_sha256"] = hashlib.sha256(mesh.read_bytes()).hexdigest()[:16]
    return d


def _log(msg: str) -> None:
    print(f"[zoo {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def lab_dataset(
    work: Path,
    name: str,
    lab_cfg: LabConfig,
    counts: dict[str, int],
    seed: int,
) -> Path:
    """A lab dataset with its split column filled in order (train, val, test), built once.

    Sample i is drawn from ``default_rng([seed, i])``; the folder is ``work/name`` and holds
    ``zoo.json`` with the key of (lab config, counts, seed). A folder with another key or an
    unfinished one is rebuilt.
    """
    n = sum(counts.values())
    gen = GenerateConfig(lab=lab_cfg, n=n, seed=seed)
    key = _key({"generate": _generate_key_dict(gen), "counts": counts})
    root = Path(work) / name
    marker = root / "zoo.json"
    if marker.exists() and json.loads(marker.read_text()).get("key") == key:
        return root
    if root.exists():
        _log(f"{root}: rebuilding (another config or unfinished)")
        shutil.rmtree(root)
    _log(f"{root}: generating {n} samples of {lab_cfg.object}")
    t0 = time.perf_counter()
    lab = Lab(lab_cfg, seed=seed, nthreads=1)
    splits = [s for s, k in counts.items() for _ in range(k)]
    with DatasetWriter(root, dataset_info(gen, lab), mode="new") as w:
        for i in range(n):
            s = lab.sample(np.random.default_rng([seed, i]))
            w.add_image_pair(s.rgb, s.depth_m, s.x_m, s.y_m, s.yaw_deg, split=splits[i])
    atomic_write_json(marker, {"key": key, "seconds": round(time.perf_counter() - t0, 1),
                               "counts": counts, "seed": seed})
    return root


# TrainConfig fields added after the first zoo runs were trained, left out of a run's key while
# they hold their defaults: the augmentations and the null answer default to off (the same
# training as before they existed); re-levelling, on by default, moves the lab's frames, whose
# bench is the base plane, by under 0.1 mm (bench/calib_sweep.py: 0.0 mm, 0.01 deg), so those
# runs stay valid; ``position`` "auto" finds the origin for every object but a body of
# revolution (the soup can), as every run before it did.
_LATER_TRAIN_FIELDS = {
    "config": ("level", "negatives", "fewshot", "position", "axis_o_m"),
    "augment": ("plane_dz_m", "plane_tilt_deg", "plane_prob", "bench_band_m",
                "bench_max_points", "ray_noise_m", "ray_quant_m", "ray_quant_prob",
                "object_scale", "object_lift_m", "object_tilt_deg", "object_prob",
                "colour_saturation"),
}


def _train_key_dict(cfg: TrainConfig) -> dict[str, Any]:
    d = config_to_dict(cfg)
    ref = config_to_dict(TrainConfig())
    for name in _LATER_TRAIN_FIELDS["config"]:
        if d.get(name) == ref[name]:
            d.pop(name)
    for name in _LATER_TRAIN_FIELDS["augment"]:
        if d["augment"].get(name) == ref["augment"][name]:
            d["augment"].pop(name)
    return d


def trained_run(
    work: Path,
    name: str,
    data_dirs: list[Path],
    cfg: TrainConfig,
    *,
    progress: bool = False,
) -> Path:
    """A run trained on ``data_dirs`` with ``cfg``, built once (resumed if it was killed).

    The folder ``work/name`` holds ``zoo.json`` with the key of (the datasets' keys, the
    config); another key trains afresh.
    """
    data_keys = [json.loads((Path(d) / "zoo.json").read_text())["key"]
                 if (Path(d) / "zoo.json").exists() else str(Path(d).resolve())
                 for d in data_dirs]
    key = _key({"data": data_keys, "config": _train_key_dict(cfg)})
    run = Path(work) / name
    marker = run / "zoo.json"
    if marker.exists():
        info = json.loads(marker.read_text())
        if info.get("key") == key and info.get("done"):
            return run
        if info.get("key") != key:
            _log(f"{run}: retraining (another config or data)")
            shutil.rmtree(run)
    elif run.exists():
        shutil.rmtree(run)
    run.mkdir(parents=True, exist_ok=True)
    atomic_write_json(marker, {"key": key, "done": False})
    _log(f"{run}: training on {[str(d) for d in data_dirs]}")
    t0 = time.perf_counter()
    train(data_dirs, run, config=cfg, resume=True, progress=progress)
    atomic_write_json(marker, {"key": key, "done": True,
                               "wall_seconds": round(time.perf_counter() - t0, 1)})
    return run


def object_entry(work: Path, key: str, *, seed: int = 0, train_run: bool = True,
                 counts: dict[str, int] | None = None,
                 lab_overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """The default lab dataset (paper's split, marked object, default Kinect v2 camera) of a
    zoo object and its ``fast`` run; returns their folders and timings."""
    lab_cfg = replace(LabConfig(object=object_source(key)), **(lab_overrides or {}))
    t0 = time.perf_counter()
    data = lab_dataset(work, f"{key}_data", lab_cfg, counts or paper_counts(key), seed=100 + seed)
    out: dict[str, Any] = {"data": str(data), "data_seconds": round(time.perf_counter() - t0, 1)}
    if train_run:
        t1 = time.perf_counter()
        run = trained_run(work, f"{key}_run", [data], preset_config("fast", seed=seed))
        out.update(run=str(run), run_seconds=round(time.perf_counter() - t1, 1))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, default=Path("out/bench/zoo"))
    ap.add_argument("--objects", nargs="+", default=list(BUILT_IN),
                    choices=(*BUILT_IN, *YCB_OBJECTS))
    ap.add_argument("--no-train", action="store_true", help="datasets only")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    out: dict[str, Any] = {}
    for key in args.objects:
        try:
            out[key] = object_entry(args.work, key, seed=args.seed, train_run=not args.no_train)
        except FileNotFoundError as err:
            out[key] = {"skipped": str(err)}
        _log(f"{key}: {out[key]}")
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
