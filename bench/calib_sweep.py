"""Benchmark (issue 7): a run's answers when the calibration is slightly wrong.

Each test cloud of a dataset is predicted with its ``T_c2b`` perturbed as a slightly wrong
calibration would be: the base frame raised or lowered against the bench, or tilted about the
workspace centre (``T_c2b' = E @ T_c2b``, ``E`` laying the bench z = 0 on a plane ``dz_m`` high
under the workspace centre, its normal tilted by ``tilt_deg`` towards ``azimuth_deg``; the label
is the object's point on the bench and its axis, moved by ``E``: the answer the run should give
in the frame it is handed). Every perturbation is run with re-levelling off and on
(:mod:`posevox.runtime.level`) where the installed posevox has it.

Issue 29 added turns of the base frame about its own x and y axes at its origin
(:data:`ORIGIN_CASES`, up to 8 degrees, and 12 beyond the correctable range: refused with the
reason, column ``refused``).

Issue 7 measured the demo run on 40 test clouds: 100 % within 1 cm and 5 deg unperturbed, 82 %
with the base 1 cm low, 70 % tilted 2 deg, 10 % tilted 4 deg (up to 9.2 cm off, at confidence
0.27). The default sweep reproduces those cases and adds others.

    .venv/bin/python bench/calib_sweep.py RUN DATA --n 40 --out out/bench/calib_sweep.json

The JSON has, for each case and levelling: n, e_x / e_y (cm), yaw error (deg), within 1 cm and
5 deg, the worst error, the confidence of the answers more than 2 cm off (and how many were above
the run's threshold), the correction re-levelling found (mean dz, tilt) and the median time of
the level stage and of the whole call (ms).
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

# (name, dz_m, tilt_deg, azimuth_deg): the base frame's error against the bench
CASES: tuple[tuple[str, float, float, float], ...] = (
    ("none", 0.0, 0.0, 0.0),
    ("base 1 cm low", 0.01, 0.0, 0.0),
    ("base 1 cm high", -0.01, 0.0, 0.0),
    ("base 2 cm low", 0.02, 0.0, 0.0),
    ("tilted 1 deg (about x)", 0.0, 1.0, 90.0),
    ("tilted 2 deg (about x)", 0.0, 2.0, 90.0),
    ("tilted 4 deg (about x)", 0.0, 4.0, 90.0),
    ("tilted 2 deg (about y)", 0.0, 2.0, 0.0),
    ("tilted 4 deg (about y)", 0.0, 4.0, 0.0),
    ("1 cm low and tilted 3 deg", 0.01, 3.0, 45.0),
    # issue 16: a camera mount measured by hand, up to the re-levelling's bound
    ("base 2 cm high", -0.02, 0.0, 0.0),
    ("tilted 6 deg (about y)", 0.0, 6.0, 0.0),
    ("tilted 8 deg (about x)", 0.0, 8.0, 90.0),
    ("tilted 8 deg (about y)", 0.0, 8.0, 180.0),
    ("2 cm low and tilted 6 deg", 0.02, 6.0, 225.0),
)

# issue 29: T_c2b' = R @ T_c2b with R turned about the base frame's x or y axis at its origin
# (the workspace's corner, 0.5 m from its centre along x): the bench under the centre lies
# 0.5 tan(a) off (y) or 0.25 tan(a) (x) besides the tilt. (name, angle about y, angle about x)
ORIGIN_CASES: tuple[tuple[str, float, float], ...] = (
    ("turned 4 deg about y at the origin", 4.0, 0.0),
    ("turned 6 deg about y at the origin", 6.0, 0.0),
    ("turned -6 deg about y at the origin", -6.0, 0.0),
    ("turned 8 deg about y at the origin", 8.0, 0.0),
    ("turned -8 deg about y at the origin", -8.0, 0.0),
    ("turned 8 deg about x at the origin", 0.0, 8.0),
    ("turned -8 deg about x at the origin", 0.0, -8.0),
    ("turned 12 deg about y at the origin", 12.0, 0.0),
)

REFUSED = "T_c2b looks wrong"
"""The start of the reason of a frame whose bench says the calibration is plainly wrong."""


def turned_at_origin(about_y_deg: float, about_x_deg: float) -> np.ndarray:
    """(4, 4) ``E = R_y R_x``: the base frame turned about its own y and x axes at its origin
    (``T_c2b' = E @ T_c2b``, the truth re-expressed as ``E @ T_o2b``)."""
    b, a = math.radians(about_y_deg), math.radians(about_x_deg)
    Ry = np.array([[math.cos(b), 0.0, math.sin(b)], [0.0, 1.0, 0.0],
                   [-math.sin(b), 0.0, math.cos(b)]])
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, math.cos(a), -math.sin(a)],
                   [0.0, math.sin(a), math.cos(a)]])
    E = np.eye(4)
    E[:3, :3] = Ry @ Rx
    return E


def perturbation(dz_m: float, tilt_deg: float, azimuth_deg: float,
                 centre_xy_m: tuple[float, float]) -> np.ndarray:
    """(4, 4) ``E``: true base frame -> the wrongly calibrated one, in which the bench lies
    ``dz_m`` high under ``centre_xy_m`` and tilted by ``tilt_deg``, its normal leaning towards
    ``azimuth_deg`` (so the bench rises towards the opposite side).

    NumPy only (the smallest rotation taking +z to the normal, about the bench point under the
    centre; ``posevox.frames.T_plane_to_xy`` inverted), so that the sweep also runs on a posevox
    from before that function existed.
    """
    t, a = math.radians(tilt_deg), math.radians(azimuth_deg)
    n = np.array([math.sin(t) * math.cos(a), math.sin(t) * math.sin(a), math.cos(t)])
    v = np.cross([0.0, 0.0, 1.0], n)
    K = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    R = np.eye(3) + K + K @ K / (1.0 + n[2])
    c = np.array([centre_xy_m[0], centre_xy_m[1], 0.0])
    E = np.eye(4)
    E[:3, :3] = R
    E[:3, 3] = c - R @ c + [0.0, 0.0, dz_m]
    return E


def moved_label(E: np.ndarray, x_m: float, y_m: float, yaw_deg: float
                ) -> tuple[float, float, float]:
    """The label in the perturbed frame: the object's point on the bench and its x axis moved
    by ``E`` (the axis projected back on the xy plane)."""
    p = E[:3, :3] @ np.array([x_m, y_m, 0.0]) + E[:3, 3]
    a = math.radians(yaw_deg)
    u = E[:3, :3] @ np.array([math.cos(a), math.sin(a), 0.0])
    return float(p[0]), float(p[1]), math.degrees(math.atan2(u[1], u[0])) % 360.0


def _load(run: Path, level: bool | None, options: dict[str, Any] | None = None) -> Any:
    """The Estimator with levelling on / off (None: the run's default) and ``options`` (other
    LevelConfig fields)."""
    from posevox.runtime import Estimator

    est = Estimator.load(run)
    if level is None:
        return est
    # the run's re-levelling as the runtime applies it (its correctable range), switched
    return est.with_options(level=replace(est.level, enabled=level, **(options or {})))


def sweep(run: str | Path, data: str | Path, *, split: str = "test", n: int = 40,
          cases: tuple[tuple[str, float, float, float], ...] = CASES,
          origin_cases: tuple[tuple[str, float, float], ...] = ORIGIN_CASES,
          levels: tuple[bool, ...] = (False, True), progress: bool = False,
          level_options: dict[str, Any] | None = None) -> dict[str, Any]:
    """Run the sweep; returns the JSON-ready result (see the module doc)."""
    from posevox.data import Dataset
    from posevox.frames import angle_diff_deg

    ds = Dataset.open(data)
    idx = [int(i) for i in ds.split_indices(split, seed=0) if ds.samples[int(i)].present][:n]
    if not idx:
        raise SystemExit(f"{data}: no {split} samples with the object")
    clouds = [ds.load_cloud(i).points for i in idx]
    T0 = np.asarray(ds.info.T_c2b, np.float64)
    out: dict[str, Any] = {"run": str(Path(run).resolve()), "data": str(Path(data).resolve()),
                           "split": split, "n": len(idx), "cases": []}
    for level in levels:
        est = _load(Path(run), level, level_options if level else None)
        ws = est.workspace
        centre = (0.5 * (ws.min_m[0] + ws.max_m[0]), 0.5 * (ws.min_m[1] + ws.max_m[1]))
        est.predict(clouds[0], T0)  # warm-up (numba, first-call allocations)
        todo = [(name, dz, tilt, az, perturbation(dz, tilt, az, centre))
                for name, dz, tilt, az in cases]
        todo += [(name, 0.0, math.hypot(ay, ax), math.nan, turned_at_origin(ay, ax))
                 for name, ay, ax in origin_cases]
        for name, dz, tilt, az, E in todo:
            T = E @ T0
            e_xy, e_yaw, conf, ms, ms_level, corr, refused = [], [], [], [], [], [], []
            for i, P in zip(idx, clouds):
                s = ds.samples[i]
                x, y, yaw = moved_label(E, s.x_m, s.y_m, s.yaw_deg)
                t0 = time.perf_counter()
                p = est.predict(P, T)
                ms.append((time.perf_counter() - t0) * 1e3)
                ms_level.append(p.ms.get("level", math.nan))
                lv = getattr(p, "level", None)
                if lv is not None and lv.applied:
                    corr.append((lv.dz_m, lv.tilt_deg))
                if math.isnan(p.x_m):
                    e_xy.append((math.inf, math.inf))
                    e_yaw.append(180.0)
                else:
                    e_xy.append((abs(p.x_m - x) * 100, abs(p.y_m - y) * 100))
                    e_yaw.append(float(abs(angle_diff_deg(p.yaw_deg, yaw))))
                conf.append(p.confidence)
                refused.append(p.reason.startswith(REFUSED))
            exy = np.array(e_xy)
            eyaw = np.array(e_yaw)
            c = np.array(conf)
            dist = np.hypot(exy[:, 0], exy[:, 1])
            ok = (dist <= 1.0) & (eyaw <= 5.0)
            wrong = dist > 2.0
            fin = np.isfinite(dist)
            row = {
                "case": name, "dz_m": dz, "tilt_deg": tilt, "azimuth_deg": az,
                "level": level, "n": len(idx),
                "e_x_cm": float(exy[fin, 0].mean()) if fin.any() else None,
                "e_y_cm": float(exy[fin, 1].mean()) if fin.any() else None,
                "yaw_err_deg": float(eyaw.mean()),
                "within_1cm_5deg": float(ok.mean()),
                "refused_calibration": int(np.sum(refused)),
                "within_or_refused": float((ok | np.asarray(refused, bool)).mean()),
                "max_err_cm": float(dist[fin].max()) if fin.any() else None,
                "n_no_answer": int((~fin).sum()),
                "n_wrong_2cm": int(wrong.sum()),
                "confidence_wrong_2cm_max": float(c[wrong].max()) if wrong.any() else None,
                "n_wrong_2cm_above_threshold": int((c[wrong] >= est.threshold).sum()),
                "threshold": est.threshold,
                "mean_confidence": float(c.mean()),
                "ms_median": float(np.median(ms)),
                "level_ms_median": float(np.nanmedian(ms_level)) if np.isfinite(
                    ms_level).any() else None,
                "level_applied": len(corr),
                "level_dz_m_mean": float(np.mean([a for a, _ in corr])) if corr else None,
                "level_tilt_deg_mean": float(np.mean([b for _, b in corr])) if corr else None,
            }
            out["cases"].append(row)
            if progress:
                print(f"  level {'on ' if level else 'off'} {name:<28} within "
                      f"{100 * row['within_1cm_5deg']:5.1f} %  max "
                      f"{row['max_err_cm'] or 0:6.2f} cm", file=sys.stderr, flush=True)
    return out


def table(res: dict[str, Any]) -> str:
    """A terminal table of a sweep."""
    head = (f"{'case':<28}{'level':>6}{'e_x cm':>8}{'e_y cm':>8}{'yaw':>7}{'<=1cm5d':>9}"
            f"{'max cm':>8}{'>2cm':>6}{'conf>2cm':>9}{'dz mm':>7}{'tilt':>6}{'ms':>7}"
            f"{'refused':>8}")
    lines = [f"{res['run']} on {res['data']} ({res['split']}, n = {res['n']})", head,
             "-" * len(head)]
    for r in res["cases"]:
        def f(v: Any, fmt: str) -> str:
            return format(v, fmt) if v is not None else "-".rjust(int(fmt.split(".")[0]))
        dz = None if r["level_dz_m_mean"] is None else r["level_dz_m_mean"] * 1e3
        lines.append(
            f"{r['case']:<28}{'on' if r['level'] else 'off':>6}{f(r['e_x_cm'], '8.2f')}"
            f"{f(r['e_y_cm'], '8.2f')}{r['yaw_err_deg']:7.1f}{100 * r['within_1cm_5deg']:8.1f}%"
            f"{f(r['max_err_cm'], '8.2f')}{r['n_wrong_2cm']:6d}"
            f"{f(r['confidence_wrong_2cm_max'], '9.2f')}{f(dz, '7.1f')}"
            f"{f(r['level_tilt_deg_mean'], '6.2f')}{r['ms_median']:7.1f}"
            f"{r.get('refused_calibration', 0):8d}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run")
    ap.add_argument("data")
    ap.add_argument("--split", default="test")
    ap.add_argument("--n", type=int, default=40, help="test clouds (the first n of the split)")
    ap.add_argument("--level", choices=("both", "off", "on"), default="both")
    ap.add_argument("--level-options", type=json.loads, default=None, metavar="JSON",
                    help='other re-levelling settings, e.g. \'{"widen": false, "max_tilt_deg": 8}\''
                         " (the settings before issue 16)")
    ap.add_argument("--out", type=Path, default=None, help="JSON file (else stdout only)")
    args = ap.parse_args(argv)
    levels = {"both": (False, True), "off": (False,), "on": (True,)}[args.level]
    import posevox

    res = sweep(args.run, args.data, split=args.split, n=args.n, levels=levels, progress=True,
                level_options=args.level_options)
    res["level_options"] = args.level_options
    res["command"] = " ".join(["bench/calib_sweep.py", *(argv or sys.argv[1:])])
    res["posevox"] = str(Path(posevox.__file__).resolve().parent)
    print(table(res))
    text = json.dumps(res, indent=1)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        tmp = args.out.with_suffix(".tmp")
        tmp.write_text(text)
        tmp.replace(args.out)
        print(f"JSON: {args.out}")
    else:
        print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
