"""The stages of one frame, written once, for one run or several.

Every command answers through :class:`FramePipeline`: :meth:`posevox.runtime.Estimator.predict`
(one run; ``predict``, ``evaluate``) and the live :class:`~posevox.runtime.chain.Chain` (its
runs; ``run``, ``ros-node``, and ``predict``'s frames), so that the same frame, run and options
(:class:`~posevox.runtime.config.InferenceConfig`) give the same answer everywhere::

    camera-frame cloud
      -> to_base            the base frame, cut to the box of every run's workspace and bench
                            band (the rows of pixels whose rays meet it: ``ray_cut``)
      -> [base stages]      shared stages a caller adds (:data:`BaseStage`)
      -> level              per group of runs (same workspace and re-levelling): the bench
                            fitted and laid on z = 0, the points cut to the workspace (or a
                            kept fit reused: ``level_reuse``, one pass from the camera frame)
      -> workspace_voxels   per group (same grid): the stage-1 grid or its occupied cells
      -> stage1, crop_voxels, stage2, refine, turn_check      per run
                            (:meth:`FrameRun.predict_grid`, with the camera that saw the frame
                            for the refinement's and the turn check's normals)
      -> unlevel            the answer in the caller's base frame
      -> units hint         where nothing was found in a cloud that looks like millimetres

The voxelisers are called in :mod:`posevox.runtime.pipeline` alone
(:func:`~posevox.runtime.pipeline.workspace_batch`, ``workspace_cells``, ``crop_batch``,
``crop_cells``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from posevox.errors import ConfigError
from posevox.runs.config import LevelConfig
from posevox.runtime.config import InferenceConfig
from posevox.runtime.level import LevelCorrection, level_box
from posevox.runtime.level_reuse import LevelReuse, LevelTracker
from posevox.runtime.pipeline import Grids, stage_timer, to_base
from posevox.runtime.prediction import NO_VALID_POINT, Prediction, no_prediction, unlevel
from posevox.sensing.cloud import units_hint
from posevox.voxels import select_in_box
from posevox.voxels.rays import RaySpans, points_to_base_in_box_rows, ray_spans
from posevox.workspace import Workspace

__all__ = ["BaseStage", "Frame", "FramePipeline", "FrameRun"]

Frame = tuple[NDArray[np.floating], NDArray[np.float64]]
"""One cloud's whole frame: its (N, 3+) camera-frame points and the (4, 4) transform into the
frame the run answers in (``T_c2b``, levelled): what the evidence looks along its rays in
(:meth:`posevox.runtime.verify.Verifier.evidence`), the bench and the occluders included."""

BaseStage = tuple[str, Callable[[NDArray[np.float32]], NDArray[np.float32]]]
"""A shared stage on the base-frame cloud, between ``to_base`` and ``level`` (e.g. a filter): a
name (its key in ``ms``) and a pure function of the (N, 6) points."""


class FrameRun(Protocol):
    """What the frame's stages ask of each run (:class:`posevox.runtime.Estimator`).

    Attributes:
        workspace: its workspace (base frame); level: its re-levelling; threshold: its
            confidence threshold; inference: its options.
        level_key, grid_key: runs with equal keys share one levelled frame, one grid.
        takes_cells: its nets read the grid's occupied cells.
    """

    level: LevelConfig
    threshold: float
    inference: InferenceConfig

    @property
    def workspace(self) -> Workspace: ...

    @property
    def level_key(self) -> tuple[Any, ...]: ...

    @property
    def grid_key(self) -> tuple[Any, ...]: ...

    @property
    def takes_cells(self) -> bool: ...

    def level_frame(self, points_b: NDArray[np.float32], *,
                    times_ms: dict[str, float] | None = None
                    ) -> tuple[NDArray[np.float32], LevelCorrection]:
        """Stage ``level`` on the points of the run's :func:`~posevox.runtime.level.level_box`."""
        ...

    def workspace_input(self, points_b: list[NDArray[np.float32]], *,
                        times_ms: dict[str, float] | None = None
                        ) -> tuple[Grids, NDArray[np.int64]]:
        """Stage ``workspace_voxels`` as the run's nets read it (cells or dense)."""
        ...

    def workspace_voxels(self, points_b: list[NDArray[np.float32]], *,
                         times_ms: dict[str, float] | None = None
                         ) -> tuple[NDArray[np.float32], NDArray[np.int64]]:
        """Stage ``workspace_voxels`` as dense grids."""
        ...

    def predict_grid(self, grid: Grids, n_ws: NDArray[np.int64],
                     points_b: list[NDArray[np.float32]], *,
                     times_ms: dict[str, float] | None = None,
                     camera_b: NDArray[np.float64] | None = None,
                     frames: list[Frame] | None = None) -> list[Prediction]:
        """The run's own stages (the nets, the refinement, the turn check, the evidence) on
        its grids; ``frames``: each cloud's whole frame (:data:`Frame`) for the evidence's
        rays."""
        ...


class FramePipeline:
    """The stages of one frame (see the module docstring) through ``runs``, each shared stage
    once for the runs that share it.

    Args:
        runs: the runs, in the order of the answers.
        T_c2b: (4, 4) the camera's own pose in the base frame (metres), where it is fixed (a
            calibration): the ray cut is fitted at it; frames at another pose read every pixel.
        base_stages: shared stages on the base-frame cloud (:data:`BaseStage`).

    The runs' options (``FrameRun.inference``) say what is done for all of them, and must agree
    there: ``level_reuse`` (the bench-plane fit reused over the frames while it holds, one
    :class:`~posevox.runtime.level_reuse.LevelTracker` per group; None: every frame fitted
    afresh) and ``ray_cut`` (on an organised cloud at ``T_c2b``, ``to_base`` reads only the
    pixels whose rays can meet the box, :mod:`posevox.voxels.rays`; the same points).

    Raises:
        ConfigError: no run, or runs whose ``level_reuse`` or ``ray_cut`` differ.
    """

    def __init__(self, runs: Sequence[FrameRun], T_c2b: NDArray[np.float64] | None = None, *,
                 base_stages: Sequence[BaseStage] = ()) -> None:
        if not runs:
            raise ConfigError("chain: at least one run")
        self.frame_runs = list(runs)
        self.T_c2b = T_c2b
        self.base_stages = list(base_stages)
        # the box holds every workspace and, where a run re-levels, the bench band below it
        lo = np.min([level_box(r.workspace, r.level)[0] for r in runs], axis=0)
        hi = np.max([r.workspace.max_m for r in runs], axis=0)
        self.box_min_m = tuple(float(v) for v in lo)
        self.box_max_m = tuple(float(v) for v in hi)
        # runs grouped by what their re-levelling and workspace grid depend on: one levelled
        # frame and one grid per group and frame
        self.groups: dict[tuple[Any, ...], list[int]] = {}
        for i, r in enumerate(runs):
            self.groups.setdefault((r.level_key, r.grid_key), []).append(i)
        self.level_reuse: LevelReuse | None = _common(runs, "level_reuse",
                                                      lambda c: c.level_reuse)
        self.trackers: dict[tuple[Any, ...], LevelTracker] = {}
        if self.level_reuse is not None:
            for key, members in self.groups.items():
                first = runs[members[0]]
                self.trackers[key] = LevelTracker(first.workspace, first.level, self.level_reuse)
        self.ray_cut = bool(_common(runs, "ray_cut", lambda c: c.ray_cut))
        self.rays: RaySpans | None = None
        self.rays_note = "" if self.ray_cut else "off"
        self._rays_refused: tuple[Any, ...] | None = None

    def predict(
        self,
        points_xyzrgb_c: NDArray[np.float32],
        T_c2b: NDArray[np.float64],
        *,
        times_ms: dict[str, float] | None = None,
        shape: tuple[int, int] | None = None,
    ) -> list[Prediction]:
        """Every run's :class:`Prediction` on one checked (N, 6) camera-frame cloud, in the
        base frame of the checked (4, 4) ``T_c2b``.

        ``times_ms`` receives the shared stages' times; each prediction's ``ms`` holds them and
        its own. ``shape``: (H, W) of an organised cloud (``PointCloud.shape``), for the ray
        cut.
        """
        shared = {} if times_ms is None else times_ms
        P = points_xyzrgb_c
        # one group re-levelled by a kept fit: the camera's points go straight to the levelled
        # frame in one pass (LevelTracker.from_camera), no base-frame cloud between
        tracker = self.trackers.get(next(iter(self.groups))) if len(self.groups) == 1 \
            and not self.base_stages else None
        done = None if tracker is None else tracker.from_camera(P, T_c2b, times_ms=shared)
        Pb = np.zeros((0, 6), np.float32)
        if done is None:
            with stage_timer(shared, "to_base"):
                spans = self._spans_for(P, T_c2b, shape)
                if spans is None:
                    Pb = to_base(P, T_c2b, self.box_min_m, self.box_max_m)
                else:
                    Pb = points_to_base_in_box_rows(P, T_c2b, self.box_min_m, self.box_max_m,
                                                    spans)
            if len(Pb) == 0 and not np.isfinite(P[:, :3]).any():
                return [no_prediction(NO_VALID_POINT, 0, r.threshold) for r in self.frame_runs]
            for stage_name, fn in self.base_stages:
                with stage_timer(shared, stage_name):
                    Pb = fn(Pb)
        out: list[Prediction | None] = [None] * len(self.frame_runs)
        for key, members in self.groups.items():
            first = self.frame_runs[members[0]]
            group_times: dict[str, float] = {}
            mine, corr = done if done is not None else self._levelled(key, first, Pb,
                                                                       group_times)
            # the camera in the levelled frame, for the normals of the refinement's fit
            cam_b = corr.T[:3, :3] @ T_c2b[:3, 3] + corr.T[:3, 3]
            if all(self.frame_runs[i].takes_cells for i in members):
                grid, n_ws = first.workspace_input([mine], times_ms=group_times)
            else:
                grid, n_ws = first.workspace_voxels([mine], times_ms=group_times)
            for i in members:
                own = {**shared, **group_times}
                p = self.frame_runs[i].predict_grid(grid, n_ws, [mine], times_ms=own,
                                                    camera_b=cam_b,
                                                    frames=[(P, corr.T @ T_c2b)])[0]
                out[i] = unlevel(p, corr)
        answers = [p for p in out if p is not None]
        if any(_missed(p) for p in answers):
            hint = units_hint(P[:, :3])  # a cloud in millimetres misses the workspace
            if hint is not None:
                answers = [replace(p, reason=f"{p.reason}; {hint}") if _missed(p) else p
                           for p in answers]
        return answers

    def _levelled(self, key: tuple[Any, ...], first: FrameRun, Pb: NDArray[np.float32],
                  group_times: dict[str, float]
                  ) -> tuple[NDArray[np.float32], LevelCorrection]:
        """A group's re-levelled points from the base-frame cloud of the box, and the
        correction (the group's tracker where it has one, else a fresh fit)."""
        lo, hi = level_box(first.workspace, first.level)
        mine = Pb
        if tuple(lo) != self.box_min_m or tuple(hi) != self.box_max_m:
            mine = select_in_box(Pb, lo, hi)
        tracker = self.trackers.get(key)
        if tracker is None:
            return first.level_frame(mine, times_ms=group_times)
        with stage_timer(group_times, "level"):
            return tracker(mine)

    def _spans_for(self, points_c: NDArray[np.float32], T_c2b: NDArray[np.float64],
                   shape: tuple[int, int] | None) -> RaySpans | None:
        """The ray spans this frame can be cut to, or None to read every pixel.

        Spans are found once per camera (shape) at the pipeline's own ``T_c2b`` and checked on
        every frame (:meth:`RaySpans.fits`). A frame they do not fit is read whole, and the
        cut stays off for that shape and calibration: a cloud whose points leave their pixels'
        rays once may do so anywhere, and a fresh fit costs tens of milliseconds.
        """
        if not self.ray_cut or shape is None or self.T_c2b is None:
            return None
        if not np.array_equal(T_c2b, self.T_c2b):
            self.rays_note = "off: this frame has its own T_c2b"
            return None
        if points_c.shape[0] != int(shape[0]) * int(shape[1]):
            return None
        key = (tuple(int(v) for v in shape),)
        if self._rays_refused == key:
            return None
        sp = self.rays
        if sp is not None:
            if sp.fits(points_c, shape, T_c2b, self.box_min_m, self.box_max_m):
                return sp
            self.rays, self._rays_refused = None, key
            self.rays_note = "off: a frame's points left the rays the cut was fitted to"
            return None
        if np.count_nonzero(np.isfinite(points_c[:, 2])) < 1000:
            return None  # a blank frame (a camera starting up): fit on a later one
        sp = ray_spans(points_c, shape, T_c2b, self.box_min_m, self.box_max_m)
        if sp is None:
            self._rays_refused = key
            self.rays_note = "off: the cloud is not a pinhole back-projection of its pixels"
            return None
        self.rays = sp
        self.rays_note = f"on: {sp.share * 100:.0f} % of the pixels read"
        return sp


def _missed(p: Prediction) -> bool:
    """No position at all: too few points in the workspace (not a pose stage 1 ruled out)."""
    return math.isnan(p.x_m)


def _common(runs: Sequence[FrameRun], name: str, of: Callable[[InferenceConfig], Any]) -> Any:
    """An option the frame's stages apply to every run (``level_reuse``, ``ray_cut``): the
    runs' own (``of`` their options), which must agree."""
    values = [of(r.inference) for r in runs]
    if any(v != values[0] for v in values):
        raise ConfigError(f"chain: the runs' {name} differ ({', '.join(map(repr, values))}): "
                          "one chain reads the frames once for all of them")
    return values[0]
