"""Triangulating depth cameras: structured light (Kinect v1, Asus Xtion, PrimeSense) and active
stereo (Intel RealSense D435), beside the Kinect v2's time of flight in :mod:`posevox.lab.sensor`.

Both measure a **disparity** ``d`` (pixels) along the image rows between the camera's image and
a second view a baseline ``b`` away along the camera's x axis - the projector of a fixed speckle
pattern (structured light) or the right infrared imager (active stereo, the emitter only adds
texture) - and report ``z = f b / d``. Everything that sets them apart from time of flight
follows from that:

1. **Disparity noise grows with z^2.** A sub-pixel matching error ``sigma_d`` gives
   ``sigma_z = z^2 sigma_d / (f b)``. Structured light: Khoshelham & Elberink 2012 ("Accuracy and
   resolution of Kinect depth data for indoor mapping applications", Sensors 12) measure a
   random error growing quadratically to about 4 cm at 5 m, i.e. ``sigma_d`` ~ 0.07 px of the
   580 px infrared camera; Nguyen et al. 2012 ("Modeling Kinect sensor noise for improved 3D
   reconstruction and tracking", 3DIMPVT) fit 1.4 mm at 0.75 m, 0.11 px. Active stereo: Intel's
   depth RMS error formula ``RMS = z^2 subpixel / (f b)`` with a sub-pixel RMS of 0.05-0.1 px
   (Grunnet-Jepsen et al., "Tuning depth cameras for best performance", Intel white paper, and
   the D400 datasheet). The defaults (0.12 px for both, correlated over 3 and 4 px) are set
   from the real captures in ``../shared/real`` at their own viewpoints
   (``bench/sensor_realism.py``): with the literature's 0.07 and 0.08 px the simulated tables
   were 2.7 x (Kinect v1, 0.75 m) and 1.7 x (RealSense, 0.5 m) smoother than the real ones.
2. **Disparity quantisation** (structured light): the Kinect v1 reports disparity in 1/8 pixel
   steps (Konolige & Mihelich 2011, "Technical description of Kinect calibration", ROS wiki), so
   depth comes in levels ``step = z^2 / (8 f b)`` apart: 2.9 mm at 1 m, 11.7 mm at 2 m. On a
   slanted plane this gives the terraces ("stripes") of Kinect v1 clouds. Real Kinect frames
   (the Point Cloud Library's test data) show it: level spacing / z^2 = 2.7-3.1 mm / m^2 from
   0.6 to 5 m (``bench/sensor_realism.py``), which is what ``focal_px`` 570.3 and
   ``baseline_m`` 0.075 give.
3. **Spatially correlated noise.** The disparity of a pixel is found by correlating a window of
   the pattern (9 x 9 for the Kinect v1, Konolige & Mihelich 2011; the census/aggregation window
   of the D4 ASIC for the D435), so neighbouring pixels share their error: the noise is a
   smooth field at the window's scale (the "speckle" blobs), not white per-pixel noise. Here a
   white field blurred with a Gaussian of ``correlation_px`` and scaled to unit variance.
4. **Occlusion by the second view.** A surface the camera sees but the projector does not light
   (its shadow), or the right imager does not see, has no disparity: a band of holes beside each
   near object on the side away from the second view, ``f b (1/z_near - 1/z_far)`` pixels wide;
   for stereo also the band at the image's left edge that the right imager does not see (Intel's
   "invalid depth band"). Computed exactly in the rectified image rows: pixel ``u`` of depth
   ``z`` is seen by the second view at ``u' = u - f b / z``; it is occluded where a pixel further
   along the row maps to ``u'`` or before it (the ordering constraint). Where the depth is
   registered to (aligned with) the colour camera, the holes are those seen from that camera:
   the projector or imager's distance from it sets their width, and the depth camera itself
   occludes from its own side (``shadow_baseline_m``, ``occlusion_baseline_m``,
   ``registration_offset_m``). Measured on the real captures in ``../shared/real``
   (``bench/sensor_realism.py``, the width of each hole beside a near surface against the two
   depths bounding it): 74-84 mm for the RealSense frames aligned to colour (its imagers are
   50 mm apart), 42 mm for a Kinect v1 frame registered to colour (projector 7.5 cm from the
   infrared camera, about 5 cm from the colour camera), with narrower holes on the other side.
5. **Depth edges.** Windows that straddle a depth jump match poorly: structured light loses
   pixels there (holes along edges); window-based stereo assigns the foreground's disparity to
   background pixels within about half a window (**foreground fattening**, Scharstein &
   Szeliski 2002, "A taxonomy and evaluation of dense two-frame stereo correspondence
   algorithms", IJCV 47).
6. **Dark and shiny surfaces.** A dark surface returns too little of the infrared pattern to be
   matched (albedo luminance stands in for infrared reflectivity); a glossy one reflects the
   pattern away except near the mirror direction, where it saturates: objects (not the matt
   scenery) lose pixels whose incidence angle is below ``specular_deg`` (the lab has no
   material model, so this applies to every object surface, with ``specular_prob``).
7. **Grazing angles**: the pattern is stretched beyond recognition; dropout rises from
   ``grazing_start_deg`` to ``grazing_end_deg``.
8. **Range** (the camera's) and **output quantisation** to ``depth_step_m`` (OpenNI and
   librealsense report millimetres by default).
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from posevox.errors import ConfigError
from posevox.lab.camera import CameraConfig
from posevox.lab.render import RenderResult

__all__ = [
    "ActiveStereoConfig",
    "StructuredLightConfig",
    "active_stereo_depth",
    "correlated_normal",
    "disparity_depth_step_m",
    "second_view_occluded",
    "structured_light_depth",
]

_STRUCTURED_LIGHT_SOURCES = {
    "disparity_noise": "Khoshelham & Elberink 2012 (Sensors 12): error ~ z^2, ~4 cm at 5 m",
    "quantise_disparity": "Konolige & Mihelich 2011, Technical description of Kinect calibration "
                          "(1/8 px disparity)",
    "correlated_noise": "Konolige & Mihelich 2011 (9 x 9 correlation window)",
    "shadows": "projector-camera baseline: surfaces the projector does not light have no depth",
    "edge_holes": "correlation windows straddling depth jumps (Khoshelham & Elberink 2012)",
    "dark_dropout": "too little infrared returned for the pattern",
    "specular_dropout": "glossy surfaces reflect the pattern away, saturate near the mirror angle",
    "grazing_dropout": "pattern stretched at grazing incidence",
    "quantise": "OpenNI depth in millimetres",
}

_ACTIVE_STEREO_SOURCES = {
    "disparity_noise": "Intel D400 depth RMS = z^2 subpixel / (f b) (Grunnet-Jepsen et al., "
                       "Tuning depth cameras for best performance)",
    "correlated_noise": "census / aggregation window of the stereo matcher",
    "occlusion": "left-right occlusion and the invalid band at the left image edge (Intel D400 "
                 "datasheet)",
    "edge_fattening": "window-based matching fattens the foreground (Scharstein & Szeliski 2002)",
    "edge_holes": "left-right consistency check fails at depth jumps",
    "dark_dropout": "no texture and too little infrared on dark surfaces",
    "specular_dropout": "glossy surfaces reflect the emitter pattern away",
    "grazing_dropout": "matching fails at grazing incidence",
    "quantise": "librealsense depth units of 1 mm",
}


def _check(ok: bool, where: str, what: str) -> None:
    if not ok:
        raise ConfigError(f"{where}: {what}")


def _json(cfg: Any, sources: dict[str, str]) -> dict[str, Any]:
    out: dict[str, Any] = {f.name: getattr(cfg, f.name) for f in fields(cfg)}
    out["sources"] = dict(sources)
    return out


@dataclass(frozen=True)
class StructuredLightConfig:
    """A Kinect v1 / Asus Xtion / PrimeSense structured-light depth camera (module docstring).

    Attributes:
        baseline_m: projector to infrared camera distance along the camera's x axis (Kinect v1,
            Xtion: 7.5 cm); ``projector_side`` +1 = the projector at +x (the Kinect v1's, seen
            from behind the sensor), -1 at -x.
        focal_px: the infrared camera's focal length in pixels at which disparity is measured
            (570.3 px at 640 x 480, OpenNI's value); may differ from the output intrinsics
            (a depth image registered to the colour camera, fx 525).
        disparity_noise: add the matching error, ``disparity_sigma_px`` (pixels of
            ``focal_px``) correlated over ``correlation_px`` pixels of the output image.
        quantise_disparity: round disparity to ``disparity_step_px`` (1/8 px).
        shadows: no depth where the projector's light does not reach (``shadow_tol_px``: the
            ordering test's tolerance, pixels); ``shadow_baseline_m`` is the projector's distance
            from the *output* camera along x where that is not the infrared camera (depth
            registered to the colour camera; None = ``baseline_m``).
        registration_offset_m: where the output image is another camera's (depth registered to
            colour), the infrared camera's x in the output camera's frame: surfaces the infrared
            camera does not see are lost too (0 = the output is the infrared camera's image).
        edge_holes: pixels within ``edge_band_px`` of a depth jump larger than ``edge_jump_m``
            are lost with probability ``edge_prob``.
        dark_dropout: below albedo luminance ``dark_albedo`` the drop probability rises to
            ``dark_max_prob`` (at black).
        specular_dropout: object pixels whose incidence angle is below ``specular_deg`` are lost
            with probability ``specular_prob``.
        grazing_dropout: drop probability rising linearly from ``grazing_start_deg`` to 1 at
            ``grazing_end_deg``.
        quantise: round the reported depth to ``depth_step_m``.
    """

    baseline_m: float = 0.075
    projector_side: int = 1
    focal_px: float = 570.3
    disparity_noise: bool = True
    disparity_sigma_px: float = 0.12
    correlation_px: float = 3.0
    quantise_disparity: bool = True
    disparity_step_px: float = 0.125
    shadows: bool = True
    shadow_tol_px: float = 0.5
    shadow_baseline_m: float | None = None
    registration_offset_m: float = 0.0
    edge_holes: bool = True
    edge_jump_m: float = 0.02
    edge_band_px: int = 1
    edge_prob: float = 0.6
    dark_dropout: bool = True
    dark_albedo: float = 0.10
    dark_max_prob: float = 0.9
    specular_dropout: bool = True
    specular_deg: float = 3.0
    specular_prob: float = 0.5
    grazing_dropout: bool = True
    grazing_start_deg: float = 65.0
    grazing_end_deg: float = 85.0
    quantise: bool = True
    depth_step_m: float = 0.001

    def __post_init__(self) -> None:
        _check_common(self, "structured_light")
        _check(self.projector_side in (-1, 1), "structured_light",
               f"projector_side must be +1 or -1, got {self.projector_side}")
        _check(self.disparity_step_px > 0, "structured_light",
               f"disparity_step_px must be positive, got {self.disparity_step_px}")

    @classmethod
    def off(cls) -> StructuredLightConfig:
        """Every effect off: exact depth (range limits still apply)."""
        return cls(disparity_noise=False, quantise_disparity=False, shadows=False,
                   edge_holes=False, dark_dropout=False, specular_dropout=False,
                   grazing_dropout=False, quantise=False)

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready description, with each effect's source."""
        return _json(self, _STRUCTURED_LIGHT_SOURCES)


@dataclass(frozen=True)
class ActiveStereoConfig:
    """A RealSense D435-like active stereo depth camera (module docstring).

    Attributes:
        baseline_m: left to right imager distance (D435: 50 mm); the right imager is at +x of
            the left one, whose frame the depth is in (``second_side`` +1).
        focal_px: the imagers' focal length in pixels at the matching resolution (about 640 px
            at 1280 x 720, Intel's recommended mode), which may differ from the output image's
            (depth aligned to the 640 x 480 colour camera, fx 616).
        disparity_noise: sub-pixel matching error of RMS ``subpixel_px`` (Intel: 0.05-0.1;
            0.08 typical), correlated over ``correlation_px`` output pixels.
        occlusion: no depth where the right imager does not see the surface (left-right
            occlusion and the invalid band at the left edge), ``occlusion_tol_px`` tolerance;
            ``occlusion_baseline_m`` is that imager's distance from the *output* camera along
            x where the depth is aligned to another camera (colour; None = ``baseline_m``).
        edge_fattening: background pixels within ``fatten_px`` of a nearer surface (a jump
            larger than ``edge_jump_m``) take its depth with probability ``fatten_prob``.
        edge_holes: pixels beside a jump are lost with probability ``edge_prob``.
        dark_dropout, specular_dropout, grazing_dropout, quantise: as for
            :class:`StructuredLightConfig`.
    """

    baseline_m: float = 0.050
    second_side: int = 1
    focal_px: float = 640.0
    disparity_noise: bool = True
    subpixel_px: float = 0.12
    correlation_px: float = 4.0
    occlusion: bool = True
    occlusion_tol_px: float = 0.5
    occlusion_baseline_m: float | None = None
    edge_fattening: bool = True
    edge_jump_m: float = 0.02
    fatten_px: int = 2
    fatten_prob: float = 0.5
    edge_holes: bool = True
    edge_band_px: int = 1
    edge_prob: float = 0.3
    dark_dropout: bool = True
    dark_albedo: float = 0.06
    dark_max_prob: float = 0.6
    specular_dropout: bool = True
    specular_deg: float = 2.0
    specular_prob: float = 0.4
    grazing_dropout: bool = True
    grazing_start_deg: float = 70.0
    grazing_end_deg: float = 88.0
    quantise: bool = True
    depth_step_m: float = 0.001

    def __post_init__(self) -> None:
        _check_common(self, "active_stereo")
        _check(self.second_side in (-1, 1), "active_stereo",
               f"second_side must be +1 or -1, got {self.second_side}")
        _check(self.fatten_px >= 0 and 0 <= self.fatten_prob <= 1, "active_stereo",
               f"need fatten_px >= 0 and fatten_prob in [0, 1], got {self.fatten_px}, "
               f"{self.fatten_prob}")

    @classmethod
    def off(cls) -> ActiveStereoConfig:
        """Every effect off: exact depth (range limits still apply)."""
        return cls(disparity_noise=False, occlusion=False, edge_fattening=False,
                   edge_holes=False, dark_dropout=False, specular_dropout=False,
                   grazing_dropout=False, quantise=False)

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready description, with each effect's source."""
        return _json(self, _ACTIVE_STEREO_SOURCES)


def _check_common(cfg: StructuredLightConfig | ActiveStereoConfig, where: str) -> None:
    _check(cfg.baseline_m > 0, where, f"baseline_m must be positive, got {cfg.baseline_m}")
    extra = cfg.shadow_baseline_m if isinstance(cfg, StructuredLightConfig) else \
        cfg.occlusion_baseline_m
    _check(extra is None or extra > 0, where,
           f"the occluding view's baseline must be positive or null, got {extra}")
    _check(cfg.focal_px > 0, where, f"focal_px must be positive, got {cfg.focal_px}")
    sigma = cfg.disparity_sigma_px if isinstance(cfg, StructuredLightConfig) else cfg.subpixel_px
    _check(sigma >= 0, where, f"the disparity sigma must be >= 0, got {sigma}")
    _check(cfg.correlation_px >= 0, where,
           f"correlation_px must be >= 0, got {cfg.correlation_px}")
    _check(cfg.edge_jump_m > 0 and cfg.edge_band_px >= 0 and 0 <= cfg.edge_prob <= 1, where,
           "need edge_jump_m > 0, edge_band_px >= 0, edge_prob in [0, 1]")
    _check(0 < cfg.dark_albedo <= 1 and 0 <= cfg.dark_max_prob <= 1, where,
           "need dark_albedo in (0, 1] and dark_max_prob in [0, 1]")
    _check(0 <= cfg.specular_deg < 90 and 0 <= cfg.specular_prob <= 1, where,
           "need specular_deg in [0, 90) and specular_prob in [0, 1]")
    _check(0 <= cfg.grazing_start_deg < cfg.grazing_end_deg <= 90, where,
           f"need 0 <= grazing_start_deg < grazing_end_deg <= 90, got "
           f"{cfg.grazing_start_deg}, {cfg.grazing_end_deg}")
    _check(cfg.depth_step_m > 0, where, f"depth_step_m must be positive, got {cfg.depth_step_m}")


# ------------------------------------------------------------------------------ building blocks


def disparity_depth_step_m(z_m: float, focal_px: float, baseline_m: float,
                           disparity_step_px: float = 0.125) -> float:
    """The spacing (metres) of the depth levels a disparity quantum gives at depth ``z_m``:
    ``z^2 q / (f b)`` (to first order)."""
    return z_m**2 * disparity_step_px / (focal_px * baseline_m)


def correlated_normal(
    shape: tuple[int, int], length_px: float, rng: np.random.Generator
) -> NDArray[np.float32]:
    """A zero-mean, unit-variance Gaussian field correlated over about ``length_px`` pixels.

    White noise blurred by a Gaussian of sigma ``length_px`` and divided by the blur's L2 norm
    (so every pixel has variance 1, whatever the length); ``length_px`` 0 = white noise.
    """
    white = rng.standard_normal(shape, dtype=np.float32)
    if length_px <= 0:
        return white
    out = ndimage.gaussian_filter(white, length_px, mode="reflect")
    delta = np.zeros(int(8 * length_px + 1) | 1, np.float32)
    delta[len(delta) // 2] = 1.0
    w = ndimage.gaussian_filter1d(delta, length_px, mode="constant")
    return np.asarray(out / np.float32(np.sum(w**2)), dtype=np.float32)


def second_view_occluded(
    z_m: NDArray[np.floating], fx: float, baseline_m: float, side: int = 1,
    tol_px: float = 0.5, *, outside: bool = False,
) -> NDArray[np.bool_]:
    """Pixels a second view (projector or imager) ``baseline_m`` along the camera's x axis does
    not see: occluded by a nearer surface of the same (rectified) image row.

    Pixel ``u`` at depth ``z`` maps to ``u' = u - side fx b / z`` in the second view. With the
    second view at +x (``side`` +1) a pixel is occluded when some pixel to its right maps to
    ``u'`` or less: that pixel is nearer and lies on the second view's ray (the ordering
    constraint; for -x, mirrored).

    Args:
        z_m: (H, W) depth (camera z), metres; NaN = nothing there (seen at infinity).
        fx: the image's focal length in pixels.
        baseline_m: the second view's distance along x.
        side: +1 (second view at +x) or -1.
        tol_px: how much earlier (pixels) the nearer pixel must map, against round-off.
        outside: also flag pixels whose ``u'`` falls outside the second view's image (the same
            size as this one): the stereo camera's invalid band at the left edge.

    Returns:
        (H, W) bool.
    """
    z = np.asarray(z_m, dtype=np.float64)
    h, w = z.shape
    with np.errstate(divide="ignore", invalid="ignore"):
        d = np.where(np.isfinite(z) & (z > 0), fx * baseline_m / z, 0.0)
    u = np.arange(w, dtype=np.float64)[None, :]
    up = side * (u - side * d)  # mirrored for side -1 so that the test below is the same
    if side == -1:
        up = up[:, ::-1]
    # Smallest u' of the pixels strictly to the right of each pixel.
    run = np.minimum.accumulate(up[:, ::-1], axis=1)[:, ::-1]
    right_min = np.concatenate([run[:, 1:], np.full((h, 1), np.inf)], axis=1)
    occ = right_min < up - tol_px
    if side == -1:
        occ = occ[:, ::-1]
    if outside:
        u_second = u - side * d
        occ |= (u_second < -0.5) | (u_second > w - 0.5)
    return occ & np.isfinite(z)


def _depth_jump(z: NDArray[np.float32], jump_m: float, band_px: int) -> NDArray[np.bool_]:
    """Pixels within ``band_px`` of a 4-neighbour depth jump larger than ``jump_m``."""
    zz = np.where(np.isfinite(z), z, np.float32(1e3))
    dx = np.abs(np.diff(zz, axis=1)) > jump_m
    dy = np.abs(np.diff(zz, axis=0)) > jump_m
    edge = np.zeros(z.shape, dtype=bool)
    edge[:, 1:] |= dx
    edge[:, :-1] |= dx
    edge[1:, :] |= dy
    edge[:-1, :] |= dy
    if band_px > 1:
        edge = ndimage.binary_dilation(edge, iterations=band_px - 1)
    return edge


def _surface_dropout(
    render: RenderResult,
    cfg: StructuredLightConfig | ActiveStereoConfig,
    rng: np.random.Generator,
) -> NDArray[np.bool_]:
    """Dark, glossy and grazing pixels whose pattern is lost (effects 6 and 7)."""
    r_dark, r_spec, r_graze = rng.spawn(3)
    shape = render.depth_m.shape
    drop = np.zeros(shape, dtype=bool)
    cos = np.clip(render.cos_incidence, 0.0, 1.0)
    theta = np.arccos(cos)
    if cfg.dark_dropout:
        lum = render.albedo @ np.array([0.2126, 0.7152, 0.0722], dtype=np.float32)
        p = cfg.dark_max_prob * np.clip(1.0 - lum / cfg.dark_albedo, 0.0, 1.0)
        drop |= r_dark.random(shape, dtype=np.float32) < p
    if cfg.specular_dropout:
        glossy = (render.body_index >= 0) & (theta < np.radians(cfg.specular_deg))
        drop |= glossy & (r_spec.random(shape, dtype=np.float32) < cfg.specular_prob)
    if cfg.grazing_dropout:
        lo, hi = np.radians(cfg.grazing_start_deg), np.radians(cfg.grazing_end_deg)
        drop |= r_graze.random(shape, dtype=np.float32) < np.clip((theta - lo) / (hi - lo), 0, 1)
    return drop


def _finish(z: NDArray[Any], camera: CameraConfig, quantise: bool, step_m: float
            ) -> NDArray[np.float32]:
    with np.errstate(invalid="ignore"):
        z = np.where((z >= camera.min_range_m) & (z <= camera.max_range_m), z, np.nan)
    if quantise:
        z = np.round(z / step_m) * step_m
    return np.asarray(z, dtype=np.float32)


# ------------------------------------------------------------------------------------ the models


def structured_light_depth(
    render: RenderResult,
    camera: CameraConfig,
    cfg: StructuredLightConfig,
    rng: np.random.Generator,
    noise_scale: float = 1.0,
) -> NDArray[np.float32]:
    """The depth image a structured-light camera reports for an exact render.

    Args:
        render: the exact render (camera frame depth, metres).
        camera: gives the output intrinsics and the valid range.
        cfg: the effects and their strengths.
        rng: the frame's generator (a child per effect).
        noise_scale: multiplies ``disparity_sigma_px`` (per-sample randomisation).

    Returns:
        (H, W) float32 depth along the optical axis, metres; NaN = no return.
    """
    r_noise, r_edge, r_surface = rng.spawn(3)
    fb = cfg.focal_px * cfg.baseline_m
    z = np.where(render.void, np.nan, render.depth_m).astype(np.float64)
    lost = np.zeros(z.shape, dtype=bool)
    if cfg.shadows:
        b = cfg.baseline_m if cfg.shadow_baseline_m is None else cfg.shadow_baseline_m
        lost |= second_view_occluded(z, camera.intrinsics.fx, b, cfg.projector_side,
                                     cfg.shadow_tol_px)
    if cfg.registration_offset_m:
        lost |= second_view_occluded(z, camera.intrinsics.fx, abs(cfg.registration_offset_m),
                                     1 if cfg.registration_offset_m > 0 else -1,
                                     cfg.shadow_tol_px)
    if cfg.edge_holes:
        near_edge = _depth_jump(z.astype(np.float32), cfg.edge_jump_m, cfg.edge_band_px)
        lost |= near_edge & (r_edge.random(z.shape, dtype=np.float32) < cfg.edge_prob)
    lost |= _surface_dropout(render, cfg, r_surface)
    with np.errstate(divide="ignore", invalid="ignore"):
        d = fb / z
        if cfg.disparity_noise and cfg.disparity_sigma_px * noise_scale > 0:
            field = correlated_normal(z.shape, cfg.correlation_px, r_noise)
            d = d + (cfg.disparity_sigma_px * noise_scale) * field
        if cfg.quantise_disparity:
            d = np.round(d / cfg.disparity_step_px) * cfg.disparity_step_px
        z = np.where(d > 0, fb / d, np.nan)
    z[lost] = np.nan
    return _finish(z, camera, cfg.quantise, cfg.depth_step_m)


def active_stereo_depth(
    render: RenderResult,
    camera: CameraConfig,
    cfg: ActiveStereoConfig,
    rng: np.random.Generator,
    noise_scale: float = 1.0,
) -> NDArray[np.float32]:
    """The depth image an active stereo camera (RealSense D435-like) reports for an exact render.

    Args and returns as :func:`structured_light_depth`; ``noise_scale`` multiplies
    ``subpixel_px``.
    """
    r_noise, r_fat, r_edge, r_surface = rng.spawn(4)
    fb = cfg.focal_px * cfg.baseline_m
    z = np.where(render.void, np.nan, render.depth_m).astype(np.float64)
    lost = np.zeros(z.shape, dtype=bool)
    if cfg.occlusion:
        b = cfg.baseline_m if cfg.occlusion_baseline_m is None else cfg.occlusion_baseline_m
        lost |= second_view_occluded(z, camera.intrinsics.fx, b, cfg.second_side,
                                     cfg.occlusion_tol_px, outside=True)
    if cfg.edge_fattening and cfg.fatten_px > 0:
        size = 2 * cfg.fatten_px + 1
        nearest = ndimage.minimum_filter(np.where(np.isfinite(z), z, np.inf), size=size)
        behind = np.isfinite(nearest) & ~(z - nearest <= cfg.edge_jump_m)
        fat = behind & (r_fat.random(z.shape, dtype=np.float32) < cfg.fatten_prob)
        z = np.where(fat, nearest, z)
        lost &= ~fat
    if cfg.edge_holes:
        near_edge = _depth_jump(z.astype(np.float32), cfg.edge_jump_m, cfg.edge_band_px)
        lost |= near_edge & (r_edge.random(z.shape, dtype=np.float32) < cfg.edge_prob)
    lost |= _surface_dropout(render, cfg, r_surface)
    if cfg.disparity_noise and cfg.subpixel_px * noise_scale > 0:
        with np.errstate(divide="ignore", invalid="ignore"):
            field = correlated_normal(z.shape, cfg.correlation_px, r_noise)
            d = fb / z + (cfg.subpixel_px * noise_scale) * field
            z = np.where(d > 0, fb / d, np.nan)
    z[lost] = np.nan
    return _finish(z, camera, cfg.quantise, cfg.depth_step_m)
