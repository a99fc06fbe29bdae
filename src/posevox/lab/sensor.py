"""Sensor realism: what a Kinect v2 does to the exact render.

Each effect is switchable in :class:`NoiseConfig` and draws from its own child of the frame's
random generator, so turning one effect off leaves the others' noise unchanged. Depth effects, in
the order applied:

1. **Flying (mixed) pixels** at depth edges. A time-of-flight pixel that straddles a depth jump
   integrates light from both surfaces and reports a depth between them, on its own ray
   (Sarbolandi et al. 2015, "Kinect range sensing: structured-light versus time-of-flight
   Kinect", CVIU 139, Sec. on mixed pixels; Lachat et al. 2015, "Assessment and calibration of
   a RGB-D camera (Kinect v2 sensor) towards a potential use for close-range 3D modeling",
   Remote Sensing 7, who see them at every object edge). Here a pixel whose 4-neighbour differs
   by more than ``flying_edge_m`` is, with probability ``flying_prob``, moved to
   ``z + a (z_nb - z)``, ``a ~ U(0, 1)``.
2. **Axial noise** growing with distance and incidence angle, Gaussian with the form fitted by
   Fankhauser et al. 2015 ("Kinect v2 for mobile robot navigation: evaluation and modeling",
   ICAR), ``sigma_z [mm] = 1.5 - 0.5 z + 0.3 z^2 + 0.1 z^1.5 theta^2 / (pi/2 - theta)^2`` with
   z in metres and theta the incidence angle; capped at ``axial_cap_m`` near 90 degrees. The
   coefficients are those of that paper's fit as we read it; ``axial_scale`` scales them.
3. **Missing returns at grazing angles**: returns fade as the incidence angle nears 90 degrees
   (Fankhauser et al. 2015 report no valid depth beyond about 70-80 degrees); the drop
   probability rises linearly from 0 at ``grazing_start_deg`` to 1 at ``grazing_end_deg``.
4. **Missing returns on dark surfaces**: a low-reflectivity surface returns too little of the
   modulated infrared light for a valid phase (Sarbolandi et al. 2015; Lachat et al. 2015 on
   black surfaces). The drop probability is ``dark_max_prob * (1 - L / dark_albedo)`` for
   albedo luminance ``L < dark_albedo`` (visible albedo stands in for infrared reflectivity).
5. **Range**: depths outside the camera's [min_range_m, max_range_m] give no return (always on;
   it is the camera's specification, not noise).
6. **Quantisation**: the Kinect v2 reports depth in whole millimetres (``depth_step_m``).

Colour effects: a per-frame **lighting change** (one gain, one offset and a white balance gain per
channel, as auto exposure and white balance do between frames) and per-pixel Gaussian **colour
noise** (``colour_sigma`` in 8-bit units).
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from posevox.errors import ConfigError
from posevox.lab.camera import CameraConfig, LightConfig
from posevox.lab.render import RenderResult

__all__ = ["NoiseConfig", "kinect_axial_sigma_m", "sensor_depth", "sensor_rgb"]

_SOURCES = {
    "flying_pixels": "Sarbolandi et al. 2015 (CVIU 139); Lachat et al. 2015 (Remote Sens. 7)",
    "axial_noise": "Fankhauser et al. 2015, Kinect v2 for mobile robot navigation (ICAR)",
    "grazing_dropout": "Fankhauser et al. 2015",
    "dark_dropout": "Sarbolandi et al. 2015; Lachat et al. 2015",
    "quantise": "Kinect v2 depth output in millimetres",
    "lighting_change": "auto exposure / white balance between frames",
    "colour_noise": "per-pixel sensor noise",
}


@dataclass(frozen=True)
class NoiseConfig:
    """Which sensor effects are on, and their strength (see the module docstring for sources).

    Attributes:
        flying_pixels: mixed depths at depth edges; ``flying_edge_m`` (jump to a 4-neighbour
            that counts as an edge), ``flying_prob`` (chance an edge pixel is mixed).
        axial_noise: Gaussian depth noise growing with distance and angle; ``axial_scale``
            multiplies Fankhauser et al.'s sigma, ``axial_cap_m`` caps it.
        grazing_dropout: no return at grazing angles, between ``grazing_start_deg`` and
            ``grazing_end_deg`` (incidence angle, degrees).
        dark_dropout: no return on dark surfaces: below albedo luminance ``dark_albedo`` with
            probability up to ``dark_max_prob``.
        quantise: round depth to ``depth_step_m``.
        lighting_change: per-frame gain in ``gain_range``, offset in ``offset_range`` (8-bit
            units) and per-channel white balance gain in [1 - white_balance, 1 + white_balance].
        colour_noise: per-pixel Gaussian noise of ``colour_sigma`` (8-bit units).
    """

    flying_pixels: bool = True
    flying_edge_m: float = 0.02
    flying_prob: float = 0.5
    axial_noise: bool = True
    axial_scale: float = 1.0
    axial_cap_m: float = 0.03
    grazing_dropout: bool = True
    grazing_start_deg: float = 70.0
    grazing_end_deg: float = 87.0
    dark_dropout: bool = True
    dark_albedo: float = 0.12
    dark_max_prob: float = 0.5
    quantise: bool = True
    depth_step_m: float = 0.001
    lighting_change: bool = True
    gain_range: tuple[float, float] = (0.8, 1.2)
    offset_range: tuple[float, float] = (-12.0, 12.0)
    white_balance: float = 0.06
    colour_noise: bool = True
    colour_sigma: float = 2.5

    def __post_init__(self) -> None:
        def need(ok: bool, what: str) -> None:
            if not ok:
                raise ConfigError(f"noise: {what}")

        need(self.flying_edge_m > 0, f"flying_edge_m must be positive, got {self.flying_edge_m}")
        need(0 <= self.flying_prob <= 1, f"flying_prob must be in [0, 1], got {self.flying_prob}")
        need(self.axial_scale >= 0, f"axial_scale must be >= 0, got {self.axial_scale}")
        need(self.axial_cap_m > 0, f"axial_cap_m must be positive, got {self.axial_cap_m}")
        need(
            0 <= self.grazing_start_deg < self.grazing_end_deg <= 90,
            f"need 0 <= grazing_start_deg < grazing_end_deg <= 90, got "
            f"{self.grazing_start_deg}, {self.grazing_end_deg}",
        )
        need(0 < self.dark_albedo <= 1, f"dark_albedo must be in (0, 1], got {self.dark_albedo}")
        need(0 <= self.dark_max_prob <= 1, f"dark_max_prob must be in [0, 1]: {self.dark_max_prob}")
        need(self.depth_step_m > 0, f"depth_step_m must be positive, got {self.depth_step_m}")
        need(
            len(self.gain_range) == 2 and 0 < self.gain_range[0] <= self.gain_range[1],
            f"gain_range must be (lo, hi) with 0 < lo <= hi, got {self.gain_range}",
        )
        need(
            len(self.offset_range) == 2 and self.offset_range[0] <= self.offset_range[1],
            f"offset_range must be (lo, hi) with lo <= hi, got {self.offset_range}",
        )
        need(0 <= self.white_balance < 1, f"white_balance must be in [0, 1): {self.white_balance}")
        need(self.colour_sigma >= 0, f"colour_sigma must be >= 0, got {self.colour_sigma}")

    @classmethod
    def off(cls) -> NoiseConfig:
        """Every effect off: depth is the exact ray depth (range limits still apply)."""
        return cls(
            flying_pixels=False, axial_noise=False, grazing_dropout=False, dark_dropout=False,
            quantise=False, lighting_change=False, colour_noise=False,
        )

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready description, with each effect's source."""
        out: dict[str, Any] = {f.name: getattr(self, f.name) for f in fields(self)}
        for k, v in out.items():
            if isinstance(v, tuple):
                out[k] = list(v)
        out["sources"] = dict(_SOURCES)
        return out


def kinect_axial_sigma_m(z_m: ArrayLike, theta_rad: ArrayLike) -> NDArray[np.float32]:
    """Fankhauser et al. 2015's axial noise sigma (metres) at depth ``z_m`` and incidence angle.

    Args:
        z_m: depths in metres (any shape).
        theta_rad: incidence angles in radians, same shape, in [0, pi/2).
    """
    z = np.asarray(z_m, dtype=np.float32)
    th = np.minimum(np.asarray(theta_rad, dtype=np.float32), np.float32(np.pi / 2 - 1e-3))
    angular = th**2 / (np.float32(np.pi / 2) - th) ** 2
    sigma_mm = 1.5 - 0.5 * z + 0.3 * z**2 + 0.1 * z**1.5 * angular
    return np.asarray(sigma_mm * np.float32(1e-3), dtype=np.float32)


def sensor_depth(
    render: RenderResult,
    camera: CameraConfig,
    noise: NoiseConfig,
    rng: np.random.Generator,
) -> NDArray[np.float32]:
    """The depth image the sensor reports for an exact render.

    Args:
        render: the exact render (camera frame depth, metres).
        camera: gives the valid depth range.
        noise: the switches and strengths.
        rng: the frame's generator (child generators are spawned from it).

    Returns:
        (H, W) float32 depth along the optical axis in metres; NaN = no return (nothing hit, a
        marker, out of range, or dropped by an effect).
    """
    r_fly, r_axial, r_graze, r_dark = rng.spawn(4)
    shape = render.depth_m.shape
    z: NDArray[Any] = np.where(render.void, np.float32(np.nan), render.depth_m).astype(np.float32)

    if noise.flying_pixels:
        zp = np.pad(z, 1, constant_values=np.nan)
        jump = np.zeros(shape, dtype=np.float32)
        with np.errstate(invalid="ignore"):
            for nb in (zp[:-2, 1:-1], zp[2:, 1:-1], zp[1:-1, :-2], zp[1:-1, 2:]):
                d = np.nan_to_num(nb - z, nan=0.0)
                jump = np.where(np.abs(d) > np.abs(jump), d, jump)
        mixed = (np.abs(jump) > noise.flying_edge_m) & (
            r_fly.random(shape, dtype=np.float32) < noise.flying_prob
        )
        z = np.where(mixed, z + r_fly.random(shape, dtype=np.float32) * jump, z)

    theta = np.arccos(np.clip(render.cos_incidence, 0.0, 1.0))
    if noise.axial_noise:
        sigma = np.minimum(noise.axial_scale * kinect_axial_sigma_m(z, theta), noise.axial_cap_m)
        z = z + sigma * r_axial.standard_normal(shape, dtype=np.float32)

    drop = np.zeros(shape, dtype=bool)
    if noise.grazing_dropout:
        lo, hi = np.radians(noise.grazing_start_deg), np.radians(noise.grazing_end_deg)
        p = np.clip((theta - lo) / (hi - lo), 0.0, 1.0)
        drop |= r_graze.random(shape, dtype=np.float32) < p
    if noise.dark_dropout:
        lum = render.albedo @ np.array([0.2126, 0.7152, 0.0722], dtype=np.float32)
        p = noise.dark_max_prob * np.clip(1.0 - lum / noise.dark_albedo, 0.0, 1.0)
        drop |= r_dark.random(shape, dtype=np.float32) < p
    z = np.where(drop, np.float32(np.nan), z)

    with np.errstate(invalid="ignore"):
        z = np.where((z >= camera.min_range_m) & (z <= camera.max_range_m), z, np.float32(np.nan))
    if noise.quantise:
        z = (np.round(z / noise.depth_step_m) * noise.depth_step_m).astype(np.float32)
    return z.astype(np.float32)


def sensor_rgb(
    render: RenderResult,
    light: LightConfig,
    noise: NoiseConfig,
    rng: np.random.Generator,
) -> NDArray[np.uint8]:
    """The registered colour image for an exact render.

    Colour is kept where depth is missing (the registered colour camera still sees the surface);
    pixels that hit nothing get ``light.background_rgb``.

    Returns:
        (H, W, 3) uint8 RGB.
    """
    r_light, r_noise = rng.spawn(2)
    c = render.albedo * (render.shade * np.float32(255.0))[..., None]
    c[render.body_index == -1] = np.asarray(light.background_rgb, dtype=np.float32)
    if noise.lighting_change:
        gain = r_light.uniform(*noise.gain_range)
        offset = r_light.uniform(*noise.offset_range)
        wb = r_light.uniform(1.0 - noise.white_balance, 1.0 + noise.white_balance, size=3)
        c *= (gain * wb).astype(np.float32)
        c += np.float32(offset)
    if noise.colour_noise and noise.colour_sigma > 0:
        c += np.float32(noise.colour_sigma) * r_noise.standard_normal(c.shape, dtype=np.float32)
    np.clip(c, 0.0, 255.0, out=c)
    np.rint(c, out=c)
    return c.astype(np.uint8)
