"""Model-free refinement of the networks' pose: upright point-to-plane ICP against the run's
reference cloud (fused from its own labelled training views, :mod:`posevox.geometry.reference`).

The object stands upright, so only x, y and yaw move (z, roll and pitch stay fixed): three
unknowns, solved by Gauss-Newton on the point-to-plane residuals ``n . (T_b2o p - q)`` (Chen and
Medioni 1992) of the crop's points against their nearest reference points, with Huber weights and
a correspondence distance that shrinks over a few iterations. A direction the points do not
constrain (yaw of a body of revolution, a slide along a flat side) is left where the network put
it: the step is solved in the eigenbasis of the scaled normal matrix and its weak directions are
dropped (Zhang, Kaess and Singh 2016, "On degeneracy of optimization-based state estimation").

The networks' answer is kept unless the refined one fits better and stays within the networks'
uncertainty (``max_shift_m``, ``max_turn_deg``): a refinement that would jump to another basin,
such as the far side of a nearly symmetric object, is refused and the prediction says why.
"Fits better" is judged on points the fit did not use (``RefineConfig.holdout``, issue 18): the
crop's points are dealt alternately to the fit and to a held-out set, and the refined pose is
kept only where the held-out points' truncated residual is lower than at the networks' pose
(by ``holdout_z`` standard errors of the per-point differences). ICP lowers the residual of
the points it fits by construction, noise included, so the fit's own points cannot say whether
the pose got better.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from posevox.errors import ConfigError
from posevox.geometry.reference import Reference

__all__ = ["IcpResult", "NearestGrid", "RefineConfig", "RefineResult", "Refiner", "TurnCheck",
           "upright_icp"]


@dataclass(frozen=True)
class RefineConfig:
    """The refinement's settings.

    Attributes:
        iterations: Gauss-Newton iterations at most.
        max_points: the crop's points are thinned to at most this many (evenly by index).
        start_corr_m, end_corr_m: the correspondence distance shrinks linearly from the first
            to the last over the iterations; ``end_corr_m`` also truncates the fit's cost.
        huber_m: residuals beyond this get Huber weights.
        max_shift_m, max_turn_deg: a refined pose that moved farther than this from the
            networks' is refused (their uncertainty). 2.5 cm since stop 27 (1.5 before): on real
            frames the networks' position was 1.6-2.2 cm off where the fit to the points moved it
            within 0.7 cm (fit 5-6 mm -> 1.3-1.5 mm); on nine lab test sets the wider gate
            changed no answer's share within 1 cm & 5 deg (docs/sim-to-real.md).
        min_matches: fewer matched points than this: not refined.
        margin_m: the crop's points within the reference's radius plus this of the networks'
            x, y take part (others belong to something else).
        degenerate_ratio: directions of the normal matrix (yaw scaled by the reference's
            radius) with an eigenvalue below this share of the largest are not moved.
        exact_iterations: the last iterations search the exact nearest reference points (a
            KD-tree); the others look them up in a 2 mm table (:class:`NearestGrid`).
        holdout: the gate compares the networks' pose and the refined one on points the fit
            did not use (every other one of the crop's points, at most ``max_points`` each);
            False: on the fit's own points, as before issue 18.
        holdout_z: the held-out residual must drop by at least this many standard errors of
            the per-point differences (0: any drop).
        turn_z, turn_ratio: :meth:`Refiner.check_turned`: the pose turned 180 degrees about
            the body's centre contradicts the answer where it fits the held-out points better
            by at least ``turn_z`` standard errors of the per-point differences and its RMS is
            at most ``turn_ratio`` of the answer's (both fitted by ICP first). Measured: on a
            shape the same both ways round (a 12 x 5 x 16 cm slab, 32 answers) the turned pose
            came to z -1.8 and a ratio of 0.80 at best; on the YCB pitcher's flips under a
            3 mm lift 4 of 6 were beyond both bounds, none of its 294 other answers
            (``bench/cell_vs_lab.py --check-turn``).
    """

    iterations: int = 8
    max_points: int = 400
    start_corr_m: float = 0.02
    end_corr_m: float = 0.008
    huber_m: float = 0.003
    max_shift_m: float = 0.025
    max_turn_deg: float = 10.0
    min_matches: int = 30
    margin_m: float = 0.02
    degenerate_ratio: float = 0.03
    exact_iterations: int = 2
    holdout: bool = True
    holdout_z: float = 0.0
    turn_z: float = 2.0
    turn_ratio: float = 0.9

    def __post_init__(self) -> None:
        if not (
            self.iterations >= 1
            and self.max_points >= 10
            and 0 < self.end_corr_m <= self.start_corr_m
            and self.huber_m > 0
            and self.max_shift_m > 0
            and self.max_turn_deg > 0
            and self.min_matches >= 3
            and self.margin_m >= 0
            and 0 <= self.degenerate_ratio < 1
            and 0 <= self.exact_iterations <= self.iterations
            and self.holdout_z >= 0
            and self.turn_z >= 0
            and 0 < self.turn_ratio <= 1
        ):
            raise ConfigError(
                f"refine: need positive sizes, 0 < end_corr_m <= start_corr_m: {self}"
            )


@dataclass(frozen=True)
class IcpResult:
    """What :func:`upright_icp` found (base frame, metres, degrees).

    Attributes:
        x_m, y_m, yaw_deg: the refined pose of the object frame.
        cost_start_m, cost_end_m: RMS of the truncated point-to-plane residual at the start and
            the end (same points; a point without a match within ``end_corr_m`` counts
            ``end_corr_m``).
        matches_start, matches_end: points with a reference point within ``end_corr_m``.
        iterations: iterations run.
        fixed_directions: directions not moved for lack of constraint (0-3).
    """

    x_m: float
    y_m: float
    yaw_deg: float
    cost_start_m: float
    cost_end_m: float
    matches_start: int
    matches_end: int
    iterations: int
    fixed_directions: int


class NearestGrid:
    """Nearest reference point by table look-up: a grid over the reference's box (plus a
    margin) whose every cell holds the index of the reference point nearest to it (a Euclidean
    distance transform, as in Fitzgibbon 2003, "Robust registration of 2D and 3D point sets").

    A query costs an array index instead of a tree search (about 50x less than a KD-tree for a
    few hundred points); the point found is the nearest to the query's cell, within about one
    cell of the true nearest. :meth:`query` answers like ``scipy.spatial.cKDTree.query``.

    Args:
        points: (M, 3) reference points (metres).
        cell_m: the cell edge.
        margin_m: how far beyond the points' box the table reaches (queries beyond: no match).
    """

    def __init__(self, points: NDArray[np.float64], cell_m: float = 0.002,
                 margin_m: float = 0.025) -> None:
        from scipy import ndimage

        self.points = np.asarray(points, np.float64)
        self.n = len(self.points)
        self.cell_m = float(cell_m)
        self.origin = self.points.min(axis=0) - margin_m
        ijk = np.floor((self.points - self.origin) / cell_m).astype(np.int64)
        self.shape = tuple(int(v) for v in ijk.max(axis=0) + int(np.ceil(margin_m / cell_m)) + 1)
        owner = np.full(self.shape, -1, np.int32)
        owner[ijk[:, 0], ijk[:, 1], ijk[:, 2]] = np.arange(self.n, dtype=np.int32)
        idx = ndimage.distance_transform_edt(owner < 0, return_distances=False,
                                             return_indices=True)
        self.table = owner[idx[0], idx[1], idx[2]]

    def query(
        self, q: NDArray[np.float64], distance_upper_bound: float = np.inf
    ) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
        """(N,) distances and indices of the nearest reference points of (N, 3) queries;
        ``inf`` and ``M`` where none lies within ``distance_upper_bound`` (or off the table)."""
        ijk = np.floor((q - self.origin) / self.cell_m).astype(np.int64)
        inside = np.all((ijk >= 0) & (ijk < np.asarray(self.shape)), axis=1)
        j = np.full(len(q), self.n, np.int64)
        t = ijk[inside]
        j[inside] = self.table[t[:, 0], t[:, 1], t[:, 2]]
        dist = np.full(len(q), np.inf)
        dist[inside] = np.linalg.norm(q[inside] - self.points[j[inside]], axis=1)
        far = dist > distance_upper_bound
        dist[far] = np.inf
        j[far] = self.n
        return dist, j


@numba.njit(cache=True, nogil=True)
def _near_nb(Q: NDArray[np.floating], x_m: float, y_m: float, reach_m: float
             ) -> NDArray[np.float64]:
    n = Q.shape[0]
    out = np.empty((n, 3), np.float64)
    k = 0
    for i in range(n):
        dx, dy = np.float64(Q[i, 0]) - x_m, np.float64(Q[i, 1]) - y_m
        # the box first (the disc lies in it: hypot is at least either side); NaN fails every
        # comparison; an infinite z is not a point
        if not (abs(dx) <= reach_m and abs(dy) <= reach_m):
            continue
        x, y, z = np.float64(Q[i, 0]), np.float64(Q[i, 1]), np.float64(Q[i, 2])
        if np.hypot(dx, dy) <= reach_m and np.isfinite(z) and np.isfinite(x) \
                and np.isfinite(y):
            out[k, 0], out[k, 1], out[k, 2] = x, y, z
            k += 1
    return out[:k]


def _near(points_b: ArrayLike, x_m: float, y_m: float, reach_m: float) -> NDArray[np.float64]:
    """(M, 3) float64: the finite points of an (N, 3+) cloud within ``reach_m`` of (x_m, y_m)
    in x, y, in one pass (a real frame's workspace holds tens of thousands of points, a few
    thousand of them near the object; converting them all to float64 first cost more than the
    test)."""
    Q = np.asarray(points_b)
    if Q.dtype not in (np.float32, np.float64):
        Q = Q.astype(np.float64)
    return _near_nb(np.ascontiguousarray(Q), float(x_m), float(y_m), float(reach_m))


def _to_object(
    P: NDArray[np.float64], x: float, y: float, yaw_rad: float
) -> NDArray[np.float64]:
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    dx, dy = P[:, 0] - x, P[:, 1] - y
    return np.stack([c * dx + s * dy, -s * dx + c * dy, P[:, 2]], axis=1)


def _query_facing(
    tree: cKDTree,
    po: NDArray[np.float64],
    bound: float,
    ref_n: NDArray[np.float64],
    cam_o: NDArray[np.float64] | None,
    k: int = 8,
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """The nearest reference point within ``bound`` whose normal faces the camera (normal
    compatibility, Rusinkiewicz and Levoy 2001), among the ``k`` nearest: the near face of a
    thin wall is matched to the near face, not to the far one a few millimetres behind it.
    Answers like ``cKDTree.query`` (``inf`` and ``M`` where none); without a camera, the plain
    nearest point."""
    d1, j1 = tree.query(po, distance_upper_bound=bound)
    if cam_o is None:
        return d1, j1
    # the nearest point where it faces the camera (most points: it is the first of the k
    # nearest that does); the k nearest only for the others, whose nearest faces away (a point
    # without one within the bound has none among the k either)
    dist, idx = d1.copy(), j1.copy()
    hit = np.flatnonzero(np.isfinite(d1))
    away = hit[np.einsum("nc,nc->n", ref_n[j1[hit]], cam_o - po[hit]) <= 0.0]
    dist[away], idx[away] = np.inf, len(ref_n)
    if len(away):
        q = po[away]
        d, j = tree.query(q, k=k, distance_upper_bound=bound)
        ok = np.isfinite(d)
        jj = np.where(ok, j, 0)
        ok &= np.einsum("nkc,nkc->nk", ref_n[jj], cam_o - q[:, None, :]) > 0.0
        first = np.argmax(ok, axis=1)
        rows = np.arange(len(q))
        found = ok[rows, first]
        dist[away] = np.where(found, d[rows, first], np.inf)
        idx[away] = np.where(found, j[rows, first], len(ref_n))
    return dist, idx


def _cam_o(cam_b: NDArray[np.float64] | None, x: float, y: float, a: float
           ) -> NDArray[np.float64] | None:
    return None if cam_b is None else _to_object(cam_b[None, :], x, y, a)[0]


def _residuals2(
    po: NDArray[np.float64],
    tree: cKDTree,
    ref_p: NDArray[np.float64],
    ref_n: NDArray[np.float64],
    tau: float,
    cam_o: NDArray[np.float64] | None = None,
) -> NDArray[np.float64]:
    """(N,) truncated squared point-to-plane residuals (a point without a match within ``tau``
    counts ``tau**2``)."""
    dist, j = _query_facing(tree, po, tau, ref_n, cam_o)
    ok = np.isfinite(dist)
    r2 = np.full(len(po), tau * tau)
    r = np.einsum("ij,ij->i", ref_n[j[ok]], po[ok] - ref_p[j[ok]])
    r2[ok] = np.minimum(r * r, tau * tau)
    return r2


def _query_grid_facing(
    grid: NearestGrid, po: NDArray[np.float64], bound: float, ref_n: NDArray[np.float64],
    cam_o: NDArray[np.float64] | None,
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """:func:`_query_facing` by table look-up: the nearest reference point within ``bound``
    (about one grid cell from the exact one), dropped where its normal faces away from the
    camera instead of searching the next nearest."""
    dist, j = grid.query(po, distance_upper_bound=bound)
    if cam_o is not None:
        k = np.flatnonzero(np.isfinite(dist))
        away = np.einsum("ij,ij->i", ref_n[j[k]], cam_o - po[k]) <= 0.0
        dist[k[away]] = np.inf
        j[k[away]] = len(ref_n)
    return dist, j


def _cost(
    po: NDArray[np.float64],
    tree: cKDTree,
    ref_p: NDArray[np.float64],
    ref_n: NDArray[np.float64],
    tau: float,
    cam_o: NDArray[np.float64] | None = None,
    grid: NearestGrid | None = None,
) -> tuple[float, int]:
    dist, j = (_query_facing(tree, po, tau, ref_n, cam_o) if grid is None
               else _query_grid_facing(grid, po, tau, ref_n, cam_o))
    ok = np.isfinite(dist)
    r = np.einsum("ij,ij->i", ref_n[j[ok]], po[ok] - ref_p[j[ok]])
    tot = np.minimum(r * r, tau * tau).sum() + (len(po) - ok.sum()) * tau * tau
    return math.sqrt(tot / max(len(po), 1)), int(ok.sum())


def upright_icp(
    points_b: ArrayLike,
    tree: cKDTree,
    ref_points_o: NDArray[np.float64],
    ref_normals_o: NDArray[np.float64],
    start: tuple[float, float, float],
    cfg: RefineConfig | None = None,
    *,
    scale_m: float = 0.1,
    grid: NearestGrid | None = None,
    camera_b: ArrayLike | None = None,
) -> IcpResult:
    """Point-to-plane ICP over x, y and yaw only, from ``start``.

    Args:
        points_b: (N, 3+) base-frame points of the object (metres).
        tree: a KD-tree of ``ref_points_o`` (exact nearest points: the cost and the last
            ``cfg.exact_iterations`` iterations).
        ref_points_o, ref_normals_o: (M, 3) the reference's points and unit normals, object
            frame (z = 0 the bench).
        start: (x_m, y_m, yaw_deg) of the object frame in the base frame.
        cfg: see :class:`RefineConfig` (its gate is not applied here: see :class:`Refiner`).
        scale_m: metres per radian of yaw when judging which directions are constrained (the
            object's radius).
        grid: a :class:`NearestGrid` of ``ref_points_o`` for the first iterations (look-ups
            instead of tree searches); None: the tree throughout. With
            ``cfg.exact_iterations`` 0 the costs are looked up in it too (no tree search at
            all: a few quick steps, as :class:`~posevox.runtime.verify.Verifier` takes).
        camera_b: (3,) the camera's position (base frame): the exact steps and the cost match
            each point to the nearest reference point whose normal faces it; None: the
            nearest point.

    Returns:
        An :class:`IcpResult`.
    """
    cfg = cfg or RefineConfig()
    P = np.asarray(points_b, np.float64)[:, :3]
    x, y, a = float(start[0]), float(start[1]), math.radians(float(start[2]))
    tau = cfg.end_corr_m
    cam = None if camera_b is None else np.asarray(camera_b, np.float64).reshape(3)
    cost_grid = grid if cfg.exact_iterations == 0 else None
    cost0, m0 = _cost(_to_object(P, x, y, a), tree, ref_points_o, ref_normals_o, tau,
                      _cam_o(cam, x, y, a), cost_grid)
    S = np.diag([1.0, 1.0, 1.0 / scale_m])  # step in (m, m, m of arc) units
    fixed = 0
    it = 0
    for it in range(1, cfg.iterations + 1):
        f = (it - 1) / max(cfg.iterations - 1, 1)
        corr = cfg.start_corr_m + f * (cfg.end_corr_m - cfg.start_corr_m)
        po = _to_object(P, x, y, a)
        if grid is None or it > cfg.iterations - cfg.exact_iterations:
            dist, j = _query_facing(tree, po, corr, ref_normals_o, _cam_o(cam, x, y, a))
        else:  # coarse steps: the nearest point by look-up, dropped where it faces away
            dist, j = _query_grid_facing(grid, po, corr, ref_normals_o, _cam_o(cam, x, y, a))
        ok = np.isfinite(dist)
        if ok.sum() < 3:
            break
        po, q, n = po[ok], ref_points_o[j[ok]], ref_normals_o[j[ok]]
        r = np.einsum("ij,ij->i", n, po - q)
        c, s = math.cos(a), math.sin(a)
        J = np.stack(
            [
                -c * n[:, 0] + s * n[:, 1],
                -s * n[:, 0] - c * n[:, 1],
                po[:, 1] * n[:, 0] - po[:, 0] * n[:, 1],
            ],
            axis=1,
        )
        ar = np.abs(r)
        w = np.where(ar <= cfg.huber_m, 1.0, cfg.huber_m / np.maximum(ar, 1e-12))
        Js = J @ S
        H = Js.T @ (Js * w[:, None])
        g = Js.T @ (w * r)
        lam, V = np.linalg.eigh(H)
        keep = lam > cfg.degenerate_ratio * max(lam[-1], 1e-18)
        fixed = int((~keep).sum())
        step_s = -V[:, keep] @ ((V[:, keep].T @ g) / lam[keep])
        step = S @ step_s
        x, y, a = x + step[0], y + step[1], a + step[2]
        if abs(step[0]) + abs(step[1]) < 1e-6 and abs(step[2]) < 1e-5 and f >= 1.0:
            break
    cost1, m1 = _cost(_to_object(P, x, y, a), tree, ref_points_o, ref_normals_o, tau,
                      _cam_o(cam, x, y, a), cost_grid)
    return IcpResult(
        x, y, math.degrees(a) % 360.0, cost0, cost1, m0, m1, it, fixed
    )


@dataclass(frozen=True)
class RefineResult:
    """The refinement's verdict on one prediction.

    Attributes:
        x_m, y_m, yaw_deg: the pose to report: the refined one where ``refined``, else the
            networks' unchanged.
        refined: the refined pose was kept.
        note: what happened, one line: the move and the fit where refined, else why not.
        icp: the ICP's result (None where it did not run).
        holdout_start_m, holdout_end_m: RMS of the truncated residual of the held-out points
            at the networks' pose and at the refined one (NaN without a held-out set).
    """

    x_m: float
    y_m: float
    yaw_deg: float
    refined: bool
    note: str
    icp: IcpResult | None = None
    holdout_start_m: float = math.nan
    holdout_end_m: float = math.nan


@dataclass(frozen=True)
class TurnCheck:
    """Whether the pose turned 180 degrees about the body's centre fits the points better than
    the answer (:meth:`Refiner.check_turned`): a front-back flip that the points contradict.

    Attributes:
        turned_fits_better: the turned pose fits the held-out points clearly better
            (``RefineConfig.turn_z`` and ``turn_ratio``).
        held_answer_m, held_turned_m: RMS of the truncated residual of the held-out points at
            the answer and at the turned pose, each after ICP from it (metres).
        z: the mean per-point difference (turned minus answer) in standard errors.
        turned_yaw_deg: the turned pose's yaw after its ICP (degrees).
        note: one line: what was compared, or why nothing was.
    """

    turned_fits_better: bool
    held_answer_m: float = math.nan
    held_turned_m: float = math.nan
    z: float = math.nan
    turned_yaw_deg: float = math.nan
    note: str = ""


class Refiner:
    """Refine pose estimates against one reference cloud.

    Args:
        reference: the object's fused cloud (object frame).
        cfg: see :class:`RefineConfig`.
        camera_b: (3,) the camera's usual position in the base frame (e.g. the training
            cameras'), for calls that do not give theirs; None: no normal check for those.
    """

    def __init__(self, reference: Reference, cfg: RefineConfig | None = None,
                 camera_b: ArrayLike | None = None) -> None:
        self.reference = reference
        self.cfg = cfg or RefineConfig()
        self.camera_b = None if camera_b is None else np.asarray(camera_b, np.float64).reshape(3)
        self._p = reference.points_o.astype(np.float64)
        self._n = reference.normals_o.astype(np.float64)
        self._tree = cKDTree(self._p)
        self._grid = NearestGrid(self._p, margin_m=self.cfg.start_corr_m + 0.005)
        self._radius = reference.radius_m

    def refine(
        self, points_b: ArrayLike, x_m: float, y_m: float, yaw_deg: float,
        camera_b: ArrayLike | None = None,
    ) -> RefineResult:
        """Refine the pose ``(x_m, y_m, yaw_deg)`` (base frame) on the points around it.

        Args:
            points_b: (N, 3+) base-frame points near the object, e.g. the crop's (metres);
                those farther than the reference's radius plus ``margin_m`` are not used.
            x_m, y_m, yaw_deg: the networks' estimate.
            camera_b: (3,) where the camera that saw the points is (base frame); None: the
                refiner's ``camera_b``.

        Returns:
            A :class:`RefineResult`: the refined pose if it fits better and moved within
            ``max_shift_m`` and ``max_turn_deg``, else the estimate unchanged, with a note.
        """
        cfg = self.cfg
        P = _near(points_b, x_m, y_m, self._radius + cfg.margin_m)

        def keep(why: str, icp: IcpResult | None = None, h0: float = math.nan,
                 h1: float = math.nan) -> RefineResult:
            return RefineResult(x_m, y_m, yaw_deg, False, f"not refined: {why}", icp, h0, h1)

        if len(P) < cfg.min_matches:
            return keep(f"{len(P)} points near the estimate (< {cfg.min_matches})")
        fit_p, held = self._split(P)
        cam = self.camera_b if camera_b is None else camera_b
        icp = upright_icp(
            fit_p, self._tree, self._p, self._n, (x_m, y_m, yaw_deg), cfg,
            scale_m=max(self._radius, 0.03), grid=self._grid, camera_b=cam,
        )
        shift = math.hypot(icp.x_m - x_m, icp.y_m - y_m)
        turn = abs((icp.yaw_deg - yaw_deg + 180.0) % 360.0 - 180.0)
        fit = f"fit {1e3 * icp.cost_start_m:.2f} -> {1e3 * icp.cost_end_m:.2f} mm"
        if icp.matches_end < cfg.min_matches:
            return keep(f"{icp.matches_end} points match the reference (< {cfg.min_matches})", icp)
        if shift > cfg.max_shift_m:
            return keep(
                f"moved {100 * shift:.1f} cm (> {100 * cfg.max_shift_m:.1f} cm; {fit})", icp
            )
        if turn > cfg.max_turn_deg:
            return keep(f"turned {turn:.1f} deg (> {cfg.max_turn_deg:.0f} deg; {fit})", icp)
        if held is None:
            if not icp.cost_end_m < icp.cost_start_m:
                return keep(f"no better fit ({fit})", icp)
            h0 = h1 = math.nan
        else:
            better, h0, h1, z = self._held_out(held, (x_m, y_m, yaw_deg),
                                               (icp.x_m, icp.y_m, icp.yaw_deg), cam)
            fit += f"; held out {1e3 * h0:.2f} -> {1e3 * h1:.2f} mm"
            if not better:
                return keep(f"no better on held-out points ({fit}; z {z:+.1f})", icp, h0, h1)
        note = f"moved {1e3 * shift:.1f} mm, {turn:.2f} deg; {fit}"
        if icp.fixed_directions:
            note += f"; {icp.fixed_directions} unconstrained direction(s) kept"
        return RefineResult(icp.x_m, icp.y_m, icp.yaw_deg, True, note, icp, h0, h1)

    def check_turned(
        self, points_b: ArrayLike, x_m: float, y_m: float, yaw_deg: float,
        centre_o: tuple[float, float], camera_b: ArrayLike | None = None,
    ) -> TurnCheck:
        """Whether the points contradict the answer's yaw: the answer and the pose turned 180
        degrees about the body's centre ``centre_o`` (object frame) are each fitted by ICP on
        half of the points near the body, and compared on the other half.

        The network's confidence is its own: under a change it was not trained for (the object
        standing 3 mm higher, another sensor) it can be sure of a flip (``bench/cell_vs_lab.py``).
        The reference cloud is the object's shape from the training views; where the turned
        pose fits what the camera sees clearly better, the yaw is not to be trusted. Where both
        fit alike (a shape the same both ways round, the mustard bottle's), nothing is said:
        the network may tell them apart by colour.
        """
        cfg = self.cfg
        a = math.radians(yaw_deg)
        c, s = math.cos(a), math.sin(a)
        cx, cy = centre_o
        bx, by = x_m + c * cx - s * cy, y_m + s * cx + c * cy  # the body's centre, base frame
        reach = float(np.hypot(self._p[:, 0] - cx, self._p[:, 1] - cy).max()) + cfg.margin_m
        P = _near(points_b, bx, by, reach)
        if len(P) < 2 * cfg.min_matches:
            return TurnCheck(False, note=f"not checked: {len(P)} points near the body")
        fit_p, held = self._split(P)
        if held is None:
            return TurnCheck(False, note="not checked: no held-out points (holdout off)")
        # turned about the centre: the centre stays, the origin goes round it
        turned = (bx + c * cx - s * cy, by + s * cx + c * cy, (yaw_deg + 180.0) % 360.0)
        cam = self.camera_b if camera_b is None else camera_b
        poses = []
        for start in ((x_m, y_m, yaw_deg), turned):
            icp = upright_icp(fit_p, self._tree, self._p, self._n, start, cfg,
                              scale_m=max(self._radius, 0.03), grid=self._grid, camera_b=cam)
            poses.append((icp.x_m, icp.y_m, icp.yaw_deg))
        better, h_answer, h_turned, z = self._held_out(held, poses[0], poses[1], cam)
        contradicted = better and z <= -cfg.turn_z and h_turned <= cfg.turn_ratio * h_answer
        note = (f"pose turned 180 deg fits the held-out points {1e3 * h_turned:.2f} mm against "
                f"{1e3 * h_answer:.2f} mm at the answer (z {z:+.1f})")
        return TurnCheck(contradicted, h_answer, h_turned, z, poses[1][2], note)

    @property
    def grid(self) -> NearestGrid:
        """The reference's nearest-point table (shared with :mod:`posevox.runtime.verify`)."""
        return self._grid

    @property
    def tree(self) -> cKDTree:
        """A KD-tree of the reference's points (object frame)."""
        return self._tree

    def split(
        self, P: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
        """The points a fit uses and the held-out ones (:meth:`_split`)."""
        return self._split(P)

    def _split(
        self, P: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
        """The points the fit uses and, with ``holdout``, the held-out ones: every other one of
        the crop's points (evenly thinned to ``2 * max_points`` first); without, the fit's
        points thinned to ``max_points`` and no held-out set."""
        cfg = self.cfg
        if not cfg.holdout or len(P) < 2 * cfg.min_matches:
            if len(P) > cfg.max_points:
                P = P[np.linspace(0, len(P) - 1, cfg.max_points).astype(np.int64)]
            return P, None
        if len(P) > 2 * cfg.max_points:
            P = P[np.linspace(0, len(P) - 1, 2 * cfg.max_points).astype(np.int64)]
        return P[0::2], P[1::2]

    def _held_out(
        self, held: NDArray[np.float64], start: tuple[float, float, float],
        end: tuple[float, float, float], cam: ArrayLike | None,
    ) -> tuple[bool, float, float, float]:
        """Whether the held-out points fit the end pose better than the start: (better, RMS
        at the start, RMS at the end, z of the mean per-point difference)."""
        tau = self.cfg.end_corr_m
        c = None if cam is None else np.asarray(cam, np.float64).reshape(3)
        r2 = []
        for x, y, yaw in (start, end):
            a = math.radians(yaw)
            r2.append(_residuals2(_to_object(held, x, y, a), self._tree, self._p, self._n, tau,
                                  _cam_o(c, x, y, a)))
        d = r2[1] - r2[0]
        se = float(d.std(ddof=1)) / math.sqrt(len(d)) if len(d) > 1 else math.inf
        z = float(d.mean()) / se if se > 0 else (0.0 if d.mean() == 0 else -math.inf)
        better = bool(d.mean() < 0) and z <= -self.cfg.holdout_z
        return better, math.sqrt(float(r2[0].mean())), math.sqrt(float(r2[1].mean())), z
