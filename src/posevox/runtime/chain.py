"""The live chain: every frame of a source through every run, once, each stage timed.

As the paper's ROS nodes, one job per stage (:data:`FRAME_STAGES` then the runs' own)::

    source -> to_base -> [base-frame stages] -> level -> workspace_voxels -> stage1 -> ...
              (shared by all runs)             (shared where workspace,    (per run)
                                                grid and count agree)

:class:`Chain` holds several runs (each answering for its own object on every frame) and is a
:class:`~posevox.runtime.frame.FramePipeline` of them: the frame's stages written once, which
:meth:`Estimator.predict` runs too, so that a run in a chain answers exactly as it does alone.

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
from posevox.runtime.estimator import Estimator
from posevox.runtime.frame import BaseStage, FramePipeline
from posevox.runtime.inputs import NO_CAMERA_POSE
from posevox.runtime.pipeline import STAGES, stage_timer
from posevox.runtime.prediction import Prediction
from posevox.sensing.cloud import check_xyzrgb
from posevox.sensing.sources import SourceFrame

__all__ = ["FRAME_STAGES", "Answer", "AnswerStage", "BaseStage", "Chain", "parse_run_arg"]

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


class Chain(FramePipeline):
    """Several runs on one stream of frames from one camera: the frame's stages of
    :class:`~posevox.runtime.frame.FramePipeline` (:meth:`predict`), each run's answer with
    why it cannot be trusted (:meth:`process`), and stages after the answers.

    Args:
        runs: (name, estimator) pairs; names must differ (each is an ``object`` in the output).
        T_c2b: (4, 4) the camera pose in the base frame (metres); None: each frame must come
            with one (:meth:`process` ``T_c2b=``).
        base_stages: shared stages on the base-frame cloud after ``to_base``, in order
            (:data:`BaseStage`).
        answer_stages: stages on each trusted answer after stage 2, in order
            (:data:`AnswerStage`), e.g. the grasp planner.

    The runs' options (:attr:`Estimator.inference`) say what the chain does for all of them
    and must agree there: ``level_reuse`` (a group's bench-plane fit reused over the frames;
    the line's ``level.reuse`` says which; with one group, a frame the kept fit serves goes from
    the camera frame to the levelled frame in one pass) and ``ray_cut`` (``to_base`` on the
    pixels whose rays can meet the box, found once at the chain's own ``T_c2b``; off by default:
    at the Table I viewpoint 77 % of a Kinect v2 frame's rays meet the box with its bench band,
    and the chain measured no gain, ``bench/latency.py``, docs/live.md); see
    :class:`~posevox.runtime.frame.FramePipeline`.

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
        T = None if T_c2b is None else check_T(T_c2b, "T_c2b")
        super().__init__([e for _, e in runs], T, base_stages=base_stages)
        self.runs = list(runs)
        self.answer_stages = list(answer_stages)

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
            T_c2b: this frame's camera pose, else the chain's
                (:func:`~posevox.runtime.inputs.camera_T_c2b` chooses it).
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
                raise InputError(f"{frame.name}: {NO_CAMERA_POSE}")
            T = check_T(T, "T_c2b")
            P = check_xyzrgb(frame.cloud.points, frame.name)
        except PoseVoxError as err:
            bad = str(err) if frame.name in str(err) else f"{frame.name}: {err}"
            return answers([None] * n, [bad] * n)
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

def _skip_reason(p: Prediction) -> str | None:
    if p.ok:
        return None
    if not p.found:
        return p.reason or "no prediction"
    why = f"low confidence {p.confidence:.2f} < {p.threshold:.2f}"
    return f"{why}: {p.reason}" if p.reason else why
