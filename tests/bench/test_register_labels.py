"""bench/register_labels.py on tiny data: a lab-made "real" frame of a handled box (its
ground truth known) and a small labelled lab set of it; the registration's labels are put
against the truth and the summary counts what was kept, right and dropped."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "baselines"))

import test_real_frames as trf
from lab_scenes import mallet

import register_labels as rl
from posevox.data import DatasetInfo, DatasetWriter
from posevox.lab import Lab, LabConfig
from posevox.sensing.camera import Intrinsics
from posevox.workspace import DEFAULT_WORKSPACE

FAST = '{"yaw_step_deg": 30, "model_points": 2000, "max_starts": 4}'


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> Path:
    base = tmp_path_factory.mktemp("register_labels")
    scans = base / "scans"
    scans.mkdir()
    trf._scan(scans / "box.ply")
    small = trf.K
    trf.K = Intrinsics(width=320, height=240, fx=280.0, fy=280.0, cx=160.0, cy=120.0)
    try:  # the frame at twice real_frames' test resolution: its handle in more than a few pixels
        trf._frame(base / "frames", scans, "s_000001", (0.45, 0.3, 40.0))
    finally:
        trf.K = small
    # the lab set of a mallet (its head a third of it): the handled box's handle is too small
    # a share of it for the default margin at the lab's viewpoint, and is dropped as ambiguous
    mesh = mallet(base / "mallet.ply")
    lab = Lab(LabConfig(object=str(mesh), markers=False), nthreads=1)
    info = DatasetInfo(object=str(mesh), T_c2b=lab.T_c2b,
                       intrinsics=lab.intrinsics, workspace=DEFAULT_WORKSPACE)
    with DatasetWriter(base / "data", info) as w:
        for k, pose in enumerate([(0.5, 0.2, 10.0), (0.6, 0.3, 250.0)]):
            s = lab.sample(np.random.default_rng(k), pose=pose)
            w.add_image_pair(s.rgb, s.depth_m, s.x_m, s.y_m, s.yaw_deg)
    return base


def test_real_frames_are_registered_against_their_truth(
        tiny: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tiny / "real.json"
    rc = rl.main(["real", "--frames", str(tiny / "frames"), "--scans", str(tiny / "scans"),
                  "--config", FAST, "--out", str(out)])
    assert rc == 0
    rep = json.loads(out.read_text())
    (row,) = rep["rows"]
    assert row["object"] == "box" and row["kept"] and row["right"], row
    assert row["e_xy_cm"] < 0.5 and row["e_yaw_deg"] < 3
    assert rep["summary"]["kept_right"] == 1 and rep["summary"]["kept_wrong"] == 0
    assert "kept" in capsys.readouterr().out


def test_a_labelled_lab_set_is_registered_against_its_labels(tiny: Path) -> None:
    out = tiny / "lab.json"
    assert rl.main(["lab", str(tiny / "data"), "--n", "2", "--config", FAST,
                    "--out", str(out)]) == 0
    s = json.loads(out.read_text())["summary"]
    assert s["n"] == 2 and s["kept_right"] == 2, s
    assert s["e_xy_cm_median"] < 0.5


def test_a_dataset_whose_object_is_no_mesh_needs_mesh(tiny: Path, tmp_path: Path) -> None:
    lab = Lab(LabConfig(object="mug", markers=False), nthreads=1)
    info = DatasetInfo(object="mug", T_c2b=lab.T_c2b, intrinsics=lab.intrinsics)
    with DatasetWriter(tmp_path / "d", info) as w:
        s = lab.sample(np.random.default_rng(0), pose=(0.5, 0.25, 0.0))
        w.add_image_pair(s.rgb, s.depth_m, s.x_m, s.y_m, s.yaw_deg)
    with pytest.raises(SystemExit, match="--mesh"):
        rl.main(["lab", str(tmp_path / "d"), "--n", "1"])
