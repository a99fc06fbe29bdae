"""Does the run's reference cloud explain the frame at the answer? Evidence for the confidence
that does not come from the networks (issue 29).

The networks' confidence is learnt on the lab's frames, and on a real camera's it drops where
the answer is still right (the real mustard bottle: 0.27-0.61 against a threshold of 0.70, each
answer within 1 cm). What the camera saw can be compared with the object's shape directly: the
run's reference cloud (fused from its own labelled views, no CAD model) placed at the answer
must lie where the frame has points, and the frame must not see through it. Pose verification
of this kind is as old as model-based recognition (Grimson and Huttenlocher 1991; the
free-space test of Hinterstoisser et al. 2012, "Model based training, detection and pose
estimation of texture-less 3D objects"); it holds on real frames as on simulated ones as far as
the reference holds the real object's shape.

:class:`Verifier` measures, at one pose (base frame, the frame the networks answered in):

* ``fit_mm``: the RMS of the truncated point-to-plane residual of the frame's points near the
  body to the reference (``tau_m``), and ``explained``: the share of them within ``tau_m``;
* ``supported`` and ``see_through``: the reference's points that face the camera, each looked
  up along its ray in a z-buffer of the frame's points (the bench included): seen where it
  should be, hidden behind something nearer (neither), or seen past (the frame has a point
  ``depth_tol_m`` or more beyond it: the object is not there);
* ``yaw_margin_mm``: how much worse the best of the other yaws (turned about the body's centre
  by ``alternatives_deg``, each fitted by a few ICP steps) explains the held-out points than
  the answer (near 0 for a shape that looks the same turned: a box, a bottle's body, a can);
  ``colour_margin``: the same for the agreement of the points' colours with the reference's
  (a correlation, so a camera's other gain and white balance do not matter), which tells a
  symmetric shape's turns apart where its print does.

:func:`trust_features` turns an :class:`Evidence` into the numbers a :class:`TrustModel`
(logistic regression, fitted on validation answers and on answers started from poses the
networks could have given wrongly) turns into the probability that the pose is right.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from posevox.errors import ConfigError, InputError
from posevox.geometry.reference import Reference
from posevox.runtime.refine import RefineConfig, Refiner, _query_facing, upright_icp

__all__ = ["TRUST_KEY", "Evidence", "ShapeTrust", "TrustModel", "Verifier", "VerifyConfig",
           "trust_features", "yaw_odds"]


@dataclass(frozen=True)
class VerifyConfig:
    """What :class:`Verifier` measures and how.

    Attributes:
        tau_m: a frame point within this of the reference's surface is explained by it; the
            residual is truncated here (metres).
        depth_tol_m: along a reference point's ray, a frame point nearer than the point by more
            than this hides it, one farther by more than this sees through it (metres).
        pixel_m: the z-buffer's pixel at the body's distance (metres): coarser than the
            camera's point spacing there, so that the body's own surface leaves no holes.
        slack_m: a ray that sees past (or has no return) but passes within this of a frame
            point at the surface (in the image, at the body's distance) counts as at it: the
            silhouette of a pose right within 1 cm is that much off the object's, and a real
            sensor loses the returns along depth edges. On the real Xtion mustard frames
            (``../shared/real/ycbv_dev``, answers 0.7 cm off) about 20 % of the rays saw past,
            at grazing incidence near the cap, two thirds of them within 8 mm of the surface;
            on the lab's 1-7 %.
        margin_m: frame points within the reference's radius plus this of the body's centre
            are the body's (metres).
        max_points: the frame's points near the body are thinned to this many (evenly).
        max_reference: the reference's camera-facing points checked along their rays, at
            most (evenly thinned).
        alternatives_deg: the other yaws tried, as turns about the body's centre (degrees).
        icp_iterations: the ICP steps each alternative (and the answer) is fitted with before
            they are compared (grid look-ups only: about 0.2 ms a step).
        exact: the residuals against the exact nearest reference point that faces the camera
            (a KD-tree), not the 2 mm table's (which blurs a 1 cm shift's misfit into the
            table's own: on the lab mustard's validation scenes the table's fit was 2.0 mm at
            the truth and 2.35 mm 1-2 cm off).
    """

    tau_m: float = 0.006
    depth_tol_m: float = 0.012
    pixel_m: float = 0.004
    slack_m: float = 0.008
    margin_m: float = 0.01
    max_points: int = 600
    max_reference: int = 1500
    exact: bool = True
    alternatives_deg: tuple[float, ...] = (180.0,)
    icp_iterations: int = 2

    def __post_init__(self) -> None:
        if not (self.tau_m > 0 and self.depth_tol_m > 0 and self.pixel_m > 0
                and self.slack_m >= 0
                and self.margin_m >= 0 and self.max_points >= 20 and self.max_reference >= 20
                and self.icp_iterations >= 1
                and all(0 < a < 360 for a in self.alternatives_deg)):
            raise ConfigError(f"verify: need positive sizes and turns in (0, 360): {self}")


@dataclass(frozen=True)
class Evidence:
    """What the frame says of one pose (see the module docstring; NaN where not measured).

    Attributes:
        fit_mm: RMS of the truncated point-to-plane residual of the frame's points near the
            body (millimetres).
        explained: share of those points within ``tau_m`` of the reference.
        supported: of the reference's camera-facing points whose ray the frame has a return
            on, not hidden behind something nearer, the share the frame has a point at
            (within ``depth_tol_m`` along the ray).
        see_through: of the same, the share the frame sees past (its point farther along the
            ray: the object is not there); ``1 - supported``.
        hidden: of all camera-facing points, the share hidden behind something nearer
            (another object, the body's own parts).
        unseen: of the camera-facing points not hidden, the share whose ray has no return at
            all (a hole in the depth; not counted either way).
        n_points: the frame's points near the body.
        n_rays: the camera-facing reference points seen at or past.
        yaw_margin_mm: the best other yaw's held-out RMS minus the answer's (millimetres;
            larger: the shape tells the answer's yaw from the others).
        colour_margin: the answer's colour agreement minus the best other yaw's (in [-2, 2]).
        alternative_yaw_deg: the other yaw that fitted best (after its ICP steps).
        yaw_odds: the networks' say between the pose's yaw and its half turn: the log of the
            ratio of their yaw posterior's mass within 15 degrees of the one and of the other
            (:func:`yaw_odds`); NaN where the posterior was not given. Low as the posterior's
            peak may be on a frame unlike the training's, which of the two it prefers is what
            neither the shape of a body the same turned half way nor a faint print can say.
    """

    fit_mm: float = math.nan
    explained: float = math.nan
    supported: float = math.nan
    see_through: float = math.nan
    hidden: float = math.nan
    unseen: float = math.nan
    n_points: int = 0
    n_rays: int = 0
    yaw_margin_mm: float = math.nan
    colour_margin: float = math.nan
    alternative_yaw_deg: float = math.nan
    yaw_odds: float = math.nan

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready dict (NaN becomes null)."""

        def num(v: float, nd: int = 4) -> float | None:
            return None if not math.isfinite(v) else round(float(v), nd)

        return {"fit_mm": num(self.fit_mm, 3), "explained": num(self.explained),
                "supported": num(self.supported), "see_through": num(self.see_through),
                "hidden": num(self.hidden), "unseen": num(self.unseen),
                "n_points": self.n_points, "n_rays": self.n_rays,
                "yaw_margin_mm": num(self.yaw_margin_mm, 3),
                "colour_margin": num(self.colour_margin),
                "alternative_yaw_deg": num(self.alternative_yaw_deg, 2),
                "yaw_odds": num(self.yaw_odds, 3)}


@numba.njit(cache=True, nogil=True)
def _near_nb(P: NDArray[np.floating], bx: float, by: float, reach: float) -> NDArray[np.int64]:
    """Indices of the finite points within ``reach`` of (bx, by) horizontally."""
    r2 = reach * reach
    out = np.empty(P.shape[0], np.int64)
    k = 0
    for i in range(P.shape[0]):
        dx = P[i, 0] - bx
        dy = P[i, 1] - by
        # NaN fails the comparison: no-return rows are left out
        if dx * dx + dy * dy <= r2 and np.isfinite(P[i, 2]):
            out[k] = i
            k += 1
    return out[:k]


@numba.njit(cache=True, nogil=True)
def _fit_nb(B: NDArray[np.float64], x: float, y: float, c: float, s: float,
            origin: NDArray[np.float64], cell: float, table: NDArray[np.int32],
            ref_p: NDArray[np.float64], ref_n: NDArray[np.float64],
            cam_o: NDArray[np.float64], has_cam: bool, tau: float
            ) -> tuple[float, float, NDArray[np.int64]]:
    """(mean truncated squared point-to-plane residual, share within ``tau``, the matched
    reference point of each point or -1) of base-frame points at the pose (x, y, cos, sin of
    yaw): each point's nearest reference point by table look-up, dropped where its normal faces
    away from the camera (object frame ``cam_o``)."""
    nx, ny, nz = table.shape
    tot = 0.0
    inside = 0
    match = np.full(B.shape[0], -1, np.int64)
    for i in range(B.shape[0]):
        dx, dy = B[i, 0] - x, B[i, 1] - y
        px, py, pz = c * dx + s * dy, -s * dx + c * dy, B[i, 2]
        ix = int(np.floor((px - origin[0]) / cell))
        iy = int(np.floor((py - origin[1]) / cell))
        iz = int(np.floor((pz - origin[2]) / cell))
        r2 = tau * tau
        if 0 <= ix < nx and 0 <= iy < ny and 0 <= iz < nz:
            j = table[ix, iy, iz]
            qx, qy, qz = px - ref_p[j, 0], py - ref_p[j, 1], pz - ref_p[j, 2]
            ok = qx * qx + qy * qy + qz * qz <= tau * tau
            if ok and has_cam:
                ok = (ref_n[j, 0] * (cam_o[0] - px) + ref_n[j, 1] * (cam_o[1] - py)
                      + ref_n[j, 2] * (cam_o[2] - pz)) > 0.0
            if ok:
                r = ref_n[j, 0] * qx + ref_n[j, 1] * qy + ref_n[j, 2] * qz
                r2 = min(r * r, tau * tau)
                if r2 < tau * tau - 1e-15:
                    inside += 1
                match[i] = j
        tot += r2
    n = max(B.shape[0], 1)
    return tot / n, inside / n, match


@numba.njit(cache=True, nogil=True)
def _zbuffer_nb(Q: NDArray[np.floating], M: NDArray[np.float64], cam: NDArray[np.float64],
                w: NDArray[np.float64], u: NDArray[np.float64], v: NDArray[np.float64],
                f: float, half: int) -> NDArray[np.float64]:
    """The nearest range per pixel of (N, 3+) points moved by the (4, 4) ``M`` (see
    :class:`_ZBuffer`; NaN rows fall off the image): each point straight into the image's
    axes (``M`` and the axes composed once), its range only where it lands on the image."""
    side = 2 * half + 1
    buf = np.full(side * side, np.inf)
    A = np.empty((3, 4))
    for r, ax in enumerate((u, v, w)):
        for j in range(3):
            A[r, j] = ax[0] * M[0, j] + ax[1] * M[1, j] + ax[2] * M[2, j]
        A[r, 3] = (ax[0] * (M[0, 3] - cam[0]) + ax[1] * (M[1, 3] - cam[1])
                   + ax[2] * (M[2, 3] - cam[2]))
    for i in range(Q.shape[0]):
        a, b, c = Q[i, 0], Q[i, 1], Q[i, 2]
        t = A[2, 0] * a + A[2, 1] * b + A[2, 2] * c + A[2, 3]
        x = A[0, 0] * a + A[0, 1] * b + A[0, 2] * c + A[0, 3]
        y = A[1, 0] * a + A[1, 1] * b + A[1, 2] * c + A[1, 3]
        k = _image_pixel_nb(x, y, t, f, half)
        if k < 0:
            continue
        rng = np.sqrt(x * x + y * y + t * t)
        if rng < buf[k]:
            buf[k] = rng
    return buf


@numba.njit(cache=True, nogil=True)
def _image_pixel_nb(x: float, y: float, t: float, f: float, half: int) -> int:
    """The pixel of a point at (x, y, t) in the image's axes (t along the view), -1 off the
    image, behind the camera or NaN: the one projection of the z-buffer and of the rays."""
    if not t > 1e-3:  # behind the camera, or a NaN row
        return -1
    e = (half + 0.5) * t  # on the image: |f x / t| < half + 0.5, without the division
    if not (-e <= f * x < e and -e <= f * y < e):
        return -1
    return ((int(np.floor(f * y / t + 0.5)) + half) * (2 * half + 1)
            + int(np.floor(f * x / t + 0.5)) + half)


@numba.njit(cache=True, nogil=True)
def _pixel_nb(px: float, py: float, pz: float, cam: NDArray[np.float64],
              w: NDArray[np.float64], u: NDArray[np.float64], v: NDArray[np.float64], f: float,
              half: int) -> tuple[int, float]:
    """The pixel (-1: off the image, behind the camera, or a NaN point) and the range of a
    base-frame point (the range only where it is on the image)."""
    dx, dy, dz = px - cam[0], py - cam[1], pz - cam[2]
    k = _image_pixel_nb(dx * u[0] + dy * u[1] + dz * u[2], dx * v[0] + dy * v[1] + dz * v[2],
                        dx * w[0] + dy * w[1] + dz * w[2], f, half)
    if k < 0:
        return -1, np.inf
    return k, np.sqrt(dx * dx + dy * dy + dz * dz)


@numba.njit(cache=True, nogil=True)
def _rays_nb(ref_o: NDArray[np.float64], nrm_o: NDArray[np.float64], x: float, y: float,
             c: float, s: float, buf: NDArray[np.float64], cam: NDArray[np.float64],
             w: NDArray[np.float64], u: NDArray[np.float64], v: NDArray[np.float64], f: float,
             half: int, tol: float, slack: int) -> tuple[int, int, int, int, int]:
    """The reference at the pose against the z-buffer: (facing, hidden, at, past, empty)
    counts; a ray past or empty is at the surface where a pixel within ``slack`` of its own
    is."""
    side = 2 * half + 1
    facing = hidden = at = past = empty = 0
    for i in range(ref_o.shape[0]):
        px = c * ref_o[i, 0] - s * ref_o[i, 1] + x
        py = s * ref_o[i, 0] + c * ref_o[i, 1] + y
        pz = ref_o[i, 2]
        nx = c * nrm_o[i, 0] - s * nrm_o[i, 1]
        ny = s * nrm_o[i, 0] + c * nrm_o[i, 1]
        if nx * (cam[0] - px) + ny * (cam[1] - py) + nrm_o[i, 2] * (cam[2] - pz) <= 0.0:
            continue
        facing += 1
        k, r = _pixel_nb(px, py, pz, cam, w, u, v, f, half)
        gap = np.inf if k < 0 else buf[k] - r
        if gap < -tol:
            hidden += 1
            continue
        if gap <= tol:
            at += 1
            continue
        near = False
        if k >= 0 and slack > 0:
            iv, iu = k // side, k % side
            for jv in range(max(iv - slack, 0), min(iv + slack + 1, side)):
                for ju in range(max(iu - slack, 0), min(iu + slack + 1, side)):
                    if abs(buf[jv * side + ju] - r) <= tol:
                        near = True
        if near:
            at += 1
        elif gap == np.inf:
            empty += 1
        else:
            past += 1
    return facing, hidden, at, past, empty


ODDS_WINDOW_DEG = 15.0
"""The half-width of the yaw windows :func:`yaw_odds` compares (degrees)."""

ODDS_FLOOR = 0.01
"""Added to both windows' masses: the odds of two empty windows are even, and no odds exceed
about 100 to 1 (4.6 in the log)."""


def yaw_odds(probs: ArrayLike, yaw_deg: float) -> float:
    """log((m(yaw) + floor) / (m(yaw + 180) + floor)) of a (72,) yaw posterior (sector k
    centred on 5k degrees), m the mass within :data:`ODDS_WINDOW_DEG` of a yaw."""
    p = np.asarray(probs, np.float64).reshape(-1)
    if len(p) == 0 or not math.isfinite(yaw_deg):
        return math.nan
    centres = np.arange(len(p)) * (360.0 / len(p))

    def mass(y: float) -> float:
        d = np.abs((centres - y + 180.0) % 360.0 - 180.0)
        return float(p[d <= ODDS_WINDOW_DEG + 1e-9].sum())

    return math.log((mass(yaw_deg) + ODDS_FLOOR) / (mass(yaw_deg + 180.0) + ODDS_FLOOR))


def _basis(w: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Two unit vectors orthogonal to the unit ``w`` and to each other."""
    a = np.array([0.0, 0.0, 1.0]) if abs(w[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    u = np.cross(w, a)
    u /= np.linalg.norm(u)
    return u, np.cross(w, u)


class _ZBuffer:
    """The nearest range per pixel of points seen from ``camera_b``, on a small pinhole image
    around the direction of ``centre_b`` (pixel ``pixel_m`` at its distance): ``points``
    (N, 3+) moved into the base frame by ``M`` (e.g. the camera's whole frame and
    ``T_c2b``)."""

    def __init__(self, points: NDArray[np.floating], M: NDArray[np.float64],
                 camera_b: NDArray[np.float64], centre_b: NDArray[np.float64], reach_m: float,
                 pixel_m: float) -> None:
        self.c = np.ascontiguousarray(camera_b, np.float64)
        d0 = centre_b - camera_b
        dist = float(np.linalg.norm(d0))
        self.w = d0 / dist
        self.u, self.v = _basis(self.w)
        self.f = dist / pixel_m  # pixels per unit of the image plane at depth 1
        self.half = math.ceil(reach_m / pixel_m) + 1
        self.buf = _zbuffer_nb(points, np.ascontiguousarray(M, np.float64), self.c, self.w,
                               self.u, self.v, self.f, self.half)


def _to_object(P: NDArray[np.float64], x: float, y: float, yaw_deg: float
               ) -> NDArray[np.float64]:
    """(N, 3) base-frame points in the frame of an upright object at (x, y, yaw)."""
    a = math.radians(yaw_deg)
    c, s = math.cos(a), math.sin(a)
    dx, dy = P[:, 0] - x, P[:, 1] - y
    return np.stack([c * dx + s * dy, -s * dx + c * dy, P[:, 2]], axis=1)


def _thin(idx: NDArray[np.int64], n: int) -> NDArray[np.int64]:
    """At most ``n`` of the indices, evenly spread."""
    if len(idx) <= n:
        return idx
    return idx[(np.arange(n, dtype=np.int64) * len(idx)) // n]


def _corr(a: NDArray[np.float64], b: NDArray[np.float64]) -> float:
    """Pearson correlation of two (n, 3) colour sets over all channels at once (each channel
    centred on its own mean: another gain or white balance per channel does not change it);
    NaN for fewer than 10 pairs or no variation."""
    if len(a) < 10:
        return math.nan
    a = a - a.mean(0)
    b = b - b.mean(0)
    den = math.sqrt(float((a * a).sum()) * float((b * b).sum()))
    return float((a * b).sum()) / den if den > 1e-9 else math.nan


class Verifier:
    """Measure an :class:`Evidence` of poses against one reference cloud.

    Args:
        reference: the object's fused cloud (object frame).
        cfg: see :class:`VerifyConfig`.
        refine: the refinement's settings (its split into fitted and held-out points and its
            ICP), default :class:`~posevox.runtime.refine.RefineConfig`.
        refiner: an existing :class:`~posevox.runtime.refine.Refiner` of the same reference to
            share its look-up tables with (else one is made).
    """

    def __init__(self, reference: Reference, cfg: VerifyConfig | None = None,
                 refine: RefineConfig | None = None, refiner: Refiner | None = None) -> None:
        self.cfg = cfg or VerifyConfig()
        self.refiner = refiner if refiner is not None else Refiner(reference, refine)
        self.reference = self.refiner.reference
        self._p = self.reference.points_o.astype(np.float64)
        self._n = self.reference.normals_o.astype(np.float64)
        self._rgb = self.reference.rgb.astype(np.float64)
        self._centre = np.array(self.reference.centre_xy_o, np.float64)
        self._reach = float(np.hypot(self._p[:, 0] - self._centre[0],
                                     self._p[:, 1] - self._centre[1]).max())
        self._height = float(self._p[:, 2].max())
        self._radius = self.reference.radius_m
        # the points the ray test looks along: about half face any camera
        keep = np.linspace(0, len(self._p) - 1, min(len(self._p), 2 * self.cfg.max_reference))
        self._ray_p = self._p[keep.astype(np.int64)]
        self._ray_n = self._n[keep.astype(np.int64)]

    def body_centre_b(self, x_m: float, y_m: float, yaw_deg: float) -> tuple[float, float]:
        """The body's centre (base frame, metres) of the object at this pose."""
        a = math.radians(yaw_deg)
        cx, cy = self._centre
        return (x_m + math.cos(a) * cx - math.sin(a) * cy,
                y_m + math.sin(a) * cx + math.cos(a) * cy)

    def evidence(self, points_b: ArrayLike, x_m: float, y_m: float, yaw_deg: float,
                 camera_b: ArrayLike | None, *, turns: bool = True,
                 frame: tuple[NDArray[np.floating], NDArray[np.float64]] | None = None
                 ) -> Evidence:
        """What the frame says of the pose (x_m, y_m, yaw_deg) (base frame).

        Args:
            points_b: (N, 3+) base-frame points around the object (x, y, z metres, then r, g,
                b in [0, 1] where given), the bench below it included where the caller has it
                (the see-through test looks past the body onto it).
            x_m, y_m, yaw_deg: the pose of the object frame.
            camera_b: (3,) where the camera that saw the points is (base frame); None: no
                ray test (``supported``, ``see_through`` NaN).
            turns: also fit and compare the other yaws (``yaw_margin_mm``, ``colour_margin``).
            frame: the whole frame the rays are looked up in: (N, 3+) points and the (4, 4)
                transform into the base frame of ``points_b`` (the camera's cloud and its
                ``T_c2b``, levelled): the bench below the workspace's floor, behind the body,
                and what stands between it and the camera far from it. None: ``points_b``.

        Returns:
            An :class:`Evidence`; NaN fields where too few points were near the body.
        """
        cfg = self.cfg
        P = np.asarray(points_b)
        if P.ndim != 2 or P.shape[1] < 3 or not np.issubdtype(P.dtype, np.floating):
            raise InputError(f"verify: expected an (N, 3+) float array of points, got "
                             f"{P.shape} {P.dtype}")
        bx, by = self.body_centre_b(x_m, y_m, yaw_deg)
        near = _near_nb(np.ascontiguousarray(P), bx, by, self._reach + cfg.margin_m)
        # the body's own points stand above the bench; the bench takes part in the rays only
        body = near[P[near, 2] > 0.01]
        out: dict[str, Any] = {"n_points": len(body)}
        if len(body) >= 20:
            B = P[_thin(body, cfg.max_points)].astype(np.float64)
            fit_mm, explained = self._fit(B, x_m, y_m, yaw_deg, camera_b)
            out.update(fit_mm=fit_mm, explained=explained)
            if turns:
                out.update(self._turns(B, x_m, y_m, yaw_deg, camera_b))
        if camera_b is not None and len(near) >= 20:
            # every point of the frame makes the z-buffer, not the body's alone: the bench
            # behind it (below the workspace's floor), and what hides it, often far from it
            Q, M = (P, np.eye(4)) if frame is None else frame
            out.update(self._rays(np.ascontiguousarray(Q), M, x_m, y_m, yaw_deg,
                                  np.asarray(camera_b, np.float64).reshape(3)))
        return Evidence(**out)

    def _fit(self, B: NDArray[np.float64], x: float, y: float, yaw: float,
             camera_b: ArrayLike | None) -> tuple[float, float]:
        """(RMS of the truncated point-to-plane residual in mm, share within ``tau_m``) of
        the points at the pose, each matched by table look-up to the nearest reference point
        facing the camera."""
        return self._match(B, x, y, yaw, camera_b)[:2]

    def _match(self, B: NDArray[np.float64], x: float, y: float, yaw: float,
               camera_b: ArrayLike | None) -> tuple[float, float, NDArray[np.int64]]:
        """:meth:`_fit` and each point's matched reference point (-1: none)."""
        g = self.refiner.grid
        a = math.radians(yaw)
        cam = np.zeros(3) if camera_b is None else _to_object(
            np.asarray(camera_b, np.float64).reshape(1, 3), x, y, yaw)[0]
        if self.cfg.exact:
            tau = self.cfg.tau_m
            po = _to_object(B[:, :3], x, y, yaw)
            dist, j = _query_facing(self.refiner.tree, po, tau, self._n,
                                    None if camera_b is None else cam)
            ok = np.isfinite(dist)
            r2 = np.full(len(po), tau * tau)
            r = np.einsum("ij,ij->i", self._n[j[ok]], po[ok] - self._p[j[ok]])
            r2[ok] = np.minimum(r * r, tau * tau)
            match = np.where(ok, j, -1).astype(np.int64)
            return (1e3 * math.sqrt(float(r2.mean())),
                    float((r2 < tau * tau - 1e-15).mean()), match)
        ms, share, match = _fit_nb(np.ascontiguousarray(B[:, :3]), x, y, math.cos(a),
                                   math.sin(a), g.origin, g.cell_m, g.table, self._p, self._n,
                                   cam, camera_b is not None, self.cfg.tau_m)
        return 1e3 * math.sqrt(ms), share, match

    def _colour(self, B: NDArray[np.float64], match: NDArray[np.int64]) -> float:
        """The colour agreement of the points ``B`` (N, 6) with their matched reference points
        (``match``, -1: none; :meth:`_match`); NaN without colour."""
        if B.shape[1] < 6:
            return math.nan
        ok = match >= 0
        return _corr(B[ok, 3:6], self._rgb[match[ok]])

    def _turns(self, B: NDArray[np.float64], x: float, y: float, yaw: float,
               camera_b: ArrayLike | None) -> dict[str, float]:
        """The answer against the other yaws: each fitted by a few ICP steps on half of the
        points and compared on the other half (as the refinement's gate)."""
        cfg = self.cfg
        fit_p, held = self.refiner.split(B)  # the rows, colour kept
        if held is None:
            return {}
        icp_cfg = RefineConfig(iterations=cfg.icp_iterations, exact_iterations=0,
                               start_corr_m=self.refiner.cfg.start_corr_m,
                               end_corr_m=self.refiner.cfg.end_corr_m)
        bx, by = self.body_centre_b(x, y, yaw)
        cx, cy = self._centre
        starts = [(x, y, yaw)]
        for turn in cfg.alternatives_deg:
            t = (yaw + turn) % 360.0
            a = math.radians(t)
            # turned about the body's centre: the centre stays, the origin goes round it
            starts.append((bx - math.cos(a) * cx + math.sin(a) * cy,
                           by - math.sin(a) * cx - math.cos(a) * cy, t))
        cam = None if camera_b is None else np.asarray(camera_b, np.float64).reshape(3)
        scale = max(self._radius, 0.03)
        poses, fits, colours = [], [], []
        for k, s in enumerate(starts):
            if k == 0:
                pose = s  # the answer as given: it is what is judged
            else:
                icp = upright_icp(fit_p[:, :3], self.refiner.tree, self._p, self._n, s, icp_cfg,
                                  scale_m=scale, grid=self.refiner.grid, camera_b=cam)
                pose = (icp.x_m, icp.y_m, icp.yaw_deg)
            poses.append(pose)
            # the held-out points tell both: their fit, and their colours at the matches
            rms, _, match = self._match(held, *pose, camera_b)
            fits.append(rms)
            colours.append(self._colour(held, match))
        best = 1 + int(np.argmin(fits[1:]))
        out = {"yaw_margin_mm": fits[best] - fits[0], "alternative_yaw_deg": poses[best][2]}
        others = [c for c in colours[1:] if math.isfinite(c)]
        if math.isfinite(colours[0]) and others:
            out["colour_margin"] = colours[0] - max(others)
        return out

    def _rays(self, Q: NDArray[np.floating], M: NDArray[np.float64], x: float, y: float,
              yaw: float, cam: NDArray[np.float64]) -> dict[str, float]:
        """The reference at the pose looked up along its rays in a z-buffer of ``Q`` (N, 3+)
        (see :class:`Evidence`: supported, see_through, hidden)."""
        cfg = self.cfg
        a = math.radians(yaw)
        bx, by = self.body_centre_b(x, y, yaw)
        centre = np.array([bx, by, 0.5 * self._height])
        zb = _ZBuffer(Q, M, cam, centre,
                      self._reach + self._height + cfg.margin_m, cfg.pixel_m)
        facing, hidden, at, past, empty = _rays_nb(
            self._ray_p, self._ray_n, x, y, math.cos(a), math.sin(a), zb.buf, zb.c, zb.w, zb.u,
            zb.v, zb.f, zb.half, cfg.depth_tol_m, math.ceil(cfg.slack_m / cfg.pixel_m - 1e-9))
        if facing < 20:
            return {}
        out = {"n_rays": at + past, "hidden": hidden / facing,
               "unseen": empty / max(facing - hidden, 1)}
        # a ray with no return at all says nothing (a real sensor's holes on dark, shiny or
        # steep surfaces): only one seen at the surface or seen past counts
        if at + past:
            out.update(supported=at / (at + past), see_through=past / (at + past))
        return out


# ------------------------------------------------------------------------------ trust


FEATURES = ("fit_mm", "explained", "see_through", "yaw_margin_mm", "colour_margin",
            "yaw_odds")
"""The inputs of a :class:`TrustModel`, in order (see :func:`trust_features`): the evidence,
and of the networks only which of a yaw and its half turn their posterior prefers
(``yaw_odds``), not how sure they are: their doubts on a frame unlike their training pull
the networks' confidence down where the answer is still right (issue 29)."""

# a feature that was not measured takes the value that says least for the pose; each is clipped
# to the range where it still says something
_MISSING = {"fit_mm": 6.0, "explained": 0.0, "see_through": 1.0,
            "yaw_margin_mm": 0.0, "colour_margin": 0.0, "yaw_odds": 0.0}
_RANGE = {"fit_mm": (0.0, 6.0), "yaw_margin_mm": (-3.0, 3.0), "colour_margin": (-1.0, 1.0),
          "yaw_odds": (-4.7, 4.7)}


def trust_features(ev: Evidence, features: Sequence[str] = FEATURES) -> NDArray[np.float64]:
    """The ``features`` (default :data:`FEATURES`) of one answer's evidence, each clipped to
    its useful range; one not measured counts against the pose."""
    out = []
    for k in features:
        v = float(getattr(ev, k))
        if not math.isfinite(v):
            v = _MISSING[k]
        lo, hi = _RANGE.get(k, (0.0, 1.0))
        out.append(min(max(v, lo), hi))
    return np.asarray(out, np.float64)


@dataclass(frozen=True)
class TrustModel:
    """The probability that an answer is right from its :data:`FEATURES`: logistic regression
    (weights per feature after standardising with ``mean`` and ``scale``, and a bias).

    Attributes:
        weights, mean, scale: per feature of ``features``.
        bias: the intercept.
        features: the feature names, in order (:data:`FEATURES`).
        info: how it was fitted (samples, right share, the negatives' kinds).
    """

    weights: tuple[float, ...]
    mean: tuple[float, ...]
    scale: tuple[float, ...]
    bias: float
    features: tuple[str, ...] = FEATURES
    info: dict[str, Any] = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        n = len(self.features)
        if not (len(self.weights) == len(self.mean) == len(self.scale) == n):
            raise ConfigError(f"trust model: {n} features, {len(self.weights)} weights, "
                              f"{len(self.mean)} means, {len(self.scale)} scales")
        unknown = sorted(set(self.features) - set(FEATURES))
        if unknown:
            raise ConfigError(f"trust model: unknown features {unknown} (known: "
                              f"{list(FEATURES)}); fit it again with posevox trust")

    def prob(self, X: ArrayLike) -> NDArray[np.float64]:
        """(n,) probabilities of (n, F) feature rows."""
        Z = (np.atleast_2d(np.asarray(X, np.float64)) - np.asarray(self.mean)) / np.asarray(
            self.scale)
        # below 1 always: a threshold of 1 is "never" (ShapeTrust)
        return np.clip(1.0 / (1.0 + np.exp(-(Z @ np.asarray(self.weights) + self.bias))),
                       0.0, 1.0 - 1e-9)

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready dict (what ``stats.json`` holds)."""
        return {"features": list(self.features), "weights": [round(w, 6) for w in self.weights],
                "mean": [round(m, 6) for m in self.mean],
                "scale": [round(s, 6) for s in self.scale], "bias": round(self.bias, 6),
                "info": self.info}

    @classmethod
    def from_json(cls, d: dict[str, Any], where: str = "trust model") -> TrustModel:
        """The model :meth:`to_json` wrote.

        Raises:
            ConfigError: a field is missing or of the wrong kind (``where`` names the file).
        """
        try:
            return cls(tuple(float(v) for v in d["weights"]), tuple(float(v) for v in d["mean"]),
                       tuple(float(v) for v in d["scale"]), float(d["bias"]),
                       tuple(str(v) for v in d["features"]), dict(d.get("info", {})))
        except (KeyError, TypeError, ValueError) as err:
            raise ConfigError(f"{where}: not a trust model ({err})") from err

    @classmethod
    def fit(cls, X: ArrayLike, right: ArrayLike, *, l2: float = 1.0,
            info: dict[str, Any] | None = None,
            features: Sequence[str] = FEATURES) -> TrustModel:
        """Fit by Newton's method on the L2-penalised log-likelihood (``l2`` on the standardised
        weights, not the bias).

        Raises:
            InputError: fewer than 10 rows, or only right or only wrong ones.
        """
        A = np.asarray(X, np.float64)
        y = np.asarray(right, bool).astype(np.float64)
        if A.ndim != 2 or len(A) != len(y) or len(A) < 10 or y.min() == y.max():
            raise InputError(f"trust model: need >= 10 rows with right and wrong answers, got "
                             f"{len(y)} rows, {int(y.sum())} right")
        mean = A.mean(0)
        scale = A.std(0)
        scale[scale < 1e-9] = 1.0
        Z = np.hstack([(A - mean) / scale, np.ones((len(A), 1))])
        w = np.zeros(Z.shape[1])
        pen = np.full(Z.shape[1], l2)
        pen[-1] = 0.0
        for _ in range(50):
            p = 1.0 / (1.0 + np.exp(-(Z @ w)))
            g = Z.T @ (p - y) + pen * w
            H = (Z * (p * (1 - p))[:, None]).T @ Z + np.diag(pen + 1e-9)
            step = np.linalg.solve(H, g)
            w -= step
            if np.abs(step).max() < 1e-8:
                break
        return cls(tuple(float(v) for v in w[:-1]), tuple(float(v) for v in mean),
                   tuple(float(v) for v in scale), float(w[-1]), tuple(features), info or {})


TRUST_KEY = "trust"
"""The key of a run's ``stats.json`` that holds its :class:`ShapeTrust` (``posevox trust``,
and training where the run has a reference cloud)."""


@dataclass(frozen=True)
class ShapeTrust:
    """When the shape vouches for an answer: a :class:`TrustModel` and the probability at or
    above which its answer is trusted, chosen on validation answers and answers started from
    wrong poses (:mod:`posevox.training.trust`).

    Attributes:
        model: the probability that a pose is right from its evidence.
        threshold: the model's probability at or above which the shape vouches for the pose
            (1: never, the model's probabilities stay below it).
        info: how the threshold was chosen (its :class:`~posevox.training.verdict.
            ThresholdChoice` and the rows it was chosen on).
    """

    model: TrustModel
    threshold: float
    info: dict[str, Any] = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        if not 0.0 < self.threshold <= 1.0:
            raise ConfigError(f"shape trust: threshold must be in (0, 1], got {self.threshold}")

    def probability(self, ev: Evidence) -> float:
        """The model's probability that the pose of this evidence is right."""
        return float(self.model.prob(trust_features(ev, self.model.features)[None, :])[0])

    def on_scale_of(self, p: float, threshold: float) -> float:
        """The probability ``p`` on the scale of the networks' confidence, whose threshold is
        ``threshold``: piecewise linear, :attr:`threshold` to ``threshold``, 0 to 0, 1 to 1, so
        that the larger of the two parts against one threshold trusts what either would."""
        t = self.threshold
        if p < t:
            return threshold * p / t
        return threshold + (1.0 - threshold) * (p - t) / (1.0 - t) if t < 1.0 else 1.0

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready dict (what ``stats.json`` holds under :data:`TRUST_KEY`)."""
        return {"model": self.model.to_json(), "threshold": round(self.threshold, 6),
                "info": self.info}

    @classmethod
    def from_stats(cls, stats: dict[str, Any], where: str) -> ShapeTrust | None:
        """The run's shape trust from its ``stats.json`` (None where it has none).

        Raises:
            ConfigError: the record is damaged (``where`` names the file).
        """
        d = stats.get(TRUST_KEY)
        if d is None:
            return None
        if not isinstance(d, dict) or "model" not in d or "threshold" not in d:
            raise ConfigError(f"{where}: '{TRUST_KEY}' is not a shape trust record")
        try:
            thr = float(d["threshold"])
        except (TypeError, ValueError) as err:
            raise ConfigError(f"{where}: '{TRUST_KEY}' threshold is not a number") from err
        return cls(TrustModel.from_json(d["model"], where), thr, dict(d.get("info", {})))
