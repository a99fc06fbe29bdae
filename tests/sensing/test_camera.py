"""Intrinsics resampling keeps every pixel's ray."""

from __future__ import annotations

import numpy as np
import pytest

from posevox.errors import ConfigError
from posevox.sensing.camera import KINECT_V2_DEPTH as K
from posevox.sensing.camera import Intrinsics


def _ray(intr: Intrinsics, u: float, v: float) -> np.ndarray:
    return np.array([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy])


def test_downscale_keeps_the_rays_of_block_centres() -> None:
    small = K.scaled(0.25)
    assert (small.width, small.height) == (128, 106)
    # The coarse pixel (u, v) covers fine pixels 4u .. 4u+3: its centre is at fine 4u + 1.5.
    for u, v in [(0, 0), (63, 50), (127, 105)]:
        np.testing.assert_allclose(_ray(small, u, v), _ray(K, 4 * u + 1.5, 4 * v + 1.5))


def test_supersampling_puts_the_middle_ray_on_the_pixel_centre() -> None:
    fine = K.scaled(3)
    assert (fine.width, fine.height) == (3 * K.width, 3 * K.height)
    for u, v in [(0, 0), (255, 211), (511, 423)]:
        np.testing.assert_allclose(_ray(fine, 3 * u + 1, 3 * v + 1), _ray(K, u, v), atol=1e-12)
    back = fine.scaled(1 / 3)
    assert (back.width, back.height) == (K.width, K.height)
    np.testing.assert_allclose([back.fx, back.cx, back.cy], [K.fx, K.cx, K.cy], atol=1e-9)


def test_bad_factor_is_refused() -> None:
    with pytest.raises(ConfigError, match="scale factor"):
        K.scaled(0)
