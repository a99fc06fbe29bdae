"""The two-stage chain on base-frame points: workspace grid -> stage 1 -> crop -> stage 2.

Shared by training (stage-2 validation runs the real chain), evaluation and the frame's stages
(:class:`~posevox.runtime.frame.FramePipeline`), so that the numbers reported are those of the
code that runs at prediction time. Each stage has one job, as the paper's ROS nodes had
(:data:`STAGES`); :func:`run_chain` adds each one's time to a ``times_ms`` dict when given one.
The grids are made here alone (:func:`workspace_batch`, :func:`workspace_cells`,
:func:`crop_batch`, :func:`crop_cells`): a faster voxeliser goes in there.
"""

from __future__ import annotations

import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from posevox.nets.stage import Heatmap, Stage1Net, Stage2Net, arrays
from posevox.voxels import GridSpec, crop_grid, points_to_base_in_box, voxelise, workspace_grid
from posevox.voxels.sparse import SparseGrid, voxelise_sparse
from posevox.workspace import Workspace

__all__ = [
    "STAGES",
    "ChainResult",
    "Grids",
    "StageMaps",
    "crop_batch",
    "crop_cells",
    "dense_grids",
    "run_chain",
    "run_nets",
    "stage_timer",
    "to_base",
    "workspace_batch",
    "workspace_cells",
]

Grids = NDArray[np.float32] | Sequence[SparseGrid]
"""Stage-1 grids: a (B, 4, nz, ny, nx) batch (:func:`workspace_batch`) or B grids as their
occupied cells (:func:`workspace_cells`), which nets with ``takes_cells`` read without the
dense grid (:mod:`posevox.nets.fronts`)."""

STAGES = ("to_base", "level", "workspace_voxels", "stage1", "crop_voxels", "stage2", "refine",
          "turn_check", "verify")
"""The stages of one frame, in order (:class:`posevox.runtime.frame.FramePipeline`): the cloud
to the base frame and cut to the box of the workspace, the bench plane fitted and laid back on
z = 0 and the points cut to the workspace (:func:`posevox.runtime.level.level_frame`), the
workspace grid, the translation net, the crop grid (once per refining pass), the rotation net
(once per pass), and where asked for (``InferenceConfig.refine``, ``check_turn``) the ICP
refinement against the run's reference cloud and the shape check of the yaw
(:mod:`posevox.runtime.refine`), and the refined pose's evidence where the run has a shape
trust (:mod:`posevox.runtime.verify`)."""


@contextmanager
def stage_timer(times_ms: dict[str, float] | None, stage: str) -> Iterator[None]:
    """Add the wall time of the ``with`` block to ``times_ms[stage]`` (milliseconds); a no-op
    when ``times_ms`` is None."""
    if times_ms is None:
        yield
        return
    t0 = time.perf_counter()
    try:
        yield
    finally:
        times_ms[stage] = times_ms.get(stage, 0.0) + (time.perf_counter() - t0) * 1e3


def workspace_batch(
    points_b: Sequence[NDArray[np.float32]], spec: GridSpec, count_mode: str
) -> tuple[NDArray[np.float32], NDArray[np.int64]]:
    """Voxelise B base-frame (N_i, 6) clouds into a (B, 4, nz, ny, nx) stage-1 batch.

    Returns the batch and the (B,) number of points that fell in the grid.
    """
    out = np.zeros((len(points_b), *spec.tensor_shape), np.float32)
    n = np.zeros(len(points_b), np.int64)
    for i, P in enumerate(points_b):
        _, n[i] = voxelise(P, spec, count_mode, out=out[i])
    return out, n


def workspace_cells(
    points_b: Sequence[NDArray[np.float32]], spec: GridSpec, count_mode: str
) -> tuple[list[SparseGrid], NDArray[np.int64]]:
    """:func:`workspace_batch` as B grids of occupied cells (:func:`voxelise_sparse`) and the
    (B,) number of points in each."""
    grids = [voxelise_sparse(P, spec, count_mode) for P in points_b]
    return grids, np.asarray([g.n_in for g in grids], np.int64)


def crop_cells(
    points_b: Sequence[NDArray[np.float32]],
    centres_xy_m: NDArray[np.floating],
    box_m: tuple[float, float, float],
    z_min_m: float,
    shape_xyz: tuple[int, int, int],
    count_mode: str,
) -> tuple[list[SparseGrid], NDArray[np.int64]]:
    """:func:`crop_batch` as B crops of occupied cells and the (B,) points in each."""
    grids = [
        voxelise_sparse(
            P, crop_grid((float(c[0]), float(c[1])), box_m, z_min_m, shape_xyz), count_mode)
        for P, c in zip(points_b, np.asarray(centres_xy_m, np.float64))
    ]
    return grids, np.asarray([g.n_in for g in grids], np.int64)


def dense_grids(grids: Grids) -> NDArray[np.float32]:
    """Stage-1 grids as a (B, 4, nz, ny, nx) batch."""
    if isinstance(grids, np.ndarray):
        return grids
    return np.stack([g.dense() for g in grids]) if len(grids) else np.zeros((0,), np.float32)


def crop_batch(
    points_b: Sequence[NDArray[np.float32]],
    centres_xy_m: NDArray[np.floating],
    box_m: tuple[float, float, float],
    z_min_m: float,
    shape_xyz: tuple[int, int, int],
    count_mode: str,
) -> tuple[NDArray[np.float32], NDArray[np.int64]]:
    """Voxelise B clouds into (B, 4, nz, ny, nx) stage-2 crops centred on ``centres_xy_m``
    (B, 2)."""
    spec0 = crop_grid((0.0, 0.0), box_m, z_min_m, shape_xyz)
    out = np.zeros((len(points_b), *spec0.tensor_shape), np.float32)
    n = np.zeros(len(points_b), np.int64)
    for i, P in enumerate(points_b):
        spec = crop_grid(
            (float(centres_xy_m[i, 0]), float(centres_xy_m[i, 1])), box_m, z_min_m, shape_xyz
        )
        _, n[i] = voxelise(P, spec, count_mode, out=out[i])
    return out, n


# A stage-1 peak below this confidence is not checked by stage 2 (run_nets(peaks > 1)): on
# single-object frames the second peak's median is 1e-4 and its 90th percentile 1e-3, while
# peaks that held the object beside a distractor had 2e-3 and more (bench/sim_to_real.py peaks on
# the drill's frames from bench/other_renderer.py).
PEAK_FLOOR = 1e-3


@dataclass
class ChainResult:
    """Per-sample results of :func:`run_chain` (B rows each; metres, degrees, base frame)."""

    xy1_m: NDArray[np.float64]  # (B, 2) stage-1 estimate
    conf1: NDArray[np.float64]  # (B,)
    xy_m: NDArray[np.float64]  # (B, 2) after refinement
    yaw_deg: NDArray[np.float64]  # (B,) in [0, 360)
    conf2: NDArray[np.float64]  # (B,)
    n_workspace: NDArray[np.int64]  # (B,) points in the workspace grid
    n_crop: NDArray[np.int64]  # (B,) points in the last crop
    # (B,) of nets.yaw_confidence on the last pass: the yaw peak window's mass, the best rival
    # window's (>= 30 degrees away) and where the rival lies from the peak (degrees)
    yaw_peak_mass: NDArray[np.float64] | None = None
    yaw_rival_mass: NDArray[np.float64] | None = None
    yaw_rival_offset_deg: NDArray[np.float64] | None = None
    # (B, 72) the last pass's sector probabilities and, where the net has them, its per-sector
    # offsets (in sectors): what the candidate yaws of an ambiguous view are read from
    yaw_probs: NDArray[np.float64] | None = None
    yaw_offsets: NDArray[np.float64] | None = None
    # (B,) stage 1's null answer ("the object is not in this scene"), where the net has one
    absent1: NDArray[np.float64] | None = None
    # per sample, what the stages looked at (run_nets(keep_maps=True) only)
    maps: list[StageMaps] | None = None
    # (B,) stage 2 did not run: stage 1 already ruled out a trusted answer (run_nets'
    # rule_out_below); yaw_deg NaN and conf2 0 there
    ruled_out: NDArray[np.bool_] | None = None
    # (B, 2) the centre of each cloud's last crop
    crop_centre_xy_m: NDArray[np.float64] | None = None


@dataclass(frozen=True)
class StageMaps:
    """What stages 1 and 2 looked at on one cloud, in the frame of the grids they saw (the
    levelled base frame where the frame was re-levelled: see ``Prediction.level``; metres).

    Attributes:
        peaks_xy_m: (k, 2) stage 1's candidates, best first (one for a net without peaks).
        peaks_conf: (k,) their confidence (the softmax mass in their 3 x 3 cells).
        crop_centre_xy_m: (2,) the centre of stage 2's last crop (the chosen candidate's, moved
            by the refining passes).
        crop_box_m: the crop's (x, y, z) size; it stands on ``crop_z_min_m``.
        heat: (H, W) stage 1's heatmap as probabilities (:class:`posevox.nets.Heatmap`), None
            for a net that regresses x, y; ``heat_min_xy_m``, ``heat_cell_m``: its cells.
    """

    peaks_xy_m: NDArray[np.float64]
    peaks_conf: NDArray[np.float64]
    crop_centre_xy_m: NDArray[np.float64]
    crop_box_m: tuple[float, float, float]
    crop_z_min_m: float
    heat: NDArray[np.float32] | None = None
    heat_min_xy_m: tuple[float, float] = (0.0, 0.0)
    heat_cell_m: tuple[float, float] = (0.0, 0.0)


def to_base(
    points_c: NDArray[np.float32],
    T_c2b: NDArray[np.float64],
    min_m: Sequence[float],
    max_m: Sequence[float],
    *,
    times_ms: dict[str, float] | None = None,
) -> NDArray[np.float32]:
    """Stage ``to_base``: an (N, 6) camera-frame cloud to the base frame, cut to the box
    ``[min_m, max_m)`` (base frame, metres) in one pass; NaN points are dropped.

    Args:
        points_c: (N, 6) float32 XYZRGB, camera frame (checked by the caller).
        T_c2b: (4, 4) checked camera pose in the base frame.
    """
    with stage_timer(times_ms, "to_base"):
        return points_to_base_in_box(points_c, T_c2b, tuple(min_m), tuple(max_m))


@torch.no_grad()
def run_chain(
    net1: Stage1Net,
    net2: Stage2Net,
    points_b: Sequence[NDArray[np.float32]],
    *,
    workspace: Workspace,
    workspace_shape_xyz: tuple[int, int, int],
    crop_box_m: tuple[float, float, float],
    crop_shape_xyz: tuple[int, int, int],
    count_mode: str,
    refine_passes: int,
    device: torch.device,
    xy1_m: NDArray[np.floating] | None = None,
    times_ms: dict[str, float] | None = None,
) -> ChainResult:
    """Run both stages on B base-frame clouds (each (N_i, 6), any points; the grids crop them).

    ``refine_passes``: 0 keeps the stage-1 position; k >= 1 adds stage 2's residual, re-cropping
    at the refined position k - 1 more times. ``xy1_m`` (B, 2) skips stage 1 where given.
    ``times_ms``: each stage's wall time (ms) is added to it (see :data:`STAGES`).
    Networks must be in eval mode.
    """
    spec = workspace_grid(workspace, workspace_shape_xyz)
    with stage_timer(times_ms, "workspace_voxels"):
        grid, n_ws = workspace_batch(points_b, spec, count_mode)
    return run_nets(
        net1,
        net2,
        grid,
        n_ws,
        points_b,
        workspace=workspace,
        crop_box_m=crop_box_m,
        crop_shape_xyz=crop_shape_xyz,
        count_mode=count_mode,
        refine_passes=refine_passes,
        device=device,
        xy1_m=xy1_m,
        times_ms=times_ms,
    )


@torch.no_grad()
def run_nets(
    net1: Stage1Net,
    net2: Stage2Net,
    grid: Grids,
    n_ws: NDArray[np.int64],
    points_b: Sequence[NDArray[np.float32]],
    *,
    workspace: Workspace,
    crop_box_m: tuple[float, float, float],
    crop_shape_xyz: tuple[int, int, int],
    count_mode: str,
    refine_passes: int,
    device: torch.device,
    xy1_m: NDArray[np.floating] | None = None,
    times_ms: dict[str, float] | None = None,
    peaks: int = 1,
    keep_maps: bool = False,
    cells: bool | None = None,
    rule_out_below: float | None = None,
) -> ChainResult:
    """Stages ``stage1``, ``crop_voxels`` and ``stage2`` on a voxelised batch.

    Args:
        grid: (B, 4, nz, ny, nx) workspace grids (:func:`workspace_batch`) or B grids of
            occupied cells (:func:`workspace_cells`; :data:`Grids`), possibly shared by
            several runs whose workspace, grid and count mode agree. Nets that take cells
            (``takes_cells``) read the crops as cells too.
        n_ws: (B,) points that fell in each grid.
        points_b: the B base-frame clouds the crops are cut from.
        peaks: stage-1 candidates per cloud (:meth:`TranslationNet.decode_peaks`). With more
            than one, stage 2's first pass runs at each that could be chosen (:func:`_rivals`),
            the answer is the candidate with the highest ``sqrt(peak confidence) x stage-2
            confidence`` and only it gets the refining passes (:func:`_stage2`): stage 2 has
            only seen the object in its crops, so it tells the object from another thing that
            took stage 1's highest peak (``bench/sim_to_real.py peaks``). ``conf1`` is then the
            peaks' summed confidence times the chosen one's share of ``peak x stage-2``
            confidence (at least its own peak's): a clear single peak keeps its confidence, two
            peaks of which stage 2 vouches for one give that one the mass of both.
        keep_maps: also return what the stages looked at (``ChainResult.maps``: the heatmap,
            the peaks, the crop) for a viewer; off, nothing more is computed.
        cells: the nets read the grids and crops as their occupied cells where they can
            (``takes_cells``); False: the dense grids always; None: where they can.
        rule_out_below: no stage-2 pass for a cloud whose candidates' summed peak mass (the
            most its confidence can be, whatever stage 2 says) is below this (e.g. the run's
            threshold: its answer cannot be trusted); ``ChainResult.ruled_out`` marks them,
            answered with stage 1's highest peak and no yaw. None: stage 2 on every cloud.

    The rest as :func:`run_chain`.
    """
    n_b = len(points_b)
    if xy1_m is None:
        with stage_timer(times_ms, "stage1"):
            xy1, conf1, absent1, out1 = _stage1(net1, grid, peaks, device, cells)
        heat = net1.heatmap(out1) if keep_maps else None
    else:
        xy1 = np.asarray(xy1_m, np.float64)
        conf1 = np.ones(len(xy1))
        absent1 = heat = None
    k = len(xy1) // n_b if n_b else 1  # candidates per cloud, row i * k + j
    peaks_xy, peaks_conf = xy1.reshape(n_b, k, 2), conf1.reshape(n_b, k)
    # a cloud whose position confidence cannot reach the bound whatever stage 2 says
    # (confidence = position x yaw x points factors, each at most 1; the position's at most
    # the peaks' summed mass) gets no stage-2 pass
    todo = np.arange(n_b)
    if rule_out_below is not None:
        bound = np.minimum(1.0, np.clip(peaks_conf, 0.0, 1.0).sum(axis=1))
        todo = np.flatnonzero(bound >= rule_out_below)
    res = _stage2(
        net2, [points_b[int(i)] for i in todo], peaks_xy[todo].reshape(-1, 2),
        peaks_conf[todo].reshape(-1), k, workspace.min_m[2], crop_box_m, crop_shape_xyz,
        count_mode, refine_passes, device, times_ms, cells,
    )
    if len(todo) < n_b:
        res = _with_ruled_out(res, todo, n_b, peaks_xy[:, 0], peaks_conf[:, 0])
    res.n_workspace, res.absent1 = n_ws, absent1
    if keep_maps:
        assert res.crop_centre_xy_m is not None
        res.maps = _stage_maps(peaks_xy, peaks_conf, res.crop_centre_xy_m, crop_box_m,
                               workspace.min_m[2], heat)
    return res


def _stage1(
    net1: Stage1Net, grid: Grids, peaks: int, device: torch.device, cells: bool | None
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64] | None, Any]:
    """Stage 1 on B grids: the (B * k, 2) candidates, their (B * k,) confidences, stage 1's
    (B,) null answer (or None) and the net's outputs."""
    if cells is not False and net1.takes_cells and not isinstance(grid, np.ndarray):
        out1 = net1.forward_cells(grid)
    else:
        out1 = net1(torch.from_numpy(dense_grids(grid)).to(device))
    o1 = arrays(out1)
    xy1, conf1 = net1.decode_peaks_np(o1, peaks)  # (B, k, 2), (B, k)
    a1 = net1.absent_prob_np(o1)
    return (xy1.astype(np.float64).reshape(-1, 2), conf1.astype(np.float64).reshape(-1),
            None if a1 is None else a1.astype(np.float64), out1)


# Refining passes stop for a candidate whose last residual moved its crop by less than this share
# of a crop cell (x, y): its next crop would hold the same cells, and the next pass the same answer
# within the cell's quantisation.
REFINE_STOP_CELLS = 0.5

# the yaw terms of each pass kept for the answer (posevox.nets.decode.yaw_terms)
_YAW_MODES = ("peak_mass", "rival_mass", "rival_offset_deg")


@dataclass
class _Pass:
    """One stage-2 pass on R crops: its (R,) yaw (degrees) and confidence, (R, 2) residual
    (metres; zeros for a net that does not refine), (R,) points per crop, and the
    :func:`posevox.nets.decode.yaw_terms`, (R, 72) sector probabilities and offsets."""

    yaw: NDArray[np.float64]
    conf2: NDArray[np.float64]
    dxy: NDArray[np.float64]
    n_crop: NDArray[np.int64]
    modes: dict[str, NDArray[np.float64]]
    probs: NDArray[np.float64]
    offsets: NDArray[np.float64] | None

    def take(self, rows: NDArray[np.int64]) -> _Pass:
        return _Pass(self.yaw[rows], self.conf2[rows], self.dxy[rows], self.n_crop[rows],
                     {k: v[rows] for k, v in self.modes.items()}, self.probs[rows],
                     None if self.offsets is None else self.offsets[rows])

    def cat(self, other: _Pass) -> _Pass:
        """This pass's rows, then ``other``'s."""
        def join(a: Any, b: Any) -> Any:
            return None if a is None or b is None else np.concatenate([a, b])

        return _Pass(join(self.yaw, other.yaw), join(self.conf2, other.conf2),
                     join(self.dxy, other.dxy), join(self.n_crop, other.n_crop),
                     {k: join(v, other.modes[k]) for k, v in self.modes.items()},
                     join(self.probs, other.probs), join(self.offsets, other.offsets))

    def put(self, rows: NDArray[np.int64], new: _Pass) -> None:
        """Rows ``rows`` replaced by ``new``'s (in that order)."""
        for name in ("yaw", "conf2", "dxy", "n_crop", "probs", "offsets"):
            a = getattr(self, name)
            if a is not None:
                a[rows] = getattr(new, name)
        for k, v in self.modes.items():
            v[rows] = new.modes[k]


def _pass(
    net2: Stage2Net, points_b: Sequence[NDArray[np.float32]], centre: NDArray[np.float64],
    z0: float, crop_box_m: tuple[float, float, float], crop_shape_xyz: tuple[int, int, int],
    count_mode: str, device: torch.device, times_ms: dict[str, float] | None, cells: bool,
) -> _Pass:
    """Stage 2 on one batch of crops, each of ``points_b[i]`` centred on ``centre[i]``."""
    args = (points_b, centre, crop_box_m, z0, crop_shape_xyz, count_mode)
    with stage_timer(times_ms, "crop_voxels"):
        crops, n_crop = crop_cells(*args) if cells else crop_batch(*args)
    with stage_timer(times_ms, "stage2"):
        if isinstance(crops, np.ndarray):
            out2 = net2(torch.from_numpy(crops).to(device))
        else:
            out2 = net2.forward_cells(crops)
        o2 = arrays(out2)
        r = net2.decode_np(o2, np.float64)  # in float64: the yaw terms are differences
        return _Pass(
            r["yaw_deg"], r["confidence"],
            r["dxy_m"] if net2.refines else np.zeros((len(centre), 2)),
            np.asarray(n_crop, np.int64), {k: r[k] for k in _YAW_MODES}, r["probs"],
            o2["offset"].astype(np.float64) if "offset" in o2 else None,
        )


def _stage2(
    net2: Stage2Net, points_b: Sequence[NDArray[np.float32]], xy1: NDArray[np.float64],
    conf1: NDArray[np.float64], k: int, z0: float, crop_box_m: tuple[float, float, float],
    crop_shape_xyz: tuple[int, int, int], count_mode: str, refine_passes: int,
    device: torch.device, times_ms: dict[str, float] | None, cells: bool | None,
) -> ChainResult:
    """Stage 2 on the k candidates of each of B clouds (``xy1`` (B * k, 2), ``conf1``) and the
    best candidate of each (see :func:`run_nets`); ``n_workspace`` and ``absent1`` are left
    for the caller.

    The first pass runs at each cloud's first candidate, then (one more batch) at those of the
    others that could still be chosen (:func:`_rivals`), and chooses each cloud's; the refining
    passes run at the chosen ones only, each re-cropping at the refined position, and stop for
    a candidate whose residual moved its crop by less than :data:`REFINE_STOP_CELLS` of a cell.
    """
    n_b = len(points_b)
    if not n_b:
        return ChainResult(xy1, conf1, xy1.copy(), np.zeros(0), np.zeros(0),
                           np.zeros(0, np.int64), np.zeros(0, np.int64),
                           crop_centre_xy_m=xy1.copy())
    rows = np.arange(len(xy1))
    if k > 1:  # stage 2 at the first peak of each cloud, then at the others that could win
        rows = np.arange(0, len(xy1), k)
    cells = cells is not False and net2.takes_cells
    args = (z0, crop_box_m, crop_shape_xyz, count_mode, device, times_ms, cells)
    centre = xy1[rows].copy()
    last = _pass(net2, [points_b[int(r) // k] for r in rows], centre, *args)
    if k > 1:  # each cloud's best candidate, from the first pass
        more = _rivals(conf1, last.conf2, k)
        if len(more):
            at = xy1[more]
            extra = _pass(net2, [points_b[int(r) // k] for r in more], at, *args)
            rows, centre, last = np.concatenate([rows, more]), np.concatenate([centre, at]), \
                last.cat(extra)
        pick, conf1 = _best_candidates(conf1, last.conf2, rows, n_b, k)
        xy1, centre, last = xy1[rows[pick]], centre[pick], last.take(pick)
    refine = net2.refines and refine_passes >= 1
    stop_m = REFINE_STOP_CELLS * min(b / n for b, n in zip(crop_box_m[:2], crop_shape_xyz[:2]))
    moving = np.arange(n_b)
    for _ in range(max(1, refine_passes) - 1 if refine else 0):
        moving = moving[np.linalg.norm(last.dxy[moving], axis=1) >= stop_m]
        if not len(moving):
            break
        centre[moving] += last.dxy[moving]
        last.put(moving, _pass(net2, [points_b[int(i)] for i in moving], centre[moving], *args))
    xy = centre + last.dxy if refine else xy1.copy()
    res = ChainResult(
        xy1, conf1, xy, last.yaw % 360.0, last.conf2, np.zeros(n_b, np.int64), last.n_crop,
        last.modes.get("peak_mass"), last.modes.get("rival_mass"),
        last.modes.get("rival_offset_deg"), last.probs, last.offsets,
    )
    res.crop_centre_xy_m = centre
    return res


def _with_ruled_out(
    res: ChainResult, todo: NDArray[np.int64], n_b: int, xy1: NDArray[np.float64],
    conf1: NDArray[np.float64],
) -> ChainResult:
    """``res`` on the clouds ``todo`` spread over all ``n_b``: the others ruled out by stage 1,
    answered with its highest peak (``xy1`` (n_b, 2), ``conf1`` (n_b,)), no yaw."""

    def spread(a: Any, fill: float, shape: tuple[int, ...] = ()) -> Any:
        if a is None:
            return None
        out = np.full((n_b, *shape), fill, dtype=np.asarray(a).dtype if fill == 0 else float)
        out[todo] = a
        return out

    x1 = xy1.copy()
    x1[todo] = res.xy1_m
    xy = xy1.copy()
    xy[todo] = res.xy_m
    c1 = np.clip(conf1, 0.0, 1.0)
    c1[todo] = res.conf1
    centre = xy1.copy()
    centre[todo] = res.crop_centre_xy_m
    n_sec = 0 if res.yaw_probs is None else res.yaw_probs.shape[1]
    out = ChainResult(
        x1, c1, xy, spread(res.yaw_deg, np.nan), spread(res.conf2, 0.0),
        np.zeros(n_b, np.int64), spread(res.n_crop, 0), spread(res.yaw_peak_mass, 0.0),
        spread(res.yaw_rival_mass, 0.0), spread(res.yaw_rival_offset_deg, 0.0),
        spread(res.yaw_probs, np.nan, (n_sec,)), spread(res.yaw_offsets, 0.0, (n_sec,)),
    )
    out.ruled_out = np.ones(n_b, bool)
    out.ruled_out[todo] = False
    out.crop_centre_xy_m = centre
    return out


def _stage_maps(
    peaks_xy: NDArray[np.float64],
    peaks_conf: NDArray[np.float64],
    centre: NDArray[np.float64],
    crop_box_m: tuple[float, float, float],
    z0: float,
    heat: Heatmap | None,
) -> list[StageMaps]:
    """Per cloud, what the stages looked at: its (k, 2) peaks and (k,) confidences, the (2,)
    centre of its last crop, the crop's box and floor, and its heatmap where there is one."""
    box = (float(crop_box_m[0]), float(crop_box_m[1]), float(crop_box_m[2]))
    return [
        StageMaps(
            peaks_xy[i], peaks_conf[i], centre[i], box, float(z0),
            None if heat is None else heat.probs[i].float().cpu().numpy(),
            heat.min_xy_m if heat is not None else (0.0, 0.0),
            heat.cell_m if heat is not None else (0.0, 0.0),
        )
        for i in range(len(peaks_xy))
    ]


def _rivals(conf1: NDArray[np.float64], conf2_first: NDArray[np.float64], k: int
            ) -> NDArray[np.int64]:
    """The rows of ``conf1`` (B * k candidates, each cloud's highest peak first) that stage 2
    must still see once it has seen each cloud's first (``conf2_first`` (B,)): the peaks not
    negligible (:data:`PEAK_FLOOR`) that could still be chosen. A peak of mass ``m_j`` is chosen
    over the first (mass ``m_1``, stage-2 confidence ``c_1``) only where ``sqrt(m_j) c_j >
    sqrt(m_1) c_1`` (:func:`_best_candidates`), and ``c_j`` is at most 1: so one with ``sqrt(m_j)
    <= sqrt(m_1) c_1`` cannot be, whatever stage 2 would say. The answer is the same as with
    stage 2 at every peak; the position confidence counts such a peak as one stage 2 does not
    vouch for (as a negligible one), which raises the chosen peak's share of the mass by at most
    ``m_j c_j / (m_1 c_1)`` of it. On a lab stream of one object, two or three candidates per
    frame became one (the others' mass about 1e-3, the first's 0.96, issue 18's note)."""
    idx = np.arange(len(conf1))
    mass = np.clip(conf1, 0.0, 1.0)
    first = np.sqrt(mass[idx - idx % k]) * np.repeat(np.clip(conf2_first, 0.0, 1.0), k)
    return np.flatnonzero((idx % k != 0) & (conf1 >= PEAK_FLOOR) & (np.sqrt(mass) > first))


def _best_candidates(
    conf1: NDArray[np.float64],
    conf2: NDArray[np.float64],
    rows: NDArray[np.int64],
    n_b: int,
    k: int,
) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Of ``k`` stage-1 candidates per cloud (``conf1`` (n_b * k,)), stage 2 having run on
    ``rows`` (``conf2`` in that order), the row of ``conf2`` to answer with per cloud and its
    position confidence (see :func:`run_nets`)."""
    c2_all = np.zeros(n_b * k)
    c2_all[rows] = conf2
    mass, c2 = np.clip(conf1, 0.0, 1.0).reshape(n_b, k), c2_all.reshape(n_b, k)
    best = (np.sqrt(mass) * c2).argmax(axis=1)  # a skipped peak scores 0: never chosen
    at = np.full(n_b * k, -1)
    at[rows] = np.arange(len(rows))
    pick = at[np.arange(n_b) * k + best]
    # its position confidence: the peaks' mass, shared among them as stage 2 vouches for
    # each (one peak, or peaks stage 2 cannot tell apart: the chosen peak's own mass)
    w = mass * c2
    chosen = w[np.arange(n_b), best]
    share = np.where(w.sum(axis=1) > 0, chosen / np.maximum(w.sum(axis=1), 1e-12), 1.0)
    own = mass[np.arange(n_b), best]
    return pick, np.clip(np.maximum(own, share * mass.sum(axis=1)), 0.0, 1.0)
