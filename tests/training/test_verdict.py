"""The confidence threshold chosen on validation, the verdict against chance and the targets,
and the calibration figures."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from synthetic_scenes import write_dataset

from posevox.errors import InputError
from posevox.training.verdict import (
    Answers,
    calibration,
    chance_baseline,
    choose_threshold,
    judge,
    plot_reliability,
)


def _brute(c: np.ndarray, r: np.ndarray, target: float, floor: float, need: int) -> float | None:
    """The lowest t >= floor (among floor and the observed values) meeting the target."""
    for t in sorted({floor, *c[c >= floor].tolist()}):
        acc = c >= t
        if acc.sum() >= need and r[acc].mean() >= target:
            return t
    return None


@pytest.mark.parametrize("seed", range(25))
def test_choose_threshold_is_the_lowest_that_reaches_the_target(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(20, 300))
    c = np.round(rng.random(n), 2)  # ties on purpose
    r = rng.random(n) < np.clip(c + rng.uniform(-0.2, 0.3), 0, 1)  # right more often when sure
    target = float(rng.choice([0.9, 0.95, 0.99]))
    ch = choose_threshold(c, r, target=target, floor=0.3, min_accepted=10)
    expect = _brute(c, r, target, 0.3, 10)
    acc = c >= ch.threshold
    assert ch.n == n and ch.n_accepted == acc.sum()
    assert ch.share_declined == pytest.approx(1 - acc.mean())
    if expect is None:
        assert not ch.reached
    elif ch.rule == "unseen":  # nothing wrong above the floor: raised to the 1 - target quantile
        assert r[c >= 0.3].all() and ch.threshold > expect and ch.reached
    else:
        assert ch.reached and ch.threshold == pytest.approx(expect)
        assert r[acc].mean() >= target and ch.share_right == pytest.approx(r[acc].mean())
    assert ch.threshold >= 0.3


def test_threshold_floor_and_unreachable_target() -> None:
    c = np.linspace(0.0, 1.0, 101)
    # everything right: the lowest allowed threshold, the floor
    ch = choose_threshold(c, np.ones(101, bool), floor=0.3)
    assert ch.reached and ch.threshold == pytest.approx(0.3) and ch.share_right == 1.0
    # right only above 0.6: 0.6 exactly, 40 % declined
    ch = choose_threshold(c, c >= 0.6 - 1e-9)
    assert ch.reached and ch.threshold == pytest.approx(0.6)
    assert ch.share_declined == pytest.approx(60 / 101)
    # one in two right whatever the confidence: not reached, told so
    r = np.arange(101) % 2 == 0
    ch = choose_threshold(c, r)
    assert not ch.reached and "not reached" in ch.describe()
    # nothing passes the floor: everything declined
    ch = choose_threshold(np.full(30, 0.1), np.ones(30, bool))
    assert not ch.reached and ch.share_declined == 1.0 and ch.threshold > 0.1
    with pytest.raises(InputError, match="as many right flags"):
        choose_threshold([0.5, 0.6], [True])
    with pytest.raises(InputError, match="n > 0"):
        choose_threshold([], [])


def test_calibration_ece_and_shares() -> None:
    rng = np.random.default_rng(0)
    c = rng.random(20000)
    honest = rng.random(20000) < c  # right with the stated probability
    cal = calibration(c, honest, 0.5)
    assert cal["ece"] < 0.02
    assert cal["share_right_above"] == pytest.approx(honest[c >= 0.5].mean())
    assert cal["share_declined"] == pytest.approx((c < 0.5).mean())
    assert sum(b["n"] for b in cal["bins"]) == 20000
    over = calibration(np.full(1000, 0.9), np.arange(1000) % 2 == 0, 0.5)
    assert over["ece"] == pytest.approx(0.4)  # says 90 %, right 50 %
    assert over["share_right_above"] == pytest.approx(0.5) and over["share_declined"] == 0.0
    none = calibration(np.full(10, 0.2), np.zeros(10, bool), 0.5)
    assert none["share_right_above"] is None and none["share_declined"] == 1.0


def test_reliability_png(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    c = rng.random(300)
    cal = calibration(c, rng.random(300) < c, 0.42)
    plot_reliability(tmp_path / "r.png", cal, "test")
    assert (tmp_path / "r.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_answers_count_misses_and_negatives_as_wrong() -> None:
    a = Answers.from_predictions(
        [[0.5, 0.2], [np.nan, np.nan], [0.5, 0.2], [0.5, 0.2]],
        [10.0, np.nan, 10.0, 17.0],
        [0.9, 0.0, 0.8, 0.9],
        [[0.505, 0.2], [0.5, 0.2], [np.nan, np.nan], [0.5, 0.2]],
        [12.0, 0.0, np.nan, 10.0],
        [True, True, False, True],
    )
    assert a.right.tolist() == [True, False, False, False]
    assert a.e_xy_cm[0] == pytest.approx(0.5) and np.isinf(a.e_xy_cm[1])


def test_judge_levels() -> None:
    rng = np.random.default_rng(2)
    xy = rng.uniform([0.1, 0.1], [0.9, 0.4], (400, 2))
    yaw = rng.uniform(0, 360, 400)
    chance = chance_baseline(xy[:300], yaw[:300], xy[300:], yaw[300:])
    assert 10 < chance["e_xy_cm"] < 20 and 80 < chance["yaw_err_deg"] <= 90
    v = judge({"e_xy_cm": 22.0, "yaw_err_deg": 82.0, "within_1cm_5deg": 0.0}, chance)
    assert v["level"] == "guessing" and v["text"].startswith("no better than guessing: more data")
    v = judge({"e_xy_cm": 0.3, "yaw_err_deg": 80.0, "within_1cm_5deg": 0.05}, chance)
    assert v["level"] == "guessing" and v["text"].startswith("yaw no better than guessing")
    v = judge({"e_xy_cm": 0.6 * chance["e_xy_cm"], "yaw_err_deg": 85.0,
               "within_1cm_5deg": 0.0}, chance)
    assert v["text"].startswith("position little better than guessing, yaw no better than "
                                "guessing: more data needed")
    v = judge({"e_xy_cm": 2.0, "yaw_err_deg": 8.0, "within_1cm_5deg": 0.4}, chance)
    assert v["level"] == "short" and "x, y <= 1 cm" in v["text"]
    v = judge({"e_xy_cm": 0.1, "yaw_err_deg": 0.6, "within_1cm_5deg": 0.99}, chance)
    assert v["level"] == "meets" and v["skill"]["e_xy_cm"] > 0.9


def test_training_writes_threshold_and_verdict(tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    from posevox.cli.main import main
    from posevox.runtime import Estimator

    data = write_dataset(tmp_path / "data", 12, seed=8)
    run = tmp_path / "run"
    assert main(["train", str(data), "--out", str(run), "--epochs", "1", "--no-int8"]) == 0
    cap = capsys.readouterr()
    out = cap.out + cap.err
    stats = json.loads((run / "stats.json").read_text())
    # one epoch on 7 training scenes cannot learn: the run says so, and trusts nothing it says
    assert stats["verdict"]["level"] == "guessing"
    assert "verdict: " in out and "better than guessing" in out and "more data needed" in out
    assert "confidence threshold" in out
    t = stats["confidence_threshold"]
    assert 0.3 <= t <= 1.0 and stats["threshold"]["n"] == stats["dataset"]["n_val"]
    assert Estimator.load(run).threshold == t


def test_share_lower_bound_is_clopper_pearson() -> None:
    from posevox.training.verdict import share_lower_bound

    for n in (10, 89, 300):  # all right: the bound is 0.05 ** (1 / n)
        assert share_lower_bound(n, n) == pytest.approx(0.05 ** (1 / n))
    assert share_lower_bound(0, 10) == 0.0 and share_lower_bound(5, 0) == 0.0
    rng = np.random.default_rng(3)  # covers the true share about 95 % of the time
    hits = sum(share_lower_bound(int((rng.random(100) < 0.9).sum()), 100) <= 0.9
               for _ in range(400))
    assert 0.92 <= hits / 400 <= 0.99
    ch = choose_threshold(np.linspace(0.3, 1.0, 89), np.ones(89, bool))
    assert ch.share_right_low95 == pytest.approx(0.05 ** (1 / 89))
    assert "at least 96.7 % with 95 % confidence" in ch.describe()


def test_a_validation_without_wrong_answers_does_not_leave_the_threshold_at_the_floor() -> None:
    """200 right answers at 0.6-0.95: validation bounds nothing, so the threshold is where all
    but 1 % of them are, not the floor; one wrong answer among them (99.5 % right at the floor)
    bounds nothing either and gives the same (issue 29: it had put the threshold at the floor);
    enough wrong ones and the data choose."""
    c = np.linspace(0.6, 0.95, 200)
    ch = choose_threshold(c, np.ones(200, bool))
    assert ch.rule == "unseen" and ch.reached
    assert ch.threshold == pytest.approx(float(np.quantile(c, 0.01, method="lower")))
    assert ch.n_accepted == 199 and ch.share_right == 1.0
    assert "unlike what validation checked" in ch.describe()
    r = np.ones(200, bool)
    r[50] = False
    one = choose_threshold(c, r)
    assert one.rule == "unseen" and one.threshold == pytest.approx(ch.threshold)
    r[:8] = False  # the 8 least sure wrong: 96 % right at the floor, the target is above them
    ch = choose_threshold(c, r)
    assert ch.rule == "target" and ch.threshold == pytest.approx(c[8])
