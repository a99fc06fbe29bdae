"""``Estimator.load(RUN).predict(points_xyzrgb_c, T_c2b)``: a trained run as a cloud-to-pose
call."""

from __future__ import annotations

import math
import warnings
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import ArrayLike, NDArray

from posevox.errors import ConfigError, InputError, PoseVoxError, RunError
from posevox.frames import check_T
from posevox.geometry.reference import read_reference
from posevox.nets import Stage1Net, Stage2Net, yaw_modes
from posevox.runs import REFERENCE_FILE, RunFolder, TrainConfig
from posevox.runtime.config import InferenceConfig
from posevox.runtime.frame import Frame, FramePipeline, FrameRun
from posevox.runtime.level import LevelCorrection, level_frame, runtime_level
from posevox.runtime.pipeline import (
    ChainResult,
    Grids,
    run_nets,
    stage_timer,
    workspace_batch,
    workspace_cells,
)
from posevox.runtime.prediction import (
    NO_POINT_IN_WORKSPACE,
    Prediction,
    no_prediction,
)
from posevox.runtime.refine import RefineConfig, Refiner, RefineResult, TurnCheck
from posevox.runtime.verify import Evidence, ShapeTrust, Verifier, yaw_odds
from posevox.sensing.cloud import check_xyzrgb
from posevox.voxels import workspace_grid
from posevox.workspace import Workspace

__all__ = ["Estimator", "Prediction"]


def _shape_reason(p: float, threshold: float, ev: Evidence) -> str:
    """Why the shape does not vouch for a pose: its probability and what the frame said."""
    bits = [f"fit {ev.fit_mm:.1f} mm" if math.isfinite(ev.fit_mm) else "no fit",
            f"{100 * ev.see_through:.0f} % seen past" if math.isfinite(ev.see_through) else "",
            f"yaw margin {ev.yaw_margin_mm:+.1f} mm" if math.isfinite(ev.yaw_margin_mm) else "",
            f"colour margin {ev.colour_margin:+.2f}" if math.isfinite(ev.colour_margin) else "",
            f"yaw odds {ev.yaw_odds:+.1f}" if math.isfinite(ev.yaw_odds) else ""]
    return (f"the shape does not confirm it ({p:.2f} < {threshold:.2f}: "
            + ", ".join(b for b in bits if b) + ")")


def _refiner(run: RunFolder, cfg: RefineConfig) -> Refiner:
    """A :class:`Refiner` on the run's reference cloud, with the training camera for the normal
    check where a caller gives none."""
    sets = run.stats.get("datasets")
    cam = None
    if isinstance(sets, list) and sets and isinstance(sets[0], dict) and "T_c2b" in sets[0]:
        cam = np.asarray(sets[0]["T_c2b"], np.float64)[:3, 3]
    return Refiner(read_reference(run.reference_path), cfg, camera_b=cam)


def _origin_from_axis(res: ChainResult, axis_o_m: tuple[float, float]) -> ChainResult:
    """The nets of a run trained to find an axis answer where the axis stands: the origin is
    that minus the axis offset turned by the answered yaw (where stage 2 gave none, the axis
    is left as the position)."""
    a = np.radians(res.yaw_deg)
    ax, ay = axis_o_m
    off = np.stack([np.cos(a) * ax - np.sin(a) * ay, np.sin(a) * ax + np.cos(a) * ay], axis=1)
    xy = np.where(np.isfinite(off), res.xy_m - off, res.xy_m)
    return replace(res, xy_m=xy)


def _centre_offset(run: RunFolder, refiner: Refiner | None) -> tuple[float, float] | None:
    """The body centre of the run's object in its own frame: the axis a run trained to find
    an axis found (``TrainConfig.position``), else from its reference cloud (None where the
    run has none, or it cannot be read: the centre is extra, never in the way)."""
    if run.config.position == "axis" and run.config.axis_o_m is not None:
        return (float(run.config.axis_o_m[0]), float(run.config.axis_o_m[1]))
    if refiner is not None:
        return refiner.reference.centre_xy_o
    if not run.reference_path.exists():
        return None
    try:
        return read_reference(run.reference_path).centre_xy_o
    except PoseVoxError:
        return None


class Estimator(FrameRun):
    """A trained run (both stages) ready to predict; see :meth:`load`.

    Args:
        run: the run folder (config, stats).
        net1, net2: its two networks, in eval mode, on the same device (any engine:
            :class:`~posevox.nets.stage.Stage1Net`, :class:`~posevox.nets.stage.Stage2Net`).
        config: how it answers (:class:`~posevox.runtime.config.InferenceConfig`: the peaks,
            the refinement and its gates, the turn check, the re-levelling, the rule-out, the
            threshold, ...); its ``backend`` is :meth:`load`'s, the nets here are given.
        backend: what runs the nets, for the record (:attr:`backend`).

    Raises:
        RunError: ``config.refine`` on a run without ``reference.ply`` (trained before the
            refinement existed): the message names the command that adds one.
    """

    def __init__(
        self,
        run: RunFolder,
        net1: Stage1Net,
        net2: Stage2Net,
        config: InferenceConfig | None = None,
        *,
        backend: str = "torch",
    ) -> None:
        self.run = run
        self.net1 = net1
        self.net2 = net2
        self.device = net1.device
        self.backend = backend
        self.median_crop_points = float(run.stats.get("median_crop_points", 0.0))
        self._configure(InferenceConfig() if config is None else config)

    def _configure(self, cfg: InferenceConfig) -> None:
        """Everything the options decide: the threshold, the re-levelling, the refiner and the
        turn checker (the reference cloud read once for both)."""
        run = self.run
        self.inference = cfg
        self.threshold = run.threshold if cfg.min_confidence is None else float(cfg.min_confidence)
        # the run's re-levelling with the runtime's correctable range (issue 29)
        self.level = cfg.level_of(runtime_level(run.config.level))
        self.refiner: Refiner | None = None
        if cfg.refine:
            path = run.reference_path
            if not path.exists():
                info = run.stats.get("reference")
                why = info.get("why_not") if isinstance(info, dict) else None
                raise RunError(
                    f"{run.root}: no {REFERENCE_FILE}, so no refinement ("
                    + (f"training could not fuse one: {why}" if why else
                       "the run was trained before it existed; add one with: "
                       f"posevox reference {run.root}")
                    + ")"
                )
            self.refiner = _refiner(run, cfg.refinement)
        # the shape check of each answer's yaw: the refinement's reference, else its own where
        # the run has one (an older run has none: not checked)
        self.turn_checker: Refiner | None = None
        if cfg.check_turn:
            self.turn_checker = self.refiner if self.refiner is not None else (
                _refiner(run, cfg.refinement) if run.reference_path.exists() else None)
        self.centre_offset_o = _centre_offset(run, self.refiner)
        # a run that finds the axis of a body of revolution (TrainConfig.position): its yaw is
        # not seen, so it neither counts in the confidence nor is a reason to decline
        self.yaw_free = run.config.position == "axis"
        # the shape's say in the confidence: refined answers of a run that has a shape trust
        # (or, with ``verify``, the evidence alone, to fit one on; ``shape`` off: none)
        self.shape_trust: ShapeTrust | None = None
        if cfg.shape:
            # one an older posevox fitted on other features is set aside, said once: the
            # answers go on, on the networks' confidence alone, until posevox trust refits it
            try:
                self.shape_trust = ShapeTrust.from_stats(run.stats,
                                                         str(run.root / "stats.json"))
            except ConfigError as err:
                warnings.warn(f"{err}; until then its answers are trusted on the networks' "
                              "confidence alone", stacklevel=2)
        self.verifier: Verifier | None = None
        if self.refiner is not None and (self.shape_trust is not None or cfg.verify):
            self.verifier = Verifier(self.refiner.reference, refiner=self.refiner)
        # the shape's probability is put on the scale of the networks' confidence at the
        # threshold validation chose, whatever threshold decides (a user's, or one chosen on
        # real frames: posevox trust --real), so that a confidence means the same under both
        v = run.stats.get("confidence_threshold_validation")
        self.scale_threshold = float(v) if isinstance(v, (int, float)) else run.threshold
        # the frame's stages with this run alone (a kept bench fit, with level_reuse, is this
        # estimator's over the frames it is given)
        self.frames = FramePipeline([self])

    def with_options(self, **changes: Any) -> Estimator:
        """The same run and nets answering with other options (fields of
        :class:`~posevox.runtime.config.InferenceConfig`, e.g. ``refine=True``,
        ``level="off"``); the backend stays (another one is another :meth:`load`)."""
        cfg = replace(self.inference, **changes)
        if cfg.backend != self.inference.backend:
            raise ConfigError("with_options: the nets are loaded; load the run again for "
                              f"backend {cfg.backend!r}")
        return Estimator(self.run, self.net1, self.net2, cfg, backend=self.backend)

    @property
    def stage1_peaks(self) -> int:
        """Stage 1's candidates that stage 2 checks (``InferenceConfig.stage1_peaks``)."""
        return self.inference.stage1_peaks

    @property
    def keep_maps(self) -> bool:
        """Each prediction keeps what the stages looked at (``InferenceConfig.keep_maps``);
        a viewer may switch it on a loaded estimator (the answers are the same)."""
        return self.inference.keep_maps

    @keep_maps.setter
    def keep_maps(self, on: bool) -> None:
        self.inference = replace(self.inference, keep_maps=bool(on))

    @property
    def run_dir(self) -> Path:
        """The run folder."""
        return self.run.root

    @property
    def config(self) -> TrainConfig:
        """The run's resolved training config."""
        return self.run.config

    @property
    def stats(self) -> dict[str, Any]:
        """The run's ``stats.json``."""
        return self.run.stats

    @property
    def workspace(self) -> Workspace:
        """The run's workspace (base frame)."""
        return self.config.workspace

    @classmethod
    def load(
        cls,
        run_dir: str | Path,
        config: InferenceConfig | None = None,
        *,
        device: str | None = None,
        num_threads: int = 1,
    ) -> Estimator:
        """Load ``config.json``, ``stats.json`` and both stages' safetensors weights from a run
        (or an ensemble of runs), to answer as ``config`` says (default
        :class:`~posevox.runtime.config.InferenceConfig`); ``config.backend`` chooses what
        runs the nets (:func:`posevox.runtime.backends.load_nets`; :attr:`backend` says which
        ran).

        ``num_threads``: torch (and ONNX Runtime) CPU threads for prediction. One by default: a
        batch of one through these small nets gains little from a second thread, and loses
        badly (10x measured) when another process holds a core (measured on a shared
        2-core machine). ``device``: torch's (default: CUDA where there is one, else the CPU).

        Raises:
            RunError: the folder or a file is missing, unreadable, or the weights do not fit the
                config (the message names the file); ``refine`` on a run without a reference.
        """
        from posevox.runtime.backends import load_nets

        cfg = InferenceConfig() if config is None else config
        run = RunFolder.open(run_dir)
        torch.set_num_threads(num_threads)
        dev = (
            torch.device(device)
            if device
            else torch.device("cuda" if torch.cuda.is_available() else "cpu")
        )
        net1, net2, chosen = load_nets(run, dev, cfg.backend, num_threads)
        return cls(run, net1, net2, cfg, backend=chosen)

    def check_workspace(self, workspace: Workspace | None, where: str) -> None:
        """Raise :class:`RunError` if ``workspace`` (e.g. a dataset's) differs from the run's."""
        if workspace is not None and (
            not np.allclose(workspace.min_m, self.workspace.min_m, atol=1e-6)
            or not np.allclose(workspace.max_m, self.workspace.max_m, atol=1e-6)
        ):
            raise RunError(
                f"{where}: workspace {workspace.to_json()} differs from the run's "
                f"{self.workspace.to_json()} ({self.run_dir})"
            )

    def predict(self, points_xyzrgb_c: ArrayLike, T_c2b: ArrayLike) -> Prediction:
        """The pose of the object in one cloud.

        Args:
            points_xyzrgb_c: (N, 6) or (N, 3) (or organised (H, W, 6)) float array: x, y, z in
                metres in the camera frame, r, g, b in [0, 1]; NaN xyz = no return.
            T_c2b: (4, 4) camera pose in the base frame (metres).

        Returns:
            A :class:`Prediction` in the base frame of ``T_c2b`` (with each stage's time in
            ``ms`` and the frame's re-levelling in ``level``), through the frame's stages of
            :class:`~posevox.runtime.frame.FramePipeline` (those of every command); no point
            in the workspace (or all NaN) gives NaN values with confidence 0 and a reason.

        Raises:
            CloudError: the array has the wrong shape or is not numeric.
            InputError: ``T_c2b`` is not a rigid 4x4 transform.
        """
        P = check_xyzrgb(np.asarray(points_xyzrgb_c), "cloud")
        T = check_T(T_c2b, "T_c2b")
        return self.frames.predict(P, T)[0]

    @property
    def level_key(self) -> tuple[Any, ...]:
        """What re-levelling depends on (workspace, options): runs with the same key can share
        one :meth:`level_frame` per frame."""
        ws = self.workspace
        return (tuple(ws.min_m), tuple(ws.max_m), self.level)

    def level_frame(
        self, points_b: NDArray[np.float32], *, times_ms: dict[str, float] | None = None
    ) -> tuple[NDArray[np.float32], LevelCorrection]:
        """Stage ``level``: :func:`posevox.runtime.level.level_frame` with this run's workspace
        and options, on a base-frame cloud cut to :func:`posevox.runtime.level.level_box`
        (what :meth:`predict` does between ``to_base`` and ``workspace_voxels``)."""
        with stage_timer(times_ms, "level"):
            return level_frame(points_b, self.workspace, self.level)

    @property
    def grid_key(self) -> tuple[Any, ...]:
        """What the stage-1 grid depends on (workspace, cells, count mode): runs with the same
        key can share one workspace grid per frame."""
        v = self.config.voxel
        ws = self.workspace
        return (tuple(ws.min_m), tuple(ws.max_m), tuple(v.workspace_shape_xyz), v.count_mode)

    def workspace_voxels(
        self,
        points_b: list[NDArray[np.float32]],
        *,
        times_ms: dict[str, float] | None = None,
    ) -> tuple[NDArray[np.float32], NDArray[np.int64]]:
        """Stage ``workspace_voxels``: B base-frame clouds to this run's (B, 4, nz, ny, nx)
        stage-1 grids and the (B,) number of points in each."""
        v = self.config.voxel
        spec = workspace_grid(self.workspace, v.workspace_shape_xyz)
        with stage_timer(times_ms, "workspace_voxels"):
            return workspace_batch(points_b, spec, v.count_mode)

    @property
    def takes_cells(self) -> bool:
        """Both nets read grids as their occupied cells (the fast nets' inference forms) and
        :attr:`cells` is on: :meth:`workspace_input` gives cells, and the dense grids are never
        made."""
        return self.inference.cells and self.net1.takes_cells and self.net2.takes_cells

    def workspace_input(
        self,
        points_b: list[NDArray[np.float32]],
        *,
        times_ms: dict[str, float] | None = None,
    ) -> tuple[Grids, NDArray[np.int64]]:
        """Stage ``workspace_voxels`` as the nets read it: the grids' occupied cells
        (:func:`~posevox.runtime.pipeline.workspace_cells`) where :attr:`takes_cells`, else
        :meth:`workspace_voxels`; and the (B,) number of points in each."""
        if not self.takes_cells:
            return self.workspace_voxels(points_b, times_ms=times_ms)
        v = self.config.voxel
        spec = workspace_grid(self.workspace, v.workspace_shape_xyz)
        with stage_timer(times_ms, "workspace_voxels"):
            return workspace_cells(points_b, spec, v.count_mode)

    def predict_base(
        self,
        points_b: list[NDArray[np.float32]],
        *,
        times_ms: dict[str, float] | None = None,
        camera_b: ArrayLike | None = None,
    ) -> list[Prediction]:
        """Predictions for B base-frame (N_i, 6) clouds (batched); points outside the workspace
        are ignored.

        ``times_ms``: the stages' times are added to it (for a batch: the batch's); each
        prediction's ``ms`` holds a copy. ``camera_b``: (3,) the camera's position in the base
        frame, for the refinement (default: the training camera's).
        """
        times = {} if times_ms is None else times_ms
        grid, n_ws = self.workspace_input(points_b, times_ms=times)
        return self.predict_grid(grid, n_ws, points_b, times_ms=times, camera_b=camera_b)

    def predict_grid(
        self,
        grid: Grids,
        n_ws: NDArray[np.int64],
        points_b: list[NDArray[np.float32]],
        *,
        times_ms: dict[str, float] | None = None,
        camera_b: ArrayLike | None = None,
        frames: list[Frame] | None = None,
    ) -> list[Prediction]:
        """Stages 1 and 2 on workspace grids already made (:meth:`workspace_voxels`, or another
        run's with the same :attr:`grid_key`): what several runs on one frame share.

        Args:
            grid: (B, 4, nz, ny, nx) stage-1 grids, or B grids of occupied cells
                (:meth:`workspace_input`; :data:`~posevox.runtime.pipeline.Grids`).
            n_ws: (B,) the points in each grid (fewer than ``min_points``: no prediction).
            points_b: the B base-frame clouds, for the crops.
            times_ms, camera_b: as :meth:`predict_base`.
            frames: each cloud's whole frame (:data:`~posevox.runtime.frame.Frame`), for the
                evidence's rays (None: ``points_b``, without the bench).
        """
        if len(points_b) != len(grid) or len(n_ws) != len(grid):
            raise InputError(
                f"predict_grid: {len(grid)} grids, {len(n_ws)} counts, {len(points_b)} clouds"
            )
        out: list[Prediction | None] = [None] * len(points_b)
        todo = []
        min_points = self.config.min_points
        for i, n in enumerate(int(k) for k in n_ws):
            if n < min_points:
                reason = (
                    NO_POINT_IN_WORKSPACE
                    if n == 0
                    else f"only {n} points in the workspace (< {min_points})"
                )
                out[i] = no_prediction(reason, n, self.threshold)
            else:
                todo.append(i)
        times = {} if times_ms is None else times_ms
        if todo:
            cfg = self.config
            assert cfg.voxel.crop_box_m is not None
            sub: Grids = grid
            if len(todo) != len(grid):
                sub = grid[todo] if isinstance(grid, np.ndarray) else [grid[i] for i in todo]
            res = run_nets(
                self.net1,
                self.net2,
                sub,
                n_ws[todo],
                [points_b[i] for i in todo],
                workspace=cfg.workspace,
                crop_box_m=cfg.voxel.crop_box_m,
                crop_shape_xyz=cfg.voxel.crop_shape_xyz,
                count_mode=cfg.voxel.count_mode,
                refine_passes=cfg.refine_passes,
                device=self.device,
                times_ms=times,
                peaks=self.stage1_peaks,
                keep_maps=self.keep_maps,
                cells=self.takes_cells,
                rule_out_below=self.threshold if self.inference.rule_out else None,
            )
            if cfg.position == "axis" and cfg.axis_o_m is not None:
                res = _origin_from_axis(res, cfg.axis_o_m)
            refs: list[RefineResult | None] = [None] * len(todo)
            if self.refiner is not None:
                with stage_timer(times, "refine"):
                    for j, i in enumerate(todo):
                        if res.ruled_out is not None and res.ruled_out[j]:
                            continue
                        refs[j] = self.refiner.refine(
                            points_b[i],
                            float(res.xy_m[j, 0]),
                            float(res.xy_m[j, 1]),
                            float(res.yaw_deg[j]),
                            camera_b,
                        )
            turns = self._check_turns(res, todo, refs, points_b, camera_b, times)
            evs = self._evidence(res, todo, refs, points_b, camera_b, times,
                                 None if frames is None else [frames[i] for i in todo], turns)
            for j, i in enumerate(todo):
                out[i] = self._prediction(res, j, int(n_ws[i]), dict(times), refs[j], turns[j],
                                          evs[j])
        for p in out:
            if p is not None and not p.ms:
                p.ms.update(times)
        return [p for p in out if p is not None]

    def _check_turns(self, res: ChainResult, todo: list[int], refs: list[RefineResult | None],
                     points_b: Any, camera_b: Any, times: dict[str, float]
                     ) -> list[TurnCheck | str | None]:
        """Each answer's shape check (:attr:`check_turn`): a :class:`TurnCheck`, a note why it
        was not checked, or None without the check."""
        if self.turn_checker is None and not self.inference.check_turn:
            return [None] * len(todo)
        if self.turn_checker is None or self.centre_offset_o is None:
            return ["not checked: the run has no reference cloud "
                    f"(posevox reference {self.run.root} adds one)"] * len(todo)
        out: list[TurnCheck | str | None] = [None] * len(todo)
        with stage_timer(times, "turn_check"):
            for j, i in enumerate(todo):
                ref = refs[j]
                x, y, yaw = (ref.x_m, ref.y_m, ref.yaw_deg) if ref is not None else (
                    float(res.xy_m[j, 0]), float(res.xy_m[j, 1]), float(res.yaw_deg[j]))
                if not math.isfinite(yaw) or (res.ruled_out is not None and res.ruled_out[j]):
                    continue
                out[j] = self.turn_checker.check_turned(points_b[i], x, y, yaw,
                                                        self.centre_offset_o, camera_b)
        return out

    def _evidence(self, res: ChainResult, todo: list[int], refs: list[RefineResult | None],
                  points_b: Any, camera_b: Any, times: dict[str, float],
                  frames: list[Frame] | None = None,
                  turns: list[TurnCheck | str | None] | None = None) -> list[Evidence | None]:
        """Each refined answer's evidence (:attr:`verifier`), None elsewhere: not measured
        where the networks alone already trust the answer (the confidence is the larger of
        the two parts, so the shape cannot change that decision; about 8 ms a real frame
        saved), unless ``InferenceConfig.verify`` asks for it everywhere."""
        out: list[Evidence | None] = [None] * len(todo)
        if self.verifier is None:
            return out
        cam = camera_b if camera_b is not None else self.verifier.refiner.camera_b
        with stage_timer(times, "verify"):
            for j, i in enumerate(todo):
                ref = refs[j]
                if ref is None or not math.isfinite(ref.yaw_deg):
                    continue
                turn = None if turns is None else turns[j]
                if not self.inference.verify and \
                        self._nets_confidence(res, j, turn)[3] >= self.threshold:
                    continue
                ev = self.verifier.evidence(points_b[i], ref.x_m, ref.y_m, ref.yaw_deg, cam,
                                            frame=None if frames is None else frames[j])
                if res.yaw_probs is not None:
                    ev = replace(ev, yaw_odds=yaw_odds(res.yaw_probs[j], ref.yaw_deg))
                out[j] = ev
        return out

    def _ruled_out(self, res: ChainResult, j: int, n_points: int, ms: dict[str, float]
                   ) -> Prediction:
        """The answer of a cloud stage 1 ruled out (:attr:`rule_out`): its highest peak, no
        yaw, confidence 0 and why."""
        reason = (f"stage 1 rules the object out: its peaks hold {float(res.conf1[j]):.2f} "
                  f"at most (< {self.threshold:.2f}), so no answer here can be trusted; "
                  "stage 2 not run")
        return Prediction(float(res.xy_m[j, 0]), float(res.xy_m[j, 1]), math.nan, 0.0, reason,
                          n_points, self.threshold, (), ms, maps=None if res.maps is None
                          else res.maps[j])

    @staticmethod
    def _yaw_reason(res: ChainResult, j: int, c2: float) -> str:
        peak = res.yaw_peak_mass
        rival = res.yaw_rival_mass
        # a second mode: a rival window holding at least a third of the peak's mass
        if (
            peak is not None
            and rival is not None
            and res.yaw_rival_offset_deg is not None
            and rival[j] >= max(0.05, peak[j] / 3.0)
        ):
            off = float(res.yaw_rival_offset_deg[j])
            return (
                f"yaw ambiguous: a second mode at {off:+.0f} deg (mass {rival[j]:.2f} against "
                f"{peak[j]:.2f} at the peak; yaw confidence {c2:.2f})"
            )
        return f"yaw ambiguous, spread over sectors (yaw confidence {c2:.2f})"

    def _nets_confidence(self, res: ChainResult, j: int, turn: TurnCheck | str | None = None
                         ) -> tuple[float, float, float, float]:
        """The networks' part of answer ``j``'s confidence: (position, yaw, crop, their
        product; a turn check that contradicts the yaw zeroes the yaw's)."""
        c1 = float(res.conf1[j])
        c2 = float(res.conf2[j])
        if isinstance(turn, TurnCheck) and turn.turned_fits_better:
            c2 = 0.0  # the shape contradicts the yaw: however sure the network is
        ref = 0.25 * self.median_crop_points
        c3 = 1.0 if ref <= 0 else min(1.0, int(res.n_crop[j]) / ref)
        # a body of revolution's yaw is not seen: its answer is the axis, trusted on its own
        nets = float(np.clip(c1 * (1.0 if self.yaw_free else c2) * c3, 0.0, 1.0))
        return c1, c2, c3, nets

    def _prediction(
        self,
        res: ChainResult,
        j: int,
        n_points: int,
        ms: dict[str, float],
        refined: RefineResult | None = None,
        turn: TurnCheck | str | None = None,
        ev: Evidence | None = None,
    ) -> Prediction:
        if res.ruled_out is not None and res.ruled_out[j]:
            return self._ruled_out(res, j, n_points, ms)
        c1, c2, c3, nets = self._nets_confidence(res, j, turn)
        turned = isinstance(turn, TurnCheck) and turn.turned_fits_better
        n_crop = int(res.n_crop[j])
        shape = math.nan
        conf = nets
        if ev is not None and self.shape_trust is not None and not turned:
            shape = self.shape_trust.probability(ev)
            conf = max(nets, self.shape_trust.on_scale_of(shape, self.scale_threshold))
        decided = "" if conf < self.threshold else ("nets" if nets >= self.threshold else "shape")
        reason = ""
        if conf < self.threshold:
            parts = []
            if c3 < 0.9:
                parts.append(
                    f"few points in the crop ({n_crop}, training median "
                    f"{self.median_crop_points:.0f}): object hidden or absent?"
                )
            a1 = None if res.absent1 is None else float(res.absent1[j])
            if a1 is not None and a1 >= 0.5:
                parts.append(f"object not found: stage 1's 'not here' answer holds {a1:.2f}")
            elif c1 < 0.7:
                parts.append(f"no clear position peak (translation confidence {c1:.2f})")
            if turned:
                assert isinstance(turn, TurnCheck)
                parts.append(f"yaw contradicted by the shape: the {turn.note}")
            elif c2 < 0.7 and not self.yaw_free:
                parts.append(self._yaw_reason(res, j, c2))
            if ev is not None and self.shape_trust is not None and not turned:
                parts.append(_shape_reason(shape, self.shape_trust.threshold, ev))
            reason = "; ".join(parts) or f"low confidence {conf:.2f}"
        x, y, yaw = float(res.xy_m[j, 0]), float(res.xy_m[j, 1]), float(res.yaw_deg[j])
        if refined is not None:
            x, y, yaw = refined.x_m, refined.y_m, refined.yaw_deg
        candidates: tuple[tuple[float, float], ...] = ()
        if res.yaw_probs is not None:
            offs = None if res.yaw_offsets is None else res.yaw_offsets[j]
            modes = yaw_modes(res.yaw_probs[j], offs)
            # the first mode is the answer: report the decoded (or refined) yaw exactly
            candidates = ((yaw, modes[0][1]), *modes[1:])
            if turned:
                assert isinstance(turn, TurnCheck)
                candidates = (*candidates, (turn.turned_yaw_deg, modes[0][1]))
        return Prediction(
            x,
            y,
            yaw,
            conf,
            reason,
            n_points,
            self.threshold,
            candidates,
            ms,
            refined.refined if refined is not None else False,
            refined.note if refined is not None else "",
            position_confidence=float(np.clip(c1 * c3, 0.0, 1.0)),
            yaw_confidence=float(np.clip(c2, 0.0, 1.0)),
            maps=None if res.maps is None else res.maps[j],
            centre_offset_o=self.centre_offset_o,
            turn_note="" if turn is None else turn if isinstance(turn, str) else turn.note,
            yaw_probs=() if res.yaw_probs is None else tuple(float(v) for v in res.yaw_probs[j]),
            nets_confidence=nets,
            shape_confidence=shape,
            decided_by=decided,
            evidence=ev,
            yaw_free=self.yaw_free,
        )
