"""A live 3D view of what the estimator sees, in Rerun (https://rerun.io; the ``view`` extra).

:class:`Viewer` logs, in the base frame and at each frame's time, with Rerun's own types:

=============================================  ============================================
entity                                         what
=============================================  ============================================
``base``                                       the base frame (z up)
``base/bench``, ``base/workspace/NAME``        the bench and each run's workspace (boxes)
``base/camera``                                ``T_c2b`` (a transform with its axes)
``base/cloud``                                 the cloud, with colour, sub-sampled
``base/NAME/pose``                             ``T_o2b`` of the answer (a transform with
                                               axes, a ring and a stem: green trusted,
                                               orange not; red: the label)
``base/NAME/label``                            ``T_o2b`` of the label or the lab's truth
``base/NAME/yaw_candidates``                   the yaw posterior's modes (arrows, length
                                               by mass)
``base/NAME/stages``                           the levelled frame the nets saw (its
                                               transform to the base frame), holding
``.../stages/heatmap``, ``.../stages/peaks``   stage 1's heatmap (a height map of tiles on
                                               the floor) and the peaks stage 2 checked
``.../stages/crop``, ``.../stages/bench``      stage 2's crop (a box) and the fitted bench
                                               plane (z = 0 of the levelled frame)
``base/robot``, ``base/robot/NAME/gripper``    ``T_r2b`` and the planned grasp ``T_g2r``
``confidence/NAME/{total,position,yaw}``       scalars
``ms/NAME/STAGE``, ``level/NAME/{dz_mm,        the stages' milliseconds, the bench fit,
tilt_deg}``, ``error/NAME/{xy_cm,yaw_deg}``    the errors against the label
``log/NAME``                                   the answer's line (pose or why skipped)
=============================================  ============================================

Time lines: ``frame`` (the frame's or sample's index) and ``stamp`` (its capture time, where
known). Where a frame has no answer, what the last one drew is cleared, so that the view never
shows a stale pose.

A viewer goes to one target (:func:`open_viewer`): a recording file (``.rrd``; open it with
``rerun FILE``, or ``rerun FILE --web-viewer`` for the browser), a viewer already running
(``rerun+http://HOST:PORT/proxy``), or, with no target, Rerun's web viewer served from the
installed package (nothing is fetched) with a gRPC server that buffers the stream for it.
"""

from __future__ import annotations

import contextlib
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from posevox._io import atomic_path
from posevox.errors import ConfigError, InputError
from posevox.extras import require
from posevox.frames import T_from_xyz_yaw, angle_diff_deg, invert
from posevox.runtime.estimator import Prediction
from posevox.runtime.pipeline import PEAK_FLOOR, StageMaps
from posevox.voxels import points_to_base_in_box
from posevox.workspace import BENCH_SIZE_M, Workspace

__all__ = ["APP_ID", "RECORDING_SUFFIX", "ViewConfig", "Viewer", "open_viewer"]

APP_ID = "posevox"
RECORDING_SUFFIX = ".rrd"

_TRUSTED = (29, 185, 84)
_DOUBT = (255, 159, 28)
_LABEL = (255, 45, 85)
_WORKSPACE = (61, 122, 184)
_BENCH = (138, 90, 0)
_CROP = (200, 80, 255)
_RING_M = 0.06
_STEM_M = 0.3
_AXES_M = 0.1


@dataclass(frozen=True)
class ViewConfig:
    """What the viewer sends and where it serves.

    Attributes:
        max_points: the cloud's points per frame, at most (an even stride through the valid
            points: 30,000 coloured points are about 0.5 MB a frame).
        margin_m: points farther than this from the bench and the workspaces are left out
            (walls, floor: they would shrink the scene); None keeps every point.
        web_port: the served web viewer's HTTP port.
        grpc_port: its gRPC proxy's (0: any free port; None: Rerun's 9876, else a free one).
        open_browser: open the served web viewer in the default browser.
        memory_limit: what the gRPC server buffers for a browser that connects late (Rerun's
            ``server_memory_limit``; the oldest frames are dropped beyond it).
    """

    max_points: int = 30_000
    margin_m: float | None = 0.3
    web_port: int = 9090
    grpc_port: int | None = None
    open_browser: bool = True
    memory_limit: str = "2GiB"

    def __post_init__(self) -> None:
        if isinstance(self.max_points, bool) or not isinstance(self.max_points, int) or (
            self.max_points < 1
        ):
            raise ConfigError(f"view: max_points must be a positive integer, got "
                              f"{self.max_points!r}")
        if self.margin_m is not None and not self.margin_m >= 0:
            raise ConfigError(f"view: margin_m must be >= 0 or None, got {self.margin_m}")
        # the web viewer's port must be known to print its address; the gRPC proxy's is
        # returned by Rerun (0: any free port)
        for name, low in (("web_port", 1), ("grpc_port", 0)):
            port = getattr(self, name)
            if port is None and name == "grpc_port":
                continue
            if isinstance(port, bool) or not isinstance(port, int) or not low <= port < 65536:
                raise ConfigError(f"view: {name} must be a port number, got {port!r}")


def _rgb(colour: tuple[int, int, int]) -> list[int]:
    return list(colour)


def _ring_xyz(radius_m: float, n: int = 33) -> NDArray[np.float64]:
    a = np.linspace(0.0, 2.0 * math.pi, n)
    return np.stack([radius_m * np.cos(a), radius_m * np.sin(a), np.full(n, 0.002)], axis=1)


def _part(name: str) -> str:
    return str(require("rerun").escape_entity_path_part(name))


class Viewer:
    """One Rerun recording: the scene, then frame by frame the cloud and each run's answer.

    Make one with :func:`open_viewer`; every method logs at the time set by :meth:`frame`.

    Args:
        stream: an ``rerun.RecordingStream`` with its sink already set.
        config: what to send (:class:`ViewConfig`).
        url: the web viewer's address where this process serves it, else None.
        path: the recording file being written, else None.
    """

    def __init__(
        self,
        stream: Any,
        config: ViewConfig | None = None,
        *,
        url: str | None = None,
        path: Path | None = None,
        closer: contextlib.ExitStack | None = None,
    ) -> None:
        self.rr = require("rerun")
        self.stream = stream
        self.config = config or ViewConfig()
        self.url = url
        self.path = path
        self._closer = closer
        self._box: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None
        self.closed = False
        self.stream.log("base", self.rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)

    # ------------------------------------------------------------------ the scene
    def scene(
        self,
        workspaces: Mapping[str, Workspace],
        T_c2b: ArrayLike | None = None,
        T_b2r: ArrayLike | None = None,
    ) -> None:
        """Log what does not change (static): the bench, each run's workspace (name ->
        workspace, base frame), the camera ``T_c2b`` and the robot base ``inv(T_b2r)``."""
        rr, log = self.rr, self.stream.log
        bx, by = BENCH_SIZE_M
        log("base/bench", rr.Boxes3D(centers=[[bx / 2, by / 2, -0.005]],
                                     half_sizes=[[bx / 2, by / 2, 0.005]],
                                     colors=[_rgb(_BENCH)]), static=True)
        # the bench and what stands on it (as posevox show draws: up to 0.6 m), each workspace
        lo, hi = np.array([0.0, 0.0, 0.0]), np.array([bx, by, 0.6])
        for name, ws in workspaces.items():
            a, b = np.asarray(ws.min_m, np.float64), np.asarray(ws.max_m, np.float64)
            log(f"base/workspace/{_part(name)}", rr.Boxes3D(
                centers=[(a + b) / 2], half_sizes=[(b - a) / 2], colors=[_rgb(_WORKSPACE)],
                fill_mode="MajorWireframe"), static=True)
            lo, hi = np.minimum(lo, a), np.maximum(hi, b)
        if self.config.margin_m is not None:
            m = self.config.margin_m
            self._box = (lo - m, hi + m)
        if T_c2b is not None:
            self.camera(T_c2b, static=True)
        if T_b2r is not None:
            self._transform("base/robot", invert(T_b2r), static=True)

    def camera(self, T_c2b: ArrayLike, *, static: bool = False) -> None:
        """Log the camera pose ``T_c2b`` (4, 4), at this frame or static."""
        self._transform("base/camera", np.asarray(T_c2b, np.float64), static=static)

    def _transform(self, entity: str, T: NDArray[np.float64], *, static: bool = False,
                   axes_m: float = _AXES_M) -> None:
        rr = self.rr
        self.stream.log(entity, rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]),
                        rr.TransformAxes3D(axes_m), static=static)

    # ------------------------------------------------------------------ per frame
    def frame(self, index: int, stamp_ns: int | None = None) -> None:
        """Set the time of what follows: ``frame`` = ``index`` and ``stamp`` = ``stamp_ns``
        (nanoseconds since the epoch) where known."""
        self.stream.reset_time()
        self.stream.set_time("frame", sequence=int(index))
        if stamp_ns is not None:
            self.stream.set_time("stamp", timestamp=np.datetime64(int(stamp_ns), "ns"))

    def cloud(self, points_c: ArrayLike, T_c2b: ArrayLike) -> int:
        """Log a camera-frame (N, 6) XYZRGB cloud (metres, colour in [0, 1]; NaN: no return)
        in the base frame, at most ``config.max_points`` of its valid points near the bench
        (an even stride); returns how many were sent."""
        P = np.asarray(points_c, np.float32)
        P = P.reshape(-1, P.shape[-1]) if P.ndim >= 2 else P
        if P.ndim != 2 or P.shape[1] not in (3, 6):
            raise InputError(f"view: a cloud must be (N, 3) or (N, 6), got {np.shape(points_c)}")
        if P.shape[1] == 3:
            P = np.hstack([P, np.full((len(P), 3), 0.5, np.float32)])
        lo, hi = self._box if self._box is not None else (np.full(3, -np.inf), np.full(3, np.inf))
        # one pass (the chain's own to_base): a Kinect frame is 217,088 points
        Pb = points_to_base_in_box(P, np.asarray(T_c2b, np.float64), tuple(lo), tuple(hi))
        n = self.config.max_points
        if len(Pb) > n:
            Pb = Pb[np.linspace(0, len(Pb) - 1, n).astype(np.int64)]
        rgb = (np.clip(Pb[:, 3:6], 0.0, 1.0) * 255).astype(np.uint8)
        self.stream.log("base/cloud", self.rr.Points3D(np.ascontiguousarray(Pb[:, :3]),
                                                       colors=rgb, radii=0.002))
        return len(Pb)

    def prediction(
        self,
        name: str,
        p: Prediction | None,
        *,
        label: tuple[float, float, float] | None = None,
        line: str | None = None,
        warn: bool | None = None,
    ) -> None:
        """Log one run's answer: the pose ``T_o2b`` (cleared where nothing was found), its
        yaw candidates, what the stages looked at (where the estimator kept it), the
        confidences, stage times and bench fit, the label (x_m, y_m, yaw_deg) and the errors
        against it where known, and ``line`` (the answer in words) in the text log, as a
        warning where ``warn`` (default: an answer that is not trusted)."""
        e = _part(name)
        self._pose(f"base/{e}/pose", p, name)
        self._candidates(f"base/{e}/yaw_candidates", p)
        self._stages(f"base/{e}/stages", p)
        self._label(f"base/{e}/label", label)
        self._scalars(e, p, label)
        if line is not None:
            if warn is None:
                warn = p is not None and not p.ok
            self.stream.log(f"log/{e}", self.rr.TextLog(line, level="WARN" if warn else "INFO"))

    def _pose(self, entity: str, p: Prediction | None, name: str) -> None:
        rr = self.rr
        if p is None or not p.found:
            self.stream.log(entity, rr.Clear(recursive=True))
            return
        self._transform(entity, T_from_xyz_yaw(p.x_m, p.y_m, 0.0, math.radians(p.yaw_deg)),
                        axes_m=0.15)
        colour = _rgb(_TRUSTED if p.ok else _DOUBT)
        # a ring on the bench and a stem above the object, the name at its top
        self.stream.log(f"{entity}/ring", rr.LineStrips3D(
            [_ring_xyz(_RING_M), [[0.0, 0.0, 0.0], [0.0, 0.0, _STEM_M]]], colors=[colour],
            radii=0.003))
        self.stream.log(f"{entity}/name", rr.Points3D(
            [[0.0, 0.0, _STEM_M]], colors=[colour], radii=0.008,
            labels=[f"{name} {p.confidence:.2f}"]))

    def _label(self, entity: str, label: tuple[float, float, float] | None) -> None:
        rr = self.rr
        if label is None:
            self.stream.log(entity, rr.Clear(recursive=True))
            return
        x, y, yaw = label
        self._transform(entity, T_from_xyz_yaw(x, y, 0.0, math.radians(yaw)), axes_m=0.06)
        self.stream.log(f"{entity}/ring", rr.LineStrips3D(
            [_ring_xyz(_RING_M * 0.8)], colors=[_rgb(_LABEL)], radii=0.002))

    def _candidates(self, entity: str, p: Prediction | None) -> None:
        rr = self.rr
        if p is None or not p.found or not p.yaw_candidates_deg:
            self.stream.log(entity, rr.Clear(recursive=True))
            return
        yaws = np.radians([y for y, _ in p.yaw_candidates_deg])
        mass = np.array([m for _, m in p.yaw_candidates_deg])
        length = 0.05 + 0.15 * np.clip(mass, 0.0, 1.0)
        vec = np.stack([length * np.cos(yaws), length * np.sin(yaws), np.zeros(len(yaws))], 1)
        self.stream.log(entity, rr.Arrows3D(
            origins=np.tile([p.x_m, p.y_m, 0.01], (len(yaws), 1)), vectors=vec,
            colors=[_rgb(_TRUSTED if k == 0 else _DOUBT) for k in range(len(yaws))],
            labels=[f"{math.degrees(a) % 360:.0f} deg {m:.2f}" for a, m in zip(yaws, mass)]
            if len(yaws) > 1 else None))

    def _stages(self, entity: str, p: Prediction | None) -> None:
        rr, log = self.rr, self.stream.log
        if p is None or p.maps is None:
            log(entity, rr.Clear(recursive=True))
            return
        m: StageMaps = p.maps
        level = p.level
        # the maps are in the frame the nets saw: the levelled one, back to base by inv(T_fix)
        T_l2b = invert(level.T) if level is not None and level.applied else np.eye(4)
        log(entity, rr.Transform3D(translation=T_l2b[:3, 3], mat3x3=T_l2b[:3, :3]))
        if m.heat is not None:
            log(f"{entity}/heatmap", heatmap_tiles(rr, m))
        else:
            log(f"{entity}/heatmap", rr.Clear(recursive=False))
        z = m.crop_z_min_m
        # the peaks stage 2 may check: the first, and the others not negligible (PEAK_FLOOR),
        # of which it saw those that could still be chosen (pipeline._rivals)
        keep = (np.arange(len(m.peaks_conf)) == 0) | (m.peaks_conf >= PEAK_FLOOR)
        xy, conf = m.peaks_xy_m[keep], m.peaks_conf[keep]
        log(f"{entity}/peaks", rr.Points3D(
            np.c_[xy, np.full(len(xy), z + 0.005)],
            radii=0.004 + 0.012 * np.sqrt(np.clip(conf, 0.0, 1.0)), colors=[255, 255, 255],
            labels=[f"peak {c:.2f}" for c in conf] if len(conf) > 1 else None))
        sx, sy, sz = m.crop_box_m
        cx, cy = (float(v) for v in m.crop_centre_xy_m)
        log(f"{entity}/crop", rr.Boxes3D(centers=[[cx, cy, z + sz / 2]],
                                         half_sizes=[[sx / 2, sy / 2, sz / 2]],
                                         colors=[_rgb(_CROP)], fill_mode="MajorWireframe"))
        if level is not None and level.applied:
            ws_lo, ws_hi = m.heat_min_xy_m, (m.heat_min_xy_m[0] + 1.0, m.heat_min_xy_m[1] + 0.5)
            if m.heat is not None:
                h, w = m.heat.shape
                ws_hi = (ws_lo[0] + w * m.heat_cell_m[0], ws_lo[1] + h * m.heat_cell_m[1])
            log(f"{entity}/bench", rr.LineStrips3D([[
                [ws_lo[0], ws_lo[1], 0.0], [ws_hi[0], ws_lo[1], 0.0], [ws_hi[0], ws_hi[1], 0.0],
                [ws_lo[0], ws_hi[1], 0.0], [ws_lo[0], ws_lo[1], 0.0]]],
                colors=[_rgb(_BENCH)], radii=0.002))
        else:
            log(f"{entity}/bench", rr.Clear(recursive=False))

    def _scalars(self, e: str, p: Prediction | None,
                 label: tuple[float, float, float] | None) -> None:
        rr, log = self.rr, self.stream.log
        if p is None:
            return
        log(f"confidence/{e}/total", rr.Scalars(p.confidence))
        log(f"confidence/{e}/position", rr.Scalars(p.position_confidence))
        log(f"confidence/{e}/yaw", rr.Scalars(p.yaw_confidence))
        for stage, ms in p.ms.items():
            log(f"ms/{e}/{_part(stage)}", rr.Scalars(ms))
        if p.level is not None and p.level.applied:
            log(f"level/{e}/dz_mm", rr.Scalars(p.level.dz_m * 1e3))
            log(f"level/{e}/tilt_deg", rr.Scalars(p.level.tilt_deg))
        if label is not None and p.found:
            x, y, yaw = label
            log(f"error/{e}/xy_cm", rr.Scalars(100.0 * math.hypot(p.x_m - x, p.y_m - y)))
            log(f"error/{e}/yaw_deg", rr.Scalars(abs(float(angle_diff_deg(p.yaw_deg, yaw)))))

    def stage_ms(self, name: str, ms: Mapping[str, float]) -> None:
        """Log stage times (milliseconds) beyond a prediction's own (e.g. the chain's
        ``read``, ``total`` and answer stages) under ``ms/NAME/STAGE``."""
        for stage, v in ms.items():
            self.stream.log(f"ms/{_part(name)}/{_part(stage)}", self.rr.Scalars(float(v)))

    def grasp(self, name: str, T_g2r: ArrayLike | None, strategy: str = "") -> None:
        """Log the planned gripper pose ``T_g2r`` (4, 4; robot frame, under ``base/robot``)
        or clear it (None: no plan on this frame)."""
        entity = f"base/robot/{_part(name)}/gripper"
        if T_g2r is None:
            self.stream.log(entity, self.rr.Clear(recursive=True))
            return
        self._transform(entity, np.asarray(T_g2r, np.float64), axes_m=0.08)
        self.stream.log(f"{entity}/label", self.rr.Points3D(
            [[0.0, 0.0, 0.0]], radii=0.006, colors=[_rgb(_TRUSTED)],
            labels=[f"grasp {strategy}".strip()]))

    # ------------------------------------------------------------------ the end
    def close(self) -> None:
        """Flush and end the recording (a file is then complete under its name); idempotent.
        A served viewer stops with the process: see :meth:`wait`."""
        if self.closed:
            return
        self.closed = True
        self.stream.flush()
        if self.path is not None:
            self.stream.disconnect()
        if self._closer is not None:
            self._closer.close()

    def wait(self) -> None:
        """Keep serving until Ctrl-C (a served viewer needs this process alive)."""
        import time

        if self.url is None:
            return
        with contextlib.suppress(KeyboardInterrupt):
            while True:
                time.sleep(3600)


def heatmap_tiles(rr: Any, m: StageMaps, floor: float = 0.005) -> Any:
    """Stage 1's heatmap as a height map of tiles on the workspace floor (a ``Mesh3D``): one
    square per cell holding at least ``floor`` of the map's maximum, coloured (turbo) and
    raised (up to 3 cm) by its probability; the cells below it are left out, so that the cloud
    under the map stays visible. (Rerun's ``GridMap`` draws every cell, transparent or not.)"""
    assert m.heat is not None
    heat = np.asarray(m.heat, np.float64)
    top = float(heat.max())
    s = heat / top if top > 0 else heat
    v, u = np.nonzero(s >= floor)
    cx, cy = m.heat_cell_m
    x0 = m.heat_min_xy_m[0] + u * cx
    y0 = m.heat_min_xy_m[1] + v * cy
    z = m.crop_z_min_m + 0.002 + 0.03 * s[v, u]
    corners = np.stack([np.c_[x0, y0, z], np.c_[x0 + cx, y0, z], np.c_[x0 + cx, y0 + cy, z],
                        np.c_[x0, y0 + cy, z]], axis=1).reshape(-1, 3)
    k = np.arange(len(u))[:, None] * 4
    tris = np.concatenate([k + np.array([0, 1, 2]), k + np.array([0, 2, 3])], axis=0)
    from matplotlib import colormaps

    rgb = (colormaps["turbo"](s[v, u])[:, :3] * 255).astype(np.uint8)
    return rr.Mesh3D(vertex_positions=corners.astype(np.float32), triangle_indices=tris,
                     vertex_colors=np.repeat(rgb, 4, axis=0))


def _blueprint(rr: Any, eye: tuple[Sequence[float], Sequence[float]] | None) -> Any:
    rrb = require("rerun.blueprint")
    eye_controls = None
    if eye is not None:
        eye_controls = rrb.EyeControls3D(position=list(eye[0]), look_target=list(eye[1]),
                                         eye_up=[0.0, 0.0, 1.0])
    view3d = rrb.Spatial3DView(origin="base", name="base frame", eye_controls=eye_controls)
    return rrb.Blueprint(
        rrb.Horizontal(
            view3d,
            rrb.Vertical(
                rrb.TimeSeriesView(origin="confidence", name="confidence"),
                rrb.TimeSeriesView(origin="error", name="error against the label"),
                rrb.TimeSeriesView(origin="ms", name="stage times (ms)"),
                rrb.TextLogView(origin="log", name="answers"),
            ),
            column_shares=[3, 1],
        ),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
    )


def eye_from_camera(T_c2b: ArrayLike, workspace: Workspace) -> tuple[list[float], list[float]]:
    """A 3D view's eye near the camera (``T_c2b``) looking at the workspace's centre on the
    bench: the scene as the camera saw it."""
    target = np.array([(workspace.min_m[0] + workspace.max_m[0]) / 2,
                       (workspace.min_m[1] + workspace.max_m[1]) / 2, 0.0])
    cam = np.asarray(T_c2b, np.float64)[:3, 3]
    # a little in front of the camera and above it: its own axes stay out of the picture
    eye = target + 0.9 * (cam - target) + np.array([0.0, 0.0, 0.35])
    return eye.tolist(), target.tolist()


def open_viewer(
    target: str | os.PathLike[str] | None,
    config: ViewConfig | None = None,
    *,
    eye: tuple[Sequence[float], Sequence[float]] | None = None,
    recording_id: str | None = None,
) -> Viewer:
    """A :class:`Viewer` sending to ``target``.

    Args:
        target: a recording file to write (``.rrd``: written beside, in place when closed);
            ``rerun+http://HOST:PORT/proxy`` (or ``rerun://...``): a viewer already running
            (e.g. ``rerun`` started by hand); None: serve Rerun's web viewer from the
            installed package on ``config.web_port`` with its gRPC proxy on
            ``config.grpc_port`` (:attr:`Viewer.url` says where to point a browser).
        config: :class:`ViewConfig`.
        eye: the 3D view's eye (position, look target; base frame) in the default layout,
            e.g. :func:`eye_from_camera`.
        recording_id: Rerun's recording id (default: a new one).

    Raises:
        MissingExtraError: rerun-sdk is not installed (``pip install 'posevox[view]'``).
        InputError: a file target without the ``.rrd`` suffix, or a folder.
    """
    rr = require("rerun")
    cfg = config or ViewConfig()
    stream = rr.RecordingStream(APP_ID, recording_id=recording_id)
    blueprint = _blueprint(rr, eye)
    text = None if target is None else os.fspath(target)
    if text is not None and text.startswith(("rerun://", "rerun+http://", "rerun+https://")):
        stream.connect_grpc(text, default_blueprint=blueprint)
        return Viewer(stream, cfg)
    if text is not None:
        path = Path(text)
        if path.suffix != RECORDING_SUFFIX or path.is_dir():
            raise InputError(f"{path}: a viewer recording is a {RECORDING_SUFFIX} file "
                             "(or give no file to serve the web viewer)")
        closer = contextlib.ExitStack()
        tmp = closer.enter_context(atomic_path(path))
        stream.save(tmp, default_blueprint=blueprint)
        return Viewer(stream, cfg, path=path, closer=closer)
    uri = stream.serve_grpc(grpc_port=cfg.grpc_port, default_blueprint=blueprint,
                            server_memory_limit=cfg.memory_limit)
    rr.serve_web_viewer(web_port=cfg.web_port, open_browser=cfg.open_browser, connect_to=uri)
    url = web_viewer_url(cfg.web_port, uri)
    return Viewer(stream, cfg, url=url)


def web_viewer_url(web_port: int, grpc_uri: str) -> str:
    """The address that opens the served web viewer on the stream of ``grpc_uri``."""
    from urllib.parse import quote

    return f"http://127.0.0.1:{web_port}/?url={quote(grpc_uri, safe='')}"
