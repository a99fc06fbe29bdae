"""posevox.voxels.rays: the pixels whose rays can meet the box give every point in it, point
for point; a cloud that is not a pinhole back-projection is refused; a later frame is checked."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "training"))
from synthetic_scenes import camera_T_c2b, organised_scene_c

from posevox.errors import CloudError
from posevox.frames import T_from_Rt
from posevox.sensing.camera import Intrinsics
from posevox.voxels import points_to_base_in_box
from posevox.voxels.rays import fit_pinhole, points_to_base_in_box_rows, ray_spans

K = Intrinsics(width=160, height=120, fx=120.0, fy=121.0, cx=79.3, cy=60.2)
LO, HI = (0.2, 0.0, -0.05), (0.8, 0.5, 0.3)


def test_the_spans_give_every_point_in_the_box_in_the_same_order() -> None:
    T = camera_T_c2b()
    P = organised_scene_c(T, K)
    sp = ray_spans(P, (K.height, K.width), T, LO, HI)
    assert sp is not None
    fx, fy, cx, cy = sp.pinhole
    assert (fx, fy, cx, cy) == pytest.approx((K.fx, K.fy, K.cx, K.cy), abs=1e-3)
    assert 0.05 < sp.share < 0.95  # the camera sees more than the box: part of it is skipped
    for seed in range(4):
        Q = organised_scene_c(T, K, seed)
        assert sp.fits(Q, (K.height, K.width), T, LO, HI)
        want = points_to_base_in_box(Q, T, LO, HI)
        got = points_to_base_in_box_rows(Q, T, LO, HI, sp)
        assert len(want) > 100
        assert np.array_equal(got, want)


def test_a_cloud_off_its_pixels_rays_is_refused_and_a_later_frame_checked() -> None:
    T = camera_T_c2b()
    P = organised_scene_c(T, K)
    shape = (K.height, K.width)
    bent = P.copy()
    r2 = (bent[:, 0] / bent[:, 2]) ** 2 + (bent[:, 1] / bent[:, 2]) ** 2
    bent[:, :2] *= (1.0 + 0.05 * r2)[:, None]  # lens distortion left in: not a pinhole
    assert ray_spans(bent, shape, T, LO, HI) is None
    sp = ray_spans(P, shape, T, LO, HI)
    assert sp is not None
    assert not sp.fits(bent, shape, T, LO, HI)
    assert not sp.fits(P, (K.width, K.height), T, LO, HI)
    moved = T_from_Rt(T[:3, :3], T[:3, 3] + np.array([0.0, 0.0, 0.01]))
    assert not sp.fits(P, shape, moved, LO, HI)
    assert not sp.fits(P, shape, T, LO, (0.9, 0.5, 0.3))


def test_bad_clouds_are_refused_with_the_problem() -> None:
    T = camera_T_c2b()
    P = organised_scene_c(T, K)
    with pytest.raises(CloudError, match="organised"):
        fit_pinhole(P[:-1], (K.height, K.width))
    with pytest.raises(CloudError, match="too few"):
        fit_pinhole(np.full_like(P, np.nan), (K.height, K.width))
    sp = ray_spans(P, (K.height, K.width), T, LO, HI)
    assert sp is not None
    with pytest.raises(CloudError, match="organised"):
        points_to_base_in_box_rows(P[:, :3], T, LO, HI, sp)
