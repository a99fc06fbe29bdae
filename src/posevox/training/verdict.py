"""Can a run's answers be trusted? Its confidence threshold, its verdict and its calibration.

Three questions a user asks of a trained run, answered on data it did not train on:

* **Which answers to believe** (:func:`choose_threshold`): the lowest confidence threshold at
  which the validation answers at or above it are at least :data:`TARGET_PRECISION` (99 %)
  right (within 1 cm and 5 degrees), never below :data:`THRESHOLD_FLOOR`. Training writes it
  into ``stats.json`` as ``confidence_threshold``; :class:`posevox.runtime.Estimator` and the
  command line use it to say "no confident pose".
* **Did training work at all** (:func:`judge`): validation errors against a chance baseline (the
  mean training position, the best constant yaw: what a guess that never looks at the cloud
  gets) and against :data:`TARGETS`. "No better than guessing: more data needed" is a verdict a
  user must hear before they put a run on a robot.
* **Does confidence mean what it says** (:func:`calibration`): on a test split, the reliability
  of the confidence as a probability of being right (expected calibration error, a diagram),
  the share right among answers above the threshold and the share declined.

An answer is *right* when the object is there, the position is within 1 cm (Euclidean, base
frame) and the yaw within 5 degrees; on a scene without the object (a negative) every answer is
wrong, so a threshold must decline them.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from posevox.errors import InputError
from posevox.frames import angle_diff_deg

__all__ = [
    "RIGHT_CM",
    "RIGHT_DEG",
    "TARGETS",
    "TARGET_PRECISION",
    "THRESHOLD_FLOOR",
    "Answers",
    "ThresholdChoice",
    "answers_on",
    "calibration",
    "chance_baseline",
    "choose_threshold",
    "judge",
    "judge_run",
    "judge_trained",
    "plot_reliability",
    "share_lower_bound",
    "validation_figures",
]

RIGHT_CM = 1.0
"""An answer is right within this x, y distance (cm, Euclidean) ..."""
RIGHT_DEG = 5.0
"""... and this yaw error (degrees): the paper's sector and the grasp's tolerance."""

TARGET_PRECISION = 0.99
"""Among the answers a run gives with confidence (at or above its threshold), the share right."""

THRESHOLD_FLOOR = 0.3
"""The threshold is never lower than this, however good validation looked. 200 validation scenes
from the training distribution cannot show every way a new scene differs; below 0.3 the answers
are those the nets themselves found doubtful (a second yaw mode holding half the peak's mass, a
diffuse position heatmap, a third of the usual points), which a grasp should not trust on the
strength of a clean validation set."""

MIN_ACCEPTED = 10
"""A threshold is chosen only where at least this many validation answers pass it (a share of a
handful of answers says nothing)."""

TARGETS = {"e_xy_cm": 1.0, "yaw_err_deg": 5.0, "within_1cm_5deg": 0.90}
"""What a run should reach on validation to be called fit for grasping: mean x, y error per
axis at most 1 cm (the paper's Table I: 0.98-1.19 cm), mean yaw error at most 5 degrees (one
sector; the paper: 1.75-5.98), and 90 % of the answers within 1 cm and 5 degrees."""

_GUESSING_SKILL = (0.25, 0.5)
"""Below these skills (1 - error / chance error) a quantity is "no better" / "little better than
guessing": either way the run needs more data."""


@dataclass(frozen=True)
class Answers:
    """A run's answers on labelled scenes, one entry per scene.

    Attributes:
        confidence: (n,) in [0, 1]; 0 where no pose was found.
        e_xy_cm: (n,) Euclidean x, y error (cm); inf where no pose was found or no object.
        yaw_err_deg: (n,) absolute yaw error (degrees); inf likewise.
        present: (n,) bool, the object is in the scene.
        e_x_cm, e_y_cm: (n,) per-axis absolute errors (cm), inf likewise.
    """

    confidence: NDArray[np.float64]
    e_xy_cm: NDArray[np.float64]
    yaw_err_deg: NDArray[np.float64]
    present: NDArray[np.bool_]
    e_x_cm: NDArray[np.float64]
    e_y_cm: NDArray[np.float64]

    @property
    def right(self) -> NDArray[np.bool_]:
        """(n,) the answer is right: object there, within 1 cm and 5 degrees."""
        return self.present & (self.e_xy_cm <= RIGHT_CM) & (self.yaw_err_deg <= RIGHT_DEG)

    @classmethod
    def concat(cls, parts: Sequence[Answers]) -> Answers:
        """The answers of several sets, one after another (e.g. one per dataset)."""
        return cls(*(np.concatenate([getattr(p, f.name) for p in parts]) for f in fields(cls)))

    @classmethod
    def from_predictions(
        cls,
        xy_pred_m: ArrayLike,
        yaw_pred_deg: ArrayLike,
        confidence: ArrayLike,
        xy_true_m: ArrayLike,
        yaw_true_deg: ArrayLike,
        present: ArrayLike | None = None,
    ) -> Answers:
        """From (n, 2) / (n,) predicted and true positions (m, base frame) and yaws (deg); NaN
        predictions (nothing found) and absent objects count as wrong."""
        xy_p = np.asarray(xy_pred_m, np.float64).reshape(-1, 2)
        xy_t = np.asarray(xy_true_m, np.float64).reshape(-1, 2)
        n = len(xy_p)
        pres = np.ones(n, bool) if present is None else np.asarray(present, bool)
        with np.errstate(invalid="ignore"):
            ex = np.abs(xy_p[:, 0] - xy_t[:, 0]) * 100.0
            ey = np.abs(xy_p[:, 1] - xy_t[:, 1]) * 100.0
            eyaw = np.abs(angle_diff_deg(yaw_pred_deg, yaw_true_deg))
        bad = ~pres | ~np.isfinite(ex) | ~np.isfinite(ey) | ~np.isfinite(eyaw)
        ex, ey, eyaw = (np.where(bad, np.inf, v) for v in (ex, ey, eyaw))
        return cls(
            confidence=np.clip(np.nan_to_num(np.asarray(confidence, np.float64)), 0.0, 1.0),
            e_xy_cm=np.hypot(ex, ey),
            yaw_err_deg=eyaw,
            present=pres,
            e_x_cm=ex,
            e_y_cm=ey,
        )


def answers_on(est: Any, ds: Any, indices: Sequence[int] | NDArray[np.int64]) -> Answers:
    """The answers of an :class:`posevox.runtime.Estimator` on samples of a dataset, through the
    run-time call (:meth:`Estimator.predict` on the camera-frame cloud, the run's own threshold
    irrelevant here).

    Args:
        est: the estimator.
        ds: a :class:`posevox.data.Dataset`.
        indices: the sample indices (e.g. ``ds.split_indices("val")``).
    """
    idx = np.asarray(indices, np.int64)
    xy_p = np.full((len(idx), 2), np.nan)
    yaw_p = np.full(len(idx), np.nan)
    conf = np.zeros(len(idx))
    # a run that answers a body of revolution's axis (yaw unseen) is right where the axis is:
    # the axis against the label's, the yaw not judged
    free = bool(est.yaw_free) and est.centre_offset_o is not None
    for j, i in enumerate(idx):
        p = est.predict(ds.load_cloud(int(i)).points, ds.info.T_c2b)
        if p.found:
            xy_p[j], yaw_p[j] = (p.centre_xy_m if free else (p.x_m, p.y_m)), p.yaw_deg
            conf[j] = p.confidence
    s = [ds.samples[int(i)] for i in idx]
    xy_t = np.array([[r.x_m, r.y_m] for r in s], np.float64).reshape(-1, 2)
    yaw_t = np.array([r.yaw_deg for r in s], np.float64)
    if free:
        from posevox.training.position import axis_labels

        xy_t = axis_labels(xy_t, yaw_t, est.centre_offset_o)
        yaw_t = np.where(np.isfinite(yaw_p), yaw_p, yaw_t)
    return Answers.from_predictions(xy_p, yaw_p, conf, xy_t, yaw_t, [r.present for r in s])


# ------------------------------------------------------------------------------ threshold


@dataclass(frozen=True)
class ThresholdChoice:
    """The threshold chosen on validation and what it gives there.

    Attributes:
        threshold: the confidence at or above which an answer is trusted.
        reached: the target share right was reached at that threshold (else the threshold is the
            one with the best share, and the run should not be trusted without more data).
        share_right: among validation answers at or above the threshold, the share right.
        share_declined: the share of validation scenes below the threshold (no confident pose).
        n: validation scenes; n_accepted: those at or above the threshold.
        target, floor: what was asked (:data:`TARGET_PRECISION`, :data:`THRESHOLD_FLOOR`).
        share_right_low95: a one-sided 95 % lower bound of the share right above the threshold
            on new scenes like the validation ones (Clopper-Pearson): how far a share measured
            on ``n_accepted`` answers can be trusted (89 of 89 right gives 0.967: a 99 % promise
            needs about 300 right answers above the threshold).
        rule: how it was chosen: ``"target"`` (the lowest reaching the target), ``"unseen"``
            (no validation answer above the floor was wrong, so validation bounds nothing: the
            confidence that all but ``1 - target`` of the answers above the floor reach),
            ``"best_share"`` (the target not reached), ``"none"`` (nothing passes the floor).
    """

    threshold: float
    reached: bool
    share_right: float | None
    share_declined: float
    n: int
    n_accepted: int
    target: float
    floor: float
    share_right_low95: float | None = None
    rule: str = "target"

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready dict."""
        return {k: (round(v, 6) if isinstance(v, float) else v) for k, v in asdict(self).items()}

    def describe(self) -> str:
        """One line for the user."""
        if self.share_right is None:
            head = (
                f"confidence threshold {self.threshold:.2f}: no validation answer reaches it "
                f"(all {self.n} declined)"
            )
        else:
            low = ("" if self.share_right_low95 is None
                   else f", at least {100 * self.share_right_low95:.1f} % with 95 % confidence")
            head = (
                f"confidence threshold {self.threshold:.2f}: on validation "
                f"{100 * self.share_right:.1f} % of the {self.n_accepted} answers above it are "
                f"right (within {RIGHT_CM:g} cm and {RIGHT_DEG:g} deg{low}), "
                f"{100 * self.share_declined:.1f} % declined"
            )
        if self.rule == "unseen":
            head += (f" (validation reaches the target already at the floor {self.floor:.2f}, "
                     f"so it bounds nothing above it: the threshold is where all but "
                     f"{100 * (1 - self.target):.0f} % of the answers are; an answer less sure "
                     "than that is unlike what validation checked)")
        if self.reached:
            return head
        return head + f" (the target {100 * self.target:.0f} % is not reached at any threshold)"


def share_lower_bound(k: int, n: int, confidence: float = 0.95) -> float:
    """One-sided Clopper-Pearson lower bound of a share from ``k`` successes in ``n`` trials: the
    true share is at least this with probability ``confidence`` (0 for ``k = 0``)."""
    if n <= 0 or k <= 0:
        return 0.0
    from scipy.stats import beta

    return float(beta.ppf(1.0 - confidence, k, n - k + 1))


def choose_threshold(
    confidence: ArrayLike,
    right: ArrayLike,
    *,
    target: float = TARGET_PRECISION,
    floor: float = THRESHOLD_FLOOR,
    min_accepted: int = MIN_ACCEPTED,
) -> ThresholdChoice:
    """The lowest threshold at which the answers at or above it are at least ``target`` right.

    Args:
        confidence: (n,) confidences of validation answers (0 where nothing was found).
        right: (n,) bool, each answer right (:attr:`Answers.right`).
        target: the share right required among accepted answers.
        floor: the lowest threshold allowed (:data:`THRESHOLD_FLOOR`).
        min_accepted: at least this many answers must pass (fewer when the set is smaller than
            ``2 * min_accepted``: then half of it).

    Where no threshold reaches ``target`` with enough answers passing, the threshold with the
    largest share right is taken (the lowest such) and ``reached`` is False; where not even that
    exists (all confidences below the floor), the threshold is just above the largest
    confidence (everything declined).

    Raises:
        InputError: the arrays are empty or of different lengths, or ``target`` / ``floor``
            are outside [0, 1].
    """
    c = np.asarray(confidence, np.float64).ravel()
    r = np.asarray(right, bool).ravel()
    if len(c) == 0 or len(c) != len(r):
        raise InputError(f"choose_threshold: need n > 0 confidences and as many right flags, got "
                         f"{len(c)} and {len(r)}")
    if not (0.0 <= target <= 1.0 and 0.0 <= floor <= 1.0):
        raise InputError(f"choose_threshold: target and floor must be in [0, 1], got {target}, "
                         f"{floor}")
    c = np.clip(np.nan_to_num(c), 0.0, 1.0)
    n = len(c)
    need = max(1, min(min_accepted, n // 2))
    # Only the observed confidences matter: a threshold between two of them accepts the same set.
    cands = np.unique(np.concatenate([[floor], c[c >= floor]]))
    order = np.argsort(-c, kind="stable")
    c_sorted, r_sorted = c[order], r[order]
    n_acc = np.searchsorted(-c_sorted, -cands, side="right")  # answers with c >= t
    cum_right = np.concatenate([[0], np.cumsum(r_sorted)])
    with np.errstate(invalid="ignore", divide="ignore"):
        share = np.where(n_acc > 0, cum_right[n_acc] / np.maximum(n_acc, 1), np.nan)
    enough = n_acc >= need
    ok = enough & (share >= target - 1e-12)

    def choice(i: int, reached: bool, rule: str = "target") -> ThresholdChoice:
        return ThresholdChoice(
            threshold=float(cands[i]),
            reached=reached,
            share_right=float(share[i]),
            share_declined=float(1.0 - n_acc[i] / n),
            n=n,
            n_accepted=int(n_acc[i]),
            target=target,
            floor=floor,
            share_right_low95=share_lower_bound(int(cum_right[n_acc[i]]), int(n_acc[i])),
            rule=rule,
        )

    if ok.any():
        i = int(np.flatnonzero(ok)[0])
        if cands[i] == floor:
            # The target is reached at the floor: validation bounds nothing above it, and a
            # wrong answer it never showed (a flip in a scene unlike its own) would pass there.
            # Take the confidence all but 1 - target of those answers reach instead. Whether
            # validation held no wrong answer above the floor or one (199 of 200 right is
            # 99.5 %) makes no difference: before issue 29 one wrong answer put the threshold
            # at the floor where none put it at that quantile (the YCB pitcher's and bleach
            # bottle's ensembles at 0.30).
            q = float(np.quantile(c[c >= floor], 1.0 - target, method="lower"))
            j = int(np.searchsorted(cands, q, side="left"))
            if j < len(cands) and cands[j] > floor and n_acc[j] >= need:
                return choice(j, True, "unseen")
        return choice(i, True)
    if enough.any():
        best = np.nanmax(np.where(enough, share, -1.0))
        return choice(int(np.flatnonzero(enough & (share >= best - 1e-12))[0]), False,
                      "best_share")
    top = float(c.max()) if len(c) else 0.0
    return ThresholdChoice(
        threshold=float(min(1.0, max(floor, math.nextafter(top, 2.0)))),
        reached=False,
        share_right=None,
        share_declined=1.0,
        n=n,
        n_accepted=0,
        target=target,
        floor=floor,
        rule="none",
    )


# -------------------------------------------------------------------------------- verdict


def chance_baseline(
    xy_train_m: ArrayLike, yaw_train_deg: ArrayLike, xy_val_m: ArrayLike, yaw_val_deg: ArrayLike
) -> dict[str, float]:
    """The errors of a guess that never looks at the cloud, on the validation labels.

    Position: the mean training position for every scene (mean absolute error per axis, cm, as
    the run's ``val_e_xy_cm``). Yaw: the better of the best constant yaw (the training yaws'
    circular mean) and a uniform guess (90 degrees mean error).
    """
    xy_t = np.asarray(xy_train_m, np.float64).reshape(-1, 2)
    xy_v = np.asarray(xy_val_m, np.float64).reshape(-1, 2)
    yaw_t = np.radians(np.asarray(yaw_train_deg, np.float64))
    guess_xy = xy_t.mean(axis=0)
    e_xy = float((np.abs(xy_v - guess_xy) * 100.0).mean())
    mean_yaw = math.degrees(math.atan2(np.sin(yaw_t).mean(), np.cos(yaw_t).mean()))
    e_const = float(np.abs(angle_diff_deg(yaw_val_deg, mean_yaw)).mean())
    return {"e_xy_cm": e_xy, "yaw_err_deg": min(90.0, e_const)}


def judge(val: dict[str, float], chance: dict[str, float]) -> dict[str, Any]:
    """The verdict on a run from its validation figures.

    Args:
        val: ``e_xy_cm`` (mean absolute x, y error per axis, cm), ``yaw_err_deg`` (mean),
            ``within_1cm_5deg`` (share).
        chance: :func:`chance_baseline`'s errors.

    Returns:
        ``level``: ``"guessing"`` (position or yaw no better than guessing), ``"short"`` (better,
        but short of :data:`TARGETS`) or ``"meets"``; ``text``: one line for the user; ``skill``
        of position and yaw (1 - error / chance error: 0 is guessing, 1 perfect); ``val``,
        ``chance`` and ``targets``.
    """
    skill = {
        k: (1.0 - val[k] / chance[k]) if chance[k] > 0 else 0.0 for k in ("e_xy_cm", "yaw_err_deg")
    }
    figures = (
        f"validation x, y error {val['e_xy_cm']:.2f} cm (guessing: {chance['e_xy_cm']:.1f}), "
        f"yaw {val['yaw_err_deg']:.1f} deg (guessing: {chance['yaw_err_deg']:.0f}), "
        f"{100 * val['within_1cm_5deg']:.1f} % within 1 cm and 5 deg"
    )

    def guess(k: str) -> str | None:
        if skill[k] < _GUESSING_SKILL[0]:
            return "no better than guessing"
        return "little better than guessing" if skill[k] < _GUESSING_SKILL[1] else None

    pos_guess, yaw_guess = guess("e_xy_cm"), guess("yaw_err_deg")
    missed = [
        name
        for name, ok in (
            (f"x, y <= {TARGETS['e_xy_cm']:g} cm", val["e_xy_cm"] <= TARGETS["e_xy_cm"]),
            (f"yaw <= {TARGETS['yaw_err_deg']:g} deg",
             val["yaw_err_deg"] <= TARGETS["yaw_err_deg"]),
            (f"{100 * TARGETS['within_1cm_5deg']:.0f} % within",
             val["within_1cm_5deg"] >= TARGETS["within_1cm_5deg"]),
        )
        if not ok
    ]
    if pos_guess or yaw_guess:
        level = "guessing"
        if pos_guess == yaw_guess:
            what = str(pos_guess)
        else:
            what = ", ".join(f"{name} {g}" for name, g in (("position", pos_guess),
                                                          ("yaw", yaw_guess)) if g)
        text = f"{what}: more data needed ({figures})"
    elif missed:
        level = "short"
        text = (
            f"better than guessing, short of the targets ({', '.join(missed)}): more data or "
            f"epochs would help ({figures})"
        )
    else:
        level = "meets"
        text = f"meets the targets ({figures})"
    return {
        "level": level,
        "text": text,
        "skill": {k: round(v, 4) for k, v in skill.items()},
        "val": {k: round(float(v), 4) for k, v in val.items()},
        "chance": {k: round(float(v), 4) for k, v in chance.items()},
        "targets": TARGETS,
    }


def validation_figures(a: Answers) -> dict[str, float]:
    """``e_xy_cm`` (mean per axis), ``yaw_err_deg`` and ``within_1cm_5deg`` of the scenes with
    the object; a scene without an answer counts as 1 m and 180 degrees off."""
    p = a.present
    if not p.any():
        return {"e_xy_cm": math.inf, "yaw_err_deg": 180.0, "within_1cm_5deg": 0.0}
    ex = np.minimum(a.e_x_cm[p], 100.0)
    ey = np.minimum(a.e_y_cm[p], 100.0)
    return {
        "e_xy_cm": float(np.concatenate([ex, ey]).mean()),
        "yaw_err_deg": float(np.minimum(a.yaw_err_deg[p], 180.0).mean()),
        "within_1cm_5deg": float(a.right[p].mean()),
    }


def judge_run(
    est: Any,
    sets: Sequence[Any],
    train_indices: Sequence[NDArray[np.int64]],
    val_indices: Sequence[NDArray[np.int64]],
) -> dict[str, Any]:
    """Threshold and verdict of a trained run on its validation split (the hook at the end of
    training, and what re-judges an older run).

    Args:
        est: the run as a :class:`posevox.runtime.Estimator`.
        sets: its :class:`posevox.data.Dataset` s; ``train_indices`` / ``val_indices``: each
            one's train and val samples (the chance guess uses the training labels).

    Returns:
        ``confidence_threshold`` (float), ``threshold`` (:meth:`ThresholdChoice.to_json`),
        ``verdict`` (:func:`judge`) and ``seconds``.
    """
    t0 = time.perf_counter()
    parts = [answers_on(est, ds, idx) for ds, idx in zip(sets, val_indices)]
    a = Answers.concat(parts)
    choice = choose_threshold(a.confidence, a.right)

    def labels(idx_sets: Sequence[NDArray[np.int64]]) -> tuple[NDArray[Any], NDArray[Any]]:
        rows = [ds.samples[int(i)] for ds, idx in zip(sets, idx_sets) for i in idx]
        rows = [r for r in rows if r.present]
        return (np.array([[r.x_m, r.y_m] for r in rows]).reshape(-1, 2),
                np.array([r.yaw_deg for r in rows]))

    xy_t, yaw_t = labels(train_indices)
    xy_v, yaw_v = labels(val_indices)
    chance = chance_baseline(xy_t, yaw_t, xy_v, yaw_v)
    verdict = judge(validation_figures(a), chance)
    verdict["threshold"] = choice.describe()
    return {
        "confidence_threshold": round(choice.threshold, 6),
        "threshold": choice.to_json(),
        "verdict": verdict,
        "seconds": round(time.perf_counter() - t0, 2),
    }


def judge_trained(
    run_dir: Path,
    cfg: Any,
    stats: dict[str, Any],
    net1: Any,
    net2: Any,
    sets: Sequence[Any],
    splits: Sequence[tuple[NDArray[np.int64], NDArray[np.int64]]],
) -> dict[str, Any]:
    """:func:`judge_run` on the nets training just finished (before ``stats.json`` is written):
    the keys to add to ``stats.json``. ``splits``: (train, val) indices per dataset."""
    from posevox.runs import RunFolder
    from posevox.runtime import Estimator

    if not any(len(va) for _, va in splits):
        # e.g. fine-tuning on a few labels with no val split: nothing to judge on; the
        # threshold stays the one the caller set (the parent run's) or the default
        t = stats.get("confidence_threshold")
        kept = f"{t:.2f}, the parent run's" if isinstance(t, (int, float)) else "the default 0.5"
        return {"verdict": {
            "level": "unjudged",
            "text": "not judged: no validation split (keep labelled scenes aside to judge a run)",
            "threshold": f"confidence threshold {kept} (no validation split to choose it on)",
        }}
    est = Estimator(RunFolder(Path(run_dir), cfg, dict(stats)), net1, net2)
    return judge_run(est, sets, [tr for tr, _ in splits], [va for _, va in splits])


# ---------------------------------------------------------------------------- calibration


def calibration(
    confidence: ArrayLike, right: ArrayLike, threshold: float, *, n_bins: int = 10
) -> dict[str, Any]:
    """How far confidence can be read as the probability of being right.

    Args:
        confidence: (n,) in [0, 1]; right: (n,) bool; threshold: the run's (or the user's).
        n_bins: equal-width confidence bins of the reliability diagram.

    Returns:
        ``ece``: expected calibration error, ``sum_b (n_b / n) |share right_b - mean conf_b|``
        (Guo et al. 2017, "On calibration of modern neural networks"); ``bins``: per bin
        ``lo``, ``hi``, ``n``, ``mean_confidence``, ``share_right`` (None where empty);
        ``threshold``; ``n_above`` and ``share_right_above`` (among answers at or above the
        threshold; None where none); ``share_declined``; ``share_right_declined`` (the right
        answers thrown away); ``n``.
    """
    c = np.clip(np.nan_to_num(np.asarray(confidence, np.float64).ravel()), 0.0, 1.0)
    r = np.asarray(right, bool).ravel()
    if len(c) == 0 or len(c) != len(r):
        raise InputError(f"calibration: need n > 0 confidences and as many right flags, got "
                         f"{len(c)} and {len(r)}")
    edges = np.linspace(0.0, 1.0, n_bins + 1)
    b = np.clip(np.digitize(c, edges[1:-1], right=False), 0, n_bins - 1)
    bins = []
    ece = 0.0
    for k in range(n_bins):
        m = b == k
        nk = int(m.sum())
        mc = float(c[m].mean()) if nk else None
        sr = float(r[m].mean()) if nk else None
        if nk:
            assert mc is not None and sr is not None
            ece += nk / len(c) * abs(sr - mc)
        bins.append({"lo": round(float(edges[k]), 6), "hi": round(float(edges[k + 1]), 6), "n": nk,
                     "mean_confidence": mc, "share_right": sr})
    above = c >= threshold
    return {
        "n": len(c),
        "ece": float(ece),
        "bins": bins,
        "threshold": float(threshold),
        "n_above": int(above.sum()),
        "share_right_above": float(r[above].mean()) if above.any() else None,
        "share_declined": float((~above).mean()),
        "share_right_declined": float((r & ~above).sum() / max(1, r.sum())),
        "share_right": float(r.mean()),
    }


def plot_reliability(path: str | os.PathLike[str], cal: dict[str, Any], title: str) -> None:
    """The reliability diagram of :func:`calibration`: share right against mean confidence per
    bin (the diagonal is perfect calibration), with the count of answers per bin below and the
    threshold marked. Written atomically as PNG."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.ticker import MaxNLocator

    from posevox._io import atomic_path

    fig = Figure(figsize=(5.2, 6.0), dpi=100)
    FigureCanvasAgg(fig)
    ax, axn = fig.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": [3, 1]})
    bins = cal["bins"]
    width = bins[0]["hi"] - bins[0]["lo"]
    centres = [(b["lo"] + b["hi"]) / 2 for b in bins]
    shares = [b["share_right"] if b["share_right"] is not None else 0.0 for b in bins]
    ax.bar(centres, shares, width=width * 0.9, color="#4c78a8", edgecolor="#2f4b6e",
           label="share right (within 1 cm and 5 deg)")
    for b in bins:
        if b["n"]:
            ax.plot([b["mean_confidence"]], [b["share_right"]], "o", color="#f58518", ms=4)
    ax.plot([0, 1], [0, 1], "--", color="0.4", lw=1, label="perfect calibration")
    t = cal["threshold"]
    for a in (ax, axn):
        a.axvline(t, color="#e45756", lw=1.5)
    above = cal["share_right_above"]
    ax.plot([], [], color="#e45756", lw=1.5, label=f"threshold {t:.2f}")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1.1)
    ax.set_ylabel("share right")
    ax.set_title(
        f"{title}\nECE {cal['ece']:.3f}, n = {cal['n']}; above the threshold: "
        + ("no answer" if above is None else f"{100 * above:.1f} % right")
        + f", {100 * cal['share_declined']:.1f} % declined",
        fontsize=9,
    )
    ax.legend(fontsize=7, loc="upper left")
    axn.bar(centres, [b["n"] for b in bins], width=width * 0.9, color="0.6")
    axn.set_ylabel("answers")
    axn.set_xlabel("confidence")
    axn.yaxis.set_major_locator(MaxNLocator(integer=True))
    fig.tight_layout()
    with atomic_path(Path(path)) as tmp:
        fig.savefig(tmp, format="png")
