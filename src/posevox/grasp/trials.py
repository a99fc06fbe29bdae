"""Grasp trials in the simulated cell: the paper's Table II protocol.

For each attempt the unmarked object is placed at a random position with its handle in a random
direction and left to settle; the lab's camera sees it (:meth:`posevox.lab.Lab.capture` of the
unmarked object: the sensor model the run was trained on); the run estimates its pose from the
cloud with the calibrated ``T_c2b``; the grasp is planned with the calibrated ``T_b2r`` and the
taught strategies, and executed: intermediate pose, straight approach, close the hand, lift
15 cm, hold 2 s. Success: the object is more than 5 cm above the bench and still between the
fingers.

* A placement where no strategy has an IK solution at the object's **true** pose is placed again
  and not counted (``replaced``), as the paper re-placed the object when planning found none.
* Each estimate goes through the planner's trust rules (:func:`~posevox.grasp.decide.decide_grasp`):
  a confident one (``Prediction.ok``) may use every strategy; one whose position is trusted but
  whose yaw is not may use the strategies whose declared yaw symmetry or tolerance covers every
  yaw candidate; otherwise it is not executed: ``declined``, a failure. The rule that decided is
  recorded per attempt (``estimate.rule``) and counted in the summary (``rules``).
* An estimate for which no strategy has a solution (while the true pose had one) is a failure
  (``no_plan``): the estimate sent the plan where the robot cannot go.
* The control: the same placement, planned from the true pose (same calibration), so that
  perception failures and grasp failures are told apart.
* ``pose_noise=(cm, deg)`` replaces the estimate by the true pose moved ``cm`` in a random
  direction and turned ``deg`` in a random sense: the accuracy budget of a grasp.

Every placement is appended to ``attempts.jsonl`` as it ends (flushed and synced), and
``summary.json`` is rewritten after each: a killed run keeps its attempts and ``resume`` goes
on from the next placement (placement k draws from ``default_rng([seed, k])``).
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from posevox._io import atomic_write_json
from posevox.calibration.io import Calibration
from posevox.errors import ConfigError, InputError, RunError
from posevox.frames import angle_diff_deg, invert, yaw_deg_from_T
from posevox.grasp.decide import DecisionConfig, decide_grasp
from posevox.grasp.ik import RobotKinematics
from posevox.grasp.planning import GraspPlan, PlanConfig, plan_grasp_motion, upright_pose
from posevox.grasp.strategies import StrategySet, check_gripper, object_key
from posevox.robots import DEFAULT_ROBOT, load_robot

__all__ = ["PAPER_TABLE2", "TrialsConfig", "cell_camera_config", "cell_lab_config",
           "format_table2", "run_trials", "training_lab_config"]

# The paper's Table II (30 attempts each, real robot): successes.
PAPER_TABLE2 = {"detergent": 27, "watering_pot": 28, "ladle": 28}


@dataclass(frozen=True)
class TrialsConfig:
    """One object's grasp trials.

    Attributes:
        object: a built-in object or a mesh file (the lab's and the cell's object).
        robot: the robot that grasps: a packaged robot's name or a robot file
            (:func:`posevox.robots.load_robot`).
        attempts: counted attempts (re-placed placements do not count).
        seed: placement k draws from ``default_rng([seed, k])``.
        control: also grasp each placement from its true pose.
        pose_noise: (cm, deg) use the true pose with this error instead of the estimate.
        max_placements: give up after this many placements (0: 10 x attempts).
        lift_m, hold_s: the lift and how long the object is held (at most: see
            ``hold_still_s``).
        hold_still_s: the hold ends early once the object has been at rest in the hand (moved
            under 0.2 mm and 0.2 degrees against the tool frame) for a window this long: the
            arm is still, so the rest of the hold would change nothing; an object slipping or
            turning in the fingers is held the whole ``hold_s``. 0: always the whole hold.
        success_height_m: the object's height above its rest for a success.
        move_s, approach_s, grip_s, lift_s: durations of the motions (simulated seconds).
        pictures: save a picture of every failure and a strip of the first success.
        decision: how far an estimate is trusted (:class:`~posevox.grasp.decide.DecisionConfig`).
        check_turn: check each estimate's yaw against the run's reference cloud
            (``Estimator(check_turn=True)``): a flip the object's shape contradicts is not
            trusted.
    """

    object: str
    robot: str = DEFAULT_ROBOT
    attempts: int = 30
    seed: int = 0
    control: bool = True
    pose_noise: tuple[float, float] | None = None
    max_placements: int = 0
    lift_m: float = 0.15
    hold_s: float = 2.0
    hold_still_s: float = 0.25
    success_height_m: float = 0.05
    move_s: float = 1.0
    approach_s: float = 0.6
    grip_s: float = 0.5
    lift_s: float = 0.8
    pictures: bool = True
    decision: DecisionConfig = field(default_factory=DecisionConfig)
    check_turn: bool = True

    def __post_init__(self) -> None:
        if self.attempts < 1:
            raise ConfigError(f"attempts must be >= 1, got {self.attempts}")
        if self.pose_noise is not None and (len(self.pose_noise) != 2 or min(self.pose_noise) < 0
                                            or not all(map(math.isfinite, self.pose_noise))):
            raise ConfigError(f"pose_noise must be two numbers >= 0 (cm, deg): {self.pose_noise}")
        if not 0.0 < self.success_height_m < self.lift_m:
            raise ConfigError("success_height_m must be in (0, lift_m)")
        if min(self.move_s, self.approach_s, self.grip_s, self.lift_s) <= 0 or self.hold_s < 0:
            raise ConfigError("motion durations must be > 0 (hold_s >= 0)")
        if not 0.0 <= self.hold_still_s <= self.hold_s:
            raise ConfigError(f"hold_still_s must be in [0, hold_s], got {self.hold_still_s}")

    def to_json(self) -> dict[str, Any]:
        """The config as written to ``config.json``."""
        d = asdict(self)
        d["pose_noise"] = list(self.pose_noise) if self.pose_noise is not None else None
        return d


@dataclass
class _Arm:
    """What one grasp execution gave."""

    outcome: str  # success | declined | no_plan | not_lifted | dropped
    strategy: str = ""
    lifted_m: float = 0.0
    contacts: int = 0
    seconds: float = 0.0
    reason: str = ""
    frames: list[NDArray[np.uint8]] = field(default_factory=list)
    rule: str = ""  # the trust rule that decided (posevox.grasp.decide)
    held_s: float = 0.0  # simulated seconds of the hold (less than hold_s: at rest sooner)

    def to_json(self) -> dict[str, Any]:
        return {"outcome": self.outcome, "success": self.outcome == "success",
                "strategy": self.strategy, "rule": self.rule,
                "lifted_m": round(self.lifted_m, 4),
                "finger_contacts": self.contacts, "held_s": round(self.held_s, 3),
                "seconds": round(self.seconds, 3),
                "reason": self.reason}


def _execute(cell: Any, plan: GraspPlan, cfg: TrialsConfig, z_rest: float, snap: bool) -> _Arm:
    frames: list[NDArray[np.uint8]] = []

    def shot() -> None:
        if snap:
            frames.append(cell.snapshot())

    cell.reset_robot()
    shot()
    cell.move_to(plan.q_pre, cfg.move_s)
    shot()
    cell.follow(plan.approach, cfg.approach_s)
    shot()
    cell.grip(cfg.grip_s)
    shot()
    cell.follow(plan.lift, cfg.lift_s)
    after_lift = cell.object_pose()[2, 3] - z_rest
    shot()
    held = cell.hold(cfg.hold_s, still_window_s=cfg.hold_still_s)
    shot()
    lifted = float(cell.object_pose()[2, 3] - z_rest)
    contacts = int(cell.finger_contacts())
    if lifted > cfg.success_height_m and contacts > 0:
        outcome, why = "success", ""
    elif after_lift > cfg.success_height_m:
        outcome, why = "dropped", f"lifted {after_lift * 100:.1f} cm, then slipped out"
    else:
        outcome, why = "not_lifted", f"object {lifted * 100:.1f} cm above its rest"
    return _Arm(outcome, plan.label, lifted_m=lifted, contacts=contacts, reason=why,
                frames=frames, held_s=held)


def _noisy(T_true: NDArray[np.float64], noise: tuple[float, float],
           rng: np.random.Generator) -> tuple[float, float, float]:
    a = rng.uniform(0.0, 2 * np.pi)
    d = noise[0] / 100.0
    sign = 1.0 if rng.uniform() < 0.5 else -1.0
    return (float(T_true[0, 3] + d * np.cos(a)), float(T_true[1, 3] + d * np.sin(a)),
            float((yaw_deg_from_T(T_true) + sign * noise[1]) % 360.0))


def _project(T_c2b: NDArray[np.float64], intr: Any, P_b: NDArray[np.float64]) -> NDArray:
    P_c = (invert(T_c2b) @ np.c_[P_b, np.ones(len(P_b))].T).T[:, :3]
    return np.asarray(intr.project(P_c))


def _failure_picture(path: Path, rgb: NDArray[np.uint8] | None, lab: Any, footprint: NDArray,
                     truth: tuple[float, float, float], est: tuple[float, float, float] | None,
                     cell_view: NDArray[np.uint8], title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.4))
    ax = axes[0]
    if rgb is not None:
        # the camera image cropped round the object (it fills a small part of the frame)
        cu, cv = _project(lab.T_c2b, lab.intrinsics, np.array([[truth[0], truth[1], 0.08]]))[0]
        h, w = rgb.shape[:2]
        u0 = int(np.clip(cu - 110, 0, max(w - 220, 0))) if math.isfinite(cu) else 0
        v0 = int(np.clip(cv - 90, 0, max(h - 180, 0))) if math.isfinite(cv) else 0
        ax.imshow(rgb, extent=(-0.5, w - 0.5, h - 0.5, -0.5))
        ax.set_xlim(u0, min(u0 + 220, w))
        ax.set_ylim(min(v0 + 180, h), v0)
        for pose, colour, label in ((truth, "lime", "true pose"), (est, "red", "estimate")):
            if pose is None or not all(map(math.isfinite, pose)):
                continue
            x, y, yaw = pose
            c, s = math.cos(math.radians(yaw)), math.sin(math.radians(yaw))
            ring = np.c_[x + c * footprint[:, 0] - s * footprint[:, 1],
                         y + s * footprint[:, 0] + c * footprint[:, 1], np.full(len(footprint),
                                                                                 0.005)]
            ring = np.r_[ring, ring[:1]]
            uv = _project(lab.T_c2b, lab.intrinsics, ring)
            ax.plot(uv[:, 0], uv[:, 1], color=colour, lw=1.5, label=label)
            arrow = _project(lab.T_c2b, lab.intrinsics,
                             np.array([[x, y, 0.005], [x + 0.1 * c, y + 0.1 * s, 0.005]]))
            ax.annotate("", xy=arrow[1], xytext=arrow[0],
                        arrowprops={"arrowstyle": "->", "color": colour, "lw": 2})
        ax.legend(loc="lower right", fontsize=8)
    ax.set_title("camera view (handle direction = arrow)", fontsize=9)
    ax.axis("off")
    axes[1].imshow(cell_view)
    axes[1].set_title("the cell at the end of the attempt", fontsize=9)
    axes[1].axis("off")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    from posevox._io import atomic_path

    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=90)
    plt.close(fig)


def _save_strip(path: Path, frames: list[NDArray[np.uint8]]) -> None:
    import cv2

    from posevox._io import atomic_write_bytes

    labels = ["start", "intermediate pose", "grasp", "hand closed", "lifted", "held 2 s"]
    tiles = []
    for img, text in zip(frames, labels):
        tile = np.ascontiguousarray(img[:, :, ::-1])
        cv2.putText(tile, text, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1,
                    cv2.LINE_AA)
        tiles.append(tile)
    ok, buf = cv2.imencode(".png", np.concatenate(tiles, axis=1))
    if ok:
        atomic_write_bytes(path, buf.tobytes())


_ATTEMPT = ("place_s", "camera_s", "estimate_s", "plan_s", "execute_s")


def _summary(rows: list[dict[str, Any]], cfg: TrialsConfig, extra: dict[str, Any]) -> dict:
    counted = [r for r in rows if not r.get("replaced")]
    n = len(counted)
    succ = sum(r["estimate"]["success"] for r in counted)
    ctrl = [r["control"] for r in counted if r.get("control")]
    outcomes: dict[str, int] = {}
    rules: dict[str, dict[str, int]] = {}
    for r in counted:
        e = r["estimate"]
        outcomes[e["outcome"]] = outcomes.get(e["outcome"], 0) + 1
        # per rule that decided: how many attempts, and how many of them lifted the object
        by = rules.setdefault(e.get("rule") or "-", {"attempts": 0, "successes": 0})
        by["attempts"] += 1
        by["successes"] += int(e["success"])
    secs = [r["seconds"] for r in rows]
    e_xy = [r["error"]["xy_cm"] for r in counted if r.get("error")]
    e_yaw = [abs(r["error"]["yaw_deg"]) for r in counted if r.get("error")]
    return {
        "object": object_key(cfg.object),
        "attempts": n,
        "successes": int(succ),
        "success_rate": round(succ / n, 4) if n else None,
        "declined": outcomes.get("declined", 0),
        "replaced": sum(1 for r in rows if r.get("replaced")),
        "control_successes": int(sum(c["success"] for c in ctrl)) if ctrl else None,
        "control_success_rate": round(sum(c["success"] for c in ctrl) / len(ctrl), 4)
        if ctrl else None,
        # one grasp attempt as a user's robot makes it: place, see, estimate, plan, execute
        "s_per_attempt": round(float(np.mean([sum(r.get("timing", {}).get(k, 0.0) for k in _ATTEMPT)
                                              for r in counted])), 3) if n else None,
        # everything this command spent per counted attempt: re-placements, the true-pose
        # plan, the control grasp, the pictures
        "s_per_attempt_total": round(sum(secs) / n, 3) if n else None,
        # the CPU seconds of those stages (this process, all its threads): what the attempt
        # costs, whatever else the machine is running
        "cpu_s_per_attempt": round(float(np.mean([r["timing"]["cpu_s"] for r in counted
                                                  if "cpu_s" in r.get("timing", {})])), 3)
        if any("cpu_s" in r.get("timing", {}) for r in counted) else None,
        "timing_s": {k: round(float(np.mean([r["timing"][k] for r in counted
                                              if k in r.get("timing", {})])), 4)
                     for k in sorted({k for r in counted for k in r.get("timing", {})})},
        "outcomes": outcomes,
        "rules": rules,
        "control_outcomes": {k: sum(1 for c in ctrl if c["outcome"] == k)
                             for k in sorted({c["outcome"] for c in ctrl})},
        # estimates turned about 180 degrees, and those the estimator trusted (the worst
        # answer a grasp can get)
        "flips": sum(1 for r in counted if r.get("error") and abs(r["error"]["yaw_deg"]) > 90),
        "flips_trusted": sum(1 for r in counted if r.get("error")
                             and abs(r["error"]["yaw_deg"]) > 90
                             and r["estimate"].get("prediction", {}).get("ok")),
        "median_e_xy_cm": round(float(np.median(e_xy)), 3) if e_xy else None,
        "median_e_yaw_deg": round(float(np.median(e_yaw)), 3) if e_yaw else None,
        "pose_noise": list(cfg.pose_noise) if cfg.pose_noise else None,
        **extra,
    }


def format_table2(summaries: list[dict[str, Any]]) -> str:
    """Table II (and the control) as text, with the paper's row where it has one; ``by rule``
    counts the successes of the estimates executed on a rule other than ``confident``."""
    w = max([16, *(len(str(s["object"])) + 2 for s in summaries)])
    head = (f"{'object':<{w}}{'attempts':>9}{'successes':>10}{'rate':>8}{'declined':>9}"
            f"{'replaced':>9}{'control':>9}{'s/attempt':>10}{'cpu s':>7}   by rule   paper")
    lines = [head, "-" * len(head)]
    for s in summaries:
        paper = PAPER_TABLE2.get(s["object"])
        ptxt = f"{paper}/30 = {100 * paper / 30:.1f} %" if paper else "-"
        ctrl = f"{100 * s['control_success_rate']:.1f} %" if s.get("control_success_rate") \
            is not None else "-"
        rate = f"{100 * s['success_rate']:.1f} %" if s.get("success_rate") is not None else "-"
        other = ", ".join(f"{k} {v['successes']}/{v['attempts']}"
                          for k, v in (s.get("rules") or {}).items() if k != "confident") or "-"
        lines.append(f"{s['object']:<{w}}{s['attempts']:>9}{s['successes']:>10}{rate:>8}"
                     f"{s['declined']:>9}{s['replaced']:>9}{ctrl:>9}"
                     f"{s['s_per_attempt'] or 0:>10.2f}{s.get('cpu_s_per_attempt') or 0:>7.2f}"
                     f"   {other}   {ptxt}")
    return "\n".join(lines)


def _read_rows(path: Path) -> list[dict[str, Any]]:
    rows = []
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            break  # the line a killed run was writing
    return rows


def run_trials(
    cfg: TrialsConfig,
    out: str | os.PathLike[str],
    strategies: StrategySet,
    *,
    run_dir: str | os.PathLike[str] | None = None,
    calib: Calibration | None = None,
    calib_path: str = "calibration",
    cell_cfg: Any = None,
    lab_cfg: Any = None,
    mode: str = "new",
    progress: bool = True,
) -> dict[str, Any]:
    """Run one object's grasp trials; write ``out/attempts.jsonl``, ``summary.json``, pictures.

    Args:
        cfg: the trials.
        out: the folder to write (``mode``: "new" refuses a folder with attempts in it,
            "resume" goes on from its last placement, "overwrite" starts again).
        strategies: the object's strategies.
        run_dir: the trained run that estimates the pose (needed unless ``cfg.pose_noise``).
        calib: ``T_c2b`` and ``T_b2r`` (as ``posevox calibrate`` writes them); None = the
            cell's truth.
        calib_path: names the calibration in messages.
        cell_cfg: a :class:`posevox.lab.physics.CellConfig` (default: the object's and
            ``cfg.robot``'s, at the robot file's placement); its ``robot_model`` must be
            ``cfg.robot``.
        lab_cfg: the :class:`posevox.lab.LabConfig` whose camera sees the cell; default
            :func:`cell_lab_config` of the run: the camera, light and sensor the run was
            trained on (else the lab's default Kinect v2), the object unmarked.
        progress: print one line per attempt on stderr.

    Returns:
        The summary (also ``out/summary.json``): ``attempts``, ``successes``, ``success_rate``,
        ``declined``, ``replaced``, ``control_success_rate``, ``s_per_attempt``, outcomes.

    Raises:
        RunError: the run is missing or was trained for another object.
        InputError: the calibration has no ``T_b2r`` or no ``T_c2b``; ``out`` holds attempts and
            ``mode`` is "new"; the strategies were taught with another gripper than the
            robot's; a bad robot file.
    """
    from posevox.lab import Lab
    from posevox.lab.physics import CellConfig, RobotCell
    from posevox.lab.scene import footprint_xy

    if mode not in ("new", "resume", "overwrite"):
        raise ConfigError(f"mode must be new, resume or overwrite, got {mode!r}")
    if cell_cfg is not None and cell_cfg.robot_model != cfg.robot:
        raise ConfigError(f"the cell's robot {cell_cfg.robot_model!r} is not the trials' "
                          f"{cfg.robot!r}")
    robot = load_robot(cfg.robot)
    check_gripper(strategies, robot)
    root = Path(out)
    estimator = _estimator(cfg, run_dir)
    if calib is not None:
        if calib.T_b2r is None:
            raise InputError(f"{calib_path}: no T_b2r; run `posevox calibrate robot` first")
        if calib.T_c2b is None:
            raise InputError(f"{calib_path}: no T_c2b; run `posevox calibrate camera` first")
    rows = _start_rows(root, cfg, mode)
    atomic_write_json(root / "config.json", cfg.to_json())
    cell = RobotCell(cell_cfg or CellConfig(object=cfg.object, robot_model=cfg.robot), robot)
    T_b2r = calib.T_b2r if calib is not None and calib.T_b2r is not None else cell.T_b2r
    if lab_cfg is None:
        lab_cfg, camera_from = cell_lab_config(cfg.object, run_dir)
    else:
        camera_from = "given"
    lab = Lab(lab_cfg, seed=cfg.seed, nthreads=1)
    T_c2b = calib.T_c2b if calib is not None and calib.T_c2b is not None else lab.T_c2b
    kin = RobotKinematics(robot, T_b2r)
    trial = _Trial(cfg, root, strategies, estimator, cell, lab, T_b2r, T_c2b, kin,
                   PlanConfig(lift_m=cfg.lift_m), footprint_xy(lab.object_mesh),
                   cell.home, strip_saved=(root / "success_strip.png").exists())
    extra: dict[str, Any] = {
        "robot": robot.name, "robot_file": robot.source, "gripper": robot.tool_name,
        "strategies": strategies.names(), "strategy_file": strategies.source,
        "calibration": calib_path if calib is not None else "cell truth",
        "run": str(run_dir) if run_dir is not None else None,
        "camera": camera_from, "mass_kg": round(cell.mass_kg, 3)}
    extra["load_average_start"] = [round(v, 2) for v in os.getloadavg()]
    try:
        _attempts(trial, rows, extra, progress)
    finally:
        cell.close()
        kin.close()
    # the machine's load while the trials ran: timings on a shared machine need it
    extra["load_average_1_5_15"] = [round(v, 2) for v in os.getloadavg()]
    extra["cpu_count"] = os.cpu_count()
    summary = _summary(rows, cfg, extra)
    atomic_write_json(root / "summary.json", summary)
    return summary


def training_lab_config(run_dir: str | os.PathLike[str]) -> tuple[Any | None, str]:
    """The :class:`posevox.lab.LabConfig` the run's first training set was generated with, and
    that set's folder; (None, ``"lab default"``) where the run names none, it is gone, or the
    lab did not make it."""
    from posevox.lab.generate import generated_lab_config

    try:
        stats = json.loads((Path(run_dir) / "stats.json").read_text(encoding="utf-8"))
        sets = stats.get("datasets") or []
        root = Path(sets[0]["root"]) if sets and isinstance(sets[0], dict) else None
    except (OSError, json.JSONDecodeError, KeyError):
        return None, "lab default"
    if root is None or not (root / "dataset.json").exists():
        return None, "lab default"
    try:
        trained = generated_lab_config(root)
    except (InputError, ConfigError, ValueError):
        return None, "lab default"
    return (trained, str(root)) if trained is not None else (None, "lab default")


def cell_camera_config(trained: Any, obj: str) -> Any:
    """A training lab as the cell's camera: its camera, light, sensor and depth model, the
    object ``obj`` unmarked, without distractors or randomisation (the cell holds the object
    alone, on the nominal bench)."""
    from dataclasses import replace

    from posevox.lab.randomise import RandomisationConfig

    return replace(trained, object=obj, markers=False, n_distractors=0, distractors_near=0,
                   distractors_from=None, randomise=RandomisationConfig())


def cell_lab_config(obj: str, run_dir: str | os.PathLike[str] | None = None
                    ) -> tuple[Any, str]:
    """The lab whose camera sees the cell: :func:`cell_camera_config` of the run's
    :func:`training_lab_config`; the lab's default Kinect v2 (unmarked) where the run is not
    given or its data were not made by the lab.

    Returns:
        (:class:`posevox.lab.LabConfig`, where it came from: the dataset's folder or
        ``"lab default"``).
    """
    from posevox.lab import LabConfig

    trained, source = training_lab_config(run_dir) if run_dir is not None else (
        None, "lab default")
    if trained is None:
        return LabConfig(object=obj, markers=False), "lab default"
    return cell_camera_config(trained, obj), source


def _estimator(cfg: TrialsConfig, run_dir: str | os.PathLike[str] | None) -> Any:
    """The run's :class:`~posevox.runtime.Estimator` (None with ``cfg.pose_noise``).

    Raises:
        RunError: no run, or a run trained for another object.
    """
    if cfg.pose_noise is not None:
        return None
    if run_dir is None:
        raise RunError("grasp trials need a trained run (or pose_noise for the true pose)")
    from posevox.runtime import Estimator, InferenceConfig

    estimator = Estimator.load(Path(run_dir), InferenceConfig(check_turn=cfg.check_turn))
    trained = estimator.run.object
    names = trained if isinstance(trained, list) else [trained]
    if trained is not None and object_key(cfg.object) not in {object_key(str(n))
                                                              for n in names}:
        raise RunError(f"{run_dir}: trained for {trained!r}, not for "
                       f"{object_key(cfg.object)!r}")
    return estimator


def _start_rows(root: Path, cfg: TrialsConfig, mode: str) -> list[dict[str, Any]]:
    """The attempts already in ``root`` to go on from (``mode`` "resume"), else none, the
    folder made ready (``attempts.jsonl`` emptied, old failure pictures removed).

    Raises:
        InputError: ``root`` holds attempts and ``mode`` is "new", or other settings.
    """
    rows_path = root / "attempts.jsonl"
    rows: list[dict[str, Any]] = []
    if rows_path.exists() and mode == "new" and rows_path.stat().st_size > 0:
        raise InputError(f"{root}: holds attempts already; use --resume or --overwrite")
    if rows_path.exists() and mode == "resume":
        old = json.loads((root / "config.json").read_text()) if (root / "config.json").exists() \
            else None
        if old is not None and old != cfg.to_json():
            raise InputError(f"{root / 'config.json'}: other trials settings; use --overwrite")
        rows = _read_rows(rows_path)
    root.mkdir(parents=True, exist_ok=True)
    if mode == "overwrite" or not rows:
        rows = []
        rows_path.write_text("", encoding="utf-8")
        for old_png in (root / "failures").glob("*.png") if (root / "failures").exists() else []:
            old_png.unlink()
    return rows


@dataclass
class _Trial:
    """What every attempt of one object's trials uses."""

    cfg: TrialsConfig
    root: Path
    strategies: StrategySet
    estimator: Any  # None: the true pose with cfg.pose_noise
    cell: Any  # posevox.lab.physics.RobotCell
    lab: Any  # posevox.lab.Lab, the camera that sees the cell
    T_b2r: NDArray[np.float64]
    T_c2b: NDArray[np.float64]
    kin: RobotKinematics
    plan_cfg: PlanConfig
    footprint: NDArray[np.float64]
    home: NDArray[np.float64]
    strip_saved: bool


def _attempts(t: _Trial, rows: list[dict[str, Any]], extra: dict[str, Any], progress: bool
              ) -> None:
    """Placements from ``len(rows)`` on until ``cfg.attempts`` count, each appended to
    ``attempts.jsonl`` (synced) and to ``rows``, ``summary.json`` rewritten after each.

    Raises:
        InputError: ``cfg.max_placements`` were drawn and too few reachable.
    """
    cfg, strategies = t.cfg, t.strategies
    max_k = cfg.max_placements or 10 * cfg.attempts
    k = len(rows)
    with open(t.root / "attempts.jsonl", "a", encoding="utf-8") as log:
        while sum(not r.get("replaced") for r in rows) < cfg.attempts:
            if k >= max_k:
                raise InputError(
                    f"{object_key(cfg.object)}: {k} placements and only "
                    f"{sum(not r.get('replaced') for r in rows)} reachable; the strategies "
                    f"{strategies.names()} do not suit this robot")
            row, arm = _attempt(t, k)
            _append(log, row)
            rows.append(row)
            k += 1
            if arm is None:
                continue  # placed again: no strategy reaches the true pose
            summary = _summary(rows, cfg, extra)
            atomic_write_json(t.root / "summary.json", summary)
            if progress:
                c = row.get("control", {}).get("outcome", "-")
                print(f"[{object_key(cfg.object)}] attempt {summary['attempts']}/"
                      f"{cfg.attempts} (placement {k - 1}): {arm.outcome}, control {c}, "
                      f"{row['seconds']:.2f} s", file=sys.stderr, flush=True)


def _attempt(t: _Trial, k: int) -> tuple[dict[str, Any], _Arm | None]:
    """Placement k: its row, and the estimate arm's result (None: placed again, no strategy
    reaches the true pose)."""
    from posevox.lab.scene import sample_upright_pose

    cfg = t.cfg
    t0, c0 = time.perf_counter(), time.process_time()
    rng = np.random.default_rng([cfg.seed, k])
    r_place, r_cap, r_noise = rng.spawn(3)
    x, y, yaw = sample_upright_pose(t.footprint, r_place, 0.0)
    T_true = t.cell.place_object(upright_pose(x, y, yaw, t.lab.rest_z_m))
    truth = (float(T_true[0, 3]), float(T_true[1, 3]), yaw_deg_from_T(T_true))
    row: dict[str, Any] = {"placement": k, "truth": {
        "x_m": round(truth[0], 5), "y_m": round(truth[1], 5), "yaw_deg": round(truth[2], 3)}}
    tp, cp = time.perf_counter(), time.process_time()
    true_plan = plan_grasp_motion(t.strategies, T_true, t.T_b2r, t.kin, t.home, t.plan_cfg)
    timing = {"place_s": tp - t0, "plan_true_s": time.perf_counter() - tp}
    if true_plan.plan is None:
        row.update(replaced=True, reason=true_plan.reason,
                   seconds=round(time.perf_counter() - t0, 3))
        return row, None
    ta, ca = time.perf_counter(), time.process_time()
    arm, est, rgb, pred_json, decision = _estimate_arm(t, T_true, r_cap, r_noise, timing)
    arm.seconds = time.perf_counter() - ta
    # the CPU time of the same stages: on a shared machine the wall time is mostly waiting
    # for a core
    timing["cpu_s"] = (cp - c0) + (time.process_time() - ca)
    view = t.cell.snapshot() if cfg.pictures and arm.outcome != "success" else None
    row["estimate"] = {**arm.to_json(), "prediction": pred_json}
    if decision is not None:
        row["estimate"]["decision"] = decision.to_json()
    if est is not None and all(map(math.isfinite, est)):
        row["error"] = {
            "xy_cm": round(100 * math.hypot(est[0] - truth[0], est[1] - truth[1]), 3),
            "yaw_deg": round(float(angle_diff_deg(est[2], truth[2])), 3)}
    if arm.outcome == "success" and arm.frames and not t.strip_saved:
        _save_strip(t.root / "success_strip.png", arm.frames)
        t.strip_saved = True
    if view is not None and rgb is None:  # the true-pose path saw nothing yet
        rgb = t.lab.capture(T_true, r_cap).rgb
    if view is not None:
        _failure_picture(t.root / "failures" / f"attempt_{k:03d}.png", rgb, t.lab, t.footprint,
                         truth, est, view, f"{object_key(cfg.object)} placement {k}: "
                         f"{arm.outcome} ({arm.reason[:90]})")
    if cfg.control:
        row["control"] = _control_arm(t, k, true_plan.plan, T_true, truth, rgb, r_cap, timing)
    row["seconds"] = round(time.perf_counter() - t0, 3)
    row["timing"] = {k: round(v, 4) for k, v in timing.items()}
    return row, arm


def _estimate_arm(
    t: _Trial,
    T_true: NDArray[np.float64],
    r_cap: np.random.Generator,
    r_noise: np.random.Generator,
    timing: dict[str, float],
) -> tuple[_Arm, tuple[float, float, float] | None, NDArray[np.uint8] | None, dict[str, Any],
           Any]:
    """The grasp from the estimate (or the true pose moved by ``cfg.pose_noise``): its result,
    the estimate, the camera's image where it looked, the prediction and the planner's
    decision (None for a given pose); the stages' times added to ``timing``."""
    cfg, strategies = t.cfg, t.strategies
    ta = time.perf_counter()
    rgb = None
    est: tuple[float, float, float] | None
    pred_json: dict[str, Any] = {}
    arm: _Arm
    decision = None
    if cfg.pose_noise is not None:
        est = _noisy(T_true, cfg.pose_noise, r_noise)
        allowed, rules = strategies, dict.fromkeys(strategies.names(), "given_pose")
    else:
        assert t.estimator is not None
        sample = t.lab.capture(T_true, r_cap)
        rgb = sample.rgb
        tq = time.perf_counter()
        timing["camera_s"] = tq - ta
        pred = t.estimator.predict(sample.points_c(), t.T_c2b)
        timing["estimate_s"] = time.perf_counter() - tq
        pred_json = pred.to_json()
        est = (pred.x_m, pred.y_m, pred.yaw_deg)
        decision = decide_grasp(pred, strategies, cfg.decision)
        allowed, rules = decision.strategy_set(strategies), decision.rules
        if not decision.execute:
            arm = _Arm("declined", rule=decision.rule, reason=decision.reason)
    if decision is None or decision.execute:
        assert est is not None
        tq = time.perf_counter()
        res = plan_grasp_motion(allowed, upright_pose(*est), t.T_b2r, t.kin, t.home, t.plan_cfg)
        timing["plan_s"] = time.perf_counter() - tq
        if res.plan is None:
            arm = _Arm("no_plan", rule=decision.rule if decision else "given_pose",
                       reason=res.reason)
        else:
            tq = time.perf_counter()
            arm = _execute(t.cell, res.plan, cfg, float(T_true[2, 3]),
                           snap=cfg.pictures and not t.strip_saved)
            arm.rule = rules[res.plan.strategy]
            timing["execute_s"] = time.perf_counter() - tq
    return arm, est, rgb, pred_json, decision


def _control_arm(
    t: _Trial,
    k: int,
    plan: GraspPlan,
    T_true: NDArray[np.float64],
    truth: tuple[float, float, float],
    rgb: NDArray[np.uint8] | None,
    r_cap: np.random.Generator,
    timing: dict[str, float],
) -> dict[str, Any]:
    """The control: the same placement grasped with the plan from its true pose."""
    cfg = t.cfg
    tc = time.perf_counter()
    t.cell.place_object(T_true, settle_s=0.05)
    ctrl = _execute(t.cell, plan, cfg, float(T_true[2, 3]), snap=False)
    ctrl.rule = "true_pose"
    ctrl.seconds = time.perf_counter() - tc
    timing["control_s"] = ctrl.seconds
    if cfg.pictures and ctrl.outcome != "success":
        if rgb is None:
            rgb = t.lab.capture(T_true, r_cap).rgb
        _failure_picture(t.root / "failures" / f"control_{k:03d}.png", rgb, t.lab, t.footprint,
                         truth, None, t.cell.snapshot(),
                         f"{object_key(cfg.object)} placement {k}, true pose: "
                         f"{ctrl.outcome} ({ctrl.reason[:90]})")
    return ctrl.to_json()


def _append(log: Any, row: dict[str, Any]) -> None:
    log.write(json.dumps(row) + "\n")
    log.flush()
    os.fsync(log.fileno())
