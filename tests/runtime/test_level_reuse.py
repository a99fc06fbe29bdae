"""The bench-plane fit reused over frames (posevox.runtime.level_reuse): a still camera reuses
the fit and answers as a fresh fit of that frame does; a bench that moved by a few millimetres
or half a degree is fitted again on that very frame; every N frames it is fitted anyway."""

from __future__ import annotations

import numpy as np
import pytest
from test_level import WS, _scene, _tilted

from posevox.errors import ConfigError
from posevox.runs.config import LevelConfig
from posevox.runtime.level import LevelCorrection, level_box, level_frame
from posevox.runtime.level_reuse import LevelReuse, LevelTracker, check_plane
from posevox.voxels import select_in_box


def _frame(seed: int, tilt: float = 2.0, dz: float = 0.006) -> np.ndarray:
    """A frame of one camera: fresh noise and a fresh object draw, the same bench."""
    P, _ = _tilted(_scene(np.random.default_rng(seed)), tilt, 45.0, (0.5, 0.25), dz)
    return select_in_box(P, *level_box(WS, LevelConfig()))


def test_a_still_camera_reuses_the_fit_and_gives_a_fresh_fits_answer() -> None:
    cfg = LevelConfig()
    tr = LevelTracker(WS, cfg, LevelReuse(every=10))
    P = _frame(0)
    out0, c0 = tr(P)
    fresh0, f0 = level_frame(P, WS, cfg)
    assert c0.reuse.startswith("fitted") and c0.T_fix == f0.T_fix
    assert np.array_equal(out0, fresh0)
    # the same frame again: the kept fit is that frame's fit, so the answer is the same
    out1, c1 = tr(P)
    assert c1.reuse.startswith("reused: fitted 1 frame(s) ago")
    assert np.array_equal(out1, fresh0) and c1.T_fix == f0.T_fix
    # other frames of the same bench: reused, within the fit's own noise of a fresh fit
    for seed in range(1, 5):
        Q = _frame(seed)
        out, c = tr(Q)
        _, f = level_frame(Q, WS, cfg)
        assert c.reuse.startswith("reused"), c.reuse
        assert c.applied and abs(c.dz_m - f.dz_m) < 3e-4 and abs(c.tilt_deg - f.tilt_deg) < 0.05
        assert len(out) == pytest.approx(len(level_frame(Q, WS, cfg)[0]), rel=0.01)
    assert c.to_json()["reuse"] == c.reuse


@pytest.mark.parametrize(("tilt", "dz", "what"), [(2.0, 0.009, "offset"), (2.5, 0.006, "tilt"),
                                                  (2.0, 0.0035, "offset")])
def test_a_moved_bench_is_fitted_again_on_that_frame(tilt: float, dz: float, what: str) -> None:
    cfg = LevelConfig()
    tr = LevelTracker(WS, cfg, LevelReuse(every=100))
    tr(_frame(0))
    assert tr(_frame(1))[1].reuse.startswith("reused")
    moved = _frame(2, tilt=tilt, dz=dz)
    out, c = tr(moved)
    assert c.reuse.startswith("fitted: moved") and what in c.reuse, c.reuse
    fresh, f = level_frame(moved, WS, cfg)
    assert c.T_fix == f.T_fix and np.array_equal(out, fresh)


def test_every_n_frames_and_refusals_are_fitted_afresh() -> None:
    cfg = LevelConfig()
    tr = LevelTracker(WS, cfg, LevelReuse(every=3))
    notes = [tr(_frame(k))[1].reuse for k in range(7)]
    assert [n.split(":")[0] for n in notes] == ["fitted", "reused", "reused", "fitted",
                                                "reused", "reused", "fitted"]
    assert notes[3] == "fitted: every 3 frames"
    # a frame without bench is refused; nothing is kept, so the next is fitted
    P = _frame(0)
    out, c = tr(P[P[:, 2] > 0.03])  # the bench hidden: only the objects' tops
    assert c.reuse.startswith("fitted: only") and not c.applied and c.reason
    assert tr(P)[1].reuse == "fitted: no fit kept"
    # levelling off: the frame is cut as level_frame cuts it, nothing to reuse
    off = LevelConfig(enabled=False)
    out, c = LevelTracker(WS, off, LevelReuse())(P)
    assert np.array_equal(out, level_frame(P, WS, off)[0]) and c.reuse == ""


def test_the_check_measures_offset_and_tilt() -> None:
    P = _frame(0, tilt=0.0, dz=0.0)
    T_fix = np.eye(4)
    T_fix[2, 3] = -0.002  # the kept plane 2 mm above this bench
    c = check_plane(P, T_fix, WS, LevelConfig(), 10)
    assert c.offset_m == pytest.approx(-0.002, abs=3e-4) and c.tilt_deg < 0.1
    assert 0.8 < c.share <= 1.0 and 0.001 < c.spread_m < 0.003  # the bench's 2 mm noise
    with pytest.raises(ConfigError, match="every"):
        LevelReuse(every=0)


def test_from_camera_is_to_base_then_the_tracker_in_one_pass() -> None:
    """The live chain's one-pass form: the camera's points through the kept correction
    composed with T_c2b give the tracker's points and check (within float32 rounding); with no
    fit kept, a refit due or a moved bench it declines and the frame takes the two steps."""
    from posevox.frames import T_from_Rt
    from posevox.voxels import points_to_base_in_box

    cfg = LevelConfig()
    rng = np.random.default_rng(7)
    a = np.deg2rad(35.0)
    R = np.array([[1.0, 0.0, 0.0], [0.0, np.cos(a), -np.sin(a)], [0.0, np.sin(a), np.cos(a)]])
    T_c2b = T_from_Rt(R, [0.5, -0.4, 0.7])
    T_b2c = np.linalg.inv(T_c2b)

    def camera(seed: int, **kw: float) -> np.ndarray:
        P = _frame(seed, **kw)
        Q = P.copy()
        Q[:, :3] = P[:, :3] @ T_b2c[:3, :3].T + T_b2c[:3, 3]
        far = rng.uniform(-2, 2, (500, 6)).astype(np.float32)  # outside every box
        far[:, 2] = 5.0
        return np.concatenate([Q, far]).astype(np.float32)

    def two_steps(tr: LevelTracker, C: np.ndarray) -> tuple[np.ndarray, LevelCorrection]:
        return tr(points_to_base_in_box(C, T_c2b, *level_box(WS, cfg)))

    one, two = (LevelTracker(WS, cfg, LevelReuse(every=4)) for _ in range(2))
    C0 = camera(0)
    assert one.from_camera(C0, T_c2b) is None  # no fit kept
    two_steps(one, C0), two_steps(two, C0)
    for seed in (1, 2):
        C = camera(seed)
        times: dict[str, float] = {}
        got = one.from_camera(C, T_c2b, times_ms=times)
        assert got is not None and set(times) == {"to_base", "level"}
        ref, ref_c = two_steps(two, C)
        out, c = got
        assert c.reuse.split(";")[0] == ref_c.reuse.split(";")[0], (c.reuse, ref_c.reuse)
        assert c.reuse == ref_c.reuse  # the same sample: the same check, to the note's digits
        assert out.shape == ref.shape and np.abs(out - ref).max() < 1e-6
    assert one.from_camera(camera(3), T_c2b) is not None
    C4 = camera(4)
    assert one.from_camera(C4, T_c2b) is None  # the 5th frame: a refit is due (every 4)
    assert two_steps(one, C4)[1].reuse == "fitted: every 4 frames"
    assert one.from_camera(camera(5), T_c2b) is not None
    assert one.from_camera(camera(6, dz=0.009), T_c2b) is None  # the bench moved
