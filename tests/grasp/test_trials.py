"""Grasp trials in the cell: the ring grasped through its hole, results kept as they go, the
command line with a trained run, and bad input refused in one line."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pybullet", reason="the grasp extra (pybullet) is not installed")
pytest.importorskip("coacd", reason="the grasp extra (coacd) is not installed")

from posevox.calibration.io import Calibration, save_calibration
from posevox.cli.main import main
from posevox.errors import InputError
from posevox.frames import invert
from posevox.grasp.decide import DECLINE_RULES, EXECUTE_RULES
from posevox.grasp.strategies import ANY, YawDependence, load_strategies
from posevox.grasp.trials import TrialsConfig, run_trials
from posevox.lab.collision import DecompositionConfig
from posevox.lab.physics import CellConfig
from posevox.lab.robot_cell import RobotCellConfig

FAST = DecompositionConfig(threshold=0.1, resolution=500, mcts_iterations=10, mcts_max_depth=1)


def _cell(ring: Path, cache: Path, **kw: object) -> CellConfig:
    return CellConfig(object=str(ring), decomposition=FAST, cache_dir=str(cache), **kw)  # type: ignore[arg-type]


def test_true_pose_grasps_lift_the_ring_and_attempts_are_kept(
    ring_mesh: Path, ring_strategies: Path, cache_dir: Path, tmp_path: Path
) -> None:
    S = load_strategies(ring_strategies)
    cfg = TrialsConfig(object=str(ring_mesh), attempts=2, pose_noise=(0.0, 0.0), control=False)
    out = tmp_path / "trials"
    s = run_trials(cfg, out, S, cell_cfg=_cell(ring_mesh, cache_dir), progress=False)
    assert s["attempts"] == 2 and s["successes"] == 2 and s["success_rate"] == 1.0
    rows = [json.loads(x) for x in (out / "attempts.jsonl").read_text().splitlines()]
    counted = [r for r in rows if not r.get("replaced")]
    assert len(counted) == 2 and all(r["estimate"]["lifted_m"] > 0.1 for r in counted)
    assert all(r["error"]["xy_cm"] == 0.0 for r in counted)
    # the grasp from a given pose is recorded as such; the hold ended once the ring was still
    assert all(r["estimate"]["rule"] == "given_pose" for r in counted)
    assert all(0.0 < r["estimate"]["held_s"] <= 2.0 for r in counted)
    assert s["cpu_s_per_attempt"] > 0 and s["rules"] == {"given_pose": {"attempts": 2,
                                                                         "successes": 2}}
    assert (out / "success_strip.png").stat().st_size > 1000
    assert json.loads((out / "summary.json").read_text())["successes"] == 2
    # a new run into the same folder is refused; resume adds only what is missing
    with pytest.raises(InputError, match="holds attempts already"):
        run_trials(cfg, out, S, cell_cfg=_cell(ring_mesh, cache_dir), progress=False)
    # a killed run: its last line half written
    with open(out / "attempts.jsonl", "a") as f:
        f.write('{"placement": 9, "tru')
    more = TrialsConfig(object=str(ring_mesh), attempts=2, pose_noise=(0.0, 0.0),
                        control=False)
    s2 = run_trials(more, out, S, cell_cfg=_cell(ring_mesh, cache_dir), mode="resume",
                    progress=False)
    assert s2["attempts"] == 2  # nothing redone


def test_a_grasp_far_off_misses_and_leaves_a_picture(
    ring_mesh: Path, ring_strategies: Path, cache_dir: Path, tmp_path: Path
) -> None:
    # 6 cm off: the fingers close beside the ring
    cfg = TrialsConfig(object=str(ring_mesh), attempts=1, pose_noise=(6.0, 0.0), control=True)
    s = run_trials(cfg, tmp_path / "t", load_strategies(ring_strategies),
                   cell_cfg=_cell(ring_mesh, cache_dir), progress=False)
    assert s["successes"] == 0 and s["control_success_rate"] == 1.0
    assert s["outcomes"] in ({"not_lifted": 1}, {"no_plan": 1})
    assert list((tmp_path / "t" / "failures").glob("attempt_*.png"))


def test_cli_trials_with_a_run_and_bad_input(
    ring_mesh: Path, ring_strategies: Path, cache_dir: Path, tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str],
) -> None:
    from posevox.lab.generate import GenerateConfig, generate_dataset
    from posevox.lab.lab import LabConfig
    from posevox.training import train

    monkeypatch.setenv("POSEVOX_CACHE", str(cache_dir))
    data = generate_dataset(GenerateConfig(lab=LabConfig(object=str(ring_mesh)), n=12, seed=3,
                                           split="paper"), tmp_path / "data", progress=False,
                            nthreads=1)
    run = train(data, tmp_path / "run", epochs=1, progress=False)
    calib = tmp_path / "calib.yaml"
    T_b2r = invert(RobotCellConfig().T_r2b)
    from posevox.lab.lab import Lab

    save_calibration(calib, Calibration(T_c2b=Lab(LabConfig(object=str(ring_mesh)),
                                                  nthreads=1).T_c2b, T_b2r=T_b2r))
    args = ["grasp-trials", str(run), "--object", str(ring_mesh), "--attempts", "1",
            "--strategies", str(ring_strategies), "--calib", str(calib), "--json",
            "--no-pictures", "--out", str(tmp_path / "g")]
    assert main(args) == 0
    s = json.loads(capsys.readouterr().out)
    for key in ("attempts", "successes", "success_rate", "declined", "replaced",
                "control_success_rate", "s_per_attempt"):
        assert key in s
    assert s["attempts"] == 1 and s["control_success_rate"] == 1.0
    # the cell is seen through the camera the run was trained with (its dataset's lab)
    assert Path(s["camera"]) == Path(data)
    row = json.loads((tmp_path / "g" / "attempts.jsonl").read_text().splitlines()[-1])
    assert "confidence" in row["estimate"]["prediction"]  # the run's estimate was used
    # the trust rule that decided is recorded with the attempt and counted
    assert row["estimate"]["rule"] in EXECUTE_RULES + DECLINE_RULES
    assert row["estimate"]["decision"]["rule"] == row["estimate"]["rule"]
    assert sum(v["attempts"] for v in s["rules"].values()) == 1

    def one_line(argv: list[str], needle: str) -> None:
        assert main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert needle in err and "\n" not in err, err

    base = ["grasp-trials", str(run), "--attempts", "1", "--out", str(tmp_path / "h")]
    one_line([*base, "--object", "teapot"], "unknown object 'teapot'")
    one_line([*base, "--object", "ladle"], "trained for")  # a run for another object
    no_robot = tmp_path / "camera_only.yaml"
    save_calibration(no_robot, Calibration(T_c2b=np.eye(4)))
    one_line([*base, "--object", str(ring_mesh), "--strategies", str(ring_strategies),
              "--calib", str(no_robot)], f"{no_robot}: no T_b2r")
    bad = tmp_path / "bad.yaml"
    bad.write_text("format: grasp-strategies/1\nobject: ring\nstrategies:\n- name: a\n"
                   "  T_g2o: [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,2]]\n"
                   "  T_pre2o: {xyz_m: [0, 0, 0.1]}\n")
    one_line([*base, "--object", str(ring_mesh), "--strategies", str(bad)], str(bad))
    # teach: calibration without T_b2r, then a strategy recorded from the controller's pose
    one_line(["teach", "--object", "mug", "--calib", str(no_robot), "--object-pose", "0.5",
              "0.25", "0", "--gripper-pose", *["0"] * 6, "--out", str(tmp_path / "m.yaml")],
             "no T_b2r")
    assert main(["teach", "--object", "mug", "--calib", str(calib), "--object-pose", "0.5",
                 "0.25", "90", "--gripper-pose", "0.3", "0.2", "0.1", "180", "0", "0",
                 "--name", "t", "--out", str(tmp_path / "m.yaml")]) == 0
    t = load_strategies(tmp_path / "m.yaml").strategies[0]
    assert t.name == "t" and np.isclose(np.linalg.norm(t.T_pre2o[:3, 3] - t.T_g2o[:3, 3]), 0.1)
    assert t.yaw == YawDependence()  # taught without a yaw dependence: it needs the yaw
    teach = ["teach", "--object", "mug", "--calib", str(calib), "--object-pose", "0.5", "0.25",
             "90", "--gripper-pose", "0.3", "0.2", "0.1", "180", "0", "0", "--out",
             str(tmp_path / "m.yaml")]
    assert main([*teach, "--name", "rim", "--yaw-symmetry", "any", "--yaw-axis", "0.01",
                 "-0.02"]) == 0
    rim = load_strategies(tmp_path / "m.yaml").strategies[1]
    assert rim.yaw == YawDependence(ANY, (0.01, -0.02)) and "any yaw" in capsys.readouterr().out
    one_line([*teach, "--name", "x", "--yaw-symmetry", "two"], "--yaw-symmetry 'two'")
    one_line([*teach, "--name", "x", "--yaw-tolerance", "400"], "tolerance_deg must be in")
