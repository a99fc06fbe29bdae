"""The threshold re-chosen on real frames (posevox.training.trust.real_threshold): no wrong real
answer above it, as many right ones as allowed, and how little a handful of frames proves."""

from __future__ import annotations

import numpy as np
import pytest

from posevox.errors import InputError
from posevox.training.trust import real_threshold


def test_the_real_threshold_trusts_no_wrong_answer_and_says_what_it_proves() -> None:
    # the mustard's case: right answers at 0.42-0.60 below a validation threshold of 0.71
    conf = [0.42, 0.55, 0.60, 0.48, 0.20, 0.35]
    right = [True, True, True, True, False, True]
    rec = real_threshold(conf, right, 0.71)
    assert rec["threshold"] == pytest.approx(0.3)  # the floor: the wrong answer is below it
    assert rec["trusted_right"] == 5 and rec["trusted"] == 5 and rec["trusted_before"] == 0
    assert rec["proven_share"] == pytest.approx(0.05 ** (1 / 5), abs=1e-4)
    assert (rec["frames_for_95"], rec["frames_for_99"]) == (59, 299)
    # a wrong answer at 0.8 raises it above the validation's
    rec = real_threshold([0.8, 0.9, 0.95], [False, True, True], 0.71)
    assert 0.8 < rec["threshold"] <= 0.9 and rec["trusted_wrong_before"] == 1
    assert rec["trusted"] == rec["trusted_right"] == 2
    # nothing right: nothing proven
    assert real_threshold([0.5], [False], 0.7)["proven_share"] == 0.0
    with pytest.raises(InputError, match="right flags"):
        real_threshold([], [], 0.7)
    with pytest.raises(InputError):
        real_threshold(np.ones(3), np.ones(2, bool), 0.7)
