"""Structured light and active stereo: each effect checked against what it states."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest

from posevox.errors import ConfigError, InputError
from posevox.lab import CameraConfig, LabConfig
from posevox.lab.render import RenderResult
from posevox.lab.triangulation import (
    ActiveStereoConfig,
    StructuredLightConfig,
    active_stereo_depth,
    correlated_normal,
    disparity_depth_step_m,
    second_view_occluded,
    structured_light_depth,
)
from posevox.sensing.camera import (
    CAMERA_PRESETS,
    XTION_REGISTERED_640,
    Intrinsics,
    camera_preset,
    camera_preset_names,
)

INTR = Intrinsics(160, 120, 150.0, 150.0, 79.5, 59.5)
CAM = CameraConfig(intrinsics=INTR, min_range_m=0.2, max_range_m=6.0)
SL_OFF = StructuredLightConfig.off()
ST_OFF = ActiveStereoConfig.off()


def _render(depth: np.ndarray, *, albedo: float = 0.8, cos: float = 1.0, body: int = -2
            ) -> RenderResult:
    h, w = depth.shape
    return RenderResult(
        depth_m=depth.astype(np.float32),
        void=np.zeros((h, w), bool),
        body_index=np.full((h, w), body, np.int16),
        albedo=np.full((h, w, 3), albedo, np.float32),
        shade=np.ones((h, w), np.float32),
        cos_incidence=np.full((h, w), cos, np.float32),
        T_c2b=np.eye(4),
        intrinsics=Intrinsics(w, h, INTR.fx, INTR.fy, (w - 1) / 2, (h - 1) / 2),
    )


def _model(name: str) -> tuple[Any, Any]:
    """The depth function and the all-off config of a model, by name."""
    if name == "structured_light":
        return structured_light_depth, SL_OFF
    return active_stereo_depth, ST_OFF


def _slanted(z0: float, dz: float = 0.05) -> np.ndarray:
    """A plane whose depth runs from z0 to z0 + dz across the image rows."""
    return np.repeat(np.linspace(z0, z0 + dz, INTR.height)[:, None], INTR.width, 1)


def _level_step(d: np.ndarray) -> float:
    levels = np.unique(d[np.isfinite(d)])
    return float(np.median(np.diff(levels)))


def test_every_effect_off_is_exact() -> None:
    z = _slanted(1.0)
    for out in (structured_light_depth(_render(z), CAM, SL_OFF, np.random.default_rng(0)),
                active_stereo_depth(_render(z), CAM, ST_OFF, np.random.default_rng(0))):
        np.testing.assert_allclose(out, z, rtol=1e-6)


def test_structured_light_depth_step_grows_with_z_squared() -> None:
    cfg = dataclasses.replace(SL_OFF, quantise_disparity=True)
    steps = {}
    for z0 in (1.0, 2.0):
        d = structured_light_depth(_render(_slanted(z0, 0.1 * z0**2)), CAM, cfg,
                                   np.random.default_rng(0))
        steps[z0] = _level_step(d)
        assert steps[z0] == pytest.approx(
            disparity_depth_step_m(z0 + 0.05 * z0**2, cfg.focal_px, cfg.baseline_m), rel=0.08)
    assert steps[2.0] / steps[1.0] == pytest.approx(4.0, rel=0.15)
    # The Kinect v1's own numbers: 2.9 mm levels at 1 m (the real frames in ../shared show 3 mm).
    assert disparity_depth_step_m(1.0, 570.3, 0.075) == pytest.approx(0.00292, abs=1e-5)


@pytest.mark.parametrize("model", ["structured_light", "active_stereo"])
def test_disparity_noise_sigma_grows_with_z_squared(model: str) -> None:
    fn, off = _model(model)
    cfg = dataclasses.replace(off, disparity_noise=True)
    sigma_d = cfg.disparity_sigma_px if model == "structured_light" else cfg.subpixel_px
    sig = {}
    for z in (0.8, 1.6):
        d = fn(_render(np.full((120, 160), z)), CAM, cfg, np.random.default_rng(1))
        sig[z] = float(np.std(d - z))
        expected = z**2 * sigma_d / (cfg.focal_px * cfg.baseline_m)
        assert sig[z] == pytest.approx(expected, rel=0.15)
    assert sig[1.6] / sig[0.8] == pytest.approx(4.0, rel=0.15)
    # The scale a randomised sample draws multiplies it.
    d2 = fn(_render(np.full((120, 160), 1.6)), CAM, cfg, np.random.default_rng(1), 2.0)
    assert float(np.std(d2 - 1.6)) == pytest.approx(2 * sig[1.6], rel=0.05)


def test_noise_is_spatially_correlated_over_the_window() -> None:
    rng = np.random.default_rng(2)
    white = correlated_normal((200, 200), 0.0, rng)
    blobs = correlated_normal((200, 200), 2.0, rng)
    for f in (white, blobs):
        assert float(np.std(f)) == pytest.approx(1.0, rel=0.1)

    def neighbour_corr(f: np.ndarray) -> float:
        return float(np.corrcoef(f[:, :-1].ravel(), f[:, 1:].ravel())[0, 1])

    assert abs(neighbour_corr(white)) < 0.05
    assert neighbour_corr(blobs) > 0.8


def _box_on_plane(z_near: float = 1.0, z_far: float = 1.5) -> np.ndarray:
    z = np.full((120, 160), z_far)
    z[30:90, 60:100] = z_near
    return z


@pytest.mark.parametrize("side", [1, -1])
def test_projector_shadow_lies_beside_near_objects_away_from_the_projector(side: int) -> None:
    cfg = dataclasses.replace(SL_OFF, shadows=True, projector_side=side)
    d = structured_light_depth(_render(_box_on_plane()), CAM, cfg, np.random.default_rng(0))
    holes = np.isnan(d)
    width = INTR.fx * cfg.baseline_m * (1 / 1.0 - 1 / 1.5)  # 3.75 px
    rows = holes[30:90]
    if side == 1:  # projector at +x: the shadow falls on the -x (left) side of the box
        band, other = rows[:, 60 - 8:60], rows[:, 100:108]
    else:
        band, other = rows[:, 100:108], rows[:, 60 - 8:60]
    assert band.sum(axis=1).mean() == pytest.approx(width, abs=1.0)
    assert not other.any() and not holes[:30].any() and not holes[90:].any()
    assert not np.isnan(d[30:90, 60:100]).any()  # the box itself is lit


def test_second_view_occlusion_is_the_ordering_test() -> None:
    z = _box_on_plane()
    occ = second_view_occluded(z, 150.0, 0.075, 1)
    # Each occluded pixel's ray to the projector (at +x) passes in front of the box: its
    # projector coordinate lies inside the box's projector span.
    u = np.arange(160)[None, :].repeat(120, 0)
    up = u - 150.0 * 0.075 / z
    box_lo, box_hi = 60 - 150 * 0.075 / 1.0, 99 - 150 * 0.075 / 1.0
    assert np.all((up[occ] > box_lo - 0.5) & (up[occ] < box_hi + 0.5))
    assert not occ[np.isnan(z)].any()


def test_stereo_invalid_band_at_the_left_edge_and_left_right_occlusion() -> None:
    cfg = dataclasses.replace(ST_OFF, occlusion=True)
    d = active_stereo_depth(_render(np.full((120, 160), 1.0)), CAM, cfg, np.random.default_rng(0))
    band = INTR.fx * cfg.baseline_m / 1.0  # 7.5 px the right imager does not see
    holes_per_row = np.isnan(d).sum(axis=1)
    assert holes_per_row.mean() == pytest.approx(band, abs=1.0)
    assert np.isnan(d[:, :7]).all() and not np.isnan(d[:, 9:]).any()


def test_stereo_fattens_the_foreground_into_the_background() -> None:
    cfg = dataclasses.replace(ST_OFF, edge_fattening=True, fatten_px=2, fatten_prob=1.0)
    z = _box_on_plane()
    d = active_stereo_depth(_render(z), CAM, cfg, np.random.default_rng(0))
    grown = (d < 1.2) & (z > 1.2)
    assert grown.any()
    assert np.all(d[grown] == pytest.approx(1.0))  # the box's own depth, outside the box
    rows, cols = np.nonzero(grown)
    assert np.all((cols >= 58) & (cols < 102) & (rows >= 28) & (rows < 92))
    assert d[60, 55] == pytest.approx(1.5)  # farther than fatten_px: untouched


def test_holes_at_depth_edges() -> None:
    cfg = dataclasses.replace(SL_OFF, edge_holes=True, edge_prob=1.0, edge_band_px=1)
    d = structured_light_depth(_render(_box_on_plane()), CAM, cfg, np.random.default_rng(0))
    assert np.isnan(d[60, 59]) and np.isnan(d[60, 60]) and np.isnan(d[29, 80])
    assert np.isfinite(d[60, 57]) and np.isfinite(d[60, 62]) and np.isfinite(d[10, 10])


@pytest.mark.parametrize("model", ["structured_light", "active_stereo"])
def test_dark_shiny_and_grazing_surfaces_lose_their_pattern(model: str) -> None:
    fn, base = _model(model)
    z = np.full((120, 160), 1.0)
    rng = np.random.default_rng(3)
    dark_cfg = dataclasses.replace(base, dark_dropout=True)
    dark = fn(_render(z, albedo=0.0), CAM, dark_cfg, rng)
    assert np.isnan(dark).mean() == pytest.approx(base.dark_max_prob, abs=0.03)
    assert np.isfinite(fn(_render(z, albedo=0.9), CAM, dark_cfg, rng)).all()
    spec_cfg = dataclasses.replace(base, specular_dropout=True)
    facing_object = fn(_render(z, cos=1.0, body=0), CAM, spec_cfg, rng)
    assert np.isnan(facing_object).mean() == pytest.approx(base.specular_prob, abs=0.03)
    assert np.isfinite(fn(_render(z, cos=1.0, body=-2), CAM, spec_cfg, rng)).all()
    assert np.isfinite(fn(_render(z, cos=0.9, body=0), CAM, spec_cfg, rng)).all()
    graze_cfg = dataclasses.replace(base, grazing_dropout=True)
    grazing = fn(_render(z, cos=float(np.cos(np.radians(89.0)))), CAM, graze_cfg, rng)
    assert np.isnan(grazing).all()


def test_range_and_millimetre_output() -> None:
    cfg = dataclasses.replace(ST_OFF, quantise=True)
    z = _slanted(1.0)
    z[0, 0], z[1, 1] = 0.1, 7.0
    d = active_stereo_depth(_render(z), CAM, cfg, np.random.default_rng(0))
    assert np.isnan(d[0, 0]) and np.isnan(d[1, 1])
    ok = np.isfinite(d)
    np.testing.assert_allclose(d[ok] * 1000, np.round(d[ok] * 1000), atol=1e-3)


def test_bad_configs_are_refused() -> None:
    with pytest.raises(ConfigError, match="structured_light: baseline_m"):
        StructuredLightConfig(baseline_m=0.0)
    with pytest.raises(ConfigError, match="projector_side"):
        StructuredLightConfig(projector_side=0)
    with pytest.raises(ConfigError, match="active_stereo: need 0 <= grazing_start_deg"):
        ActiveStereoConfig(grazing_start_deg=80.0, grazing_end_deg=70.0)
    with pytest.raises(ConfigError, match="depth_model"):
        LabConfig(depth_model="lidar")


def test_camera_presets_and_their_lab() -> None:
    assert camera_preset_names() == ["kinect_v2", "xtion", "d435"]
    for alias in ("kinect_v1", "PrimeSense", "xtion", "Kinect-V1"):
        assert camera_preset(alias) is CAMERA_PRESETS["xtion"]
    with pytest.raises(InputError, match="unknown camera 'kinect3': use one of kinect_v2, "
                                         "xtion, d435"):
        camera_preset("kinect3")
    xtion = LabConfig.for_camera("xtion", object="mug")
    assert xtion.depth_model == "structured_light" and xtion.object == "mug"
    assert xtion.camera.intrinsics == XTION_REGISTERED_640
    assert (xtion.camera.min_range_m, xtion.camera.max_range_m) == (0.45, 4.0)
    assert xtion.structured_light.focal_px == 570.3
    d435 = LabConfig.for_camera("d435")
    assert d435.depth_model == "active_stereo" and d435.active_stereo.baseline_m == 0.05
    assert d435.describe()["active_stereo"]["sources"]["disparity_noise"].startswith("Intel")
    assert LabConfig.for_camera("kinect_v2").depth_model == "time_of_flight"
    T = np.eye(4)
    T[:3, :3] = [[1, 0, 0], [0, 0, 1], [0, -1, 0]]
    T[:3, 3] = [0.5, -0.6, 0.3]
    own = Intrinsics(320, 240, 260.0, 260.0, 160.0, 120.0)
    cal = LabConfig.for_camera("xtion", T_c2b=T, intrinsics=own)
    assert cal.camera.intrinsics == own and np.array_equal(np.asarray(cal.camera.T_c2b), T)
