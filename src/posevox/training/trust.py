"""Fit a run's shape trust (:class:`posevox.runtime.verify.ShapeTrust`) on its validation
split: when does the way the run's reference cloud explains a frame vouch for the pose?

On a run's own validation split nearly every answer is right, so the answers alone cannot show
what a wrong pose looks like to the verifier. Each validation scene is therefore also started
from poses the networks could have given wrongly (:data:`STARTS`: turned half way about the
body's centre, a quarter turn, 15-45 degrees off, 2.5 cm off, elsewhere on the bench) and from
one near the truth, each refined as an answer is and measured
(:class:`~posevox.runtime.verify.Verifier`), and labelled by where the refinement left it:
right within 1 cm and 5 degrees, wrong beyond 2 cm or 20 degrees (:data:`WRONG_CM`), neither
between. A logistic model of the evidence (:class:`~posevox.runtime.verify.TrustModel`) is
fitted on the right and the wrong rows, and its threshold (:func:`fit_shape_trust`) keeps the
shape off all but 1 % of the wrong poses while the answers trusted by the networks or by the
shape stay as right as validation asks.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from posevox._io import atomic_write_json
from posevox.errors import RunError
from posevox.frames import angle_diff_deg, check_T
from posevox.runs import RunFolder
from posevox.runtime.config import InferenceConfig
from posevox.runtime.level import level_box
from posevox.runtime.pipeline import to_base
from posevox.runtime.verify import (
    FEATURES,
    TRUST_KEY,
    ShapeTrust,
    TrustModel,
    trust_features,
    yaw_odds,
)
from posevox.training.verdict import RIGHT_CM, RIGHT_DEG

__all__ = ["STARTS", "TrustRows", "fit_shape_trust", "shape_trust_rows", "trust_run"]

STARTS = ("near", "flip", "quarter", "turn", "shift", "elsewhere")
"""The starts of each validation scene: ``near`` the truth (3 mm and 2 degrees off, as the
networks' right answers are: a right pose for every scene, however few of the networks'
answers are right), and the wrong ones (see the module docstring)."""

SHAPE_FLOOR = 0.5
"""The shape's threshold is never below this probability."""


WRONG_CM, WRONG_DEG = 2.0, 20.0
"""A pose farther off than this (cm, or degrees) is wrong: no grasp holds it (the grasp budget
of docs/grasping.md) and the shape must never vouch for it; between right and wrong a pose is
neither, and left out of the fit."""


@dataclass
class TrustRows:
    """Evidence rows, one per pose measured.

    Attributes:
        X: (n, F) features (:data:`~posevox.runtime.verify.FEATURES`).
        err_cm, err_deg: (n,) the pose's position and yaw error (inf: no object there).
        kind: (n,) "answer" (the run's own, refined) or one of :data:`STARTS`.
        nets: (n,) the networks' confidence of an answer (NaN for a start).
    """

    X: NDArray[np.float64]
    err_cm: NDArray[np.float64]
    err_deg: NDArray[np.float64]
    kind: NDArray[np.str_]
    nets: NDArray[np.float64]

    @property
    def right(self) -> NDArray[np.bool_]:
        """(n,) within 1 cm and 5 degrees, as training judges."""
        return (self.err_cm <= RIGHT_CM) & (self.err_deg <= RIGHT_DEG)

    @property
    def wrong(self) -> NDArray[np.bool_]:
        """(n,) beyond :data:`WRONG_CM` or :data:`WRONG_DEG`."""
        return (self.err_cm > WRONG_CM) | (self.err_deg > WRONG_DEG)

    @classmethod
    def concat(cls, parts: Sequence[TrustRows]) -> TrustRows:
        """The rows of several sets, one after another."""
        return cls(np.concatenate([p.X for p in parts]).reshape(-1, len(_feature_names())),
                   *(np.concatenate([getattr(p, k) for p in parts])
                     for k in ("err_cm", "err_deg", "kind", "nets")))


def _feature_names() -> tuple[str, ...]:
    from posevox.runtime.verify import FEATURES

    return FEATURES


def _errors(x: float, y: float, yaw: float, truth: tuple[float, float, float] | None
            ) -> tuple[float, float]:
    """(cm, deg) of a pose against the truth; inf where there is none or no pose."""
    if truth is None or not (math.isfinite(x) and math.isfinite(yaw)):
        return math.inf, math.inf
    return (math.hypot(x - truth[0], y - truth[1]) * 100.0,
            abs(float(angle_diff_deg(yaw, truth[2]))))


def _starts(truth: tuple[float, float, float], centre_o: tuple[float, float],
            rng: np.random.Generator) -> list[tuple[str, tuple[float, float, float]]]:
    """The wrong starts about the true pose (levelled base frame; metres, degrees)."""
    x, y, yaw = truth
    a = math.radians(yaw)
    cx, cy = centre_o
    bx, by = x + math.cos(a) * cx - math.sin(a) * cy, y + math.sin(a) * cx + math.cos(a) * cy

    def turned(deg: float) -> tuple[float, float, float]:
        t = (yaw + deg) % 360.0
        b = math.radians(t)
        return (bx - math.cos(b) * cx + math.sin(b) * cy, by - math.sin(b) * cx - math.cos(b) * cy,
                t)

    d = float(rng.uniform(0, 2 * math.pi))
    far = float(rng.uniform(0.06, 0.15))
    e = float(rng.uniform(0, 2 * math.pi))
    nx, ny = rng.normal(0.0, 0.003, 2)
    return [("near", (x + float(nx), y + float(ny), yaw + float(rng.normal(0.0, 2.0)))),
            ("flip", turned(180.0)),
            ("quarter", turned(float(rng.choice([90.0, 270.0])))),
            ("turn", turned(float(rng.choice([-1.0, 1.0]) * rng.uniform(15.0, 45.0)))),
            ("shift", (x + 0.025 * math.cos(d), y + 0.025 * math.sin(d), yaw)),
            ("elsewhere", (x + far * math.cos(e), y + far * math.sin(e),
                           float(rng.uniform(0.0, 360.0))))]


def shape_trust_rows(est: Any, ds: Any, indices: Sequence[int] | NDArray[np.int64],
                     rng: np.random.Generator,
                     progress: Callable[[int, int], None] | None = None) -> TrustRows:
    """Evidence rows of a dataset's samples: each sample's refined answer (through the run-time
    call) and its wrong starts (:data:`STARTS`), refined and measured as an answer is.

    Args:
        est: an :class:`posevox.runtime.Estimator` answering with ``refine`` and ``verify``
            (:class:`~posevox.runtime.config.InferenceConfig`).
        ds: a labelled :class:`posevox.data.Dataset`.
        indices: its samples (e.g. the val split).
        rng: draws the starts' offsets.
        progress: called with (done, total) after each sample.
    """
    if est.verifier is None or est.refiner is None:
        raise RunError(f"{est.run_dir}: the shape trust needs the run's reference cloud "
                       f"(posevox reference {est.run_dir})")
    T = check_T(ds.info.T_c2b, f"{ds.root}/dataset.json T_c2b")
    ws = est.workspace
    centre = est.verifier.reference.centre_xy_o
    X: list[NDArray[np.float64]] = []
    errs: list[tuple[float, float]] = []
    kind: list[str] = []
    nets: list[float] = []
    idx = [int(i) for i in indices]
    for k, i in enumerate(idx):
        s = ds.samples[i]
        P = ds.load_cloud(i).points
        p = est.predict(P, T)
        if p.evidence is not None:
            X.append(trust_features(p.evidence))
            errs.append(_errors(p.x_m, p.y_m, p.yaw_deg,
                                (s.x_m, s.y_m, s.yaw_deg) if s.present else None))
            kind.append("answer")
            nets.append(float(p.nets_confidence))
        if s.present:
            # the frame as the networks saw it (levelled), the truth and the camera with it
            Pb = to_base(P, T, *level_box(ws, est.level))
            L, corr = est.level_frame(Pb)
            cam = corr.T[:3, :3] @ T[:3, 3] + corr.T[:3, 3]
            truth = corr.from_base(s.x_m, s.y_m, s.yaw_deg)
            for name, start in _starts(truth, centre, rng):
                r = est.refiner.refine(L, *start, cam)
                ev = est.verifier.evidence(L, r.x_m, r.y_m, r.yaw_deg, cam,
                                           frame=(P, corr.T @ T))
                # the networks' posterior of this frame, read at the start's yaw
                ev = replace(ev, yaw_odds=yaw_odds(p.yaw_probs, r.yaw_deg))
                X.append(trust_features(ev))
                errs.append(_errors(r.x_m, r.y_m, r.yaw_deg, truth))
                kind.append(name)
                nets.append(math.nan)
        if progress is not None:
            progress(k + 1, len(idx))
    F = len(_feature_names())
    e = np.asarray(errs, np.float64).reshape(-1, 2)
    return TrustRows(np.asarray(X, np.float64).reshape(-1, F), e[:, 0], e[:, 1],
                     np.asarray(kind, dtype=str), np.asarray(nets, np.float64))


MAX_FALSE_VOUCH = 0.01
"""The share of wrong poses (:attr:`TrustRows.wrong`, answers and starts) the shape may vouch
for on validation."""


def fit_shape_trust(rows: TrustRows, nets_threshold: float,
                    features: Sequence[str] | None = None) -> ShapeTrust:
    """The logistic model of the rows and its threshold (``features``: the names of the rows'
    columns, default :data:`~posevox.runtime.verify.FEATURES`).

    The model is fitted on the right and the wrong rows (those between are left out). Its
    threshold is the lowest probability at which (a) the shape vouches for at most
    :data:`MAX_FALSE_VOUCH` of the wrong poses, answers and starts together, and (b) the
    validation answers it adds to the networks' (those the networks at ``nets_threshold``
    decline) are right as often as :data:`~posevox.training.verdict.TARGET_PRECISION` asks,
    or as often as the networks' own where those fall short of it; 1 (never) where none is.

    Raises:
        InputError: the rows hold no right or no wrong pose.
    """
    from posevox.training.verdict import TARGET_PRECISION

    right, wrong = rows.right, rows.wrong
    answers = rows.kind == "answer"
    use = right | wrong
    model = TrustModel.fit(rows.X[use], right[use], features=features or FEATURES, info={
        "rows": int(use.sum()), "right": int(right.sum()), "wrong": int(wrong.sum()),
        "answers": int(answers.sum()), "starts": list(STARTS)})
    p = model.prob(rows.X)
    by_nets = answers & (np.nan_to_num(rows.nets, nan=0.0) >= nets_threshold)

    def precision(trusted: NDArray[np.bool_]) -> float:
        return float(right[trusted].mean()) if trusted.any() else 1.0

    need = min(TARGET_PRECISION, precision(by_nets))
    n_wrong = max(int(wrong.sum()), 1)
    t = 1.0
    for cand in np.unique(p[p >= SHAPE_FLOOR]):
        vouched = p >= cand
        if (vouched & wrong).sum() / n_wrong > MAX_FALSE_VOUCH:
            continue
        # the answers the shape adds must be as right on their own: in the union the nets'
        # many right answers hid a few the shape added 5-9 deg off (the RealSense mustard's
        # lab test split: 94 % of the trusted right by 1 cm & 5 deg, the nets alone 100 %)
        if precision(answers & vouched & ~by_nets) >= need - 1e-12:
            t = float(cand)
            break
    above = p >= t
    by_kind = {str(k): {"n": int((rows.kind == k).sum()),
                        "right": int((right & (rows.kind == k)).sum()),
                        "wrong": int((wrong & (rows.kind == k)).sum()),
                        "vouched": int((above & (rows.kind == k)).sum()),
                        "vouched_wrong": int((above & wrong & (rows.kind == k)).sum())}
               for k in np.unique(rows.kind)}
    ans = by_kind.get("answer", {"n": 0, "vouched": 0})
    both = by_nets | (answers & above)
    stats = {"nets_threshold": round(float(nets_threshold), 6),
             "false_vouch": round(float((above & wrong).sum() / n_wrong), 5),
             "answers_trusted_nets": int(by_nets.sum()),
             "answers_trusted_either": int(both.sum()),
             "precision_nets": round(precision(by_nets), 5),
             "precision_either": round(precision(both), 5),
             "answers_added": int((answers & above & ~by_nets).sum()),
             "precision_added": round(precision(answers & above & ~by_nets), 5)}
    text = (f"the shape vouches for a refined pose from a probability of {t:.2f} (for "
            f"{100 * stats['false_vouch']:.1f} % of the {n_wrong} wrong poses on validation); "
            f"with it {stats['answers_trusted_either']} of {ans['n']} validation answers are "
            f"trusted, {100 * stats['precision_either']:.1f} % of them right (the networks "
            f"alone: {stats['answers_trusted_nets']}, {100 * stats['precision_nets']:.1f} %; "
            f"the {stats['answers_added']} the shape adds: "
            f"{100 * stats['precision_added']:.1f} %)")
    if t >= 1.0:
        text = ("the shape vouches for no pose: no probability keeps it off the wrong poses "
                f"and the trusted answers right (the networks alone: "
                f"{stats['answers_trusted_nets']} of {ans['n']} validation answers trusted)")
    return ShapeTrust(model, t, {"by_kind": by_kind, "text": text, **stats})


MAX_SCENES = 200
"""Validation scenes the shape trust is fitted on, at most (evenly over each dataset's split):
each costs an answer and six refined starts (about 0.1 s on one core)."""


def trust_run(run_dir: str | Path, data: Sequence[str | Path] | None = None, *,
              seed: int = 0, say: Callable[[str], None] | None = None,
              max_scenes: int = MAX_SCENES) -> dict[str, Any]:
    """Fit the shape trust of a run (or ensemble) on its validation split and write it into its
    ``stats.json`` (``trust``); what ``posevox trust RUN`` does.

    Args:
        run_dir: a finished run with a reference cloud.
        data: its datasets (default: those ``stats.json`` names).
        seed: the starts' draws.
        say: told what is under way.
        max_scenes: validation scenes used at most, over all the datasets (evenly thinned).

    Returns:
        The record written, and ``seconds``.

    Raises:
        RunError: the run has no reference cloud or no datasets to read.
    """
    from posevox.data import Dataset
    from posevox.runtime import Estimator
    from posevox.runtime.quantize import training_datasets

    t0 = time.perf_counter()
    run = RunFolder.open(run_dir)
    if not run.reference_path.exists():
        raise RunError(f"{run.root}: no reference cloud, so no shape trust; add one with: "
                       f"posevox reference {run.root}")
    # measured afresh: an older trust (shape off) must not decide what is fitted
    est = Estimator.load(run.root, InferenceConfig(backend="torch", refine=True, verify=True,
                                                   shape=False))
    rng = np.random.default_rng(seed)
    parts = []
    roots = training_datasets(run, list(data) if data else None)
    for root in roots:
        ds = Dataset.open(root)
        val = np.asarray(ds.split_indices("val", seed=0), np.int64)
        keep = max(1, max_scenes // len(roots))
        if len(val) > keep:
            val = val[(np.arange(keep) * len(val)) // keep]
        if say is not None:
            say(f"{root}: {len(val)} validation samples, each with {len(STARTS)} starts")
        parts.append(shape_trust_rows(est, ds, val, rng))
    rows = TrustRows.concat(parts)
    trust = fit_shape_trust(rows, est.threshold)
    record = trust.to_json()
    stats = dict(run.stats)
    stats[TRUST_KEY] = record
    atomic_write_json(run.root / "stats.json", stats)
    return {**record, "seconds": round(time.perf_counter() - t0, 2)}


# ------------------------------------------------------------------ the threshold on real frames

REAL_RIGHT = (1.0, 10.0)
"""A real answer is right within 1 cm and 10 degrees: what a grasp needs (issue 29)."""


REAL_PROOF = 0.95
"""The share right that a user's real frames must prove (with 95 % confidence) before the
threshold is lowered on them: 59 right answers above it, none wrong."""


def real_threshold(confidence: ArrayLike, right: ArrayLike, current: float,
                   *, floor: float = 0.3, proof: float = REAL_PROOF) -> dict[str, Any]:
    """The threshold re-chosen on a user's labelled real frames.

    Raised above every wrong real answer whenever one is trusted (a wrong answer above the
    threshold is never kept); lowered to the lowest at which every real answer at or above it
    is right (never below ``floor``) only where the right answers there prove ``proof`` (a
    one-sided Clopper-Pearson bound at 95 % confidence: ``k`` right and none wrong prove
    ``0.05 ** (1 / k)``, so 59 right prove 95 %); else kept. A handful of frames proves
    little, and the record says how little: ``proven_share`` (what the right answers above the
    lowest such threshold prove), ``lowered`` and ``frames_for_95`` / ``frames_for_99`` (59 and
    299).

    Args:
        confidence: (n,) the answers' confidences (0 where none was found).
        right: (n,) each answer right (within :data:`REAL_RIGHT` of its label).
        current: the run's threshold now (chosen on its validation split).
        floor: the lowest threshold allowed.
        proof: the share the frames must prove before the threshold goes down.

    Raises:
        InputError: no answer, or lengths that differ.
    """
    from posevox.errors import InputError
    from posevox.training.verdict import share_lower_bound

    c = np.clip(np.nan_to_num(np.asarray(confidence, np.float64)), 0.0, 1.0)
    r = np.asarray(right, bool)
    if len(c) == 0 or len(c) != len(r):
        raise InputError(f"real threshold: need answers and as many right flags, got {len(c)} "
                         f"and {len(r)}")
    wrong_top = float(c[~r].max()) if (~r).any() else -1.0
    low = max(floor, wrong_top + 1e-6) if wrong_top >= 0 else floor  # 1e-6: above it rounded
    low = min(low, 1.0)
    k = int(((c >= low) & r).sum())
    proven = share_lower_bound(k, k)
    lowered = proven >= proof and low < current
    t = low if (lowered or low > current) else float(current)
    return {"threshold": round(float(t), 6), "was": round(float(current), 6), "n": len(c),
            "right": int(r.sum()), "trusted": int((c >= t).sum()),
            "trusted_right": int(((c >= t) & r).sum()),
            "trusted_before": int((c >= current).sum()),
            "trusted_wrong_before": int(((c >= current) & ~r).sum()),
            "lowest_safe": round(float(low), 6), "lowered": bool(lowered),
            "proven_share": round(proven, 4),
            "frames_for_99": _frames_to_prove(0.99), "frames_for_95": _frames_to_prove(proof)}


def _frames_to_prove(share: float, confidence: float = 0.95) -> int:
    """Right answers (none wrong) whose 95 % lower bound reaches ``share``."""
    return math.ceil(math.log(1.0 - confidence) / math.log(share))


def real_answers(est: Any, ds: Any) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """A run's confidences on every labelled frame of a dataset of real frames, and whether
    each is right (within :data:`REAL_RIGHT`)."""
    T = check_T(ds.info.T_c2b, f"{ds.root}/dataset.json T_c2b")
    conf, right = [], []
    for i, s in enumerate(ds.samples):
        p = est.predict(ds.load_cloud(i).points, T)
        conf.append(p.confidence if p.found else 0.0)
        ok = bool(s.present) and p.found and math.hypot(p.x_m - s.x_m, p.y_m - s.y_m) * 100.0 \
            <= REAL_RIGHT[0] and abs(float(angle_diff_deg(p.yaw_deg, s.yaw_deg))) <= REAL_RIGHT[1]
        right.append(ok)
    return np.asarray(conf, np.float64), np.asarray(right, bool)


def rechoose_on_real(run_dir: str | Path, data: Sequence[str | Path], *, refine: bool = True,
                     write: bool = True) -> dict[str, Any]:
    """Re-choose a run's threshold on labelled real frames (``posevox trust RUN --real DATA``):
    :func:`real_threshold` on the run's answers (refined, as ``predict --refine`` answers, where
    ``refine``), written into ``stats.json`` (``confidence_threshold``; the validation's kept as
    ``confidence_threshold_validation``, which the shape's part stays scaled to, the record as
    ``real_threshold``) where ``write``. It chooses on the frames it is given alone: give every
    labelled real frame at once.

    Raises:
        RunError: the run cannot be read, or ``refine`` without a reference cloud.
        DatasetError: a dataset is unreadable.
    """
    from posevox.data import Dataset
    from posevox.runtime import Estimator

    run = RunFolder.open(run_dir)
    was = run.threshold
    est = Estimator.load(run.root, InferenceConfig(backend="torch", refine=refine))
    parts = [real_answers(est, Dataset.open(d)) for d in data]
    conf = np.concatenate([p[0] for p in parts])
    right = np.concatenate([p[1] for p in parts])
    rec = {**real_threshold(conf, right, float(was)), "data": [str(Path(d)) for d in data],
           "refined": refine}
    if write:
        stats = dict(run.stats)
        stats.setdefault("confidence_threshold_validation", est.scale_threshold)
        stats["confidence_threshold"] = rec["threshold"]
        stats["real_threshold"] = rec
        atomic_write_json(run.root / "stats.json", stats)
    return rec
