"""How good are the labels ``posevox label --register MESH`` makes without MoCap (issue 16)?

The scan is registered onto clouds whose pose is known, and each kept label is put against
the truth; the clouds it drops are counted by reason. Two sources:

* ``real``: frames with ground truth (``scene.ply`` + ``calib.yaml`` + ``gt_<object>.json``,
  e.g. ``../shared/real/ycbv_dev`` or what ``bench/real_frames.py import-npz`` made of the
  RealSense captures), the object's scan from ``--scans``;
* ``lab``: the samples of a labelled ``posevox-dataset/1`` folder (``posevox generate`` or
  ``bench/zoo.py``'s sets; its MoCap-style labels are the truth), the scan from ``--mesh``
  or the dataset's own object when that is a mesh file.

A kept label is *right* within 1 cm and 5 deg (yaw modulo the object's symmetry), *wrong*
beyond 2 cm or 10 deg; the registration is worth using only where wrong kept labels are rare.

    .venv/bin/python bench/register_labels.py real --frames ../shared/real/ycbv_dev \\
        --out out/bench/register_real.json
    .venv/bin/python bench/register_labels.py lab DATA --n 40 --out out/bench/register_lab.json

prints a table and writes one JSON object (``--out``) with every cloud's row.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from posevox._io import atomic_write_json
from posevox.errors import PoseVoxError
from posevox.frames import angle_diff_deg, yaw_deg_from_T

sys.path.insert(0, str(Path(__file__).resolve().parent))
import real_frames as rf

RIGHT_CM, RIGHT_DEG, WRONG_CM, WRONG_DEG = 1.0, 5.0, 2.0, 10.0


def row(reg: Any, truth: tuple[float, float, float], period_deg: float, name: str,
        seconds: float) -> dict[str, Any]:
    """One cloud's result: the registration's decision and, where it fitted, its error."""
    out: dict[str, Any] = {"cloud": name, "seconds": round(seconds, 2), **reg.to_json()}
    if np.isfinite(reg.T_o2b).all():
        e = float(np.hypot(reg.T_o2b[0, 3] - truth[0], reg.T_o2b[1, 3] - truth[1])) * 100
        d = abs(float(angle_diff_deg(yaw_deg_from_T(reg.T_o2b), truth[2], period_deg)))
        out.update(e_xy_cm=round(e, 3), e_yaw_deg=round(d, 2),
                   right=bool(e <= RIGHT_CM and d <= RIGHT_DEG),
                   wrong=bool(e > WRONG_CM or d > WRONG_DEG))
    return out


def summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Kept share, the kept labels' errors, wrong kept labels and the drops by reason."""
    kept = [r for r in rows if r["kept"]]
    drops: dict[str, int] = {}
    for r in rows:
        if not r["kept"]:
            drops[r["reason"]] = drops.get(r["reason"], 0) + 1

    def med(key: str) -> float | None:
        v = [r[key] for r in kept if key in r]
        return round(float(np.median(v)), 3) if v else None

    return {"n": len(rows), "kept": len(kept),
            "kept_right": sum(bool(r.get("right")) for r in kept),
            "kept_wrong": sum(bool(r.get("wrong")) for r in kept),
            "e_xy_cm_median": med("e_xy_cm"), "e_yaw_deg_median": med("e_yaw_deg"),
            "dropped": drops,
            "dropped_would_be_right": sum(bool(r.get("right")) for r in rows if not r["kept"]),
            "seconds_median": round(float(np.median([r["seconds"] for r in rows])), 2)}


def real(frames: Path, scans: Path, cfg: Any) -> list[dict[str, Any]]:
    """Every frame's object registered onto the whole real frame."""
    from posevox.lab.objects import load_mesh
    from posevox.scanlabel.register import ScanModel, register_cloud
    from posevox.sensing.files import read_cloud

    rows = []
    for fr in rf.find_frames(frames):
        model = ScanModel(load_mesh(rf.scan_path(scans, fr.obj)), cfg.model_points)
        order = max(1, round(360.0 / fr.yaw_period_deg))
        t0 = time.perf_counter()
        reg = register_cloud(read_cloud(fr.folder / "scene.ply").points, fr.T_c2b, model,
                             replace(cfg, symmetry_order=order), fr.intrinsics)
        rows.append({"object": fr.obj, **row(reg, fr.gt, fr.yaw_period_deg, fr.folder.name,
                                             time.perf_counter() - t0)})
        _print_row(rows[-1])
    return rows


def lab(data: Path, mesh: Path | None, n: int, order: int, cfg: Any) -> list[dict[str, Any]]:
    """The first ``n`` test samples of a labelled dataset (all of them if it has no split)."""
    from posevox.data import Dataset
    from posevox.lab.objects import load_mesh
    from posevox.scanlabel.register import ScanModel, register_cloud

    ds = Dataset.open(data)
    mesh = mesh or Path(ds.info.object)
    if not mesh.is_file():
        raise SystemExit(f"{data}: its object {ds.info.object!r} is not a mesh file; "
                         "name the scan with --mesh")
    model = ScanModel(load_mesh(mesh), cfg.model_points)
    order_ = ds.split_indices("test") if ds.has_split_column() else np.arange(len(ds))
    present = ds.present()
    idx = [int(i) for i in order_ if present[int(i)]][:n]
    labels = ds.labels()
    rows = []
    for i in idx:
        t0 = time.perf_counter()
        reg = register_cloud(ds.load_cloud(i).points, ds.info.T_c2b, model,
                             replace(cfg, symmetry_order=order), ds.info.intrinsics)
        x, y, yaw = (float(v) for v in labels[i])
        rows.append(row(reg, (x, y, yaw), 360.0 / order, f"sample {i}",
                        time.perf_counter() - t0))
        _print_row(rows[-1])
    return rows


def _print_row(r: dict[str, Any]) -> None:
    err = f"{r['e_xy_cm']:.2f} cm {r['e_yaw_deg']:.1f} deg" if "e_xy_cm" in r else "no fit"
    what = "kept" if r["kept"] else f"dropped ({r['reason']})"
    print(f"  {r['cloud']:28s} {what:22s} {err:18s} score {r['score']:.2f} "
          f"margin {r['margin']:.2f} ({r['seconds']:.1f} s)", flush=True)


def main(argv: list[str] | None = None) -> int:
    from posevox.scanlabel.register import RegisterConfig

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("real", help="frames with ground truth")
    r.add_argument("--frames", type=Path, default=rf.FRAMES)
    r.add_argument("--scans", type=Path, default=rf.SCANS)
    la = sub.add_parser("lab", help="a labelled dataset")
    la.add_argument("data", type=Path)
    la.add_argument("--mesh", type=Path, default=None)
    la.add_argument("--n", type=int, default=40)
    la.add_argument("--order", type=int, default=1, help="the object's yaw symmetry order")
    for p in (r, la):
        p.add_argument("--config", default="{}", help="RegisterConfig fields as JSON")
        p.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    try:
        cfg = RegisterConfig(**json.loads(args.config))
        rows = real(args.frames, args.scans, cfg) if args.cmd == "real" else \
            lab(args.data, args.mesh, args.n, args.order, cfg)
    except PoseVoxError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    s = summary(rows)
    print(json.dumps(s))
    if args.out is not None:
        atomic_write_json(args.out, {"summary": s, "config": json.loads(args.config),
                                     "rows": rows, "commit": rf._commit()})
    return 0


if __name__ == "__main__":
    sys.exit(main())
