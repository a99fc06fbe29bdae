"""Latency of the live chain on full Kinect v2 clouds (512 x 424 = 217,088 points), each stage
beside its limit, for the levers of issue 18 side by side.

* **Variants** (``--variants``), each a configuration of the chain, measured in cold processes
  (a fresh interpreter loads the runs and replays a bag), in interleaved rounds (``--rounds``:
  every variant once per round, so that the machine's load falls on all alike):

  - ``before``: the chain as it was: ONNX Runtime on the dense grids, the bench fitted on every
    frame (with ``--before-src DIR``: run from another tree's ``src``, e.g. a worktree of the
    commit before the levers, with only the options it knows);
  - ``cells``: the nets' first layers from the grids' occupied cells (:mod:`posevox.nets.fronts`);
  - ``cells+reuse``: and the bench-plane fit reused (``--level-refit 30``,
    :mod:`posevox.runtime.level_reuse`);
  - ``cells+reuse+ruleout``: and no stage-2 pass where stage 1 already rules out a trusted
    answer (:attr:`posevox.runtime.Estimator.rule_out`; what ``posevox run`` does);
  - ``cells+reuse+ruleout+int8``: and the INT8 rest graphs (``posevox export --int8``; made
    here in the run folder where missing); ``cells+reuse+int8`` without the rule-out;
  - ``cells+reuse+ruleout+rays`` (``+int8``): and ``to_base`` on the pixels whose rays can
    meet the box (:mod:`posevox.voxels.rays`, ``Chain(ray_cut=True)``, off by default and in
    ``posevox run``); the variants above read every pixel;
  - ``torch``, ``torch-dense``, ``eager``: the torch inference form with every lever, without
    the cells, and the trained nets as they are.

  Per stage (and ``chain``, everything after reading): the median and the 95th percentile over
  the frames after the first, for one run and for three (the runs of ``--runs``, the first
  repeated where fewer than three), in wall time and (``--clock cpu``) in the thread's CPU
  time, which another process on the core does not inflate.
* **Limits** (``--limits``): the machine's one-core copy bandwidth and plain 3 x 3 conv rate
  (:mod:`posevox.runtime.cost`) and, per stage, what it cannot go below: the bytes it moves
  (``to_base``: the cloud read and the box's points written; ``level``: those read, the
  workspace's written; the voxelisers: the workspace's points read and the grid or cells
  written) over the bandwidth, and the nets' FLOPs (from their ONNX graphs' shapes, at each
  frame's stage-2 rows) over the conv rate; the distance to the limit as their ratio.
* **Accuracy** (``--accuracy RUN=DATA``): Table I metrics of each variant on the dataset's test
  split, the same samples for all (the test split as one camera's stream for the level reuse),
  and each variant's largest pose difference from ``before``.

The bag is written once into ``--work`` from the lab's camera watching the first run's object
(rests and moves, :class:`posevox.lab.stream.LabSource`), 20 distinct clouds repeated with fresh
stamps up to the length needed.

    nice -n 10 .venv/bin/python bench/latency.py --runs /work/cache/speed/runs/watering_pot \\
        /work/cache/speed/runs/detergent --work /work/cache/speed/latency --frames 60 \\
        --rounds 3 --clock wall cpu --limits \\
        --accuracy /work/cache/speed/runs/watering_pot=/work/cache/zoo/watering_pot_data \\
        --out /work/cache/speed/latency/latency.json

Prints a table and writes JSON (``--out``). One torch / ONNX Runtime / numba thread; the
machine's load is reported (``os.getloadavg``) since these 2 cores are shared.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
TOPIC = "/kinect2/sd/points"
STAGES = ("to_base", "level", "workspace_voxels", "stage1", "crop_voxels", "stage2", "chain")
VARIANTS: dict[str, dict[str, Any]] = {
    "before": {"backend": "onnx", "cells": False, "reuse": None},
    "cells": {"backend": "onnx", "cells": True, "reuse": None},
    "cells+reuse": {"backend": "onnx", "cells": True, "reuse": 30},
    "cells+reuse+ruleout": {"backend": "onnx", "cells": True, "reuse": 30, "rule_out": True},
    "cells+reuse+ruleout+int8": {"backend": "onnx-int8", "cells": True, "reuse": 30,
                                 "rule_out": True},
    "cells+reuse+int8": {"backend": "onnx-int8", "cells": True, "reuse": 30},
    "cells+reuse+ruleout+rays": {"backend": "onnx", "cells": True, "reuse": 30,
                                 "rule_out": True, "rays": True},
    "cells+reuse+ruleout+rays+int8": {"backend": "onnx-int8", "cells": True, "reuse": 30,
                                      "rule_out": True, "rays": True},
    "torch": {"backend": "torch", "cells": True, "reuse": 30, "rule_out": True, "rays": True},
    "torch-dense": {"backend": "torch", "cells": False, "reuse": None},
    "eager": {"backend": "eager", "cells": False, "reuse": None},
}


def _q(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q)) if values else float("nan")


def make_bag(work: Path, obj: str, n_frames: int, n_distinct: int = 20) -> Path:
    """A ROS 1 bag of ``n_frames`` full lab clouds (``n_distinct`` distinct ones repeated)."""
    from posevox.lab.stream import LabSource
    from posevox.sensing.bags import write_bag_clouds
    from posevox.sensing.cloud import PointCloud

    name = f"lab_{Path(obj).stem}_{n_frames}.bag"
    path = work / name
    if path.exists():
        return path
    work.mkdir(parents=True, exist_ok=True)
    src = LabSource(obj, n_frames=n_distinct, rest_s=0.5, move_s=0.5, seed=0)
    frames = list(src)
    assert src.T_c2b is not None
    (work / f"{name}.json").write_text(json.dumps({"T_c2b": src.T_c2b.tolist(), "object": obj,
                                                   "truth": [f.truth for f in frames]}))

    def clouds():  # type: ignore[no-untyped-def]
        for k in range(n_frames):
            c = frames[k % n_distinct].cloud
            assert c is not None
            yield PointCloud(c.points, shape=c.shape, stamp_ns=1_700_000_000_000_000_000
                             + k * 100_000_000)

    tmp = work / f".{name}.partial"
    tmp.unlink(missing_ok=True)
    write_bag_clouds(tmp, TOPIC, clouds())
    tmp.rename(path)
    return path


# ------------------------------------------------------------------------------------------
# one cold process
# ------------------------------------------------------------------------------------------


def _load_chain(runs: list[str], variant: dict[str, Any], T: Any, threads: int,
                old_src: bool) -> Any:
    """The chain of ``runs`` in a variant's configuration (``old_src``: only the options the
    code before the levers knows)."""
    import torch

    from posevox.runs import RunFolder
    from posevox.runtime import Estimator, InferenceConfig
    from posevox.runtime.chain import Chain

    names = [f"{Path(r).name}#{i}" for i, r in enumerate(runs)]
    if old_src:  # the tree before the levers: its load took the backend alone
        old_load: Any = Estimator.load
        return Chain(list(zip(names, [old_load(r, device="cpu", num_threads=threads,
                                               backend=variant["backend"]) for r in runs])), T)
    from posevox.runtime.level_reuse import LevelReuse

    cfg = InferenceConfig(
        backend="torch" if variant["backend"] == "eager" else variant["backend"],
        cells=variant["cells"], rule_out=bool(variant.get("rule_out", False)),
        level_reuse=None if variant["reuse"] is None else LevelReuse(every=variant["reuse"]),
        ray_cut=bool(variant.get("rays", False)))
    ests = []
    for r in runs:
        if variant["backend"] == "eager":
            run = RunFolder.open(r)
            n1, n2 = run.load_nets(torch.device("cpu"))
            ests.append(Estimator(run, n1, n2, cfg, backend="eager"))
        else:
            ests.append(Estimator.load(r, cfg, device="cpu", num_threads=threads))
    return Chain(list(zip(names, ests)), T)


def child(args: argparse.Namespace) -> dict[str, Any]:
    """One cold process: load the runs in one variant, replay the bag, time every stage."""
    if args.clock == "cpu":
        # every stage timer (and the chain's total) in the calling thread's CPU time: one
        # thread runs numba, ONNX Runtime and torch here, and another process's share of the
        # core is not counted
        time.perf_counter = time.thread_time
    t_start = time.perf_counter()  # on the same clock as t_loaded
    import torch

    from posevox.sensing.sources import BagSource

    torch.set_num_threads(args.threads)
    meta = json.loads(Path(str(args.bag) + ".json").read_text())
    T = np.asarray(meta["T_c2b"])
    variant = VARIANTS[args.variant]
    chain = _load_chain(args.runs, variant, T, args.threads, args.old_src)
    t_loaded = time.perf_counter()
    src = BagSource(args.bag, TOPIC)
    per_frame: list[dict[str, float]] = []
    first: dict[str, float] = {}
    level_notes: dict[str, int] = {}
    frames = 0
    for f in src:
        answers = chain.process(f, read_ms=0.0)
        ms: dict[str, float] = {}
        firsts = {m[0] for m in chain.groups.values()}
        for j, a in enumerate(answers):
            for k, v in a.ms.items():
                if k in ("read", "to_base", "total"):
                    ms[k] = v
                elif k in ("level", "workspace_voxels"):
                    if j in firsts:  # shared: once per group of runs
                        ms[k] = ms.get(k, 0.0) + v
                else:
                    ms[k] = ms.get(k, 0.0) + v
            lv = a.prediction.level if a.prediction is not None else None
            note = getattr(lv, "reuse", "") if lv is not None else ""
            key = note.split(":")[0] if note else "fitted alone"
            level_notes[key] = level_notes.get(key, 0) + 1
        ms["chain"] = ms["total"]
        if frames == 0:
            first = ms
        else:
            per_frame.append(ms)
        frames += 1
        if frames >= args.frames:
            break
    src.close()
    keys = [k for k in per_frame[0] if k != "read"] if per_frame else []
    est0 = chain.runs[0][1]
    return {
        "variant": args.variant,
        "backend": est0.backend,
        "cells": bool(getattr(est0, "takes_cells", False)),
        "runs": len(chain.runs),
        "clock": args.clock,
        "src": "before-src" if args.old_src else "this tree",
        "frames": frames,
        "load_s": round(t_loaded - t_start, 3),
        "level_fits": level_notes,
        "rays": getattr(chain, "rays_note", "not in this tree"),
        "first_frame_ms": {k: round(v, 3) for k, v in first.items()},
        "median_ms": {k: round(statistics.median(m.get(k, 0.0) for m in per_frame), 4)
                      for k in keys},
        "p95_ms": {k: round(_q([m.get(k, 0.0) for m in per_frame], 95), 4) for k in keys},
        "loadavg": os.getloadavg(),
    }


def run_child(bag: Path, runs: list[str], variant: str, frames: int, threads: int, clock: str,
              src: Path | None) -> Any:
    cmd = [sys.executable, __file__, "--child", "--bag", str(bag), "--variant", variant,
           "--frames", str(frames), "--threads", str(threads), "--clock", clock,
           "--runs", *runs]
    if src is not None:
        cmd.append("--old-src")
    env = {**os.environ, "PYTHONPATH": str(src if src is not None else ROOT / "src"),
           "OMP_NUM_THREADS": str(threads), "NUMBA_NUM_THREADS": str(threads)}
    out = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
    if out.returncode != 0:
        raise RuntimeError(f"child {variant} failed: {out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


# ------------------------------------------------------------------------------------------
# limits
# ------------------------------------------------------------------------------------------


def frame_sizes(bag: Path, run: str, n: int = 20) -> dict[str, float]:
    """:func:`cloud_sizes` of the bag's first ``n`` clouds."""
    from posevox.sensing.sources import BagSource

    meta = json.loads(Path(str(bag) + ".json").read_text())
    src = BagSource(bag, TOPIC)
    clouds = []
    for k, f in enumerate(src):
        if k >= n:
            break
        assert f.cloud is not None
        clouds.append((f.cloud.points, f.cloud.shape))
    src.close()
    return cloud_sizes(clouds, np.asarray(meta["T_c2b"]), run)


def cloud_sizes(clouds: list[tuple[Any, Any]], T: Any, run: str) -> dict[str, float]:
    """Medians over camera-frame clouds (``(points, shape)`` pairs, camera pose ``T``) of what
    the stages move: points in the cloud, those the ray cut reads (:mod:`posevox.voxels.rays`),
    in the level box, in the workspace; occupied cells of the workspace grid and of the crop;
    stage-2 rows at most (the first pass at the first candidate and at the others that could
    still be chosen, ``pipeline._rivals``; the refining passes at the chosen one: candidates +
    passes - 1)."""
    from posevox.nets.estimators import arrays
    from posevox.runtime import Estimator, InferenceConfig
    from posevox.runtime.level import level_box
    from posevox.runtime.pipeline import _rivals, crop_cells, to_base
    from posevox.voxels.rays import ray_spans

    est = Estimator.load(run, InferenceConfig(backend="onnx"))
    box = level_box(est.workspace, est.level)
    cfg = est.config
    assert cfg.voxel.crop_box_m is not None
    rows: list[dict[str, float]] = []
    for P, shape in clouds:
        Pb = to_base(P, T, *box)
        sp = None if shape is None else ray_spans(P, shape, T, *box)
        W, _ = est.level_frame(Pb)
        g, _ = est.workspace_input([W])
        assert not isinstance(g, np.ndarray)
        out1 = est.net1.forward_cells(g)
        xy, conf = est.net1.decode_peaks_np(arrays(out1), est.stage1_peaks)
        crops, _ = crop_cells([W], np.asarray(xy[0, :1], np.float64), cfg.voxel.crop_box_m,
                              cfg.workspace.min_m[2], cfg.voxel.crop_shape_xyz,
                              cfg.voxel.count_mode)
        c2 = est.net2.decode_np(arrays(est.net2.forward_cells(crops)),
                                np.float64)["confidence"]
        cand = 1 + len(_rivals(np.asarray(conf[0], np.float64), c2, est.stage1_peaks))
        passes = max(1, cfg.refine_passes) if est.net2.refines else 1
        rows.append({"n_cloud": len(P), "n_read": len(P) * (1.0 if sp is None else sp.share),
                     "n_box": len(Pb), "n_workspace": len(W),
                     "cells_workspace": len(g[0].cells), "cells_crop": len(crops[0].cells),
                     "points_crop": float(crops[0].n_in),
                     "stage2_rows": cand + passes - 1, "passes": passes})
    return {k: float(np.median([r[k] for r in rows])) for k in rows[0]}


def machine_rates() -> dict[str, Any]:
    from posevox.runtime.cost import measure_bandwidth, measure_conv_gflops

    return {"copy": measure_bandwidth(), "conv_fp32": measure_conv_gflops(),
            "conv_int8": measure_conv_gflops(int8=True), "loadavg": os.getloadavg()}


def stage_limits(run: str, sizes: dict[str, float], rates: dict[str, Any], cells: bool,
                 int8: bool, rays: bool = False) -> dict[str, dict[str, float]]:
    """Per stage of one run: bytes or FLOPs and the limit in ms (see the module docstring)."""
    from posevox.runs import RunFolder
    from posevox.runs.ensemble import member_folders
    from posevox.runtime.cost import graph_flops

    run_f = RunFolder.open(run)
    cfg = run_f.config
    bw = rates["copy"]["best_gb_s"] * 1e9
    gf = rates["conv_fp32"]["best_gflop_s"] * 1e9
    gf8 = rates["conv_int8"]["best_gflop_s"] * 1e9
    nx, ny, nz = cfg.voxel.workspace_shape_xyz
    cx, cy, cz = cfg.voxel.crop_shape_xyz
    rows = sizes["stage2_rows"]
    pt = 24.0  # bytes of one XYZRGB float32 point
    cell = 8.0 + 16.0  # a cell's key and four float32 features
    grid_b = 4.0 * 4 * nx * ny * nz
    crop_b = 4.0 * 4 * cx * cy * cz
    out: dict[str, dict[str, float]] = {
        "to_base": {"bytes": sizes["n_read" if rays else "n_cloud"] * pt + sizes["n_box"] * pt},
        "level": {"bytes": sizes["n_box"] * pt + sizes["n_workspace"] * pt},
        "workspace_voxels": {"bytes": sizes["n_workspace"] * pt
                             + (sizes["cells_workspace"] * cell if cells else grid_b)},
        # a crop reads at least its own points (all the workspace's where not counted)
        "crop_voxels": {"bytes": rows * (sizes.get("points_crop", sizes["n_workspace"]) * pt
                                         + (sizes["cells_crop"] * cell if cells else crop_b))},
    }
    for v in out.values():
        v["limit_ms"] = v["bytes"] / bw * 1e3
    names = {1: "stage1_map.onnx" if cells else "stage1.onnx",
             2: "stage2_patches.onnx" if cells else "stage2.onnx"}
    # an ensemble runs each member's nets on the same grids and crops
    members = member_folders(run_f) if run_f.is_ensemble else [run_f]
    for k, stage in ((1, "stage1"), (2, "stage2")):
        fl = sum(float(graph_flops(m.root / "onnx" / names[k])["total"]) for m in members) \
            * (rows if k == 2 else 1.0)
        rate = gf8 if int8 else gf
        out[stage] = {"flops": fl, "limit_ms": fl / rate * 1e3, "limit_fp32_ms": fl / gf * 1e3}
    out["chain"] = {"limit_ms": sum(v["limit_ms"] for v in out.values())}
    return out


# ------------------------------------------------------------------------------------------
# accuracy
# ------------------------------------------------------------------------------------------


def accuracy(run: str, data: Path, variants: list[str]) -> dict[str, Any]:
    """Table I metrics of each variant on the dataset's test split (the same samples), the
    level reuse over the split in order as one camera's stream, and each variant's largest
    pose difference from ``before``."""
    from posevox.data import Dataset
    from posevox.frames import angle_diff_deg
    from posevox.sensing.cloud import PointCloud
    from posevox.sensing.sources import SourceFrame
    from posevox.training.evaluate import metrics

    ds = Dataset.open(data)
    test = [int(i) for i in ds.split_indices("test")]
    labels = ds.labels()
    T = ds.info.T_c2b
    truth = np.asarray([labels[i][:3] for i in test], np.float64)
    out: dict[str, Any] = {"data": str(data), "run": run, "n": len(test),
                           "samples": "the test split, in order"}
    preds: dict[str, np.ndarray] = {}
    for name in variants:
        v = VARIANTS[name]
        if v["backend"] == "eager":
            continue
        chain = _load_chain([run], v, T, 1, False)
        got = []
        for k, i in enumerate(test):
            c = ds.load_cloud(i)
            p = chain.process(SourceFrame(k, str(i), None, cloud=PointCloud(c.points,
                                                                             shape=c.shape)))[0]
            q = p.prediction
            got.append((q.x_m, q.y_m, q.yaw_deg) if q is not None and q.found
                       else (0.5, 0.25, 0.0))
        P = np.asarray(got, np.float64)
        preds[name] = P
        m = metrics(truth[:, :2], truth[:, 2], P[:, :2], P[:, 2])
        out[name] = {k: (round(v, 5) if isinstance(v, float) else v) for k, v in m.items()}
    if "before" in preds:
        ref = preds["before"]
        for name, P in preds.items():
            out[name]["max_dxy_m_vs_before"] = float(np.abs(P[:, :2] - ref[:, :2]).max())
            out[name]["max_dyaw_deg_vs_before"] = float(
                np.abs(angle_diff_deg(P[:, 2], ref[:, 2])).max())
    return out


# ------------------------------------------------------------------------------------------
# report
# ------------------------------------------------------------------------------------------


def _group_firsts(runs: list[str]) -> list[str]:
    """The first run of each group that shares the level stage and the workspace grid."""
    from posevox.runs import RunFolder

    seen: dict[str, str] = {}
    for r in runs:
        c = RunFolder.open(r).config
        key = json.dumps([c.workspace.to_json(), repr(c.level), repr(c.voxel.workspace_shape_xyz),
                          c.voxel.count_mode])
        seen.setdefault(key, r)
    return list(seen.values())


def summarise(results: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per (variant, runs, clock): the median over rounds of each stage's median and p95."""
    groups: dict[tuple[str, int, str], list[dict[str, Any]]] = {}
    for r in results:
        groups.setdefault((r["variant"], r["runs"], r["clock"]), []).append(r)
    rows = []
    for (variant, runs, clock), rs in groups.items():
        med = {s: round(float(np.median([r["median_ms"].get(s, 0.0) for r in rs])), 3)
               for s in STAGES}
        p95 = {s: round(float(np.median([r["p95_ms"].get(s, 0.0) for r in rs])), 3)
               for s in STAGES}
        rows.append({"variant": variant, "runs": runs, "clock": clock, "rounds": len(rs),
                     "backend": rs[0]["backend"], "cells": rs[0]["cells"],
                     "median_ms": med, "p95_ms": p95, "level_fits": rs[0]["level_fits"],
                     "loadavg": [r["loadavg"] for r in rs]})
    return rows


def table(rows: list[dict[str, Any]], limits: dict[str, Any] | None) -> str:
    head = "| variant | runs | clock | " + " | ".join(STAGES) + " |"
    lines = [head, "|" + "---|" * (len(STAGES) + 3)]
    for r in rows:
        cells = []
        for s in STAGES:
            c = f"{r['median_ms'][s]:.2f} / {r['p95_ms'][s]:.2f}"
            lim = (limits or {}).get(f"{r['variant']}|{r['runs']}", {}).get(s)
            if lim and lim.get("limit_ms"):
                c += f" ({r['median_ms'][s] / lim['limit_ms']:.1f}x)"
            cells.append(c)
        lines.append(f"| {r['variant']} | {r['runs']} | {r['clock']} | " + " | ".join(cells)
                     + " |")
    return "\n".join(lines)


def limits_report(bag: Path, runs: list[str], three: list[str], variants: list[str],
                  counts: list[int]) -> dict[str, Any]:
    """The machine's rates, the frames' sizes and each variant's per-stage limits for one run
    and for three (keys ``"VARIANT|COUNT"``)."""
    rates = machine_rates()
    sizes = {r: frame_sizes(bag, r) for r in set(three)}
    per_run = {v: {r: stage_limits(r, sizes[r], rates, bool(VARIANTS[v]["cells"]),
                                   VARIANTS[v]["backend"] == "onnx-int8",
                                   bool(VARIANTS[v].get("rays", False))) for r in set(three)}
               for v in variants}
    limits: dict[str, Any] = {}
    for v in variants:
        for count in counts:
            rs = [runs[0]] if count == 1 else three
            lim: dict[str, dict[str, float]] = {}
            for s in STAGES[:-1]:
                # to_base once per frame, level and the workspace grid once per group of runs
                # (Chain.groups), the nets and crops per run
                who = rs[:1] if s == "to_base" else (
                    _group_firsts(rs) if s in ("level", "workspace_voxels") else rs)
                lim[s] = {"limit_ms": float(sum(per_run[v][r][s]["limit_ms"] for r in who))}
            lim["chain"] = {"limit_ms": sum(lim[s]["limit_ms"] for s in STAGES[:-1])}
            limits[f"{v}|{count}"] = lim
    return {"rates": rates, "frame_sizes": sizes, "per_stage": limits, "per_run": per_run}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--runs", nargs="+", required=True, help="run folders (the first for one run)")
    ap.add_argument("--work", type=Path, default=Path("out/bench/latency_work"))
    ap.add_argument("--frames", type=int, default=60, help="frames per measurement")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--variants", nargs="+", default=["before", "cells", "cells+reuse",
                                                      "cells+reuse+ruleout",
                                                      "cells+reuse+ruleout+int8"],
                    choices=list(VARIANTS))
    ap.add_argument("--rounds", type=int, default=2, help="interleaved rounds of every variant")
    ap.add_argument("--clock", nargs="+", default=["wall"], choices=["wall", "cpu"])
    ap.add_argument("--counts", nargs="+", type=int, default=[1, 3], choices=[1, 3],
                    help="one run, three runs")
    ap.add_argument("--before-src", type=Path, default=None, metavar="DIR",
                    help="run the 'before' variant from this src tree (the code before)")
    ap.add_argument("--limits", action="store_true", help="each stage beside its limit")
    ap.add_argument("--accuracy", nargs="+", default=[], metavar="RUN=DATA",
                    help="Table I metrics of every variant on DATA's test split")
    ap.add_argument("--out", type=Path)
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--old-src", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--bag", type=Path, help=argparse.SUPPRESS)
    ap.add_argument("--variant", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        args.clock = args.clock[0]
        print(json.dumps(child(args)))
        return
    from posevox.runs import RunFolder
    from posevox.runtime.backends import export_onnx, int8_current, onnx_current
    from posevox.runtime.quantize import quantize_run

    runs = [str(r) for r in args.runs]
    three = (runs * 3)[:3] if len(runs) < 3 else runs[:3]
    for r in set(three):
        rf = RunFolder.open(r)
        if not onnx_current(rf):
            export_onnx(r)
        if any("int8" in v for v in args.variants) and not int8_current(rf):
            quantize_run(r)
    obj = RunFolder.open(runs[0]).object
    bag = make_bag(args.work, obj if isinstance(obj, str) else "mug", max(args.frames, 150))
    results = []
    for rnd in range(args.rounds):
        for clock in args.clock:
            for count in args.counts:
                for v in args.variants:
                    src = args.before_src if v == "before" else None
                    r = run_child(bag, [runs[0]] if count == 1 else three, v, args.frames,
                                  args.threads, clock, src)
                    r["round"] = rnd
                    results.append(r)
                    print(f"round {rnd} {clock} {v} x{count}: chain median "
                          f"{r['median_ms']['chain']:.2f} ms (load {r['loadavg'][0]:.1f})",
                          file=sys.stderr)
    rows = summarise(results)
    report: dict[str, Any] = {
        "what": "full Kinect v2 clouds (217,088 points) from a ROS 1 bag of the lab, each "
                "measurement a cold process; medians and p95 over the frames after the first, "
                "then the median over rounds",
        "bag": str(bag), "runs": runs, "three_runs": three, "threads": args.threads,
        "summary": rows, "measurements": results,
    }
    limits = None
    if args.limits:
        report["limits"] = limits_report(bag, runs, three, args.variants, args.counts)
        limits = report["limits"]["per_stage"]
    if args.accuracy:
        report["accuracy"] = []
        for pair in args.accuracy:
            run, _, data = pair.partition("=")
            report["accuracy"].append(accuracy(run, Path(data), args.variants))
    print(table(rows, limits))
    print(json.dumps({k: v for k, v in report.items() if k != "measurements"}, indent=1))
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(report, indent=1) + "\n")


if __name__ == "__main__":
    main()
