"""The live chain: every frame of a source through every run, once, each stage timed.

As the paper's ROS nodes, one job per stage (:data:`FRAME_STAGES` then the runs' own)::

    source -> to_base -> [base-frame stages] -> workspace_voxels -> stage1 -> crop_voxels -> stage2
              (shared by all runs)               (shared where       (per run)
                                                  workspace, grid
                                                  and count agree)

:class:`Chain` holds several runs (each answering for its own object on every frame). The cloud
goes to the base frame once, cut to the box that holds every run's workspace; runs whose
workspace, stage-1 grid and count mode agree share one workspace grid; then each run's nets run
through :meth:`Estimator.predict_grid`, the code :meth:`Estimator.predict` runs too, so a run
in a chain answers exactly as it does alone.

A frame is never fatal. An unreadable frame, a cloud of the wrong shape, no valid point, no
point in a workspace, or an answer below the run's confidence threshold gives an
:class:`Answer` whose ``skipped`` says why (one line), and the next frame comes.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from posevox.errors import ConfigError, InputError, PoseVoxError
from posevox.frames import angle_diff_deg, check_T
from posevox.runtime.config import InferenceConfig
from posevox.runtime.estimator import NO_VALID_POINT, Estimator, Prediction
from posevox.runtime.level import level_box
from posevox.runtime.level_reuse import LevelReuse, LevelTracker
from posevox.runtime.pipeline import STAGES, stage_timer, to_base
from posevox.sensing.cloud import check_xyzrgb
from posevox.sensing.sources import SourceFrame
from posevox.voxels import select_in_box
from posevox.voxels.rays import RaySpans, points_to_base_in_box_rows, ray_spans

__all__ = ["FRAME_STAGES", "Answer", "AnswerStage", "BaseStage", "Chain", "parse_run_arg"]

BaseStage = tuple[str, Callable[[NDArray[np.float32]], NDArray[np.float32]]]
"""A shared stage on the base-frame cloud, between ``to_base`` and ``workspace_voxels`` (e.g.
the bench re-levelling): a name (its key in ``ms``) and a pure function of the (N, 6) points."""

AnswerStage = tuple[str, Callable[["Answer"], "dict[str, Any] | None"]]
"""A stage after a run's answer (e.g. the grasp planner, which lives a layer above and is
handed in by the caller): a name (its key in ``ms`` and in the JSON line) and a function of
the :class:`Answer` returning what to add under that name (None: nothing). It runs on trusted
answers only; an exception is reported in the line, never raised."""

FRAME_STAGES = ("read", "to_base")
"""Stages run once per frame for all runs: reading the frame from the source and moving it to the
base frame; ``workspace_voxels`` is shared among runs whose grids agree."""


@dataclass
class Answer:
    """One run's answer on one frame.

    Attributes:
        object: the run's name (``--run NAME=RUN``; else the run's object).
        index: the frame's 0-based index in the source; name: its name there.
        stamp_ns: the frame's capture time, where known.
        prediction: the run's :class:`Prediction`, or None where the frame never reached it.
        skipped: None when the pose can be trusted, else why not (one line).
        ms: the time of each stage (``read``, ``to_base``, shared stages, ``workspace_voxels``,
            ``stage1``, ``crop_voxels``, ``stage2``) and ``total``: the frame's wall time through
            the whole chain, every run included (shared stages counted once).
        truth: (x_m, y_m, yaw_deg) where the source knows it (the lab).
        extra: what the answer stages added (e.g. ``{"grasp": {...}}``), in the JSON line as is.
    """

    object: str
    index: int
    name: str
    stamp_ns: int | None
    prediction: Prediction | None
    skipped: str | None
    ms: dict[str, float] = field(default_factory=dict)
    truth: tuple[float, float, float] | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        """The JSON line: stamp_ns, object, x_m, y_m, yaw_deg, confidence, skipped, ms first,
        then ok, threshold, reason, n_points, yaw_candidates_deg, frame, source, the
        Prediction's other fields (e.g. refined, refine_note) and, where known, the truth and
        the errors against it (err_xy_m, err_yaw_deg)."""
        p = self.prediction.to_json() if self.prediction is not None else {}
        out: dict[str, Any] = {
            "stamp_ns": self.stamp_ns,
            "object": self.object,
            "x_m": p.get("x_m"),
            "y_m": p.get("y_m"),
            "yaw_deg": p.get("yaw_deg"),
            "confidence": p.get("confidence", 0.0),
            "skipped": self.skipped,
            "ms": {k: round(v, 3) for k, v in self.ms.items()},
            "ok": self.skipped is None,
            "threshold": p.get("threshold"),
            "reason": p.get("reason", self.skipped or ""),
            "n_points": p.get("n_points", 0),
            "yaw_candidates_deg": p.get("yaw_candidates_deg", []),
            "frame": self.index,
            "source": self.name,
        }
        # the Prediction's other fields (e.g. refined, refine_note), as it writes them
        out.update({k: v for k, v in p.items() if k not in out and k != "ok"})
        if self.truth is not None:
            x, y, yaw = self.truth
            out["truth"] = {"x_m": round(x, 6), "y_m": round(y, 6), "yaw_deg": round(yaw, 3)}
            pr = self.prediction
            if pr is not None and pr.found:
                out["err_xy_m"] = round(math.hypot(pr.x_m - x, pr.y_m - y), 6)
                out["err_yaw_deg"] = round(abs(float(angle_diff_deg(pr.yaw_deg, yaw))), 3)
        out.update(self.extra)
        return out


def parse_run_arg(text: str) -> tuple[str | None, Path]:
    """``NAME=RUN`` or ``RUN`` -> (name or None, run folder)."""
    name, sep, path = text.partition("=")
    if sep and name and os.sep not in name and not Path(text).exists():
        return name, Path(path)
    return None, Path(text)


class Chain:
    """Several runs on one stream of frames from one camera.

    Args:
        runs: (name, estimator) pairs; names must differ (each is an ``object`` in the output).
        T_c2b: (4, 4) the camera pose in the base frame (metres); None: each frame must come
            with one (:meth:`process` ``T_c2b=``).
        base_stages: shared stages on the base-frame cloud after ``to_base``, in order
            (:data:`BaseStage`).
        answer_stages: stages on each trusted answer after stage 2, in order
            (:data:`AnswerStage`), e.g. the grasp planner.

    The runs' options (:attr:`Estimator.inference`) say what the chain does for all of them,
    and must agree there:

    * ``level_reuse``: reuse each group's bench-plane fit over the frames while the camera and
      the bench stay put (:class:`~posevox.runtime.level_reuse.LevelTracker`; the line's
      ``level.reuse`` says which); None fits every frame afresh, so that every run answers
      exactly as :meth:`Estimator.predict` does alone. With one group (the runs share their
      workspace and re-levelling) a frame the kept fit serves goes from the camera frame to
      the levelled frame in one pass
      (:meth:`~posevox.runtime.level_reuse.LevelTracker.from_camera`: ``to_base`` times that
      pass, ``level`` the check), reading every pixel.
    * ``ray_cut``: on an organised cloud at the chain's own ``T_c2b``, ``to_base`` reads only
      the pixels whose rays can meet the box (:mod:`posevox.voxels.rays`: a span of columns
      per row, found once per camera and calibration, each frame checked against it); the
      points are those of the whole frame, point for point. A cloud that is not a pinhole
      back-projection, or a per-frame ``T_c2b``, reads every pixel (:attr:`rays_note` says
      why). Off by default: at the Table I viewpoint 77 % of a Kinect v2 frame's rays meet
      the box with its bench band, and the chain measured no gain (``bench/latency.py``,
      docs/live.md).

    Raises:
        ConfigError: no run, two runs of one name, or runs whose ``level_reuse`` or
            ``ray_cut`` differ.
    """

    def __init__(
        self,
        runs: Sequence[tuple[str, Estimator]],
        T_c2b: NDArray[np.floating] | None = None,
        *,
        base_stages: Sequence[BaseStage] = (),
        answer_stages: Sequence[AnswerStage] = (),
    ) -> None:
        if not runs:
            raise ConfigError("chain: at least one run")
        names = [n for n, _ in runs]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ConfigError(
                f"chain: two runs answer for {dup[0]!r}; name them with --run NAME=RUN"
            )
        self.runs = list(runs)
        self.T_c2b = None if T_c2b is None else check_T(T_c2b, "T_c2b")
        self.base_stages = list(base_stages)
        self.answer_stages = list(answer_stages)
        # the box holds every workspace and, where a run re-levels, the bench band below it
        lo = np.min([level_box(e.workspace, e.level)[0] for _, e in runs], axis=0)
        hi = np.max([e.workspace.max_m for _, e in runs], axis=0)
        self.box_min_m = tuple(float(v) for v in lo)
        self.box_max_m = tuple(float(v) for v in hi)
        # runs grouped by what their re-levelling and workspace grid depend on: one levelled
        # frame and one grid per group and frame
        self.groups: dict[tuple[Any, ...], list[int]] = {}
        for i, (_, est) in enumerate(runs):
            self.groups.setdefault((est.level_key, est.grid_key), []).append(i)
        self.level_reuse: LevelReuse | None = _chain_option(
            self.runs, "level_reuse", lambda c: c.level_reuse)
        self.trackers: dict[tuple[Any, ...], LevelTracker] = {}
        if self.level_reuse is not None:
            for key, members in self.groups.items():
                first = self.runs[members[0]][1]
                self.trackers[key] = LevelTracker(first.workspace, first.level, self.level_reuse)
        self.ray_cut = bool(_chain_option(self.runs, "ray_cut", lambda c: c.ray_cut))
        self.rays: RaySpans | None = None
        self.rays_note = "" if self.ray_cut else "off"
        self._rays_refused: tuple[Any, ...] | None = None

    @classmethod
    def load(
        cls,
        runs: Sequence[str | tuple[str | None, str | os.PathLike[str]]],
        T_c2b: NDArray[np.floating] | None = None,
        config: InferenceConfig | None = None,
        *,
        device: str | None = None,
        num_threads: int = 1,
        base_stages: Sequence[BaseStage] = (),
        answer_stages: Sequence[AnswerStage] = (),
    ) -> Chain:
        """Load runs given as ``"NAME=RUN"``, ``"RUN"`` or (name, path) pairs, each answering
        as ``config`` says (:class:`~posevox.runtime.config.InferenceConfig`, default its
        defaults; :meth:`Estimator.load`); a run without a name answers as its object
        (``stats.json``), else as its folder's name. ``device``, ``num_threads``: torch's (one
        thread: see :meth:`Estimator.load`).
        """
        pairs: list[tuple[str, Estimator]] = []
        for r in runs:
            name, path = parse_run_arg(r) if isinstance(r, str) else (r[0], Path(r[1]))
            est = Estimator.load(path, config, device=device, num_threads=num_threads)
            if name is None:
                obj = est.run.object
                name = obj if isinstance(obj, str) and obj else Path(path).name
            pairs.append((name, est))
        return cls(pairs, T_c2b, base_stages=base_stages, answer_stages=answer_stages)

    @property
    def names(self) -> list[str]:
        """The runs' names, in order (every frame gives one answer each)."""
        return [n for n, _ in self.runs]

    @property
    def stage_names(self) -> tuple[str, ...]:
        """Every key ``Answer.ms`` can hold, in chain order."""
        return (
            "read",
            "to_base",
            *(n for n, _ in self.base_stages),
            *STAGES[1:],
            *(n for n, _ in self.answer_stages),
            "total",
        )

    def process(
        self,
        frame: SourceFrame,
        *,
        T_c2b: NDArray[np.floating] | None = None,
        read_ms: float | None = None,
    ) -> list[Answer]:
        """Every run's answer on one frame (one per run, in order); never raises for the frame.

        Args:
            frame: from a source; its cloud is in the camera frame.
            T_c2b: this frame's camera pose, else the chain's.
            read_ms: how long reading the frame took (reported as ``ms["read"]``).
        """
        t0 = time.perf_counter()
        shared: dict[str, float] = {} if read_ms is None else {"read": read_ms}

        def answers(
            preds: list[Prediction | None], skipped: list[str | None]
        ) -> list[Answer]:
            total = (time.perf_counter() - t0) * 1e3 + shared.get("read", 0.0)
            out = []
            for (name, _), p, why in zip(self.runs, preds, skipped):
                ms = {**shared, **(p.ms if p is not None else {}), "total": total}
                truth = None if frame.truth is None else frame.truth.get(name)
                out.append(
                    Answer(name, frame.index, frame.name, frame.stamp_ns, p, why, ms, truth)
                )
            return out

        n = len(self.runs)
        if frame.error is not None or frame.cloud is None:
            return answers([None] * n, [frame.error or "no cloud in this frame"] * n)
        T = self.T_c2b if T_c2b is None else T_c2b
        try:
            if T is None:
                raise InputError(f"{frame.name}: no T_c2b for this frame (give --calib)")
            T = check_T(T, "T_c2b")
            P = check_xyzrgb(frame.cloud.points, frame.name)
        except PoseVoxError as err:
            return answers([None] * n, [str(err)] * n)
        preds = self.predict(P, T, times_ms=shared, shape=frame.cloud.shape)
        skipped = [_skip_reason(p) for p in preds]
        if not self.answer_stages:
            return answers(list(preds), skipped)
        extra: list[dict[str, Any]] = [{} for _ in preds]
        stage_ms: list[dict[str, float]] = [{} for _ in preds]
        for i, (name, p, why) in enumerate(zip(self.names, preds, skipped)):
            if why is not None:
                continue
            probe = Answer(name, frame.index, frame.name, frame.stamp_ns, p, None, dict(p.ms))
            for stage_name, fn in self.answer_stages:
                with stage_timer(stage_ms[i], stage_name):
                    try:
                        got = fn(probe)
                    except Exception as err:  # a stage's failure is this answer's, not the run's
                        got = {"error": f"{type(err).__name__}: {err}"}
                if got is not None:
                    extra[i][stage_name] = got
        out = answers(list(preds), skipped)
        for a, e, ms in zip(out, extra, stage_ms):
            a.extra = e
            total = a.ms.pop("total")  # the frame's time, answer stages included: kept last
            a.ms = {**a.ms, **ms, "total": total}
        return out

    def predict(
        self,
        points_xyzrgb_c: NDArray[np.float32],
        T_c2b: NDArray[np.float64],
        *,
        times_ms: dict[str, float] | None = None,
        shape: tuple[int, int] | None = None,
    ) -> list[Prediction]:
        """Every run's :class:`Prediction` on one checked (N, 6) camera-frame cloud.

        ``times_ms`` receives the shared stages' times; each prediction's ``ms`` holds them and
        its own. ``shape``: (H, W) of an organised cloud (``PointCloud.shape``), for
        ``ray_cut``.
        """
        shared = {} if times_ms is None else times_ms
        # one group re-levelled by a kept fit: the camera's points go straight to the levelled
        # frame in one pass (LevelTracker.from_camera), no base-frame cloud between
        tracker = self.trackers.get(next(iter(self.groups))) if len(self.groups) == 1 \
            and not self.base_stages else None
        done = None if tracker is None else tracker.from_camera(points_xyzrgb_c, T_c2b,
                                                                times_ms=shared)
        Pb = np.zeros((0, 6), np.float32)
        if done is None:
            with stage_timer(shared, "to_base"):
                spans = self._spans_for(points_xyzrgb_c, T_c2b, shape)
                if spans is None:
                    Pb = to_base(points_xyzrgb_c, T_c2b, self.box_min_m, self.box_max_m)
                else:
                    Pb = points_to_base_in_box_rows(points_xyzrgb_c, T_c2b, self.box_min_m,
                                                    self.box_max_m, spans)
            if len(Pb) == 0 and not np.isfinite(points_xyzrgb_c[:, :3]).any():
                return [_nan_prediction(est) for _, est in self.runs]
            for stage_name, fn in self.base_stages:
                with stage_timer(shared, stage_name):
                    Pb = fn(Pb)
        out: list[Prediction | None] = [None] * len(self.runs)
        for key, members in self.groups.items():
            first = self.runs[members[0]][1]
            group_times: dict[str, float] = {}
            if done is not None:
                mine, corr = done
            else:
                mine, corr = self._levelled(key, first, Pb, group_times)
            if all(self.runs[i][1].takes_cells for i in members):
                grid, n_ws = first.workspace_input([mine], times_ms=group_times)
            else:
                grid, n_ws = first.workspace_voxels([mine], times_ms=group_times)
            for i in members:
                own = {**shared, **group_times}
                p = self.runs[i][1].predict_grid(grid, n_ws, [mine], times_ms=own)[0]
                out[i] = first.unlevel(p, corr)
        return [p for p in out if p is not None]

    def _levelled(self, key: tuple[Any, ...], first: Estimator, Pb: NDArray[np.float32],
                  group_times: dict[str, float]) -> tuple[NDArray[np.float32], Any]:
        """A group's re-levelled points from the base-frame cloud of the chain's box, and the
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

        Spans are found once per camera (shape) at the chain's own ``T_c2b`` and checked on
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


def _chain_option(runs: Sequence[tuple[str, Estimator]], name: str,
                  of: Callable[[InferenceConfig], Any]) -> Any:
    """An option the chain applies to every run (``level_reuse``, ``ray_cut``): the runs'
    own (``of`` their config), which must agree."""
    values = [of(e.inference) for _, e in runs]
    if any(v != values[0] for v in values):
        raise ConfigError(f"chain: the runs' {name} differ ({', '.join(map(repr, values))}): "
                          "one chain reads the frames once for all of them")
    return values[0]


def _nan_prediction(est: Estimator) -> Prediction:
    return Prediction(math.nan, math.nan, math.nan, 0.0, NO_VALID_POINT, 0, est.threshold)


def _skip_reason(p: Prediction) -> str | None:
    if p.ok:
        return None
    if not p.found:
        return p.reason or "no prediction"
    why = f"low confidence {p.confidence:.2f} < {p.threshold:.2f}"
    return f"{why}: {p.reason}" if p.reason else why
