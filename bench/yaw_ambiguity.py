"""Benchmark: yaw where the shape is ambiguous (issue 12): flips, hidden features, candidates.

For a run and a dataset split, every sample is predicted with :class:`posevox.runtime.Estimator`
(the cloud in the camera frame and the dataset's ``T_c2b``, as at run time) and scored:

* ``flip_share``: yaw errors above 90 degrees (a front/back flip of a near-symmetric object);
  ``flipped_above_threshold``: those the run still trusts (confidence >= its threshold);
* ``off5_above_threshold``: answers more than 5 degrees off that the run still trusts (the mug
  target: none), and ``above_threshold``: the share trusted at all (the mug target: >= 85 %);
* ``truth_in_candidates``: of the answers more than 5 degrees off, the share whose true yaw lies
  within 10 degrees of one of ``Prediction.yaw_candidates_deg`` (the posterior held it), and
  for the flips, within 10 degrees of a candidate other than the answer;
* with ``--feature X,Y,R`` (object frame, metres: the part of the object farther than R from the
  vertical axis through X, Y, e.g. the mug's handle beyond its body): the points of every cloud
  on that part at the labelled pose, and the figures split by whether the view shows it
  (``feature_seen``: at least ``--feature-min-points``) or hides it, so that the errors a view
  cannot avoid are told from those it could.

    .venv/bin/python bench/yaw_ambiguity.py --case mustard=RUN:DATA --case mug=RUN:DATA \
        --out out/bench/yaw_ambiguity.json

writes the JSON and a PNG (confidence against yaw error per case, the threshold drawn) beside it;
``bench/few_shot.py --yaw`` calls :func:`analyse` on its own runs.

``--against-peak-mass``: does the confidence flag front/back flips better than the term it
replaced? Each case's split is evaluated twice with the same predictions (:func:`posevox.
training.evaluate`), stage 2's yaw confidence taken once as the mass of the peak sector and its
two neighbours (the term before :func:`posevox.nets.yaw_confidence`) and once as the current
peak window minus the best rival window at least 30 degrees away; the Table I metrics are the
same for both (only the confidence differs), the mean confidences on flipped and not flipped
samples are not (``against_peak_mass`` of each case; docs/estimator.md has the figures).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np


def feature_points(points_b: np.ndarray, x_m: float, y_m: float, yaw_deg: float,
                   feature: tuple[float, float, float], z_min_m: float = 0.01,
                   reach_m: float = 0.15) -> int:
    """How many of a cloud's base-frame points lie on the object's feature at its labelled pose:
    in the object frame (x, y about the label, yaw undone) farther than ``feature[2]`` from the
    vertical axis through ``feature[:2]``, within ``reach_m`` of the label and above ``z_min_m``
    (not the table)."""
    P = np.asarray(points_b, np.float64)
    P = P[np.isfinite(P[:, :3]).all(axis=1)]
    d = P[:, :2] - (x_m, y_m)
    a = np.radians(-yaw_deg)
    c, s = np.cos(a), np.sin(a)
    o = np.stack([c * d[:, 0] - s * d[:, 1], s * d[:, 0] + c * d[:, 1]], axis=1)
    near = (np.hypot(o[:, 0], o[:, 1]) <= reach_m) & (P[:, 2] > z_min_m)
    r = np.hypot(o[:, 0] - feature[0], o[:, 1] - feature[1])
    return int((near & (r > feature[2])).sum())


def analyse(run: Path, data: Path, split: str = "test", limit: int | None = None,
            feature: tuple[float, float, float] | None = None, feature_min_points: int = 20
            ) -> dict[str, Any]:
    """Per-sample predictions of ``run`` on ``data``'s ``split`` and the yaw-ambiguity figures
    (``feature``: see the module docstring)."""
    from posevox.data import Dataset
    from posevox.frames import angle_diff_deg, apply_T
    from posevox.runtime import Estimator

    est = Estimator.load(run)
    ds = Dataset.open(data)
    est.check_workspace(ds.info.workspace, str(data / "dataset.json"))
    idx = ds.split_indices(split, seed=0)[:limit]
    rows: list[dict[str, Any]] = []
    for i in idx:
        s = ds.samples[int(i)]
        pts_c = ds.load_cloud(int(i)).points
        p = est.predict(pts_c, ds.info.T_c2b)
        extra: dict[str, Any] = {}
        if feature is not None:
            pts_b = apply_T(ds.info.T_c2b, np.asarray(pts_c)[:, :3])
            n_f = feature_points(pts_b, s.x_m, s.y_m, s.yaw_deg, feature)
            extra = {"feature_points": n_f, "feature_seen": n_f >= feature_min_points}
        if not p.found:
            rows.append({"index": int(i), "found": False, "confidence": 0.0, "ok": False,
                         **extra})
            continue
        e = abs(float(angle_diff_deg(p.yaw_deg, s.yaw_deg)))
        cands = [(float(y), float(m)) for y, m in p.yaw_candidates_deg]
        d = [abs(float(angle_diff_deg(y, s.yaw_deg))) for y, _ in cands]
        rows.append({
            "index": int(i), "found": True, "e_xy_cm": float(np.hypot(p.x_m - s.x_m,
                                                                       p.y_m - s.y_m) * 100),
            "yaw_err_deg": e, "confidence": float(p.confidence), "ok": bool(p.ok),
            "candidates": [[round(y, 2), round(m, 4)] for y, m in cands],
            "truth_in_candidates": bool(min(d) <= 10.0) if d else False,
            "truth_in_other_candidates": bool(min(d[1:]) <= 10.0) if len(d) > 1 else False,
            **extra,
        })
    out = {"run": str(run), "data": str(data), "split": split, "threshold": est.threshold,
           **summary(rows)}
    if feature is not None:
        out["feature"] = {"xy_m": list(feature[:2]), "radius_m": feature[2],
                          "min_points": feature_min_points,
                          "seen": summary([r for r in rows if r["feature_seen"]]),
                          "hidden": summary([r for r in rows if not r["feature_seen"]])}
    return {**out, "per_sample": rows}


def summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The figures of :func:`analyse`'s per-sample rows (see the module docstring)."""
    n = len(rows)
    found = [r for r in rows if r["found"]]
    e = np.array([r["yaw_err_deg"] for r in found])
    exy = np.array([r["e_xy_cm"] for r in found])
    ok = np.array([r["ok"] for r in found], bool)
    flip = e > 90.0
    off5 = e > 5.0
    within = (exy <= 1.0) & (e <= 5.0)
    other = np.array([r["truth_in_other_candidates"] for r in found], bool)
    anyc = np.array([r["truth_in_candidates"] for r in found], bool)
    ncand = np.array([len(r["candidates"]) for r in found])

    if not found:
        return {"n": n, "n_no_prediction": n}

    def share(mask: np.ndarray, of: np.ndarray | None = None) -> float | None:
        base = np.ones_like(mask) if of is None else of
        return float(mask[base].mean()) if base.any() else None

    return {
        "n": n,
        "n_no_prediction": n - len(found),
        "within_1cm_5deg": float(within.sum() / n) if n else None,
        "yaw_err_deg": float(e.mean()) if len(e) else None,
        "yaw_err_mod180_deg": float(np.minimum(e, 180 - e).mean()) if len(e) else None,
        "flip_share": float(flip.sum() / n) if n else None,
        "above_threshold": float(ok.sum() / n) if n else None,
        "flipped_above_threshold": int((flip & ok).sum()),
        "off5_above_threshold": int((off5 & ok).sum()),
        "wrong_above_threshold": int((~within & ok).sum()),
        "within_among_trusted": share(within, ok),
        "truth_in_candidates_when_off5": share(anyc, off5),
        "truth_in_other_candidates_when_flipped": share(other, flip),
        "two_or_more_candidates_when_flipped": share(ncand >= 2, flip),
        "two_or_more_candidates_when_right": share(ncand >= 2, ~off5),
    }


def plot(cases: dict[str, dict[str, Any]], path: Path) -> None:
    """Confidence against yaw error, one panel per case, the run's threshold drawn."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(cases), figsize=(5 * len(cases), 4), squeeze=False)
    for ax, (name, c) in zip(axes[0], cases.items()):
        rows = [r for r in c["per_sample"] if r["found"]]
        e = np.array([r["yaw_err_deg"] for r in rows])
        conf = np.array([r["confidence"] for r in rows])
        ax.scatter(np.maximum(e, 0.05), conf, s=9, alpha=0.6)
        ax.axhline(c["threshold"], color="C3", lw=1, label=f"threshold {c['threshold']:.2f}")
        ax.axvline(5.0, color="0.5", lw=0.8, ls="--")
        ax.set_xscale("log")
        ax.set_xlabel("yaw error (deg, log)")
        ax.set_ylabel("confidence")
        ax.set_title(f"{name}: flips {100 * c['flip_share']:.0f} %, trusted "
                     f"{100 * c['above_threshold']:.0f} %", fontsize=9)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def table(cases: dict[str, dict[str, Any]]) -> str:
    head = (f"{'case':<34}{'n':>5}{'within':>8}{'flip%':>7}{'trusted%':>9}{'flip>thr':>9}"
            f"{'off5>thr':>9}{'cand':>6}")
    lines = [head, "-" * len(head)]
    for name, c in cases.items():
        cand = c["truth_in_candidates_when_off5"]
        lines.append(
            f"{name:<34}{c['n']:>5}{100 * c['within_1cm_5deg']:>7.1f}%{100 * c['flip_share']:>7.1f}"
            f"{100 * c['above_threshold']:>9.1f}{c['flipped_above_threshold']:>9}"
            f"{c['off5_above_threshold']:>9}{'-' if cand is None else f'{100 * cand:.0f}%':>6}")
    return "\n".join(lines)


def feature_table(cases: dict[str, dict[str, Any]]) -> str:
    """Per case: the views that show the feature and those that hide it, each with its share
    within 5 degrees, answers more than 5 degrees off, trusted share and off5 trusted."""
    head = (f"{'case':<34}{'feature':>9}{'n':>5}{'yaw<=5':>8}{'off5':>6}{'trusted%':>9}"
            f"{'off5>thr':>9}")
    lines = [head, "-" * len(head)]
    for name, c in cases.items():
        for part in ("seen", "hidden"):
            f = c["feature"][part]
            if f["n"] == 0 or "flip_share" not in f:
                lines.append(f"{name:<34}{part:>9}{f['n']:>5}")
                continue
            rows = [r for r in c["per_sample"] if r.get("feature_seen") == (part == "seen")
                    and r["found"]]
            off5 = sum(r["yaw_err_deg"] > 5.0 for r in rows)
            lines.append(
                f"{name:<34}{part:>9}{f['n']:>5}{100 * (1 - off5 / f['n']):>7.1f}%{off5:>6}"
                f"{100 * f['above_threshold']:>9.1f}{f['off5_above_threshold']:>9}")
    return "\n".join(lines)


PEAK_MASS_KEYS = ("n", "e_x_cm", "e_y_cm", "e_psi_deg", "yaw_err_deg", "within_1cm_5deg",
                  "flip_share", "mean_confidence", "mean_confidence_flipped",
                  "mean_confidence_not_flipped", "mean_confidence_within",
                  "mean_confidence_outside")


@contextlib.contextmanager
def peak_mass_confidence() -> Iterator[None]:
    """Within it, the fast preset's stage 2 reports as its yaw confidence the mass of the peak
    sector and its two neighbours (the term before ``yaw_confidence``); its yaw and offsets
    are unchanged."""
    import torch

    from posevox.nets.estimators import N_SECTORS, FastRotationNet

    current = FastRotationNet.decode

    def peak_mass(self: FastRotationNet, out: dict[str, torch.Tensor]) -> Any:
        yaw, dxy, _ = current(self, out)
        p = torch.softmax(out["logits"], dim=1)
        k = p.argmax(dim=1)
        idx = torch.remainder(k[:, None] + torch.tensor([-1, 0, 1], device=k.device), N_SECTORS)
        return yaw, dxy, p.gather(1, idx).sum(dim=1).clamp(0.0, 1.0)

    setattr(FastRotationNet, "decode", peak_mass)  # noqa: B010 (mypy: no method assignment)
    try:
        yield
    finally:
        setattr(FastRotationNet, "decode", current)  # noqa: B010


def against_peak_mass(run: Path, data: Path, split: str) -> dict[str, Any]:
    """The evaluation figures of ``run`` on ``data``'s ``split`` with the peak-mass yaw
    confidence (``peak_mass``) and the current one (``current``)."""
    from posevox.training.evaluate import evaluate

    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        with peak_mass_confidence():
            old = evaluate(run, data, split, out_dir=Path(tmp) / "old", progress=False)
        new = evaluate(run, data, split, out_dir=Path(tmp) / "new", progress=False)
    for name, r in (("peak_mass", old), ("current", new)):
        out[name] = {k: r[k] for k in PEAK_MASS_KEYS}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", action="append", required=True, metavar="NAME=RUN:DATA",
                    help="a run and a dataset to score (repeatable)")
    ap.add_argument("--split", default="test")
    ap.add_argument("--feature", default=None, metavar="X,Y,R",
                    help="object-frame metres: count the points farther than R from the "
                    "vertical axis through X, Y (the mug's handle) and split the figures by "
                    "whether the view shows them")
    ap.add_argument("--feature-min-points", type=int, default=20,
                    help="points on the feature for a view to show it (default 20)")
    ap.add_argument("--against-peak-mass", action="store_true",
                    help="also evaluate each case with the yaw confidence it replaced (the peak "
                    "sector's mass): does the current one flag flips better?")
    ap.add_argument("--out", type=Path, default=Path("out/bench/yaw_ambiguity.json"))
    args = ap.parse_args()
    feature = None
    if args.feature:
        try:
            fx, fy, fr = (float(v) for v in args.feature.split(","))
        except ValueError:
            raise SystemExit(f"--feature {args.feature}: expected X,Y,R in metres") from None
        feature = (fx, fy, fr)
    cases = {}
    for spec in args.case:
        name, _, rest = spec.rpartition("=")  # names may hold "=" (K=30), paths rarely
        run, _, data = rest.partition(":")
        if not (name and run and data):
            raise SystemExit(f"--case {spec}: expected NAME=RUN:DATA")
        cases[name] = analyse(Path(run), Path(data), args.split, feature=feature,
                              feature_min_points=args.feature_min_points)
        if args.against_peak_mass:
            cases[name]["against_peak_mass"] = against_peak_mass(Path(run), Path(data),
                                                                 args.split)
        print(f"{name}: done", file=sys.stderr)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    import subprocess

    commit = subprocess.run(["git", "-C", str(Path(__file__).parent), "rev-parse", "HEAD"],
                            capture_output=True, text=True).stdout.strip() or None
    tmp = args.out.with_suffix(".tmp")
    tmp.write_text(json.dumps({"command": " ".join(sys.argv), "commit": commit, "cases": cases},
                              indent=1))
    tmp.replace(args.out)
    plot(cases, args.out.with_suffix(".png"))
    print(table(cases))
    if feature is not None:
        print(feature_table(cases))
    for name, c in cases.items():
        if "against_peak_mass" in c:
            a, b = c["against_peak_mass"]["peak_mass"], c["against_peak_mass"]["current"]
            print(f"{name}: mean confidence flipped {a['mean_confidence_flipped']} -> "
                  f"{b['mean_confidence_flipped']}, not flipped "
                  f"{a['mean_confidence_not_flipped']} -> {b['mean_confidence_not_flipped']} "
                  "(peak mass -> current)")
    print(f"JSON: {args.out}  PNG: {args.out.with_suffix('.png')}")


if __name__ == "__main__":
    main()
