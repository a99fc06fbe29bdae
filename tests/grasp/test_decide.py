"""The planner's trust rules: which strategies a prediction may use, given what its yaw
candidates and each strategy's declared yaw dependence say."""

from __future__ import annotations

import math

import numpy as np
import pytest

from posevox.errors import ConfigError
from posevox.frames import T_from_Rt
from posevox.grasp.decide import DecisionConfig, decide_grasp, fold_arc
from posevox.grasp.strategies import ANY, GraspStrategy, StrategySet, YawDependence
from posevox.runtime import Prediction

_TOP = np.diag([1.0, -1.0, -1.0])  # top-down, fingers across the object's y


def _strategy(name: str, yaw: YawDependence, x_m: float = 0.05) -> GraspStrategy:
    return GraspStrategy(name, T_from_Rt(_TOP, [x_m, 0.0, 0.08]),
                         T_from_Rt(_TOP, [x_m, 0.0, 0.18]), yaw=yaw)


HANDLE = _strategy("handle", YawDependence(1, (0.0, 0.0), 20.0))
RIM = _strategy("rim", YawDependence(ANY, (-0.02, 0.017)), x_m=-0.06)
BODY2 = _strategy("body", YawDependence(2, (0.0, 0.0), 10.0), x_m=0.0)


def _pred(yaw: float, cands: tuple[tuple[float, float], ...], pos: float = 0.97,
          yaw_conf: float = 0.2, threshold: float = 0.5) -> Prediction:
    return Prediction(0.4, 0.3, yaw, pos * yaw_conf, "yaw ambiguous", 5000, threshold, cands,
                      position_confidence=pos, yaw_confidence=yaw_conf)


# a hidden handle: the posterior spread over a quarter turn, modes 30 degrees apart
HIDDEN = _pred(104.8, ((104.8, 0.28), (70.1, 0.11), (131.4, 0.06)))


def test_a_yaw_ambiguous_prediction_executes_a_yaw_free_strategy_only() -> None:
    assert not HIDDEN.ok  # the estimator's own gate is left as it is
    d = decide_grasp(HIDDEN, StrategySet("mug", (HANDLE, RIM)))
    assert d.execute and d.rule == "yaw_free"
    assert [s.name for s in d.strategies] == ["rim"] and d.rules == {"rim": "yaw_free"}
    np.testing.assert_allclose(d.strategies[0].T_g2o, RIM.T_g2o)  # planned as taught
    assert d.yaw_deg == {"rim": pytest.approx(104.8)}
    assert "105 (0.28)" in d.reason and d.to_json()["allowed"] == {"rim": "yaw_free"}


def test_a_yaw_ambiguous_prediction_with_order_1_strategies_declines_with_the_reason() -> None:
    d = decide_grasp(HIDDEN, StrategySet("mug", (HANDLE,)))
    assert not d.execute and d.rule == "yaw_ambiguous" and d.strategies == ()
    # the reason names the candidates and what the strategy needs, in one line
    assert "70 (0.11)" in d.reason and "handle: needs the yaw (+-20 deg)" in d.reason
    assert "span +-31 deg" in d.reason and "\n" not in d.reason
    # switched off, even the yaw-free strategy is not used
    off = decide_grasp(HIDDEN, StrategySet("mug", (RIM,)), DecisionConfig(use_symmetry=False))
    assert not off.execute and off.rule == "yaw_ambiguous"


def test_an_untrusted_position_declines_whatever_the_strategies() -> None:
    d = decide_grasp(_pred(90.0, ((90.0, 0.3),), pos=0.4), StrategySet("mug", (RIM,)))
    assert not d.execute and d.rule == "position_untrusted" and "0.40 < 0.50" in d.reason
    # the caller's own position threshold
    d = decide_grasp(_pred(90.0, ((90.0, 0.3),), pos=0.4), StrategySet("mug", (RIM,)),
                     DecisionConfig(min_position_confidence=0.3))
    assert d.rule == "yaw_free"
    none = Prediction(math.nan, math.nan, math.nan, 0.0, "no point in the workspace")
    assert decide_grasp(none, StrategySet("mug", (RIM,))).rule == "no_pose"


def test_a_confident_prediction_may_use_every_strategy() -> None:
    p = _pred(30.0, ((30.0, 0.7),), yaw_conf=0.7)
    assert p.ok
    d = decide_grasp(p, StrategySet("mug", (HANDLE, RIM)))
    assert d.rule == "confident" and [s.name for s in d.strategies] == ["handle", "rim"]


def test_a_flip_folds_onto_an_order_2_strategy_and_is_planned_at_the_arc_middle() -> None:
    # two sharp modes half a turn apart, holding most of the posterior
    flip = _pred(10.0, ((10.0, 0.46), (196.0, 0.42)))
    d = decide_grasp(flip, StrategySet("bottle", (HANDLE, BODY2)))
    assert d.rule == "yaw_tolerance" and d.rules == {"body": "yaw_tolerance"}
    # folded modulo 180: 10 and 16; the middle, 13, is 3 degrees from the estimate
    turned = d.strategies[0]
    np.testing.assert_allclose(turned.T_g2o, BODY2.yaw.turn(3.0) @ BODY2.T_g2o, atol=1e-12)
    assert d.yaw_deg == {"body": pytest.approx(13.0)}
    # the same modes with too little of the posterior in them: the rest is spread
    thin = _pred(10.0, ((10.0, 0.30), (196.0, 0.25)))
    d = decide_grasp(thin, StrategySet("bottle", (BODY2,)))
    assert d.rule == "yaw_ambiguous" and "0.55 of the yaw within +-10 deg (< 0.80)" in d.reason


def test_the_posterior_within_the_tolerance_decides_where_the_prediction_carries_it() -> None:
    """One mode holding 0.55 in its 15-degree window but 0.9 within the strategy's +-10 deg
    (folded by its order 2): planned; the same posterior spread wider: declined."""
    p = np.zeros(72)
    p[[70, 71, 0, 1, 2]] = [0.1, 0.2, 0.3, 0.2, 0.1]  # -10 .. +10 deg round 0
    p[36] = 0.05  # a little at 180, which order 2 folds onto 0
    p[18] = 0.05
    sharp = Prediction(0.4, 0.3, 0.0, 0.2, "", 5000, 0.5, ((0.0, 0.55),),
                       position_confidence=0.97, yaw_confidence=0.2, yaw_probs=tuple(p))
    assert sharp.yaw_mass_within(0.0, 10.0, 180.0) == pytest.approx(0.95)
    assert sharp.yaw_mass_within(0.0, 10.0) == pytest.approx(0.9)
    d = decide_grasp(sharp, StrategySet("bottle", (BODY2,)))
    assert d.rule == "yaw_tolerance" and d.yaw_deg == {"body": pytest.approx(0.0)}
    wide = np.full(72, 1.0 / 72)
    spread = Prediction(0.4, 0.3, 0.0, 0.2, "", 5000, 0.5, ((0.0, 0.55),),
                        position_confidence=0.97, yaw_confidence=0.2, yaw_probs=tuple(wide))
    d = decide_grasp(spread, StrategySet("bottle", (BODY2,)))
    assert d.rule == "yaw_ambiguous" and "0.14 of the yaw within +-10 deg" in d.reason
    assert Prediction(0.4, 0.3, 0.0, 0.2).yaw_mass_within(0.0, 10.0) is None


def test_fold_arc_takes_the_shortest_arc_across_zero() -> None:
    mid, half = fold_arc([350.0, 10.0], 360.0)
    assert mid == pytest.approx(0.0, abs=1e-9) and half == pytest.approx(10.0)
    mid, half = fold_arc([10.0, 196.0], 180.0)
    assert mid == pytest.approx(13.0) and half == pytest.approx(3.0)
    assert fold_arc([42.0], 360.0) == (pytest.approx(42.0), 0.0)
    with pytest.raises(ConfigError):
        DecisionConfig(min_candidate_mass=1.5)


def test_turning_a_strategy_about_its_axis_keeps_its_distance_to_the_axis() -> None:
    ax = np.array([-0.02, 0.017])

    def polar(T: np.ndarray) -> tuple[float, float]:
        dx, dy = T[:2, 3] - ax
        return float(np.hypot(dx, dy)), math.degrees(math.atan2(dy, dx))

    r0, a0 = polar(RIM.T_g2o)
    for turn in (0.0, 45.0, 180.0, 300.0):
        t = RIM.turned(turn)
        r, a = polar(t.T_g2o)
        assert r == pytest.approx(r0) and t.T_g2o[2, 3] == pytest.approx(RIM.T_g2o[2, 3])
        assert (a - a0 - turn + 180.0) % 360.0 - 180.0 == pytest.approx(0.0, abs=1e-9)
        # the gripper turns with it: the closing direction stays radial
        np.testing.assert_allclose(t.T_g2o[:3, :3], RIM.yaw.turn(turn)[:3, :3] @ RIM.T_g2o[:3, :3])
    assert RIM.yaw.turns_deg(90.0) == [0.0, 90.0, 180.0, 270.0]
    assert BODY2.yaw.turns_deg(90.0) == [0.0, 180.0]
    assert HANDLE.yaw.turns_deg(90.0) == [0.0]
