"""The threshold re-chosen on real frames (posevox.training.trust.real_threshold): no wrong real
answer above it, as many right ones as allowed, and how little a handful of frames proves."""

from __future__ import annotations

import math

import numpy as np
import pytest

from posevox.errors import ConfigError, InputError
from posevox.runtime.verify import FEATURES, Evidence, ShapeTrust, TrustModel, trust_features
from posevox.training.trust import TrustRows, fit_shape_trust, real_threshold


def test_the_real_threshold_trusts_no_wrong_answer_and_says_what_it_proves() -> None:
    # the mustard's case: right answers at 0.42-0.60 below a validation threshold of 0.71;
    # five right answers prove only 55 %: the threshold stays
    conf = [0.42, 0.55, 0.60, 0.48, 0.20, 0.35]
    right = [True, True, True, True, False, True]
    rec = real_threshold(conf, right, 0.71)
    assert rec["threshold"] == pytest.approx(0.71) and not rec["lowered"]
    assert rec["lowest_safe"] == pytest.approx(0.3)  # the floor: the wrong answer is below it
    assert rec["trusted_right"] == 0 and rec["trusted"] == 0 and rec["trusted_before"] == 0
    assert rec["proven_share"] == pytest.approx(0.05 ** (1 / 5), abs=1e-4)
    assert (rec["frames_for_95"], rec["frames_for_99"]) == (59, 299)
    # 59 right answers above 0.5 and the wrong ones below: lowered to the wrong ones' top
    rng = np.random.default_rng(0)
    conf = np.r_[rng.uniform(0.5, 0.7, 59), [0.45, 0.2]]
    right = np.r_[np.ones(59, bool), [False, False]]
    rec = real_threshold(conf, right, 0.71)
    assert rec["lowered"] and rec["threshold"] == pytest.approx(0.45, abs=1e-5)
    assert rec["trusted_right"] == rec["trusted"] == 59 and rec["proven_share"] >= 0.95
    # a wrong answer at 0.8 raises it above the validation's, however few the frames
    rec = real_threshold([0.8, 0.9, 0.95], [False, True, True], 0.71)
    assert 0.8 < rec["threshold"] <= 0.9 and rec["trusted_wrong_before"] == 1
    assert rec["trusted"] == rec["trusted_right"] == 2 and not rec["lowered"]
    # nothing right: nothing proven
    assert real_threshold([0.5], [False], 0.7)["proven_share"] == 0.0
    with pytest.raises(InputError, match="right flags"):
        real_threshold([], [], 0.7)
    with pytest.raises(InputError):
        real_threshold(np.ones(3), np.ones(2, bool), 0.7)


def _rows(n: int, seed: int = 0) -> TrustRows:
    """Synthetic rows: right answers and near starts that fit well, flips that fit as well
    but whose print and nets disagree, shifted starts that fit badly."""
    rng = np.random.default_rng(seed)
    X, err_cm, err_deg, kind, nets = [], [], [], [], []
    for _ in range(n):
        for k, e_cm, e_deg, fit, colour, odds, conf in (
                ("answer", 0.3, 1.0, 1.4, 0.2, 4.5, float(rng.uniform(0.3, 0.9))),
                ("near", 0.3, 1.5, 1.5, 0.2, 4.5, math.nan),
                ("flip", 0.4, 180.0, 1.5, -0.2, -4.5, math.nan),
                ("shift", 2.6, 0.5, 5.0, 0.0, 4.5, math.nan)):
            ev = Evidence(fit_mm=fit + float(rng.normal(0, 0.2)), explained=0.95,
                          supported=0.9, see_through=0.1, yaw_margin_mm=0.0,
                          colour_margin=colour + float(rng.normal(0, 0.05)), yaw_odds=odds)
            X.append(trust_features(ev))
            err_cm.append(e_cm)
            err_deg.append(e_deg)
            kind.append(k)
            nets.append(conf)
    return TrustRows(np.asarray(X), np.asarray(err_cm), np.asarray(err_deg),
                     np.asarray(kind), np.asarray(nets))


def test_the_shape_vouches_for_right_poses_and_keeps_off_the_wrong_ones() -> None:
    rows = _rows(60)
    assert rows.right.sum() == 120 and rows.wrong.sum() == 120
    st = fit_shape_trust(rows, nets_threshold=0.7)
    assert 0.5 <= st.threshold < 1.0
    assert st.info["false_vouch"] <= 0.01
    k = st.info["by_kind"]
    assert k["flip"]["vouched"] == 0 and k["shift"]["vouched"] == 0
    assert k["answer"]["vouched"] > 50  # the answers the nets alone declined, too
    assert st.info["answers_trusted_either"] > st.info["answers_trusted_nets"]
    assert "vouches for a refined pose" in st.info["text"]
    # where nothing tells right from wrong, the shape vouches for nothing
    same = TrustRows(np.zeros_like(rows.X) + rows.X.mean(0), rows.err_cm, rows.err_deg,
                     rows.kind, rows.nets)
    assert fit_shape_trust(same, 0.7).threshold == 1.0


def test_a_model_of_fewer_features_reads_them_by_name() -> None:
    rows = _rows(30, seed=1)
    names = ("fit_mm", "colour_margin")
    cols = [FEATURES.index(n) for n in names]
    m = TrustModel.fit(rows.X[:, cols], rows.right, features=names)
    ev = Evidence(fit_mm=1.4, colour_margin=0.2, yaw_odds=-4.0)
    st = ShapeTrust(m, 0.9)
    assert st.probability(ev) == pytest.approx(float(m.prob(trust_features(ev, names))[0]))
    with pytest.raises(ConfigError, match="unknown features"):
        TrustModel((1.0,), (0.0,), (1.0,), 0.0, ("no_such",))
