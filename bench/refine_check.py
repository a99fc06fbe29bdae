"""Does ``--refine`` ever make a pose worse? The refinement against the networks alone, on the
same test samples, and why it moves where it moves (issue 18).

Cases (each a run and a dataset's test split):

* ``--case NAME RUN DATA``: any run and dataset, e.g. the zoo's lab sets;
* ``--other pitcher mug``: another renderer's views (``bench/other_renderer.py``, a D435-like
  stereo camera; the pitcher in its own cell, viewpoint ``high`` of ``bench/few_shot.py``, the
  mug at the real captures' pose): per object a pool of 600 labelled views (450 train, 150 val)
  and 200 held-out test views, and the run trained on the pool alone (``few_shot.py``'s
  ``real`` variant at K = 600), all cached under ``--work``.

For every case and test sample the networks' pose and the refined pose under each gate
(``--gates``: ``same``, the fit's own points as before issue 18; ``holdout``, points the fit did
not use), and the diagnostics that tell the causes apart:

* ``from_truth``: ICP started at the true pose: where the reference and the crop's points pull
  a perfect start (the reference's bias, fused from noisy training views, is this move);
* ``dense``: ICP on up to 4x the points (is the crop too sparse?);
* per gate, the share of kept refinements that are worse than the networks' pose in truth.

    nice -n 10 .venv/bin/python bench/refine_check.py --work /work/cache/speed/refine \\
        --other pitcher mug --case watering_pot /work/cache/zoo/watering_pot_run \\
        /work/cache/zoo/watering_pot_data --out /work/cache/speed/refine/refine_check.json

Prints a table and writes JSON (``--out``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

SIZES = {"pool": 600, "test": 200}


def _log(msg: str) -> None:
    print(f"[refine_check {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def other_case(work: Path, key: str) -> tuple[Path, Path]:
    """The other renderer's pool and test set of a YCB object (``few_shot.py``'s key: pitcher,
    mug, drill, mustard) at its viewpoint there (the pitcher's ``high``, the others' the real
    captures') and the run trained on the pool alone (built once under ``work``, as
    ``few_shot.py`` builds them)."""
    import few_shot as fs
    import other_renderer as orr

    fs.KEEP["on"] = True  # a finished run is reused whatever code trained it
    vp_name = fs.OBJECT_VIEWPOINT.get(key, "captures")
    T_c2b, vp = fs.viewpoint(vp_name)
    r_m = float(vp["max_range_m"])
    scan = orr.load_scan(fs.YCB / f"{fs.OBJECTS[key]}.ply")
    w = fs.object_folder(work, key, vp_name)
    pool = fs.real_dataset(w / "real_pool", scan, T_c2b, SIZES["pool"], seed=200,
                           split="train", max_range_m=r_m)
    test = fs.real_dataset(w / "real_test", scan, T_c2b, SIZES["test"], seed=300,
                           split="test", max_range_m=r_m)
    run = fs.k_shot_run(w, "real", SIZES["pool"], {"real_pool": pool}, Path("."))
    return run, test


GATES = {"none": None, "same": {"holdout": False, "max_points": 400},
         "holdout": {"holdout": True, "max_points": 400},
         "holdout_z2": {"holdout": True, "holdout_z": 2.0, "max_points": 400},
         "holdout_800": {"holdout": True, "max_points": 800}}


def _err(pose: tuple[float, float, float], truth: tuple[float, float, float]
         ) -> tuple[float, float, float]:
    """|e_x|, |e_y| (cm) and the yaw error (degrees) of a pose against the truth."""
    dyaw = abs((pose[2] - truth[2] + 180.0) % 360.0 - 180.0)
    return abs(pose[0] - truth[0]) * 100, abs(pose[1] - truth[1]) * 100, dyaw


def case_samples(run: Path, data: Path, n: int | None) -> list[dict[str, Any]]:
    """Per test sample: the networks' pose, each gate's refined pose, ICP from the truth and
    ICP on 4x the points, all in the levelled base frame where the refinement works, with the
    truth taken there too."""
    from posevox.data import Dataset
    from posevox.runtime import Estimator, InferenceConfig
    from posevox.runtime.level import level_box
    from posevox.runtime.pipeline import to_base
    from posevox.runtime.refine import RefineConfig, Refiner

    ds = Dataset.open(data)
    test = [int(i) for i in ds.split_indices("test")][:n]
    labels = ds.labels()
    est = Estimator.load(run, InferenceConfig(refine=True))
    assert est.refiner is not None
    plain = est.with_options(refine=False)
    base = RefineConfig()
    refiners = {g: Refiner(est.refiner.reference, replace(base, **kw), est.refiner.camera_b)
                for g, kw in GATES.items() if kw is not None}
    dense = Refiner(est.refiner.reference, replace(base, max_points=4 * base.max_points,
                                                   holdout=False), est.refiner.camera_b)
    T = ds.info.T_c2b
    out = []
    for i in test:
        P = ds.load_cloud(i).points
        Pb, corr = est.level_frame(to_base(P, T, *level_box(est.workspace, est.level)))
        cam = corr.T[:3, :3] @ T[:3, 3] + corr.T[:3, 3]
        p = plain.predict_base([Pb], camera_b=cam)[0]
        if not p.found:
            continue
        truth = corr.from_base(*(float(v) for v in labels[i][:3]))
        net = (p.x_m, p.y_m, p.yaw_deg)
        row: dict[str, Any] = {"sample": i, "truth": truth, "none": net,
                               "confidence": p.confidence}
        for g, r in refiners.items():
            t0 = time.thread_time()
            res = r.refine(Pb, *net, cam)
            row[f"{g}_cpu_ms"] = (time.thread_time() - t0) * 1e3
            row[g] = (res.x_m, res.y_m, res.yaw_deg)
            row[f"{g}_refined"] = res.refined
            row[f"{g}_note"] = res.note
        ft = refiners["same"]
        fr = replace(ft.cfg, max_shift_m=1.0, max_turn_deg=180.0)
        res = Refiner(ft.reference, fr, ft.camera_b).refine(Pb, *truth, cam)
        assert res.icp is not None or not res.refined
        row["from_truth"] = (res.icp.x_m, res.icp.y_m, res.icp.yaw_deg) if res.icp else truth
        d = dense.refine(Pb, *net, cam)
        row["dense"] = (d.x_m, d.y_m, d.yaw_deg)
        out.append(row)
    return out


def summarise(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Per variant: mean |e_x|, |e_y| (cm), mean and median yaw error (degrees), the share
    refined and the share of refined samples worse than the networks' pose in truth (the
    distance in x, y plus the yaw error at the object's scale, 5 cm a radian)."""
    truth = [r["truth"] for r in rows]
    out: dict[str, Any] = {"n": len(rows)}
    net_err = [_err(r["none"], t) for r, t in zip(rows, truth)]
    for v in ("none", *[g for g in GATES if g != "none"], "from_truth", "dense"):
        e = np.asarray([_err(r[v], t) for r, t in zip(rows, truth)])
        s: dict[str, Any] = {"e_x_cm": round(float(e[:, 0].mean()), 4),
                             "e_y_cm": round(float(e[:, 1].mean()), 4),
                             "yaw_err_deg": round(float(e[:, 2].mean()), 3),
                             "yaw_err_median_deg": round(float(np.median(e[:, 2])), 3)}
        if f"{v}_refined" in rows[0]:
            kept = np.asarray([r[f"{v}_refined"] for r in rows])
            score = lambda a: math.hypot(a[0], a[1]) + 5.0 * math.radians(a[2])  # noqa: E731
            worse = np.asarray([score(a) > score(b) for a, b in zip(e, net_err)])
            s["refined_share"] = round(float(kept.mean()), 3)
            s["cpu_ms_median"] = round(float(np.median([r[f"{v}_cpu_ms"] for r in rows])), 2)
            s["worse_share_of_refined"] = round(float(worse[kept].mean()) if kept.any() else 0.0, 3)
        out[v] = s
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--work", type=Path, default=Path("out/bench/refine_check_work"))
    ap.add_argument("--other", nargs="+", default=[], metavar="OBJECT",
                    help="the other renderer's cases: pitcher, mug, drill, mustard")
    ap.add_argument("--case", nargs=3, action="append", default=[], metavar=("NAME", "RUN", "DATA"))
    ap.add_argument("--build-only", action="store_true", help="build the data and runs, stop")
    ap.add_argument("--n", type=int, default=None, help="the first N test samples (all)")
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    cases: list[tuple[str, Path, Path]] = [(n, Path(r), Path(d)) for n, r, d in args.case]
    for key in args.other:
        run, test = other_case(args.work, key)
        cases.append((f"{key}_other_renderer", run, test))
    if args.build_only:
        print(json.dumps({"cases": [[n, str(r), str(d)] for n, r, d in cases]}, indent=1))
        return
    report: dict[str, Any] = {"cases": {}}
    for name, run, data in cases:
        _log(f"{name}: {run} on {data}")
        rows = case_samples(run, data, args.n)
        report["cases"][name] = {"run": str(run), "data": str(data), "summary": summarise(rows),
                                 "samples": rows}
        print(name, json.dumps(report["cases"][name]["summary"], indent=1))
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(report, indent=1) + "\n")


if __name__ == "__main__":
    main()
