"""Labels without MoCap (``posevox label --register MESH``): the scan registered onto lab
clouds of known pose is found, an object that looks the same at every yaw is dropped as
ambiguous, an empty bench gives nothing, and a folder of clouds becomes a dataset."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "baselines"))
from lab_scenes import lab, mallet

from posevox.cli.main import main
from posevox.data import Dataset
from posevox.errors import ConfigError, InputError, LabellingError
from posevox.frames import angle_diff_deg
from posevox.lab.objects import load_mesh
from posevox.scanlabel.register import (
    RegisterConfig,
    ScanModel,
    register_cloud,
    register_recording,
)
from posevox.sensing.files import write_ply

FAST = RegisterConfig(yaw_step_deg=30.0, model_points=3000, max_starts=4)


@pytest.fixture(scope="module")
def scene(tmp_path_factory: pytest.TempPathFactory) -> dict[str, object]:
    """The mallet at a known pose, and the empty bench, seen by the lab's camera."""
    root = tmp_path_factory.mktemp("register")
    mesh = mallet(root / "mallet.ply")
    the_lab = lab(mesh)
    s = the_lab.sample(np.random.default_rng(0), pose=(0.52, 0.23, 117.0))
    empty = the_lab.sample(np.random.default_rng(1), present=False)
    return {"root": root, "mesh": mesh, "lab": the_lab, "sample": s,
            "cloud": s.points_c(), "empty": empty.points_c()}


def test_the_pose_of_an_asymmetric_object_is_recovered(scene: dict) -> None:
    lab_ = scene["lab"]
    model = ScanModel(load_mesh(scene["mesh"]), FAST.model_points)
    reg = register_cloud(scene["cloud"], lab_.T_c2b, model, FAST, lab_.intrinsics)
    s = scene["sample"]
    assert reg.kept, reg.to_json()
    assert np.hypot(reg.T_o2b[0, 3] - s.T_o2b_true[0, 3], reg.T_o2b[1, 3] - s.T_o2b_true[1, 3]
                    ) < 0.005
    yaw = float(np.degrees(np.arctan2(reg.T_o2b[1, 0], reg.T_o2b[0, 0])))
    assert abs(float(angle_diff_deg(yaw, 117.0))) < 3.0
    assert reg.margin >= FAST.min_margin and reg.fitness > 0.8
    # the fit's turned rival was scored, and it is far below
    assert np.isfinite(reg.rival_T_o2b).all() and reg.rival_score < reg.score


def test_an_object_the_same_at_every_yaw_is_dropped_as_ambiguous(scene: dict) -> None:
    tin = trimesh.creation.cylinder(radius=0.04, height=0.12, sections=64)
    tin.apply_translation((0.0, 0.0, 0.06))
    tin.visual.face_colors = [180, 60, 40, 255]
    path = Path(scene["root"]) / "tin.ply"
    tin.export(path)
    the_lab = lab(path)
    cloud = the_lab.sample(np.random.default_rng(2), pose=(0.5, 0.28, 40.0)).points_c()
    model = ScanModel(load_mesh(path), FAST.model_points)
    reg = register_cloud(cloud, the_lab.T_c2b, model, FAST, the_lab.intrinsics)
    assert not reg.kept and reg.reason == "ambiguous", reg.to_json()
    # where it stands is still found: the fit is on the tin
    assert np.hypot(reg.T_o2b[0, 3] - 0.5, reg.T_o2b[1, 3] - 0.28) < 0.005
    # told that every turn looks the same (order 64 is beyond the distinct angle), it is kept
    same = RegisterConfig(**{**FAST.__dict__, "symmetry_order": 64, "distinct_deg": 5.0})
    assert register_cloud(cloud, the_lab.T_c2b, model, same, the_lab.intrinsics).kept


def test_an_empty_bench_gives_nothing(scene: dict) -> None:
    model = ScanModel(load_mesh(scene["mesh"]), FAST.model_points)
    reg = register_cloud(scene["empty"], scene["lab"].T_c2b, model, FAST)
    assert not reg.kept and reg.reason == "nothing_on_bench"
    assert not np.isfinite(reg.T_o2b).any()


def test_a_folder_of_clouds_becomes_a_dataset_and_the_cli_says_what_it_kept(
        scene: dict, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    clouds = tmp_path / "clouds"
    clouds.mkdir()
    write_ply(clouds / "000.ply", scene["cloud"])
    write_ply(clouds / "001.ply", scene["empty"])
    (clouds / "002.ply").write_text("not a cloud")
    lab_ = scene["lab"]
    out = tmp_path / "real"
    summary = register_recording(clouds, scene["mesh"], lab_.T_c2b, "mallet", out, cfg=FAST,
                                 intrinsics=lab_.intrinsics)
    assert (summary.kept, summary.n_clouds) == (1, 3)
    assert summary.dropped["nothing_on_bench"] == 1 and summary.dropped["unreadable"] == 1
    ds = Dataset.open(out)
    assert len(ds) == 1
    x, y, yaw = ds.labels()[0]
    assert np.hypot(x - 0.52, y - 0.23) < 0.005 and abs(float(angle_diff_deg(yaw, 117))) < 3
    info = json.loads((out / "dataset.json").read_text())
    assert info["labelling"]["method"] == "register"
    decisions = [None if c is None else c["kept"] for c in info["labelling"]["clouds"]]
    assert decisions == [True, False, None]
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # nothing half-made
    # an existing dataset is not replaced unless asked; nothing kept is an error, named
    with pytest.raises(Exception, match="exists and is not empty"):
        register_recording(clouds, scene["mesh"], lab_.T_c2b, "mallet", out, cfg=FAST)
    (clouds / "000.ply").unlink()
    with pytest.raises(LabellingError, match="none of the 2 clouds"):
        register_recording(clouds, scene["mesh"], lab_.T_c2b, "mallet", tmp_path / "none",
                           cfg=FAST)
    assert not (tmp_path / "none").exists()
    # a built-in object's name serves as the scan (here nothing stands on the bench)
    with pytest.raises(LabellingError, match="nothing_on_bench 1"):
        register_recording(clouds / "001.ply", "detergent", lab_.T_c2b, "detergent",
                           tmp_path / "builtin", cfg=FAST)


def test_the_cli_registers_without_mocap(scene: dict, tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    from posevox.calibration.io import Calibration, save_calibration

    clouds = tmp_path / "clouds"
    clouds.mkdir()
    write_ply(clouds / "000.ply", scene["cloud"])
    calib = tmp_path / "calib.yaml"
    save_calibration(calib, Calibration(T_c2b=scene["lab"].T_c2b,
                                        intrinsics=scene["lab"].intrinsics))
    rc = main(["label", "--register", str(scene["mesh"]), "--clouds", str(clouds), "--calib",
               str(calib), "--object", "mallet", "--out", str(tmp_path / "ds"), "--json"])
    assert rc == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["kept"] == 1
    # --mocap without --topic is a clear error
    rc = main(["label", "--mocap", "x.csv", "--clouds", str(clouds), "--calib", str(calib),
               "--object", "mallet", "--out", str(tmp_path / "ds2")])
    assert rc != 0 and "--topic" in capsys.readouterr().err


def test_bad_settings_and_clouds_are_refused(scene: dict) -> None:
    model = ScanModel(load_mesh(scene["mesh"]), FAST.model_points)
    with pytest.raises(InputError, match=r"\(N, 3\) or \(N, 6\)"):
        register_cloud(np.zeros((10, 4)), scene["lab"].T_c2b, model, FAST)
    with pytest.raises(ConfigError):
        RegisterConfig(min_margin=1.0)
    with pytest.raises(ConfigError):
        RegisterConfig(symmetry_order=0)
