"""SLERP labels and drop reasons on synthetic MoCap tracks; the clock offset estimator."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from posevox.errors import LabellingError
from posevox.frames import yaw_deg_from_T
from posevox.labelling import (
    MocapTrack,
    MotionLimits,
    estimate_clock_offset,
    label_poses,
    poses_at,
)

RATE = 120.0


def _track(
    t_s: np.ndarray, xyz: np.ndarray, yaw_deg: np.ndarray, tilt_deg: float = 0.0
) -> MocapTrack:
    yaw = np.asarray(yaw_deg, dtype=float).reshape(-1, 1)
    R = Rotation.from_euler("x", tilt_deg, degrees=True) * Rotation.from_euler(
        "z", yaw, degrees=True
    )
    return MocapTrack(
        np.round(t_s * 1e9).astype(np.int64), xyz.astype(float), R.as_quat(), np.arange(len(t_s))
    )


def test_slerp_between_samples_is_exact() -> None:
    t = np.array([0.0, 0.01, 0.02])
    tr = _track(t, np.array([[0, 0, 0], [0.01, 0, 0], [0.02, 0, 0]]), np.array([10, 30, 50]))
    T = poses_at(tr, [5_000_000, 12_500_000])
    assert T[0, 0, 3] == pytest.approx(0.005) and yaw_deg_from_T(T[0]) == pytest.approx(20.0)
    assert yaw_deg_from_T(T[1]) == pytest.approx(35.0)
    assert np.isnan(poses_at(tr, [30_000_000])).all()  # outside the stream


def test_each_drop_reason() -> None:
    t = np.arange(0, 4.0, 1 / RATE)
    xyz = np.tile([0.3, 0.2, 0.0], (t.size, 1))
    yaw = np.full(t.size, 40.0)
    moving = (t > 1.0) & (t < 1.5)
    xyz[moving, 0] += 0.2 * (t[moving] - 1.0)  # 0.2 m/s
    xyz[t >= 1.5, 0] += 0.1
    yaw[(t > 2.0) & (t < 2.5)] += 30 * (t[(t > 2.0) & (t < 2.5)] - 2.0)  # 30 deg/s, in place
    yaw[t >= 2.5] += 15
    tr = _track(t, xyz, yaw)
    tr.position_m[(t > 0.6) & (t < 0.8)] = np.nan  # tracking lost
    tr.quat_xyzw[(t > 0.6) & (t < 0.8)] = np.nan
    keep = ~((t > 3.0) & (t < 3.3))  # dropout: rows missing
    tr = MocapTrack(tr.stamp_ns[keep], tr.position_m[keep], tr.quat_xyzw[keep], tr.lines[keep])
    q = np.array([0.3, 0.7, 1.25, 1.75, 2.25, 2.75, 3.15, 3.6, 4.5])
    lab = label_poses(tr, np.round(q * 1e9).astype(np.int64), MotionLimits())
    assert lab.reason.tolist() == [
        None,
        "tracking_lost",
        "moving",
        None,
        "moving",
        None,
        "mocap_too_far",
        None,
        "mocap_too_far",
    ]
    assert lab.counts() == {"mocap_too_far": 2, "tracking_lost": 1, "moving": 2, "tilted": 0}
    assert lab.speed_m_s[2] == pytest.approx(0.2, rel=1e-3)
    assert lab.angular_speed_deg_s[4] == pytest.approx(30.0, rel=1e-3)
    assert lab.T_o2b[3, 0, 3] == pytest.approx(0.4)
    assert yaw_deg_from_T(lab.T_o2b[5]) == pytest.approx(55.0)
    tilted = label_poses(_track(t, xyz, yaw, tilt_deg=8.0), [int(0.3e9)], MotionLimits())
    assert tilted.reason.tolist() == ["tilted"] and tilted.tilt_deg[0] == pytest.approx(8.0)


def _steps(rng: np.random.Generator, t: np.ndarray) -> np.ndarray:
    """Positions of an object that rests 1 s and moves 0.5 s, eight times."""
    out = np.zeros((t.size, 3))
    p = rng.uniform(0.1, 0.4, 3)
    for i in range(8):
        q = rng.uniform(0.1, 0.4, 3)
        a = 0.5 + i * 1.5 + 1.0
        u = np.clip((t - a) / 0.5, 0, 1)
        s = 10 * u**3 - 15 * u**4 + 6 * u**5
        out += np.where((t >= a)[:, None], (q - p) * s[:, None], 0)
        p = q
    return out


@pytest.mark.parametrize("offset_s", [0.1234, -3.21, 1_700_000_000.0487])
def test_clock_offset_is_recovered(offset_s: float) -> None:
    rng = np.random.default_rng(1)
    t_m = np.arange(0, 13.0, 1 / RATE)
    path = _steps(np.random.default_rng(2), t_m)
    tr = _track(t_m, path + rng.normal(0, 1e-4, path.shape), np.zeros(t_m.size))
    t_c = np.arange(0.8, 12.5, 1 / 10)  # 10 Hz camera on its own clock
    true_pos = np.stack([np.interp(t_c, t_m, path[:, a]) for a in range(3)], axis=1)
    # The cloud centroid follows the object partly (clutter dilutes it) plus noise.
    centroids = 0.4 * true_pos + 0.1 + rng.normal(0, 5e-4, true_pos.shape)
    stamps = np.round((t_c + offset_s) * 1e9).astype(np.int64)
    est = estimate_clock_offset(tr, stamps, centroids)
    assert abs(est.offset_ns / 1e9 - offset_s) < 0.003
    assert est.score > 0.9 and est.estimated


def test_no_shared_motion_is_a_clear_error() -> None:
    t_m = np.arange(0, 13.0, 1 / RATE)
    tr = _track(t_m, _steps(np.random.default_rng(2), t_m), np.zeros(t_m.size))
    stamps = np.round(np.arange(1, 12, 0.1) * 1e9).astype(np.int64)
    noise = np.random.default_rng(3).normal(0, 1e-3, (stamps.size, 3))
    with pytest.raises(LabellingError, match=r"agree poorly.*--clock-offset-s"):
        estimate_clock_offset(tr, stamps, noise, where="rec.bag")
    with pytest.raises(LabellingError, match="no motion"):
        estimate_clock_offset(tr, stamps, np.zeros((stamps.size, 3)))


def test_a_cut_mocap_stream_is_named_not_the_recording() -> None:
    t_m = np.arange(0, 0.2, 1 / RATE)  # what a MoCap export cut after 0.2 s leaves
    tr = _track(t_m, _steps(np.random.default_rng(2), t_m), np.zeros(t_m.size))
    tr.source = "take.csv"
    stamps = np.round(np.arange(0, 6, 0.25) * 1e9).astype(np.int64)
    centroids = np.random.default_rng(4).normal(0, 0.01, (stamps.size, 3))
    with pytest.raises(LabellingError) as err:
        estimate_clock_offset(tr, stamps, centroids, where="rec.bag")
    msg = str(err.value)
    assert msg.startswith("take.csv: the MoCap stream covers 0.19 s") and "rec.bag" not in msg
    assert "truncated" in msg and "--clock-offset-s" in msg
