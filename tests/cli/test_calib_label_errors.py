"""Bad input to ``posevox calibrate`` and ``posevox label``: one line naming the input and the
problem, exit status 2, and nothing written."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from posevox.calibration import Calibration, save_calibration
from posevox.cli.main import main
from posevox.sensing.bags import write_bag_clouds
from posevox.sensing.cloud import PointCloud


def _one_line(capsys: pytest.CaptureFixture[str], argv: list[str], *needles: str) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err, err
    assert err.startswith(f"posevox {argv[0]}: error: "), err
    for n in needles:
        assert n in err, (n, err)


def _files(root: Path) -> list[str]:
    return sorted(str(p.relative_to(root)) for p in root.rglob("*"))


def test_calibrate_robot_bad_points(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    line = tmp_path / "line.csv"
    line.write_text("x,y,z\n" + "".join(f"{0.1 * i},{0.05 * i},0.2\n" for i in range(6)))
    nocol = tmp_path / "nocol.csv"
    nocol.write_text("x,y\n1,2\n")
    empty = tmp_path / "empty.csv"
    empty.write_text("")
    badnum = tmp_path / "badnum.csv"
    badnum.write_text("x,y,z\n0,0,0\n1,zero,0\n")
    before = _files(tmp_path)
    out = str(tmp_path / "calib.yaml")

    def robot(a: Path, *extra: str) -> list[str]:
        return ["calibrate", "robot", "--robot-points", str(a), "--mocap-points", str(a),
                *extra, "--out", out]

    _one_line(capsys, robot(line, "--paired"), "line.csv + ", "robot points lie on a line")
    _one_line(capsys, robot(nocol, "--paired"), "nocol.csv: line 1: missing column(s) z")
    _one_line(capsys, robot(empty, "--paired"), "empty.csv: empty file; expected a header x,y,z")
    _one_line(capsys, robot(badnum, "--paired"), "badnum.csv: line 3: expected numbers")
    grid = tmp_path / "grid.csv"
    grid.write_text("x,y,z\n" + "".join(f"{i % 3 * 0.1},{i // 3 * 0.1},{i % 2 * 0.1}\n"
                                         for i in range(9)))
    _one_line(capsys, robot(grid, "--rough", *["0"] * 6, "--max-distance-m", "0"),
              "ICP match distance must be positive")
    assert _files(tmp_path) == sorted([*before, "grid.csv"])  # no calibration file written


def test_calibrate_camera_bad_arguments(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cents = tmp_path / "c.csv"
    cents.write_text("image,x,y,z\n000.png,0.5,0.2,0.1\n")
    bad_yaml = tmp_path / "intr.yaml"
    bad_yaml.write_text("width: [512,\n height")
    out = str(tmp_path / "calib.yaml")

    def camera(*extra: str) -> list[str]:
        return ["calibrate", "camera", "--images", str(tmp_path), "--centroids", str(cents),
                *extra, "--out", out]

    _one_line(capsys, camera("--intrinsics", "kinect_v2", "--pattern", "8x5"),
              "--pattern '8x5': expected odd numbers")
    _one_line(capsys, camera("--intrinsics", str(bad_yaml), "--pattern", "7x5"),
              "intr.yaml: line 2: not valid YAML")
    _one_line(capsys, camera("--intrinsics", str(tmp_path / "no.yaml"), "--pattern", "7x5"),
              "no.yaml: no such intrinsics file")
    _one_line(capsys, camera("--intrinsics", "kinect_v2", "--pattern", "7x5"),
              "c.csv: image '000.png' is not in")
    assert not (tmp_path / "calib.yaml").exists()


def test_label_bad_inputs_leave_no_dataset(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    pts = np.zeros((6, 6), np.float32)
    pts[:, 2] = 1.0
    bag = tmp_path / "rec.bag"
    write_bag_clouds(bag, "/points", [PointCloud(pts, stamp_ns=10**9 + k) for k in range(2)])
    calib = tmp_path / "calib.yaml"
    save_calibration(calib, Calibration(T_c2b=np.eye(4)))
    mocap = tmp_path / "mocap.csv"
    mocap.write_text("stamp_ns,x,y,z,qx,qy,qz\n1,0,0,0,0,0,0\n2,0,0,0,0,0,0\n")
    before = _files(tmp_path)

    def label(topic: str, m: Path = mocap) -> list[str]:
        return ["label", "--mocap", str(m), "--clouds", str(bag), "--topic", topic, "--calib",
                str(calib), "--object", "mug", "--out", str(tmp_path / "ds")]

    _one_line(capsys, label("/points"), "mocap.csv: line 1: missing column(s) qw")
    mocap.write_text("stamp_ns,x,y,z,qx,qy,qz,qw\n1,0,0,0,0,0,0,1\n2,0,0,0,0,0,0,1\n")
    _one_line(capsys, label("/nope"), "rec.bag: no topic '/nope' (topics: /points")
    _one_line(capsys, label("/points"), "rec.bag", "2 clouds; at least 10 are needed")
    assert _files(tmp_path) == before


def test_simulate_session_checks_before_writing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "session"
    _one_line(capsys, ["simulate-session", "--out", str(out), "--distractors", "99"],
              "lab.n_distractors must be 0-20, got 99")
    assert not out.exists()  # the chessboard and robot folders used to be written first
