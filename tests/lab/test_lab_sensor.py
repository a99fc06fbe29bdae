"""Sensor effects one at a time, on synthetic exact renders."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from posevox.errors import ConfigError
from posevox.lab import CameraConfig, LightConfig, NoiseConfig
from posevox.lab.render import RenderResult
from posevox.lab.sensor import kinect_axial_sigma_m, sensor_depth, sensor_rgb
from posevox.sensing.camera import Intrinsics

INTR = Intrinsics(64, 48, 50.0, 50.0, 31.5, 23.5)
CAM = CameraConfig(intrinsics=INTR)
OFF = NoiseConfig.off()


def _flat(depth: float = 1.0, albedo: float = 0.8, cos: float = 1.0) -> RenderResult:
    h, w = INTR.height, INTR.width
    return RenderResult(
        depth_m=np.full((h, w), depth, np.float32),
        void=np.zeros((h, w), bool),
        body_index=np.zeros((h, w), np.int16),
        albedo=np.full((h, w, 3), albedo, np.float32),
        shade=np.ones((h, w), np.float32),
        cos_incidence=np.full((h, w), cos, np.float32),
        T_c2b=np.eye(4),
        intrinsics=INTR,
    )


def _only(**kw: object) -> NoiseConfig:
    return dataclasses.replace(OFF, **kw)  # type: ignore[arg-type]


def test_off_switches_every_effect_off() -> None:
    switches = [f.name for f in dataclasses.fields(NoiseConfig) if f.type in (bool, "bool")]
    assert len(switches) == 7
    assert not any(getattr(OFF, s) for s in switches)
    assert all(getattr(NoiseConfig(), s) for s in switches)


def test_exact_depth_passes_through_with_voids_and_range() -> None:
    r = _flat(1.234567)
    r.void[3, 4] = True
    r.depth_m[5, 6] = 0.3  # closer than the Kinect's 0.5 m
    r.depth_m[7, 8] = np.nan
    d = sensor_depth(r, CAM, OFF, np.random.default_rng(0))
    assert d[0, 0] == np.float32(1.234567)
    assert np.isnan(d[3, 4]) and np.isnan(d[5, 6]) and np.isnan(d[7, 8])
    assert np.isfinite(d).sum() == d.size - 3


def test_axial_noise_follows_fankhauser_and_grows_with_distance_and_angle() -> None:
    assert kinect_axial_sigma_m(np.float32(1.0), np.float32(0.0)) == pytest.approx(1.3e-3)
    s = kinect_axial_sigma_m(np.array([1.0, 2.0, 3.0]), np.zeros(3))
    assert np.all(np.diff(s) > 0)
    s = kinect_axial_sigma_m(np.full(3, 1.0), np.radians([0.0, 40.0, 70.0]))
    assert np.all(np.diff(s) > 0)
    d = sensor_depth(_flat(2.0), CAM, _only(axial_noise=True), np.random.default_rng(0))
    assert np.std(d - 2.0) == pytest.approx(kinect_axial_sigma_m(np.float32(2.0), 0.0), rel=0.1)


def test_flying_pixels_lie_between_foreground_and_background() -> None:
    r = _flat(1.5)
    r.depth_m[:, :32] = 1.0
    d = sensor_depth(r, CAM, _only(flying_pixels=True, flying_prob=1.0), np.random.default_rng(0))
    edge = d[:, 31:33]
    assert np.all((edge > 1.0) & (edge < 1.5))
    np.testing.assert_array_equal(d[:, :31], 1.0)
    np.testing.assert_array_equal(d[:, 33:], 1.5)


def test_dark_and_grazing_surfaces_lose_returns() -> None:
    rng = np.random.default_rng(0)
    dark = sensor_depth(_flat(albedo=0.0), CAM, _only(dark_dropout=True), rng)
    assert np.isnan(dark).mean() == pytest.approx(0.5, abs=0.05)  # dark_max_prob
    white = sensor_depth(_flat(albedo=0.9), CAM, _only(dark_dropout=True), rng)
    assert np.isfinite(white).all()
    graze = sensor_depth(_flat(cos=np.cos(np.radians(88.0))), CAM, _only(grazing_dropout=True), rng)
    assert np.isnan(graze).all()
    facing = sensor_depth(_flat(cos=1.0), CAM, _only(grazing_dropout=True), rng)
    assert np.isfinite(facing).all()


def test_quantisation_to_millimetres() -> None:
    d = sensor_depth(_flat(1.23456), CAM, _only(quantise=True), np.random.default_rng(0))
    np.testing.assert_allclose(d, 1.235, atol=1e-6)


def test_colour_lighting_change_and_noise() -> None:
    r = _flat(albedo=0.5)
    light = LightConfig()
    exact = sensor_rgb(r, light, OFF, np.random.default_rng(0))
    assert np.all(exact == 128)
    a = sensor_rgb(r, light, _only(lighting_change=True), np.random.default_rng(1))
    b = sensor_rgb(r, light, _only(lighting_change=True), np.random.default_rng(2))
    assert len(np.unique(a.reshape(-1, 3), axis=0)) == 1  # one change for the whole frame
    assert not np.array_equal(a, b)
    n = sensor_rgb(r, light, _only(colour_noise=True), np.random.default_rng(0)).astype(float)
    assert np.std(n - 128) == pytest.approx(2.5, rel=0.15)


def test_bad_noise_config_is_refused() -> None:
    with pytest.raises(ConfigError, match="flying_prob"):
        NoiseConfig(flying_prob=1.5)
    with pytest.raises(ConfigError, match="grazing"):
        NoiseConfig(grazing_start_deg=80.0, grazing_end_deg=70.0)
