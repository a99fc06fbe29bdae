"""What each command sends to the viewer (:class:`posevox.viz.viewer.Viewer`): the live chain's
frames (:class:`ViewSink`, ``posevox run --view``), single predictions (:func:`view_input`,
``predict --view``), a test split beside its labels (:func:`view_sample`, ``evaluate --view``)
and a dataset's samples (:func:`view_dataset`, ``show --view``).

Data flows one way: the runtime answers, this module draws; the runtime knows nothing of it.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from posevox.runtime.chain import Answer, Chain
from posevox.runtime.estimator import Prediction
from posevox.runtime.sinks import Sink
from posevox.sensing.sources import SourceFrame
from posevox.viz.viewer import Viewer

__all__ = ["ViewSink", "answer_line", "view_dataset", "view_input", "view_sample"]


def answer_line(p: Prediction | None, skipped: str | None = None) -> str:
    """One line for the viewer's text log: the pose and confidence, or why not trusted."""
    if p is None or not p.found:
        why = skipped or (p.reason if p is not None else "") or "no prediction"
        return f"no pose: {why}"
    pose = f"x {p.x_m:.4f} m  y {p.y_m:.4f} m  yaw {p.yaw_deg:.1f} deg  conf {p.confidence:.2f}"
    if skipped is None and p.ok:
        return pose
    return f"not trusted ({skipped or p.reason}): {pose}"


class ViewSink(Sink):
    """The live chain's answers into a viewer, frame by frame (a :class:`Sink` of
    :func:`posevox.runtime.live.run_source`).

    It asks every run of ``chain`` to keep what its stages looked at
    (:attr:`posevox.runtime.Estimator.keep_maps`), so that the viewer shows stage 1's heatmap
    and peaks and stage 2's crop; the answers are the same.

    Args:
        viewer: where to send (:func:`posevox.viz.viewer.open_viewer`).
        chain: the runs (their names and workspaces); its ``T_c2b`` places the cloud.
        T_b2r: (4, 4) the base in the robot frame, where grasps are planned (the ``grasp``
            answer stage): the gripper ``T_g2r`` is drawn under the robot.
    """

    def __init__(self, viewer: Viewer, chain: Chain, *, T_b2r: ArrayLike | None = None) -> None:
        self.viewer = viewer
        self.chain = chain
        self.T_b2r = None if T_b2r is None else np.asarray(T_b2r, np.float64)
        for _, est in chain.runs:
            est.keep_maps = True
        self._started = False

    def write(self, frame: SourceFrame, answers: Sequence[Answer]) -> None:
        """Log the frame's cloud and every run's answer at the frame's time."""
        v, T = self.viewer, self.chain.T_c2b
        if not self._started:
            v.scene({n: e.workspace for n, e in self.chain.runs}, T, self.T_b2r)
            self._started = True
        v.frame(frame.index, frame.stamp_ns)
        if frame.cloud is not None and T is not None:
            v.cloud(frame.cloud.points, T)
        for a in answers:
            truth = None if frame.truth is None else frame.truth.get(a.object)
            v.prediction(a.object, a.prediction, label=truth,
                         line=answer_line(a.prediction, a.skipped))
            own = a.prediction.ms if a.prediction is not None else {}
            v.stage_ms(a.object, {k: t for k, t in a.ms.items() if k not in own})
            if "grasp" in a.extra or self.T_b2r is not None:
                self._grasp(a)

    def _grasp(self, a: Answer) -> None:
        g = a.extra.get("grasp")
        if isinstance(g, dict) and g.get("T_g2r") is not None:
            self.viewer.grasp(a.object, g["T_g2r"], str(g.get("strategy", "")))
        else:
            self.viewer.grasp(a.object, None)

    def close(self) -> None:
        """End the recording (a served viewer stays up: :meth:`Viewer.wait`)."""
        self.viewer.close()


def view_input(
    viewer: Viewer, k: int, frame: Any, p: Prediction | None, T_c2b: ArrayLike | None,
    name: str, error: str | None = None,
) -> None:
    """Log one answer of ``posevox predict``: frame ``k`` (an
    :class:`~posevox.runtime.inputs.InputFrame`), its camera pose ``T_c2b`` (4, 4) and cloud,
    the run's prediction ``p`` under ``name`` beside the frame's label where known, or
    ``error`` where it could not be read."""
    viewer.frame(k, frame.stamp_ns)
    if T_c2b is not None:
        viewer.camera(T_c2b)
        if frame.cloud is not None:
            viewer.cloud(frame.cloud.points, T_c2b)
    line = f"{frame.name}: " + (error if error is not None else answer_line(p))
    viewer.prediction(name, p, label=frame.label, line=line,
                      warn=True if error is not None else None)


def view_sample(
    viewer: Viewer, name: str, index: int, points_c: ArrayLike, T_c2b: ArrayLike,
    p: Prediction, sample: Any,
) -> None:
    """Log one evaluated sample (a :class:`~posevox.data.SampleRecord`): its cloud, the
    prediction beside its label (the errors as scalars), at time ``frame`` = its index."""
    viewer.frame(index, sample.stamp_ns)
    viewer.cloud(points_c, T_c2b)
    label = (sample.x_m, sample.y_m, sample.yaw_deg) if sample.present else None
    line = f"sample {index}: {answer_line(p)}"
    if label is not None and p.found:
        dyaw = abs((p.yaw_deg - label[2] + 180.0) % 360.0 - 180.0)
        line += f"  (off {100 * math.hypot(p.x_m - label[0], p.y_m - label[1]):.2f} cm, " \
                f"{dyaw:.1f} deg)"
    elif label is None:
        line += "  (no object in this scene)"
    viewer.prediction(name, p, label=label, line=line)


def view_dataset(viewer: Viewer, ds: Any, indices: Iterable[int]) -> int:
    """Log the samples ``indices`` of a :class:`~posevox.data.Dataset`: each cloud in the
    base frame with its label, at time ``frame`` = its index; returns how many."""
    info = ds.info
    workspaces = {} if info.workspace is None else {info.object: info.workspace}
    viewer.scene(workspaces, info.T_c2b)
    n = 0
    for i in indices:
        s = ds.samples[i]
        viewer.frame(i, s.stamp_ns)
        viewer.cloud(ds.load_cloud(i).points, info.T_c2b)
        label = (s.x_m, s.y_m, s.yaw_deg) if s.present else None
        split = f" [{s.split}]" if s.split else ""
        text = (f"sample {i}{split}: label x {s.x_m:.4f} m  y {s.y_m:.4f} m  yaw "
                f"{s.yaw_deg:.1f} deg" if label is not None else
                f"sample {i}{split}: no object in this scene")
        viewer.prediction(info.object, None, label=label, line=text)
        n += 1
    return n
