"""Fit a run's shape trust (:class:`posevox.runtime.verify.ShapeTrust`) on its validation
split: when does the way the run's reference cloud explains a frame vouch for the pose?

On a run's own validation split nearly every answer is right, so the answers alone cannot show
what a wrong pose looks like to the verifier. Each validation scene is therefore also started
from poses the networks could have given wrongly (:data:`STARTS`: turned half way about the
body's centre, a quarter turn, 15-45 degrees off, 2.5 cm off, elsewhere on the bench) and from
one near the truth, each
refined as an answer is and measured (:class:`~posevox.runtime.verify.Verifier`); a start the
refinement brings back within 1 cm and 5 degrees counts as right, as it would at run time. A
logistic model of the evidence (:class:`~posevox.runtime.verify.TrustModel`) is fitted on all of
them, and its threshold is the lowest at which 99 % of the rows above it are right
(:func:`posevox.training.verdict.choose_threshold`), over the answers and the starts together:
five wrong starts a scene make the threshold stricter than the answers alone would.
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
from posevox.runtime.verify import TRUST_KEY, ShapeTrust, TrustModel, trust_features, yaw_odds
from posevox.training.verdict import RIGHT_CM, RIGHT_DEG, choose_threshold

__all__ = ["STARTS", "TrustRows", "fit_shape_trust", "shape_trust_rows", "trust_run"]

STARTS = ("near", "flip", "quarter", "turn", "shift", "elsewhere")
"""The starts of each validation scene: ``near`` the truth (3 mm and 2 degrees off, as the
networks' right answers are: a right pose for every scene, however few of the networks'
answers are right), and the wrong ones (see the module docstring)."""

SHAPE_FLOOR = 0.5
"""The shape's threshold is never below this probability."""


@dataclass
class TrustRows:
    """Evidence rows: (n, F) features, (n,) right, (n,) kind ("answer" or a :data:`STARTS`)."""

    X: NDArray[np.float64]
    right: NDArray[np.bool_]
    kind: NDArray[np.str_]

    @classmethod
    def concat(cls, parts: Sequence[TrustRows]) -> TrustRows:
        """The rows of several sets, one after another."""
        return cls(np.concatenate([p.X for p in parts]).reshape(-1, len(_feature_names())),
                   np.concatenate([p.right for p in parts]),
                   np.concatenate([p.kind for p in parts]))


def _feature_names() -> tuple[str, ...]:
    from posevox.runtime.verify import FEATURES

    return FEATURES


def _right(x: float, y: float, yaw: float, truth: tuple[float, float, float]) -> bool:
    return (math.hypot(x - truth[0], y - truth[1]) * 100.0 <= RIGHT_CM
            and abs(float(angle_diff_deg(yaw, truth[2]))) <= RIGHT_DEG)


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
    right: list[bool] = []
    kind: list[str] = []
    idx = [int(i) for i in indices]
    for k, i in enumerate(idx):
        s = ds.samples[i]
        P = ds.load_cloud(i).points
        p = est.predict(P, T)
        if p.evidence is not None:
            X.append(trust_features(p.evidence))
            right.append(bool(s.present) and p.found
                         and _right(p.x_m, p.y_m, p.yaw_deg, (s.x_m, s.y_m, s.yaw_deg)))
            kind.append("answer")
        if s.present:
            # the frame as the networks saw it (levelled), the truth and the camera with it
            Pb = to_base(P, T, *level_box(ws, est.level))
            L, corr = est.level_frame(Pb)
            cam = corr.T[:3, :3] @ T[:3, 3] + corr.T[:3, 3]
            truth = corr.from_base(s.x_m, s.y_m, s.yaw_deg)
            for name, start in _starts(truth, centre, rng):
                r = est.refiner.refine(L, *start, cam)
                ev = est.verifier.evidence(L, r.x_m, r.y_m, r.yaw_deg, cam)
                # the networks' posterior of this frame, read at the start's yaw
                ev = replace(ev, yaw_odds=yaw_odds(p.yaw_probs, r.yaw_deg))
                X.append(trust_features(ev))
                right.append(_right(r.x_m, r.y_m, r.yaw_deg, truth))
                kind.append(name)
        if progress is not None:
            progress(k + 1, len(idx))
    F = len(_feature_names())
    return TrustRows(np.asarray(X, np.float64).reshape(-1, F), np.asarray(right, bool),
                     np.asarray(kind, dtype=str))


def fit_shape_trust(rows: TrustRows) -> ShapeTrust:
    """The logistic model of the rows and its threshold (see the module docstring).

    Raises:
        InputError: the rows hold only right or only wrong poses.
    """
    answers = rows.kind == "answer"
    model = TrustModel.fit(rows.X, rows.right, info={
        "rows": len(rows.right), "right": int(rows.right.sum()),
        "answers": int(answers.sum()), "starts": list(STARTS)})
    p = model.prob(rows.X)
    choice = choose_threshold(p, rows.right, floor=SHAPE_FLOOR)
    above = p >= choice.threshold
    by_kind = {str(k): {"n": int((rows.kind == k).sum()),
                        "right": int((rows.right & (rows.kind == k)).sum()),
                        "vouched": int((above & (rows.kind == k)).sum()),
                        "vouched_wrong": int((above & ~rows.right & (rows.kind == k)).sum())}
               for k in np.unique(rows.kind)}
    ans = by_kind.get("answer", {"n": 0, "vouched": 0})
    text = (f"the shape vouches for a refined pose from a probability of {choice.threshold:.2f}"
            + ("" if choice.share_right is None else
               f": {100 * choice.share_right:.1f} % of the {choice.n_accepted} validation rows "
               f"above it right (answers and wrong starts)")
            + f"; it vouches for {ans['vouched']} of {ans['n']} validation answers")
    return ShapeTrust(model, choice.threshold, {"choice": choice.to_json(), "by_kind": by_kind,
                                                "text": text})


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
    est = Estimator.load(run.root, InferenceConfig(backend="torch", refine=True, verify=True))
    est.shape_trust = None  # measured afresh: an older trust must not decide what is fitted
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
    trust = fit_shape_trust(rows)
    record = trust.to_json()
    stats = dict(run.stats)
    stats[TRUST_KEY] = record
    atomic_write_json(run.root / "stats.json", stats)
    return {**record, "seconds": round(time.perf_counter() - t0, 2)}


# ------------------------------------------------------------------ the threshold on real frames

REAL_RIGHT = (1.0, 10.0)
"""A real answer is right within 1 cm and 10 degrees: what a grasp needs (issue 29)."""


def real_threshold(confidence: ArrayLike, right: ArrayLike, current: float,
                   *, floor: float = 0.3) -> dict[str, Any]:
    """The threshold re-chosen on a user's labelled real frames: the lowest at which every
    real answer at or above it is right, so that no wrong real answer is trusted and as many
    right ones as the frames allow are; never below ``floor``.

    A handful of frames proves little, and the record says how little: ``proven_share`` is
    the share right that the ``k`` right answers above the threshold prove with 95 %
    confidence (a one-sided Clopper-Pearson bound: all ``k`` right proves ``0.05 ** (1 / k)``),
    and ``frames_for_99`` / ``frames_for_95`` how many right answers above it, none wrong,
    prove 99 % and 95 % (299 and 59).

    Args:
        confidence: (n,) the answers' confidences (0 where none was found).
        right: (n,) each answer right (within :data:`REAL_RIGHT` of its label).
        current: the run's threshold now (chosen on its validation split).
        floor: the lowest threshold allowed.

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
    t = max(floor, wrong_top + 1e-6) if wrong_top >= 0 else floor  # 1e-6: above it when rounded
    t = min(t, 1.0)
    k = int(((c >= t) & r).sum())
    return {"threshold": round(float(t), 6), "was": round(float(current), 6), "n": len(c),
            "right": int(r.sum()), "trusted": int((c >= t).sum()), "trusted_right": k,
            "trusted_before": int((c >= current).sum()),
            "trusted_wrong_before": int(((c >= current) & ~r).sum()),
            "proven_share": round(share_lower_bound(k, k), 4),
            "frames_for_99": _frames_to_prove(0.99), "frames_for_95": _frames_to_prove(0.95)}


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
