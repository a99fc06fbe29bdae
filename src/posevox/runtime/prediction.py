"""What a run answers on one frame: :class:`Prediction` (base frame, metres, degrees), and the
answers where no pose could be computed."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from posevox.frames import angle_diff_deg
from posevox.runs import DEFAULT_THRESHOLD
from posevox.runtime.level import LevelCorrection
from posevox.runtime.pipeline import StageMaps
from posevox.runtime.verify import Evidence

__all__ = ["NO_POINT_IN_WORKSPACE", "NO_VALID_POINT", "Prediction", "no_prediction", "unlevel"]


@dataclass(frozen=True)
class Prediction:
    """One pose estimate of an upright object, base frame.

    Attributes:
        x_m, y_m: position on the bench (metres, base frame); NaN where nothing was found.
        yaw_deg: rotation about the base z axis, degrees in [0, 360); NaN where nothing was found.
        confidence: in [0, 1]: stage 1's heatmap peak mass x stage 2's yaw term (the yaw peak
            window's mass minus the best rival window's, :func:`posevox.nets.yaw_confidence`)
            x a factor for too few points in the crop; near 0 when the answer is likely wrong
            (nothing there, a hidden view, a symmetric view).
        reason: empty when confident, else why not (one line).
        n_points: points of the cloud inside the workspace.
        threshold: the confidence below which the answer is not trusted (the run's, or the
            caller's ``min_confidence``).
        yaw_candidates_deg: the modes of the yaw posterior as (yaw_deg, mass), best first
            (:func:`posevox.nets.yaw_modes`): one for a clear view, two about 180 degrees apart
            for a near-symmetric object seen from a symmetric side; empty without a prediction.
        ms: wall time of each stage of the chain (milliseconds; see
            :data:`posevox.runtime.pipeline.STAGES`).
        refined: the pose is the networks' refined by ICP against the run's reference cloud
            (``InferenceConfig.refine``); False without refinement or where it was refused.
        position_confidence: the position's own factors of ``confidence`` (stage 1's peak mass x
            the crop's point-count factor): a planner whose grasp does not depend on yaw (a
            mug's rim) may trust the position where the yaw is ambiguous.
        yaw_confidence: the yaw's own factor of ``confidence`` (stage 2's peak window mass minus
            its best rival's); ``confidence = position_confidence x yaw_confidence``.
        refine_note: what the refinement did (the move and the fit), or why the networks'
            pose was kept; empty without refinement.
        yaw_probs: stage 2's 72 sector probabilities (sector k centred on 5k degrees) where the
            net has them, else empty: what :meth:`yaw_mass_within` sums (not in ``to_json``).
        turn_note: what the shape check said (``InferenceConfig.check_turn``: the pose
            turned 180 degrees about the body's centre against the answer, on the points the
            fits did not use); where the turned pose fits clearly better, the yaw confidence is
            0 and the turned yaw is a candidate. Empty without the check.
        level: the frame's re-levelling (:class:`~posevox.runtime.level.LevelCorrection`: the
            bench's height and tilt against the base frame, applied or why not); None where the
            caller passed base-frame points (:meth:`Estimator.predict_base`). A calibration
            drifting over days shows here first.
        maps: what the stages looked at (stage 1's heatmap and peaks, stage 2's crop; in the
            levelled frame, :class:`~posevox.runtime.pipeline.StageMaps`) where the estimator
            keeps them (``InferenceConfig.keep_maps``, for a viewer), else None.
        centre_offset_o: (x, y) of the object's body centre in its own frame (metres; the
            run's reference cloud, :attr:`posevox.geometry.reference.Reference.centre_xy_o`),
            where the run has one: :attr:`centre_xy_m` is then where the body stands.
        nets_confidence: the networks' own confidence (the product above); ``confidence``
            is the larger of it and the shape's, each against the one threshold.
        shape_confidence: where the answer was refined and the run has a shape trust
            (:class:`~posevox.runtime.verify.ShapeTrust`: ``posevox trust RUN``), the
            probability that the pose is right from how the run's reference cloud explains
            the frame there (:attr:`evidence`), fitted on validation answers and on answers
            started from wrong poses; NaN without.
        decided_by: which part made the answer trusted: ``"nets"``, ``"shape"``, or empty
            where it is not trusted.
        evidence: what the frame says of the pose (:class:`~posevox.runtime.verify.Evidence`)
            where it was measured, else None.
        yaw_free: the run finds the vertical axis of a body of revolution (a can:
            ``TrainConfig.position`` ``"axis"``), whose yaw no camera sees: the answer is
            :attr:`centre_xy_m`, trusted on the position alone (the yaw does not count in
            ``confidence``); ``x_m``, ``y_m`` and ``yaw_deg`` are the networks' guess of the
            object frame.
    """

    x_m: float
    y_m: float
    yaw_deg: float
    confidence: float
    reason: str = ""
    n_points: int = 0
    threshold: float = DEFAULT_THRESHOLD
    yaw_candidates_deg: tuple[tuple[float, float], ...] = ()
    ms: dict[str, float] = field(default_factory=dict, compare=False)
    refined: bool = False
    refine_note: str = ""
    turn_note: str = ""
    yaw_probs: tuple[float, ...] = field(default=(), compare=False, repr=False)
    position_confidence: float = 0.0
    yaw_confidence: float = 0.0
    level: LevelCorrection | None = field(default=None, compare=False)
    maps: StageMaps | None = field(default=None, compare=False, repr=False)
    centre_offset_o: tuple[float, float] | None = None
    nets_confidence: float = math.nan
    shape_confidence: float = math.nan
    decided_by: str = ""
    evidence: Evidence | None = field(default=None, compare=False)
    yaw_free: bool = False

    @property
    def centre_xy_m(self) -> tuple[float, float] | None:
        """(x, y) of the object's body centre in the base frame (metres): where the body stands
        whatever its yaw, which a front-back flip or a body of revolution leaves open while the
        origin of an off-centre object frame moves with it; None without a reference cloud or
        a pose."""
        if self.centre_offset_o is None or not self.found:
            return None
        a = math.radians(self.yaw_deg)
        cx, cy = self.centre_offset_o
        return (self.x_m + math.cos(a) * cx - math.sin(a) * cy,
                self.y_m + math.sin(a) * cx + math.cos(a) * cy)

    def yaw_mass_within(self, yaw_deg: float, half_width_deg: float,
                        period_deg: float = 360.0) -> float | None:
        """The yaw posterior's mass in the sectors centred within ``half_width_deg`` of
        ``yaw_deg``, folded by ``period_deg`` (a grasp the same after 180 degrees: 180): the
        chance, as the net sees it, that a grasp with that tolerance holds. None where the
        prediction carries no posterior."""
        if not self.yaw_probs:
            return None
        p = np.asarray(self.yaw_probs, np.float64)
        centres = np.arange(len(p)) * (360.0 / len(p))
        d = angle_diff_deg(centres, yaw_deg, period_deg)
        return float(min(1.0, p[np.abs(d) <= half_width_deg + 1e-9].sum()))

    @property
    def found(self) -> bool:
        """A pose was computed (x, y, yaw are numbers), trusted or not."""
        return not (math.isnan(self.x_m) or math.isnan(self.y_m) or math.isnan(self.yaw_deg))

    @property
    def ok(self) -> bool:
        """The answer can be trusted: a pose was found and its confidence reaches the threshold."""
        return self.found and self.confidence >= self.threshold

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready dict (NaN becomes null)."""

        def num(v: float) -> float | None:
            return None if math.isnan(v) else round(float(v), 6)

        return {
            "ok": self.ok,
            "x_m": num(self.x_m),
            "y_m": num(self.y_m),
            "yaw_deg": num(self.yaw_deg),
            "confidence": round(float(self.confidence), 4),
            "threshold": round(float(self.threshold), 4),
            "reason": self.reason,
            "n_points": self.n_points,
            "yaw_candidates_deg": [[round(y, 2), round(m, 4)] for y, m in self.yaw_candidates_deg],
            "ms": {k: round(v, 3) for k, v in self.ms.items()},
            "refined": self.refined,
            "refine_note": self.refine_note,
            "turn_note": self.turn_note,
            "position_confidence": round(float(self.position_confidence), 4),
            "yaw_confidence": round(float(self.yaw_confidence), 4),
            "centre_xy_m": None if (c := self.centre_xy_m) is None else [
                round(c[0], 6), round(c[1], 6)],
            "level": None if self.level is None else self.level.to_json(),
            "confidence_parts": {"nets": _rounded(self.nets_confidence),
                                 "shape": _rounded(self.shape_confidence)},
            "decided_by": self.decided_by,
            "yaw_free": self.yaw_free,
            "evidence": None if self.evidence is None else self.evidence.to_json(),
        }


def _rounded(v: float) -> float | None:
    return None if math.isnan(v) else round(float(v), 4)


NO_VALID_POINT = "no valid point: every coordinate is NaN or infinite"
NO_POINT_IN_WORKSPACE = "no point in the workspace"


def no_prediction(reason: str, n_points: int = 0, threshold: float = DEFAULT_THRESHOLD
                  ) -> Prediction:
    """The answer where no pose was computed: NaN pose, confidence 0 and why (one line)."""
    return Prediction(math.nan, math.nan, math.nan, 0.0, reason, n_points, threshold)


def unlevel(p: Prediction, corr: LevelCorrection) -> Prediction:
    """A prediction made on a levelled frame, in the caller's base frame (the object on the
    fitted bench: :meth:`LevelCorrection.to_base`), carrying ``corr``; no pose where the bench
    says that ``T_c2b`` is plainly wrong (:attr:`LevelCorrection.calibration_off`: the reason
    names the tilt and height found)."""
    if corr.calibration_off:
        return replace(no_prediction(corr.refusal(), p.n_points, p.threshold), ms=p.ms,
                       level=corr)
    if not corr.applied:
        return replace(p, level=corr)
    x, y, yaw = corr.to_base(p.x_m, p.y_m, p.yaw_deg)
    d_yaw = yaw - p.yaw_deg if p.found else 0.0
    cands = tuple(
        (yaw if k == 0 else (y0 + d_yaw) % 360.0, m)
        for k, (y0, m) in enumerate(p.yaw_candidates_deg)
    )
    return replace(p, x_m=x, y_m=y, yaw_deg=yaw, yaw_candidates_deg=cands, level=corr)
