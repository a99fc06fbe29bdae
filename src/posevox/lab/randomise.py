"""Domain randomisation at generation: what a real cell gets wrong, drawn per sample.

A lab trained on one perfect cell does not transfer: runs trained at a real camera's exact
viewpoint were 3-6 cm and 23-117 degrees off on real frames while a simulated copy of those
frames was right (issue 7; ``docs/sim-to-real.md``). Each knob below is a difference between the
lab and a real cell, with its reason:

* **Bench height and tilt against the base frame** (``bench_height_m``, ``bench_tilt_deg``):
  the rendered bench (and everything standing on it) is raised by ``U(-h, h)`` and tilted by
  ``U(0, t)`` degrees about a random horizontal axis through the placement area's centre, while
  dataset.json keeps the nominal ``T_c2b`` and the labels stay the objects' true poses. A
  table-plane fit, a MoCap ground plane on a warped board or a calibration drifting over days
  leave the real base frame a few millimetres and a degree or two off; on the simulated copy of a
  real frame, 1 cm low moved stage 1 by 8.7 cm, a 3.4 degree tilt by 4 cm.
* **Camera pose around the nominal one** (``camera_shift_m``, ``camera_turn_deg``): the scene is
  rendered from a camera shifted by ``U(-s, s)`` per axis and turned by ``U(0, r)`` degrees about
  a random axis, dataset.json keeping the nominal pose, as a calibration would. Its height and
  tilt part is what the bench knobs already give; its in-plane part moves the cloud against the
  label, so it is label noise and must stay small (a few mm).
* **Object tilt within what stands stably** (``object_tilt_deg``): real objects do not all
  stand dead level (a crumb, a warped base, a soft table cloth); each object leans by
  ``U(0, min(t, half its tipping angle))`` towards a random side, touching the bench.
* **Depth model and noise level per sample** (``depth_models``, ``noise_scale``): the test
  camera may be another one (time of flight, structured light, active stereo) and is never
  exactly as noisy as the model: each sample draws a model and a log-uniform noise multiplier.
* **The bench's appearance** (``table_looks``, ``table_margin_m``): a real table is larger than
  the workspace and wood, grey, white or textured, not the paper's white board; its extent
  beyond the workspace (each side ``U(lo, hi)``) and its look are drawn per sample.
* **Lighting** (``light``): the light's direction (30-90 degrees above the horizon, any
  azimuth) and its ambient and diffuse strengths.

Defaults are all off, so that ``posevox generate`` still reproduces the paper's Table I
protocol (one camera, the MoCap ground plane set on the bench, a white board, one light):
that protocol trains and tests in the same cell, where none of these differences exists, and
every figure measured on it so far stays comparable. :meth:`RandomisationConfig.sim2real`
turns them on for a run meant for another (real) cell.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
import trimesh
from numpy.typing import NDArray
from scipy.spatial import ConvexHull

from posevox.errors import ConfigError
from posevox.frames import T_from_Rt
from posevox.sensing.camera import DEPTH_PRINCIPLES

__all__ = [
    "RANDOMISATION_PRESETS",
    "TABLE_LOOKS",
    "RandomisationConfig",
    "Stance",
    "axis_angle_R",
    "stable_tilt_limit_deg",
    "table_albedo",
    "tilt_on_bench",
]

TABLE_LOOKS = ("white", "grey", "wood", "textured")


@dataclass(frozen=True)
class RandomisationConfig:
    """Per-sample randomisation of the simulated cell (see the module docstring for reasons).

    Attributes:
        bench_height_m: the rendered bench's height against the base frame, ``U(-h, h)``.
        bench_tilt_deg: its tilt, ``U(0, t)`` degrees about a random horizontal axis.
        camera_shift_m: rendering camera shifted ``U(-s, s)`` per axis from the nominal pose.
        camera_turn_deg: and turned ``U(0, r)`` degrees about a random axis.
        object_tilt_deg: object lean, ``U(0, min(t, half its tipping angle))``.
        depth_models: depth models to draw from per sample (``"time_of_flight"``,
            ``"structured_light"``, ``"active_stereo"``); empty = the lab's own.
        noise_scale: (lo, hi) log-uniform multiplier of the depth noise's sigma.
        table_looks: looks to draw from (``TABLE_LOOKS``); empty = the paper's white board.
        table_margin_m: (lo, hi): the table reaches ``U(lo, hi)`` beyond the placement area on
            each side (the paper's board: 0).
        light: draw the light's direction and strength.
    """

    bench_height_m: float = 0.0
    bench_tilt_deg: float = 0.0
    camera_shift_m: float = 0.0
    camera_turn_deg: float = 0.0
    object_tilt_deg: float = 0.0
    depth_models: tuple[str, ...] = ()
    noise_scale: tuple[float, float] = (1.0, 1.0)
    table_looks: tuple[str, ...] = ()
    table_margin_m: tuple[float, float] = (0.0, 0.0)
    light: bool = False

    def __post_init__(self) -> None:
        def need(ok: bool, what: str) -> None:
            if not ok:
                raise ConfigError(f"randomise: {what}")

        need(0 <= self.bench_height_m <= 0.1, f"bench_height_m must be in [0, 0.1] m, got "
             f"{self.bench_height_m}")
        need(0 <= self.bench_tilt_deg <= 15, f"bench_tilt_deg must be in [0, 15], got "
             f"{self.bench_tilt_deg}")
        need(0 <= self.camera_shift_m <= 0.1, f"camera_shift_m must be in [0, 0.1] m, got "
             f"{self.camera_shift_m}")
        need(0 <= self.camera_turn_deg <= 10, f"camera_turn_deg must be in [0, 10], got "
             f"{self.camera_turn_deg}")
        need(0 <= self.object_tilt_deg <= 30, f"object_tilt_deg must be in [0, 30], got "
             f"{self.object_tilt_deg}")
        bad = [m for m in self.depth_models if m not in DEPTH_PRINCIPLES]
        need(not bad, f"depth_models: unknown {bad} (use {', '.join(DEPTH_PRINCIPLES)})")
        lo, hi = self.noise_scale
        need(len(self.noise_scale) == 2 and 0 < lo <= hi <= 10,
             f"noise_scale must be (lo, hi) with 0 < lo <= hi <= 10, got {self.noise_scale}")
        bad = [t for t in self.table_looks if t not in TABLE_LOOKS]
        need(not bad, f"table_looks: unknown {bad} (use {', '.join(TABLE_LOOKS)})")
        mlo, mhi = self.table_margin_m
        need(len(self.table_margin_m) == 2 and 0 <= mlo <= mhi <= 3,
             f"table_margin_m must be (lo, hi) with 0 <= lo <= hi <= 3 m, got "
             f"{self.table_margin_m}")

    @property
    def active(self) -> bool:
        """Whether anything is drawn per sample (False: the fixed lab, byte for byte)."""
        return self != RandomisationConfig()

    @property
    def moves_scenery(self) -> bool:
        """Whether the bench, camera or light change per sample (the static cache is redone)."""
        return bool(self.bench_height_m or self.bench_tilt_deg or self.camera_shift_m
                    or self.camera_turn_deg or self.table_looks or self.table_margin_m[1]
                    or self.light)

    @classmethod
    def sim2real(cls) -> RandomisationConfig:
        """For a run meant for another (real) cell: bench +-1.5 cm and up to 4 degrees (the
        issue's minimum), camera 2 mm / 0.2 degrees, object lean up to 3 degrees, all three
        depth models at 0.7-1.5 x their noise, every table look reaching 5-50 cm beyond the
        workspace, random light."""
        return cls(
            bench_height_m=0.015,
            bench_tilt_deg=4.0,
            camera_shift_m=0.002,
            camera_turn_deg=0.2,
            object_tilt_deg=3.0,
            depth_models=DEPTH_PRINCIPLES,
            noise_scale=(0.7, 1.5),
            table_looks=TABLE_LOOKS,
            table_margin_m=(0.05, 0.5),
            light=True,
        )

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready dict (tuples as lists)."""
        return {f.name: list(v) if isinstance(v := getattr(self, f.name), tuple) else v
                for f in fields(self)}


RANDOMISATION_PRESETS: dict[str, RandomisationConfig] = {
    "none": RandomisationConfig(),
    "sim2real": RandomisationConfig.sim2real(),
}
"""``posevox generate --randomise NAME``: ``none`` (the default, the paper's cell) or
``sim2real``."""


# ------------------------------------------------------------------------------------- geometry


def axis_angle_R(axis: NDArray[np.float64], angle_rad: float) -> NDArray[np.float64]:
    """The 3 x 3 rotation by ``angle_rad`` about the unit ``axis`` (Rodrigues)."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    K = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    return np.eye(3) + math.sin(angle_rad) * K + (1.0 - math.cos(angle_rad)) * (K @ K)


class Stance:
    """How an object stands on z = 0: its support polygon and centre of mass.

    The centre of mass is that of the convex hull (a solid stand-in for scans that are not
    watertight); the support polygon is the hull of the vertices within ``contact_m`` of the
    bottom.
    """

    def __init__(self, mesh: trimesh.Trimesh, contact_m: float = 0.004) -> None:
        V = np.asarray(mesh.vertices, dtype=np.float64)
        z0 = float(V[:, 2].min())
        base = V[V[:, 2] <= z0 + contact_m, :2]
        hull = trimesh.convex.convex_hull(V)
        com = np.asarray(hull.center_mass if hull.is_volume else V.mean(axis=0), np.float64)
        self.com_xy = com[:2]
        self.height_m = max(float(com[2] - z0), 1e-4)
        try:
            self.support_xy: NDArray[np.float64] | None = base[ConvexHull(base).vertices]
        except Exception:  # a point or a line of contact (scipy's QhullError): no support area
            self.support_xy = None

    def tip_angle_deg(self, direction_rad: float) -> float:
        """The lean (degrees) towards ``direction_rad`` (object frame, from +x) at which the
        object tips over: ``atan(reach / height)``, ``reach`` the distance from the centre of
        mass (projected) to the support polygon's edge in that direction."""
        if self.support_xy is None:
            return 0.0
        direction = np.array([math.cos(direction_rad), math.sin(direction_rad)])
        reach = np.inf
        poly = self.support_xy
        for a, b in zip(poly, np.roll(poly, -1, axis=0)):
            M = np.array([direction, a - b]).T
            if abs(np.linalg.det(M)) < 1e-12:
                continue
            t, s = np.linalg.solve(M, a - self.com_xy)
            if t >= 0 and -1e-9 <= s <= 1 + 1e-9:
                reach = min(reach, float(t))
        if not np.isfinite(reach):  # the centre of mass is outside its support
            return 0.0
        return float(np.degrees(math.atan2(reach, self.height_m)))


def stable_tilt_limit_deg(mesh: trimesh.Trimesh, direction_rad: float) -> float:
    """The tipping angle (degrees) of ``mesh`` standing on z = 0, leaned towards
    ``direction_rad`` (see :class:`Stance`)."""
    return Stance(mesh).tip_angle_deg(direction_rad)


def tilt_on_bench(mesh_vertices: NDArray[np.float64], yaw_rad: float, lean_dir_rad: float,
                  lean_rad: float) -> NDArray[np.float64]:
    """The (4, 4) pose of an object in its bench's frame (at the origin, before its x, y shift)
    leaning by ``lean_rad`` towards ``lean_dir_rad`` (bench frame) after turning by ``yaw_rad``,
    lifted so that its lowest vertex touches z = 0."""
    Rz = axis_angle_R(np.array([0.0, 0.0, 1.0]), yaw_rad)
    if lean_rad == 0.0:
        R = Rz
    else:
        axis = np.array([-math.sin(lean_dir_rad), math.cos(lean_dir_rad), 0.0])
        R = axis_angle_R(axis, lean_rad) @ Rz
    lift = -float((mesh_vertices @ R.T)[:, 2].min())
    return T_from_Rt(R, [0.0, 0.0, lift])


# ------------------------------------------------------------------------------ table looks


def _value_noise(x: NDArray[np.float64], y: NDArray[np.float64], cell_m: float,
                 rng: np.random.Generator) -> NDArray[np.float64]:
    """Smooth noise in [0, 1] on the plane: bilinear interpolation of a random lattice."""
    gx, gy = x / cell_m, y / cell_m
    x0, y0 = np.floor(gx), np.floor(gy)
    nx = int(np.ptp(x0)) + 2 if x0.size else 2
    ny = int(np.ptp(y0)) + 2 if y0.size else 2
    lattice = rng.random((ny, nx))
    ix = (x0 - (x0.min() if x0.size else 0)).astype(np.int64)
    iy = (y0 - (y0.min() if y0.size else 0)).astype(np.int64)
    fx, fy = gx - x0, gy - y0
    fx, fy = fx * fx * (3 - 2 * fx), fy * fy * (3 - 2 * fy)
    a = lattice[iy, ix] * (1 - fx) + lattice[iy, ix + 1] * fx
    b = lattice[iy + 1, ix] * (1 - fx) + lattice[iy + 1, ix + 1] * fx
    return np.asarray(a * (1 - fy) + b * fy, dtype=np.float64)


def table_albedo(look: str, xy_m: NDArray[np.float64], rng: np.random.Generator
                 ) -> NDArray[np.float32]:
    """(N, 3) albedo in [0, 1] of a table of ``look`` at the (N, 2) points of its top (table
    frame, metres); every look's colour and pattern are drawn from ``rng``.

    * ``white``: a white laminate or board, 0.80-0.95, a faint blotchy variation;
    * ``grey``: a grey top, 0.25-0.65, slightly tinted;
    * ``wood``: a brown between light oak and walnut, grain stripes along a random direction
      with a slow wobble, darker plank seams every 10-25 cm;
    * ``textured``: a printed or woven cover: two random colours mixed by smooth noise at
      2-8 cm, with a fine speckle.
    """
    if look not in TABLE_LOOKS:
        raise ConfigError(f"table look must be one of {TABLE_LOOKS}, got {look!r}")
    x, y = xy_m[:, 0], xy_m[:, 1]
    n = len(xy_m)
    if look == "white":
        base = rng.uniform(0.80, 0.95) * np.array([1.0, 1.0, rng.uniform(0.95, 1.0)])
        v = 1.0 + 0.03 * (_value_noise(x, y, 0.05, rng) - 0.5)
        out = base[None, :] * v[:, None]
    elif look == "grey":
        g = rng.uniform(0.25, 0.65)
        base = g * (1.0 + rng.uniform(-0.05, 0.05, 3))
        v = 1.0 + 0.06 * (_value_noise(x, y, 0.03, rng) - 0.5)
        out = base[None, :] * v[:, None]
    elif look == "wood":
        base = np.array([rng.uniform(0.35, 0.70), 0.0, 0.0])
        base[1] = base[0] * rng.uniform(0.62, 0.72)
        base[2] = base[0] * rng.uniform(0.38, 0.50)
        a = rng.uniform(0.0, np.pi)
        along = x * math.cos(a) + y * math.sin(a)
        across = -x * math.sin(a) + y * math.cos(a)
        freq = rng.uniform(25.0, 60.0)
        wobble = 0.02 * np.sin(along * rng.uniform(4.0, 9.0) + rng.uniform(0, 2 * np.pi))
        grain = 0.5 + 0.5 * np.sin(2 * np.pi * freq * (across + wobble))
        plank = rng.uniform(0.10, 0.25)
        seam = (np.abs(((across + rng.uniform(0, plank)) % plank) - plank / 2) > plank / 2 - 0.002)
        tone = 0.85 + 0.25 * grain + 0.15 * (_value_noise(along, across, 0.2, rng) - 0.5)
        out = base[None, :] * (tone - 0.35 * seam)[:, None]
    else:
        c1, c2 = rng.uniform(0.1, 0.9, 3), rng.uniform(0.1, 0.9, 3)
        m = _value_noise(x, y, rng.uniform(0.02, 0.08), rng)
        speckle = 1.0 + 0.08 * (rng.random(n) - 0.5)
        out = (c1[None, :] * m[:, None] + c2[None, :] * (1 - m[:, None])) * speckle[:, None]
    return np.clip(out, 0.0, 1.0).astype(np.float32)
