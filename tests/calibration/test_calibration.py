"""Camera-to-base and base-to-robot calibration on the simulated lab; the calibration file."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from posevox.calibration import (
    Calibration,
    T_from_extrinsics,
    calibrate_base_to_robot,
    calibrate_camera_from_folder,
    calibrate_camera_to_base,
    find_central_corner,
    load_calibration,
    load_T_c2b,
    read_points_csv,
    save_calibration,
)
from posevox.cli.main import main
from posevox.errors import CalibrationError, InputError
from posevox.frames import invert, transform_error
from posevox.lab import Lab, LabConfig
from posevox.lab.chessboard import ChessboardConfig, simulate_chessboard_session
from posevox.lab.robot_cell import RobotCellConfig, simulate_robot_session


def _errors(T_est: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    t_m, r_deg = transform_error(T_est, T_true)
    return t_m * 1000, r_deg


@pytest.fixture(scope="module")
def board_session(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict, Lab]:
    lab = Lab(LabConfig(object="mug"))
    root = tmp_path_factory.mktemp("board")
    truth = simulate_chessboard_session(
        lab, ChessboardConfig(n_placements=16, n_bad_centroids=2), root, np.random.default_rng(3)
    )
    return root, truth, lab


def test_camera_calibration_recovers_T_c2b(board_session: tuple[Path, dict, Lab]) -> None:
    root, truth, lab = board_session
    res = calibrate_camera_from_folder(root, root / "centroids.csv", lab.intrinsics, (7, 5))
    e_mm, e_deg = _errors(res.T_c2b, np.array(truth["T_c2b"]))
    assert e_mm < 2.0 and e_deg < 0.2, (e_mm, e_deg)
    bad = {i["image"] for i in truth["images"] if i["bad_centroid"]}
    assert len(bad) == 2
    flagged = {n for n, ok in zip(res.names, res.inliers) if not ok}
    assert flagged == bad
    for name in bad:
        assert any(name in w and "outlier" in w for w in res.warnings)
    assert res.residuals_px[res.inliers].max() < 0.5


def test_central_corner_is_where_the_board_centre_projects(
    board_session: tuple[Path, dict, Lab],
) -> None:
    import cv2

    root, truth, lab = board_session
    K = lab.intrinsics.K
    T_b2c = invert(np.array(truth["T_c2b"]))
    for item in truth["images"][:4]:
        img = cv2.imread(str(root / item["image"]), cv2.IMREAD_GRAYSCALE)
        assert img is not None
        uv = find_central_corner(img, (7, 5))
        assert uv is not None
        p = T_b2c[:3, :3] @ np.array(item["corner_b"]) + T_b2c[:3, 3]
        expect = (K @ (p / p[2]))[:2]
        assert np.linalg.norm(uv - expect) < 0.3


def test_blank_image_has_no_corner() -> None:
    assert find_central_corner(np.full((60, 80), 200, np.uint8), (7, 5)) is None
    with pytest.raises(InputError, match="odd"):
        find_central_corner(np.zeros((60, 80), np.uint8), (6, 5))


def test_too_few_detections_is_named(tmp_path: Path, board_session: tuple[Path, dict, Lab]) -> None:
    root, _, lab = board_session
    lines = (root / "centroids.csv").read_text().splitlines()
    (tmp_path / "c.csv").write_text("\n".join(lines[:5]) + "\n")  # 4 placements
    with pytest.raises(CalibrationError, match=r"found in 4 of 4 images; expected at least 6"):
        calibrate_camera_from_folder(root, tmp_path / "c.csv", lab.intrinsics, (7, 5))
    (tmp_path / "d.csv").write_text("\n".join(lines[:7]) + "\n")
    with pytest.raises(CalibrationError, match="found in 0 of 6"):  # wrong pattern size
        calibrate_camera_from_folder(root, tmp_path / "d.csv", lab.intrinsics, (9, 5))


def test_centroid_csv_errors(tmp_path: Path, board_session: tuple[Path, dict, Lab]) -> None:
    root, _, lab = board_session
    (tmp_path / "a.csv").write_text("image,x,y\n000.png,1,2\n")
    with pytest.raises(InputError, match=r"a\.csv: line 1: missing column\(s\) z"):
        calibrate_camera_from_folder(root, tmp_path / "a.csv", lab.intrinsics, (7, 5))
    (tmp_path / "b.csv").write_text("image,x,y,z\n000.png,1,2,zz\n")
    with pytest.raises(InputError, match=r"b\.csv: line 2: x, y, z must be numbers"):
        calibrate_camera_from_folder(root, tmp_path / "b.csv", lab.intrinsics, (7, 5))
    (tmp_path / "c.csv").write_text("image,x,y,z\nnope.png,1,2,3\n")
    with pytest.raises(InputError, match=r"image 'nope\.png' is not in"):
        calibrate_camera_from_folder(root, tmp_path / "c.csv", lab.intrinsics, (7, 5))


def test_pnp_refuses_degenerate_pairs() -> None:
    from posevox.sensing.camera import KINECT_V2_DEPTH

    line_b = np.stack([np.linspace(0, 1, 8), np.zeros(8), np.zeros(8)], axis=1)
    with pytest.raises(CalibrationError, match="lie on a line"):
        calibrate_camera_to_base(np.zeros((8, 2)), line_b, KINECT_V2_DEPTH)
    with pytest.raises(CalibrationError, match="5 chessboard detections"):
        calibrate_camera_to_base(np.zeros((5, 2)), np.zeros((5, 3)), KINECT_V2_DEPTH)


def test_calibration_file_round_trip_and_hand_written(tmp_path: Path) -> None:
    from posevox.sensing.camera import KINECT_V2_DEPTH

    T = T_from_extrinsics(0.5, -0.4, 0.7, -135, 0, 0)
    c = Calibration(
        T_c2b=T,
        intrinsics=KINECT_V2_DEPTH,
        T_b2r=invert(T),
        residuals={"camera_px": np.array([0.1, 0.2])},
        date="2024-05-01T10:00:00Z",
    )
    save_calibration(tmp_path / "c.yaml", c)
    back = load_calibration(tmp_path / "c.yaml")
    assert back.T_b2r is not None
    np.testing.assert_array_equal(back.T_c2b, T)
    np.testing.assert_allclose(back.T_b2r, invert(T))
    assert back.intrinsics == KINECT_V2_DEPTH and back.residuals["camera_px"] == [0.1, 0.2]
    # By hand: only T_c2b, as YAML and as JSON.
    (tmp_path / "h.yaml").write_text("T_c2b:\n" + "".join(f"  - {list(r)}\n" for r in T.tolist()))
    np.testing.assert_allclose(load_T_c2b(tmp_path / "h.yaml"), T)
    (tmp_path / "h.json").write_text(json.dumps({"T_c2b": T.tolist()}))
    np.testing.assert_allclose(load_T_c2b(tmp_path / "h.json"), T)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("intrinsics: {width: 1}\n", "no T_c2b"),
        ("T_c2b: [[1, 0], [0, 1]]\n", "expected a 4x4 matrix"),
        ("T_c2b: [[2,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]\n", "not a rotation"),
        ("T_c2b: [1, 2\n", "not valid YAML"),
        ("- 1\n- 2\n", "expected a mapping"),
    ],
)
def test_bad_calibration_files(tmp_path: Path, text: str, match: str) -> None:
    (tmp_path / "bad.yaml").write_text(text)
    with pytest.raises(InputError, match=rf"bad\.yaml: .*{match}"):
        load_calibration(tmp_path / "bad.yaml")


# -- base to robot --------------------------------------------------------------------------------


def test_icp_from_rough_parameters_recovers_T_b2r(tmp_path: Path) -> None:
    truth = simulate_robot_session(RobotCellConfig(), tmp_path, np.random.default_rng(5))
    Pr, Pb = (
        read_points_csv(tmp_path / "robot_points.csv"),
        read_points_csv(tmp_path / "mocap_points.csv"),
    )
    assert len(Pb) == len(Pr) - 1  # shuffled, one missed: no correspondences
    rough = invert(T_from_extrinsics(0.50, 0.67, 0.0, 1.0, -1.0, -90.0))  # 3 cm, 2 deg off
    res = calibrate_base_to_robot(Pr, Pb, T_init=rough)
    e_mm, _ = _errors(res.T_b2r, np.array(truth["T_b2r"]))
    assert e_mm < 1.0
    assert res.residuals_m.shape == (len(Pb),) and res.residuals_m.max() < 0.002


def test_paired_points_use_the_closed_form_start(tmp_path: Path) -> None:
    truth = simulate_robot_session(
        RobotCellConfig(shuffle=False, n_missed=0), tmp_path, np.random.default_rng(6)
    )
    res = calibrate_base_to_robot(
        read_points_csv(tmp_path / "robot_points.csv"),
        read_points_csv(tmp_path / "mocap_points.csv"),
    )
    assert _errors(res.T_b2r, np.array(truth["T_b2r"]))[0] < 1.0
    np.testing.assert_array_equal(res.matches, np.arange(len(res.matches)))


def test_degenerate_or_misaligned_robot_points() -> None:
    line = np.stack([np.linspace(0, 0.5, 6), np.zeros(6), np.zeros(6)], axis=1)
    with pytest.raises(CalibrationError, match="robot points lie on a line"):
        calibrate_base_to_robot(line, line)
    grid = np.random.default_rng(0).uniform(0, 0.5, (10, 3))
    with pytest.raises(CalibrationError, match="3 robot points"):
        calibrate_base_to_robot(grid[:3], grid[:3])
    far = T_from_extrinsics(0.4, 0, 0, 0, 0, 40)
    with pytest.raises(CalibrationError, match="ICP matched"):
        calibrate_base_to_robot(grid, grid, T_init=far)


def test_cli_calibrate_camera_then_robot(
    tmp_path: Path, board_session: tuple[Path, dict, Lab], capsys: pytest.CaptureFixture[str]
) -> None:
    root, truth, _ = board_session
    cal = tmp_path / "calib.yaml"
    (tmp_path / "intr.json").write_text(json.dumps(truth["intrinsics"]))
    assert (
        main(
            [
                "calibrate",
                "camera",
                "--images",
                str(root),
                "--centroids",
                str(root / "centroids.csv"),
                "--intrinsics",
                str(tmp_path / "intr.json"),
                "--pattern",
                "7x5",
                "--out",
                str(cal),
                "--json",
            ]
        )
        == 0
    )
    out = json.loads(capsys.readouterr().out)
    assert out["inliers"] == 14
    robot = simulate_robot_session(RobotCellConfig(), tmp_path / "robot", np.random.default_rng(1))
    assert (
        main(
            [
                "calibrate",
                "robot",
                "--robot-points",
                str(tmp_path / "robot/robot_points.csv"),
                "--mocap-points",
                str(tmp_path / "robot/mocap_points.csv"),
                "--rough",
                "0.5",
                "0.7",
                "0",
                "0",
                "0",
                "-90",
                "--out",
                str(cal),
            ]
        )
        == 0
    )
    c = load_calibration(cal)
    assert c.T_c2b is not None and c.T_b2r is not None
    assert _errors(c.T_c2b, np.array(truth["T_c2b"]))[0] < 2.0
    assert _errors(c.T_b2r, np.array(robot["T_b2r"]))[0] < 1.0
    assert len(c.residuals["camera_px"]) == 16 and len(c.residuals["robot_m"]) == 35
    assert c.date is not None and c.intrinsics is not None
    # A bad input is one line on stderr and status 2.
    assert (
        main(
            [
                "calibrate",
                "robot",
                "--robot-points",
                str(tmp_path / "nope.csv"),
                "--mocap-points",
                str(tmp_path / "nope.csv"),
                "--paired",
                "--out",
                str(cal),
            ]
        )
        == 2
    )
    err = capsys.readouterr().err.strip()
    assert "nope.csv: no such points file" in err and "\n" not in err


def test_update_calibration_replaces_one_kind_and_keeps_the_other(tmp_path: Path) -> None:
    from posevox.calibration import load_calibration, update_calibration
    from posevox.errors import InputError

    path = tmp_path / "calib.yaml"
    T_c2b = T_from_extrinsics(0.5, -0.4, 0.7, -135.0, 0.0, 0.0)
    T_b2r = T_from_extrinsics(0.5, 0.8, 0.0, 0.0, 0.0, -90.0)
    update_calibration(path, "camera", {"camera_rms_px": 0.3}, T_c2b=T_c2b)
    update_calibration(path, "robot", {"robot_rms_m": 0.001}, T_b2r=T_b2r)
    update_calibration(path, "camera", {"camera_rms_px": 0.1}, T_c2b=T_c2b)
    c = load_calibration(path)
    assert c.T_c2b is not None and c.T_b2r is not None
    np.testing.assert_allclose(c.T_b2r, T_b2r, atol=1e-12)
    assert c.residuals == {"robot_rms_m": 0.001, "camera_rms_px": 0.1}
    # Without keep_other the file is written afresh: the robot calibration is gone.
    update_calibration(path, "camera", {"camera_rms_px": 0.2}, keep_other=False, T_c2b=T_c2b)
    fresh = load_calibration(path)
    assert fresh.T_b2r is None and fresh.residuals == {"camera_rms_px": 0.2}
    with pytest.raises(InputError, match="kind"):
        update_calibration(path, "lidar", {})
