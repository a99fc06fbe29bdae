"""Benchmark (issue 29): can a run's confidence be trusted on real frames as on simulated ones?

For each case (one object in one scene) of a folder of real frames with ground truth
(``bench/real_frames.py``'s layout: ``../shared/real/ycbv_dev``, or the RealSense captures
``bench/real_frames.py import-npz`` makes) and each of the named runs of that case in a
``bench/real_frames.py`` work folder (``WORK/runs/NAME/CASE``: a run, or an ensemble), every
real frame and the first ``--lab-n`` samples of the case's lab test split are answered through
the run-time call, refined (``predict --refine``), and each answer is scored:

* real frames: *right* within 1 cm and 10 deg (yaw modulo the object's symmetry), *wrong* more
  than 2 cm or 20 deg off; the lab: right within 1 cm and 5 deg, wrong otherwise;
* *before*: trusted on the networks' confidence alone (``Prediction.nets_confidence``, what
  ``predict`` trusted until issue 29); *after*: on the confidence (the larger of the networks'
  and the shape's part, :mod:`posevox.runtime.verify`), with which part decided.

A run without a shape trust gets one first (``posevox trust``, on its validation split; the
run folder's ``stats.json`` is rewritten, nothing else). The report holds every answer (errors,
confidence and its parts, the evidence) and, per (source, run), the reliability: answers,
right, wrong, and before and after: trusted, trusted right, trusted wrong, declined right, the
share right among the trusted. ``table`` prints the per-frame and summary tables of reports::

    python bench/trust.py eval --work W --runs robust robust_seed1 robust_ens0+1 \\
        [--frames DIR] [--cases C ...] [--lab-n 100] --out W/trust.json
    python bench/trust.py table W/trust.json [R/trust.json ...]

``--frames`` (default ``../shared/real/ycbv_dev``) as ``bench/real_frames.py``'s.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import real_frames as rf

LAB_RIGHT = (1.0, 5.0)  # cm, deg: the lab's "right", as training judges
REAL_RIGHT = (1.0, 10.0)  # cm, deg: a real answer a grasp can use (issue 29's target)
WRONG = (2.0, 20.0)  # cm, deg: an answer that must never be trusted


def _log(msg: str) -> None:
    print(f"[trust {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def _row(pred: Any, truth: tuple[float, float, float], period: float,
         right: tuple[float, float]) -> dict[str, Any]:
    """One answer against the truth: errors, right / wrong, trusted before and after."""
    thr = float(pred.threshold)
    out: dict[str, Any] = {
        "confidence": round(float(pred.confidence), 4), "threshold": round(thr, 4),
        "nets": round(float(pred.nets_confidence), 4) if math.isfinite(pred.nets_confidence)
        else round(float(pred.confidence), 4),
        "shape": None if not math.isfinite(pred.shape_confidence)
        else round(float(pred.shape_confidence), 4),
        "decided_by": pred.decided_by, "reason": pred.reason,
        "evidence": None if pred.evidence is None else pred.evidence.to_json(),
    }
    out["trusted_after"] = bool(pred.ok)
    out["trusted_before"] = bool(pred.found and out["nets"] >= thr)
    if not pred.found:
        return {**out, "err_xy_cm": None, "err_yaw_deg": None, "right": False, "wrong": True}
    e_xy = 100.0 * math.hypot(pred.x_m - truth[0], pred.y_m - truth[1])
    d = (pred.yaw_deg - truth[2] + period / 2) % period - period / 2
    e_yaw = abs(d)
    return {**out, "err_xy_cm": round(e_xy, 3), "err_yaw_deg": round(e_yaw, 2),
            "right": bool(e_xy <= right[0] and e_yaw <= right[1]),
            "wrong": bool(e_xy > WRONG[0] or e_yaw > WRONG[1])}


def ensure_trust(run: Path) -> dict[str, Any]:
    """The run's shape trust, fitted first where it has none (``posevox trust``); {} where it
    cannot have one (no reference cloud, no right or no wrong pose on validation: said)."""
    from posevox.errors import PoseVoxError
    from posevox.runs import RunFolder
    from posevox.training.trust import trust_run

    stats = RunFolder.open(run).stats
    if "trust" in stats:
        return dict(stats["trust"])
    _log(f"{run}: fitting its shape trust on its validation split")
    try:
        return trust_run(run)
    except PoseVoxError as err:
        _log(f"{run}: no shape trust ({err}): its answers are trusted on the nets alone")
        return {}


def eval_case(work: Path, name: str, case: str, frames: list[Any], lab_n: int,
              backend: str = "torch") -> list[dict[str, Any]]:
    """Every real frame of a case and ``lab_n`` samples of its lab test split through one run
    (refined): a row each."""
    from posevox.data import Dataset
    from posevox.runtime import Estimator
    from posevox.runtime.config import InferenceConfig
    from posevox.sensing.files import read_cloud

    run = work / "runs" / name / case
    if not (run / "stats.json").exists():
        _log(f"{run}: no such run, skipped")
        return []
    trust = ensure_trust(run)
    est = Estimator.load(run, InferenceConfig(backend=backend, refine=True))
    rows: list[dict[str, Any]] = []
    for f in frames:
        P = read_cloud(f.folder / "scene.ply").points
        r = _row(est.predict(P, f.T_c2b), f.gt, f.yaw_period_deg, REAL_RIGHT)
        rows.append({"source": "real", "case": case, "run": name, "item": f.name, **r})
        _log(f"{name} {f.name} {f.obj}: {r['err_xy_cm']} cm {r['err_yaw_deg']} deg, nets "
             f"{r['nets']:.2f} shape {r['shape']} -> {r['confidence']:.2f} / {r['threshold']:.2f}"
             f" ({r['decided_by'] or 'not trusted'})")
    data = sorted(p.parent for p in work.glob(f"data/*/{case}/real_frames.json"))
    if data and lab_n > 0:
        ds = Dataset.open(data[0])
        idx = [int(i) for i in ds.split_indices("test", seed=0)][:lab_n]
        for i in idx:
            s = ds.samples[i]
            p = est.predict(ds.load_cloud(i).points, ds.info.T_c2b)
            if not s.present:
                r = _row(p, (math.nan, math.nan, math.nan), 360.0, LAB_RIGHT)
                r.update(right=False, wrong=True)
            else:
                r = _row(p, (s.x_m, s.y_m, s.yaw_deg), 360.0, LAB_RIGHT)
            rows.append({"source": "lab", "case": case, "run": name, "item": f"test#{i}", **r})
        _log(f"{name} {case}: {len(idx)} lab test samples")
    for r in rows:
        r["shape_threshold"] = trust.get("threshold")
    return rows


def reliability(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per (source, run): answers, right, wrong; before and after: trusted, trusted right,
    trusted wrong, declined right (right but not trusted), share right among the trusted."""
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["source"], r["run"]), []).append(r)
    out = []
    for (source, run), rs in sorted(groups.items()):
        entry: dict[str, Any] = {"source": source, "run": run, "n": len(rs),
                                 "right": sum(r["right"] for r in rs),
                                 "wrong": sum(r["wrong"] for r in rs)}
        for when in ("before", "after"):
            t = [r for r in rs if r[f"trusted_{when}"]]
            entry[when] = {
                "trusted": len(t), "trusted_right": sum(r["right"] for r in t),
                "trusted_wrong": sum(r["wrong"] for r in t),
                "declined_right": sum(r["right"] and not r[f"trusted_{when}"] for r in rs),
                "declined": round(1.0 - len(t) / len(rs), 4),
                "share_right_trusted": None if not t else round(
                    sum(r["right"] for r in t) / len(t), 4)}
        entry["after"]["by_shape"] = sum(r["decided_by"] == "shape" for r in rs)
        out.append(entry)
    return out


def table(reports: list[dict[str, Any]]) -> str:
    """The real frames one by one, then the reliability of every (source, run)."""
    lines = ["| run | frame | error | nets | shape | confidence / threshold | trusted before "
             "-> after |", "|---|---|---|---|---|---|---|"]
    for rep in reports:
        for r in rep["rows"]:
            if r["source"] != "real":
                continue
            err = "none" if r["err_xy_cm"] is None else \
                f"{r['err_xy_cm']:.2f} cm {r['err_yaw_deg']:.1f} deg"
            mark = "**" if r["right"] else ("~~" if r["wrong"] else "")
            shape = "-" if r["shape"] is None else f"{r['shape']:.2f}"
            by = " (shape)" if r["decided_by"] == "shape" else ""
            lines.append(f"| {r['run']} | {r['case']} {r['item']} | {mark}{err}{mark} | "
                         f"{r['nets']:.2f} | {shape} | {r['confidence']:.2f} / "
                         f"{r['threshold']:.2f} | {_yn(r['trusted_before'])} -> "
                         f"{_yn(r['trusted_after'])}{by} |")
    lines += ["", "| source | run | n | right | wrong | trusted before (right / wrong) | "
              "trusted after (right / wrong; by the shape) | right declined before -> after |",
              "|---|---|---|---|---|---|---|---|"]
    for rep in reports:
        for e in rep["reliability"]:
            b, a = e["before"], e["after"]
            lines.append(f"| {e['source']} | {e['run']} | {e['n']} | {e['right']} | "
                         f"{e['wrong']} | {b['trusted']} ({b['trusted_right']} / "
                         f"{b['trusted_wrong']}) | {a['trusted']} ({a['trusted_right']} / "
                         f"{a['trusted_wrong']}; {a['by_shape']}) | {b['declined_right']} -> "
                         f"{a['declined_right']} |")
    return "\n".join(lines)


def _yn(v: bool) -> str:
    return "yes" if v else "no"


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="stage", required=True)
    e = sub.add_parser("eval", help="answer the real frames and the lab test splits")
    e.add_argument("--work", type=Path, required=True,
                   help="a bench/real_frames.py work folder (its runs and lab sets)")
    e.add_argument("--frames", type=Path, default=rf.FRAMES, help="folder of real frames")
    e.add_argument("--cases", nargs="*", help="only these cases (default all)")
    e.add_argument("--runs", nargs="+", required=True, metavar="NAME",
                   help="run folders' names under WORK/runs (e.g. robust robust_ens0+1)")
    e.add_argument("--lab-n", type=int, default=100, help="lab test samples a case (default 100)")
    e.add_argument("--backend", default="torch", help="the nets' backend (default torch)")
    e.add_argument("--out", type=Path, required=True, help="the report (JSON)")
    t = sub.add_parser("table", help="print reports' tables")
    t.add_argument("reports", type=Path, nargs="+")
    return ap


def main(argv: list[str] | None = None) -> int:
    a = _parser().parse_args(argv)
    if a.stage == "table":
        print(table([json.loads(p.read_text()) for p in a.reports]))
        return 0
    if not a.frames.is_dir():
        print(f"{a.frames}: no real frames here (../shared/real/ycbv_dev holds the dev set)",
              file=sys.stderr)
        return 2
    by_case = rf.cases(rf.find_frames(a.frames))
    if a.cases:
        by_case = {k: v for k, v in by_case.items() if k in a.cases}
    rows: list[dict[str, Any]] = []
    for case, frames in by_case.items():
        for name in a.runs:
            rows += eval_case(a.work, name, case, frames, a.lab_n, a.backend)
    if not rows:
        print(f"{a.work}: none of the runs {a.runs} exists for the cases {list(by_case)}",
              file=sys.stderr)
        return 2
    report = {"rows": rows, "reliability": reliability(rows), "frames": str(a.frames),
              "commit": rf._commit()}
    a.out.parent.mkdir(parents=True, exist_ok=True)
    rf._write_json(a.out, report)
    print(table([report]))
    return 0


if __name__ == "__main__":
    np.seterr(all="ignore")
    sys.exit(main())
