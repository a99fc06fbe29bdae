"""Whether and how to grasp from one pose estimate: the planner's trust rules.

The estimator's :class:`~posevox.runtime.Prediction` says how far each part of the pose can be
trusted: ``confidence = position_confidence x yaw_confidence``, the run's ``threshold``, and
the modes of the yaw posterior (``yaw_candidates_deg``, with their mass). A grasp always needs
the position; whether it needs the yaw depends on the strategy
(:class:`~posevox.grasp.strategies.YawDependence`): a mug's rim grasp holds at every yaw about
the rim's axis, its handle grasp does not. So the decision is made per prediction and per
strategy, by the first rule that applies:

``no_pose``             nothing was found: decline.
``position_untrusted``  ``position_confidence`` under the threshold: decline (every grasp needs
                        the position).
``confident``           ``Prediction.ok`` (the estimator's own gate, unchanged): every strategy.
``yaw_free``            the position is trusted, the yaw is not: the strategies that hold at any
                        yaw about their axis (``symmetry: any``) are planned at the estimate.
``yaw_tolerance``       the position is trusted, the yaw is not, and every yaw candidate, folded
                        by the strategy's symmetry, lies within its ``tolerance_deg`` of one yaw
                        (the middle of their arc), where the yaw posterior holds at least
                        ``min_candidate_mass`` within ``tolerance_deg`` of that yaw (folded by
                        the strategy's symmetry; where the prediction carries no posterior, the
                        candidates' own mass): the strategy is planned at that yaw.
``yaw_ambiguous``       otherwise: decline, naming the candidates and what each strategy needs.

Declined counts as a failure in the trials. The candidate-mass condition is there because the
modes list where the posterior peaks, not where the truth may lie: on the lab's YCB mug with
the handle hidden, estimates with 85-90 % of the posterior within 20 degrees of one yaw were
still 25-46 degrees off (docs/grasping.md), so a tolerance covers only a posterior that its
listed modes explain (a flip between sharp modes, not a spread).

Trying each candidate in turn (the issue's "try each") is not done: with an order-1 grasp the
approach at a wrong candidate drives the fingers into the object (a handle grasp turned 90
degrees meets the mug's body), and nothing model-free here can check that it would not; see
docs/grasping.md for what would make it safe.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from posevox.errors import ConfigError
from posevox.frames import angle_diff_deg
from posevox.grasp.strategies import GraspStrategy, StrategySet

__all__ = ["DECLINE_RULES", "EXECUTE_RULES", "DecisionConfig", "GraspDecision", "decide_grasp",
           "fold_arc"]

EXECUTE_RULES = ("confident", "yaw_free", "yaw_tolerance")
DECLINE_RULES = ("no_pose", "position_untrusted", "yaw_ambiguous")


@dataclass(frozen=True)
class DecisionConfig:
    """How far a prediction is trusted.

    Attributes:
        min_position_confidence: the position is trusted at or above this; None: the
            prediction's own threshold (the run's, or the caller's ``min_confidence``).
        min_candidate_mass: the yaw candidates' summed mass (each a 15-degree window of the
            posterior) below which a tolerance covers nothing: the rest of the posterior is
            spread where no candidate says.
        use_symmetry: False: decline every prediction that is not ``ok`` (the gate before the
            strategies declared their yaw dependence).
    """

    min_position_confidence: float | None = None
    min_candidate_mass: float = 0.8
    use_symmetry: bool = True

    def __post_init__(self) -> None:
        if self.min_position_confidence is not None and not (
                0.0 <= self.min_position_confidence <= 1.0):
            raise ConfigError(f"min_position_confidence must be in [0, 1], got "
                              f"{self.min_position_confidence}")
        if not 0.0 <= self.min_candidate_mass <= 1.0:
            raise ConfigError(f"min_candidate_mass must be in [0, 1], got "
                              f"{self.min_candidate_mass}")


@dataclass(frozen=True)
class GraspDecision:
    """What to do with one prediction.

    Attributes:
        rule: the rule that decided (one of :data:`EXECUTE_RULES` or :data:`DECLINE_RULES`;
            where several strategies are allowed by different rules, the first of
            ``confident``, ``yaw_free``, ``yaw_tolerance`` among them).
        reason: one line: why it declines, or what allowed the strategies.
        strategies: the strategies to plan at the estimated pose, each already turned to the
            yaw it is to be planned at (empty when declining).
        rules: the rule that allowed each strategy, by name.
        yaw_deg: the object yaw each allowed strategy is planned for, by name (degrees, base
            frame): the estimate's, or for ``yaw_tolerance`` the middle of the candidates' arc.
    """

    rule: str
    reason: str
    strategies: tuple[GraspStrategy, ...] = ()
    rules: dict[str, str] = field(default_factory=dict)
    yaw_deg: dict[str, float] = field(default_factory=dict)

    @property
    def execute(self) -> bool:
        """Some strategy may be planned."""
        return bool(self.strategies)

    def strategy_set(self, base: StrategySet) -> StrategySet:
        """The allowed strategies as a set of ``base``'s object (for the planner)."""
        return replace(base, strategies=self.strategies)

    def to_json(self) -> dict[str, Any]:
        """``rule``, ``reason``, the allowed strategies with their rules and planned yaws."""
        return {"rule": self.rule, "reason": self.reason, "allowed": dict(self.rules),
                "yaw_deg": {k: round(v, 2) for k, v in self.yaw_deg.items()}}


def fold_arc(yaws_deg: list[float], period_deg: float) -> tuple[float, float]:
    """The shortest arc holding every yaw, folded modulo ``period_deg`` (360 / the order).

    Returns:
        (middle_deg, half_width_deg): the arc's middle in [0, period) and half its width.
    """
    if not yaws_deg:
        raise ValueError("fold_arc: no yaw")
    a = np.sort(np.mod(np.asarray(yaws_deg, dtype=np.float64), period_deg))
    gaps = np.diff(np.r_[a, a[0] + period_deg])  # gap after each angle, the last wrapping
    k = int(np.argmax(gaps))
    start = a[(k + 1) % len(a)]  # the arc starts after the largest gap
    width = period_deg - float(gaps[k])
    return float((start + width / 2.0) % period_deg), width / 2.0


def _fmt_candidates(cands: tuple[tuple[float, float], ...]) -> str:
    return ", ".join(f"{y:.0f} ({m:.2f})" for y, m in cands)


def decide_grasp(pred: Any, strategies: StrategySet,
                 cfg: DecisionConfig | None = None) -> GraspDecision:
    """Decide, for one prediction, which strategies may be planned (see the module docstring).

    Args:
        pred: a :class:`posevox.runtime.Prediction` (``found``, ``ok``, ``yaw_deg``,
            ``position_confidence``, ``yaw_confidence``, ``threshold``, ``yaw_candidates_deg``).
        strategies: the object's strategies.
        cfg: the trust settings.

    Returns:
        A :class:`GraspDecision`; its strategies are to be planned at
        ``upright_pose(pred.x_m, pred.y_m, pred.yaw_deg)``.
    """
    cfg = cfg or DecisionConfig()
    if not pred.found:
        return GraspDecision("no_pose", pred.reason or "no pose")
    every = tuple(strategies.strategies)
    if pred.ok:
        return GraspDecision("confident", f"confidence {pred.confidence:.2f} >= "
                             f"{pred.threshold:.2f}", every,
                             dict.fromkeys(strategies.names(), "confident"),
                             dict.fromkeys(strategies.names(), float(pred.yaw_deg)))
    min_pos = pred.threshold if cfg.min_position_confidence is None \
        else cfg.min_position_confidence
    if pred.position_confidence < min_pos:
        return GraspDecision("position_untrusted",
                             f"position confidence {pred.position_confidence:.2f} < "
                             f"{min_pos:.2f}: {pred.reason or 'low confidence'}")
    cands = tuple(pred.yaw_candidates_deg) or ((float(pred.yaw_deg), 0.0),)
    head = (f"yaw confidence {pred.yaw_confidence:.2f}, position {pred.position_confidence:.2f}"
            f"; yaw candidates {_fmt_candidates(cands)}")
    if not cfg.use_symmetry:
        return GraspDecision("yaw_ambiguous", f"{head}; strategies' yaw symmetry not used")
    cand_mass = float(sum(m for _, m in cands))
    allowed: list[GraspStrategy] = []
    rules: dict[str, str] = {}
    yaws: dict[str, float] = {}
    needs: list[str] = []
    for s in every:
        dep = s.yaw
        if dep.free:
            allowed.append(s)
            rules[s.name] = "yaw_free"
            yaws[s.name] = float(pred.yaw_deg)
            continue
        mid, half = fold_arc([y for y, _ in cands], dep.period_deg())
        # the chance the grasp's tolerance holds, as the posterior sees it
        within = pred.yaw_mass_within(mid, dep.tolerance_deg, dep.period_deg())
        mass = cand_mass if within is None else within
        if half <= dep.tolerance_deg and mass >= cfg.min_candidate_mass:
            # plan it at the arc's middle: the strategy turned about its axis by the difference
            period = dep.period_deg()
            delta = float(angle_diff_deg(mid, float(pred.yaw_deg), period))
            allowed.append(s.turned(delta))
            rules[s.name] = "yaw_tolerance"
            yaws[s.name] = float((pred.yaw_deg + delta) % 360.0)
            continue
        why = dep.describe()
        if half > dep.tolerance_deg:
            why += f"; candidates span +-{half:.0f} deg"
        else:
            why += (f"; {mass:.2f} of the yaw within +-{dep.tolerance_deg:.0f} deg "
                    f"(< {cfg.min_candidate_mass:.2f})")
        needs.append(f"{s.name}: {why}")
    if not allowed:
        return GraspDecision("yaw_ambiguous", f"{head}; no strategy covers them ("
                             + "; ".join(needs) + ")")
    rule = next(r for r in EXECUTE_RULES if r in rules.values())
    text = ", ".join(f"{n} {r}" for n, r in rules.items())
    return GraspDecision(rule, f"{head}; planned with {text}", tuple(allowed), rules, yaws)
