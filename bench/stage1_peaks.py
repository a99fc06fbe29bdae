"""Diagnostic: where stage 1 puts its heatmap peaks, and whether stage 2 could pick among them.

For each sample with the object: the run's chain as :meth:`Estimator.predict` runs it (to the
base frame, re-levelled, voxelised), then stage 1's heatmap; its K highest local maxima (3 x 3
cells; each at its cell centre plus offset) with their 3 x 3 softmax mass; which of them lies
within 2 cm of the labelled position (its rank, or none); and stage 2 run at each peak (its
confidence there), to say whether choosing the peak as ``run_nets(peaks=K)`` does
(sqrt(peak confidence) x stage-2 confidence; here every peak is checked, without the runtime's
``PEAK_FLOOR``) finds the object where the highest peak does not.

    .venv/bin/python bench/stage1_peaks.py RUN DATA [DATA ...] --k 3 --out out/bench/peaks.json

Reports the shares by rank, the "re-ranked" share, and the confidences of each kind of peak.
``--latency``: also the median ``Estimator.predict`` time (and its crop + stage-2 part) on the
same frames with ``stage1_peaks`` 1 and K, the two interleaved, twice over (default backend).
It measures what ``Estimator(stage1_peaks=K)`` relies on: that stage 2 is sure on the object
and unsure elsewhere.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import torch

NEAR_M = 0.02  # a peak within this of the labelled position found the object


def analyse(run: Path, datas: list[Path], split: str, k: int) -> dict[str, Any]:
    from posevox.data import Dataset
    from posevox.runtime import Estimator
    from posevox.runtime.level import level_box
    from posevox.runtime.pipeline import run_nets, to_base

    est = Estimator.load(run, backend="torch")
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
                xy_t, mass_t = est.net1.decode_peaks(est.net1(torch.from_numpy(grid)), k)
            xy, mass = xy_t[0].double().numpy(), mass_t[0].double().numpy()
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
            near = [j for j in range(len(xy)) if d[j] <= NEAR_M]
            score = np.sqrt(mass) * res.conf2  # what run_nets(peaks=k) chooses by
            rows.append({
                "data": str(data), "index": int(i), "masses": mass.tolist(),
                "dist_m": d.tolist(), "conf2": res.conf2.tolist(),
                "rank_found": near[0] if near else None, "reranked": int(np.argmax(score)),
            })
    n = len(rows)
    by_rank = {str(r): sum(1 for x in rows if x["rank_found"] == r) / n for r in range(k)}
    by_rank["none"] = sum(1 for x in rows if x["rank_found"] is None) / n
    rerank_ok = sum(1 for x in rows if x["dist_m"][x["reranked"]] <= NEAR_M) / n

    def conf_of(sel: str) -> list[float]:
        out = []
        for x in rows:
            for j, dj in enumerate(x["dist_m"]):
                if (sel == "object") == (dj <= NEAR_M):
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


def latency(run: Path, datas: list[Path], k: int, reps: int = 2) -> dict[str, Any]:
    """Median predict times (ms) with 1 and ``k`` stage-1 peaks on the frames of ``datas``."""
    import time

    from posevox.data import Dataset
    from posevox.runtime import Estimator

    ests = {n: Estimator.load(run, stage1_peaks=n) for n in (1, k)}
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("data", type=Path, nargs="+")
    ap.add_argument("--split", default="test")
    ap.add_argument("--k", type=int, default=3, help="peaks per sample")
    ap.add_argument("--out", type=Path, default=Path("out/bench/stage1_peaks.json"))
    ap.add_argument("--latency", action="store_true",
                    help="also time the chain with 1 and K peaks on the same frames")
    args = ap.parse_args()
    from posevox.errors import PoseVoxError

    try:
        r = analyse(args.run, args.data, args.split, args.k)
        if args.latency:
            r["latency"] = latency(args.run, args.data, args.k)
    except PoseVoxError as e:  # a run or dataset folder that cannot be read: one line
        raise SystemExit(f"stage1_peaks: {e}") from None
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_suffix(".tmp")
    tmp.write_text(json.dumps(r, indent=1))
    tmp.replace(args.out)
    summary = {k: v for k, v in r.items() if k != "per_sample"}
    json.dump(summary, sys.stdout, indent=1)
    print()


if __name__ == "__main__":
    main()
