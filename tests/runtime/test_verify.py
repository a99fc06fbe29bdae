"""The verifier (posevox.runtime.verify): the reference cloud at the right pose explains the
frame and is not seen through, at a wrong one it is; a shape the same turned half way has no
yaw margin, its print has a colour margin; the trust model separates what it was fitted on and
reads back what it wrote."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_refine import CAMERA_B, _handled_box, _refiner, _slab, _view

from posevox.errors import ConfigError, InputError
from posevox.geometry import fuse_views
from posevox.runtime.refine import Refiner
from posevox.runtime.verify import (
    FEATURES,
    Evidence,
    ShapeTrust,
    TrustModel,
    Verifier,
    VerifyConfig,
    trust_features,
)


def _frame(mesh: trimesh.Trimesh, pose: tuple[float, float, float], seed: int) -> np.ndarray:
    """The object's visible points at ``pose`` and a bench of 0.6 x 0.5 m behind it (z = 0)."""
    rng = np.random.default_rng(seed)
    bench = np.c_[rng.uniform(0.2, 0.8, 20000), rng.uniform(0.0, 0.5, 20000),
                  rng.normal(0.0, 0.001, 20000)]
    return np.vstack([_view(mesh, pose, seed), bench])


@pytest.fixture(scope="module")
def handled() -> Verifier:
    ref = _refiner(_handled_box())
    return Verifier(ref.reference, refiner=ref)


def test_the_right_pose_explains_the_frame_and_a_wrong_one_does_not(handled: Verifier) -> None:
    truth = (0.5, 0.25, 40.0)
    P = _frame(_handled_box(), truth, 11)
    right = handled.evidence(P, *truth, CAMERA_B)
    assert right.fit_mm < 2.0 and right.explained > 0.9
    assert right.see_through < 0.1 and right.supported > 0.9
    assert right.n_points > 1000 and right.n_rays > 500
    # the handle tells the yaw: the turned pose explains the held-out points far worse
    assert right.yaw_margin_mm > 1.0
    strict = Verifier(handled.reference, VerifyConfig(slack_m=0.0), refiner=handled.refiner)
    for wrong in ((0.52, 0.25, 40.0), (0.5, 0.25, 60.0), (0.56, 0.3, 40.0)):
        ev = handled.evidence(P, *wrong, CAMERA_B)
        assert ev.fit_mm > right.fit_mm + 1.5, (wrong, ev)
        # a ray passing within slack_m (8 mm) of the surface counts as at it: 2 cm off, the
        # band seen past is 12 mm wide instead of 20; a turn by 20 deg moves the silhouette
        # less than that (the fit tells it)
        if wrong[2] == truth[2]:
            assert ev.see_through > right.see_through + 0.05, (wrong, ev)
        assert strict.evidence(P, *wrong, CAMERA_B).see_through > ev.see_through + 0.02, wrong
    js = right.to_json()
    assert js["colour_margin"] is None and js["n_points"] == right.n_points  # no colour given
    nothing = handled.evidence(P[:10], *truth, CAMERA_B)
    assert nothing.n_points <= 10 and math.isnan(nothing.fit_mm)
    with pytest.raises(InputError, match="expected an"):
        handled.evidence(np.zeros((5, 2)), *truth, CAMERA_B)
    blind = handled.evidence(P, *truth, None)  # no camera: no ray test
    assert math.isnan(blind.see_through) and blind.fit_mm < 2.0


def _painted_slab_views(poses: list[tuple[float, float, float]], seed0: int) -> list[np.ndarray]:
    """Views of the slab with colour: its +x half red, its -x half blue (object frame)."""
    out = []
    for k, pose in enumerate(poses):
        P = _view(_slab(), pose, seed0 + k)
        a = math.radians(pose[2])
        x_o = math.cos(a) * (P[:, 0] - pose[0]) + math.sin(a) * (P[:, 1] - pose[1])
        rgb = np.where((x_o > 0)[:, None], [0.9, 0.2, 0.1], [0.1, 0.2, 0.9])
        out.append(np.c_[P, rgb])
    return out


def test_a_shape_the_same_turned_has_no_yaw_margin_but_its_print_tells() -> None:
    rng = np.random.default_rng(3)
    poses = [(float(rng.uniform(0.3, 0.7)), float(rng.uniform(0.15, 0.35)), 10.0 * k)
             for k in range(36)]
    views = _painted_slab_views(poses, 100)
    ref = fuse_views(views, [p[:2] for p in poses], [p[2] for p in poses], camera_b=CAMERA_B)
    v = Verifier(ref, refiner=Refiner(ref, camera_b=CAMERA_B))
    truth = (0.45, 0.25, 70.0)
    P = _painted_slab_views([truth], 7)[0]
    right = v.evidence(P, *truth, CAMERA_B)
    flipped = v.evidence(P, truth[0], truth[1], truth[2] + 180.0, CAMERA_B)
    assert abs(right.yaw_margin_mm) < 0.5 and abs(flipped.yaw_margin_mm) < 0.5
    assert right.fit_mm < 2.0 and flipped.fit_mm < 2.0  # the shape cannot tell
    assert right.colour_margin > 0.5 and flipped.colour_margin < -0.5  # the print can
    # the colours of another camera (other gains per channel) tell it as well
    P2 = P.copy()
    P2[:, 3:6] = np.clip(P2[:, 3:6] * [0.6, 1.1, 0.8] + 0.05, 0.0, 1.0)
    assert v.evidence(P2, *truth, CAMERA_B).colour_margin > 0.5


def test_the_trust_model_separates_and_reads_back() -> None:
    rng = np.random.default_rng(0)
    good = [Evidence(fit_mm=float(rng.uniform(0.5, 2.0)), explained=0.95, supported=0.9,
                     see_through=float(rng.uniform(0, 0.1)), yaw_margin_mm=1.5,
                     colour_margin=0.3) for _ in range(40)]
    bad = [Evidence(fit_mm=float(rng.uniform(3.0, 6.0)), explained=0.4, supported=0.5,
                    see_through=float(rng.uniform(0.2, 0.7)), yaw_margin_mm=-0.5,
                    colour_margin=-0.2) for _ in range(40)]
    X = np.stack([trust_features(e) for e in good + bad])
    assert X.shape == (80, len(FEATURES))
    y = np.r_[np.ones(40, bool), np.zeros(40, bool)]
    m = TrustModel.fit(X, y)
    p = m.prob(X)
    assert p[:40].min() > 0.9 and p[40:].max() < 0.1
    back = TrustModel.from_json(m.to_json())
    assert np.allclose(back.prob(X), p, atol=1e-5)
    # a feature not measured counts against the pose
    assert m.prob(trust_features(Evidence())[None, :])[0] < 0.1
    with pytest.raises(InputError, match="right and wrong"):
        TrustModel.fit(X[:40], y[:40])
    with pytest.raises(ConfigError, match="not a trust model"):
        TrustModel.from_json({"weights": [1.0]})
    st = ShapeTrust(m, 0.9)
    # on the networks' scale: the shape's threshold lands on theirs, 0 and 1 stay
    assert st.on_scale_of(0.9, 0.7) == pytest.approx(0.7)
    assert st.on_scale_of(0.0, 0.7) == 0.0 and st.on_scale_of(1.0, 0.7) == pytest.approx(1.0)
    assert st.on_scale_of(0.95, 0.7) > 0.7 > st.on_scale_of(0.85, 0.7)
    stats = {"trust": st.to_json()}
    again = ShapeTrust.from_stats(stats, "stats.json")
    assert again is not None and again.threshold == pytest.approx(0.9)
    assert again.probability(good[0]) == pytest.approx(st.probability(good[0]), abs=1e-5)
    assert ShapeTrust.from_stats({}, "stats.json") is None
    with pytest.raises(ConfigError, match=r"stats\.json"):
        ShapeTrust.from_stats({"trust": {"threshold": 0.9}}, "stats.json")
    with pytest.raises(ConfigError):
        VerifyConfig(tau_m=0.0)
