"""posevox generate --camera / --calib / --workspace / --distractors-from / --negatives /
--randomise: what lands in dataset.json, and bad input as one-line errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from posevox.calibration import Calibration, save_calibration
from posevox.cli.main import main
from posevox.data import Dataset
from posevox.lab import camera_pose
from posevox.lab.camera import CameraConfig
from posevox.sensing.camera import XTION_REGISTERED_640, Intrinsics

SMALL = Intrinsics(160, 120, 130.0, 131.0, 80.5, 60.25)
T_CAM = camera_pose(CameraConfig(distance_m=0.9, elevation_deg=50.0, azimuth_deg=80.0,
                                 target_b=(0.45, 0.25, 0.0)))


def _run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str]:
    rc = main(["generate", "--object", "mug", "--quiet", *argv])
    return rc, capsys.readouterr().err


def _one_line_error(err: str, *needles: str) -> None:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("posevox generate: error: "), err
    for n in needles:
        assert n in lines[0], err


def _calib(path: Path, *, intrinsics: Intrinsics | None = SMALL) -> Path:
    save_calibration(path, Calibration(T_c2b=T_CAM, intrinsics=intrinsics))
    return path


def test_calib_writes_its_T_c2b_and_intrinsics_into_dataset_json(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    calib = _calib(tmp_path / "calib.yaml")
    rc, err = _run(capsys, "--n", "2", "--out", str(tmp_path / "ds"), "--calib", str(calib))
    assert rc == 0, err
    assert "wrote 2 samples of 'mug'" in err and "placements drawn again:" in err
    ds = Dataset.open(tmp_path / "ds")
    np.testing.assert_array_equal(ds.info.T_c2b, T_CAM)
    assert ds.info.intrinsics == SMALL
    rgb, depth = ds.load_image_pair(0)
    assert depth.shape == (120, 160) and rgb.shape == (120, 160, 3)


def test_calib_without_intrinsics_needs_a_camera(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    calib = _calib(tmp_path / "bare.yaml", intrinsics=None)
    rc, err = _run(capsys, "--n", "1", "--out", str(tmp_path / "a"), "--calib", str(calib))
    assert rc == 2
    _one_line_error(err, str(calib), "no intrinsics", "--camera NAME")
    assert not (tmp_path / "a").exists()
    rc, err = _run(capsys, "--n", "1", "--out", str(tmp_path / "b"), "--calib", str(calib),
                   "--camera", "xtion")
    assert rc == 0, err
    ds = Dataset.open(tmp_path / "b")
    assert ds.info.intrinsics == XTION_REGISTERED_640
    np.testing.assert_array_equal(ds.info.T_c2b, T_CAM)
    assert ds.info.sensor["depth_model"] == "structured_light"


@pytest.mark.parametrize(("camera", "model", "width"),
                         [("xtion", "structured_light", 640), ("d435", "active_stereo", 640),
                          ("kinect_v2", "time_of_flight", 512)])
def test_camera_presets(tmp_path: Path, capsys: pytest.CaptureFixture[str], camera: str,
                        model: str, width: int) -> None:
    rc, err = _run(capsys, "--n", "1", "--out", str(tmp_path / "ds"), "--camera", camera)
    assert rc == 0, err
    ds = Dataset.open(tmp_path / "ds")
    assert ds.info.sensor["depth_model"] == model
    assert ds.info.intrinsics is not None and ds.info.intrinsics.width == width
    assert ds.info.extra["generator"]["lab"]["camera"]["model"] == camera


def test_workspace_negatives_and_randomise(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                           ) -> None:
    calib = _calib(tmp_path / "calib.yaml")
    rc, err = _run(capsys, "--n", "4", "--out", str(tmp_path / "ds"), "--calib", str(calib),
                   "--workspace", "0.2", "0.1", "0.02", "0.7", "0.45", "0.4",
                   "--negatives", "0.5", "--randomise", "sim2real", "--split", "paper")
    assert rc == 0, err
    assert "(2 without the object)" in err
    ds = Dataset.open(tmp_path / "ds")
    ws = ds.info.workspace
    assert ws is not None and ws.min_m == (0.2, 0.1, 0.02) and ws.max_m == (0.7, 0.45, 0.4)
    assert ds.present().sum() == 2
    for s in ds.samples:
        if s.present:
            assert 0.2 < s.x_m < 0.7 and 0.1 < s.y_m < 0.45
    assert ds.info.sensor["randomise"]["bench_tilt_deg"] == 4.0
    own = tmp_path / "rand.json"
    own.write_text(json.dumps({"bench_height_m": 0.01, "table_looks": ["wood"]}))
    rc, err = _run(capsys, "--n", "1", "--out", str(tmp_path / "ds2"), "--calib", str(calib),
                   "--randomise", str(own))
    assert rc == 0, err
    assert Dataset.open(tmp_path / "ds2").info.sensor["randomise"]["table_looks"] == ["wood"]


def test_distractors_from_a_folder(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = tmp_path / "scans"
    folder.mkdir()
    box = trimesh.creation.box(extents=(0.05, 0.05, 0.08))
    box.apply_translation((0, 0, 0.04))
    box.export(folder / "box.ply")
    calib = _calib(tmp_path / "calib.yaml")
    rc, err = _run(capsys, "--n", "1", "--out", str(tmp_path / "ds"), "--calib", str(calib),
                   "--distractors-from", str(folder))
    assert rc == 0, err
    gen = Dataset.open(tmp_path / "ds").info.extra["generator"]["lab"]
    assert gen["distractors_from"] == str(folder) and gen["n_distractors"] == 3


@pytest.mark.parametrize(
    ("argv", "needles"),
    [
        (["--camera", "kinect3"], ["unknown camera 'kinect3'", "kinect_v2, xtion, d435"]),
        (["--distractors-from", "{tmp}/nothing_here"], ["nothing_here: no such folder"]),
        (["--distractors-from", "{tmp}"], ["holds no PLY or OBJ mesh"]),
        (["--workspace", "1", "0", "0", "0", "0.5", "0.4"], ["--workspace 1 0 0 0 0.5 0.4",
                                                              "max_m must exceed min_m"]),
        (["--randomise", "wild"], ["--randomise 'wild': use none, sim2real or a JSON file"]),
        (["--randomise", "{tmp}/r.json"], ["r.json: no such randomisation file"]),
        (["--negatives", "1.5"], ["--negatives must be a share in [0, 1), got 1.5"]),
        (["--calib", "{tmp}/missing.yaml"], ["missing.yaml"]),
    ],
)
def test_bad_input_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                               argv: list[str], needles: list[str]) -> None:
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    rc, err = _run(capsys, "--n", "1", "--out", str(tmp_path / "ds"), *argv)
    assert rc == 2
    _one_line_error(err, *needles)
    assert not (tmp_path / "ds").exists()
