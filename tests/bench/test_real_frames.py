"""bench/real_frames.py on tiny data: a "real" frame folder written from the lab itself (so its
object, twin and hybrids must agree), a 16-sample lab set at its calibration, a one-epoch run,
and the report with every variant, the statistics and the picture."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "training"))

from synthetic_scenes import camera_T_c2b

import real_frames as rf
from posevox.calibration.io import Calibration, save_calibration
from posevox.errors import InputError
from posevox.frames import T_from_xyz_yaw
from posevox.lab import Lab, LabConfig
from posevox.sensing.camera import Intrinsics
from posevox.sensing.files import write_ply

K = Intrinsics(width=160, height=120, fx=140.0, fy=140.0, cx=80.0, cy=60.0)


def _scan(path: Path) -> Path:
    """A red 6 x 4 x 12 cm box with a blue handle on +x, resting on z = 0."""
    body = trimesh.creation.box([0.06, 0.04, 0.12])
    body.apply_translation([0, 0, 0.06])
    handle = trimesh.creation.box([0.04, 0.015, 0.04])
    handle.apply_translation([0.05, 0, 0.08])
    body.visual.vertex_colors = [200, 30, 30, 255]
    handle.visual.vertex_colors = [30, 30, 200, 255]
    mesh = trimesh.util.concatenate([body, handle])
    mesh.export(path)
    return path


def _frame(root: Path, scans: Path, name: str, pose: tuple[float, float, float]) -> None:
    T_c2b = camera_T_c2b()
    folder = root / name
    folder.mkdir(parents=True)
    lab = Lab(LabConfig.for_camera("xtion", T_c2b=T_c2b, intrinsics=K,
                                   object=str(scans / "box.ply"), markers=False), nthreads=1)
    T_o2b = T_from_xyz_yaw(pose[0], pose[1], 0.0, np.radians(pose[2]))
    s = lab.capture(T_o2b, np.random.default_rng(5))
    P = s.points_c()
    write_ply(folder / "scene.ply", P[np.isfinite(P[:, 2])])
    save_calibration(folder / "calib.yaml", Calibration(T_c2b=T_c2b, intrinsics=K))
    gt = {"object": "box", "T_ply2b": T_o2b.tolist(),
          "gt": {"x_m": pose[0], "y_m": pose[1], "yaw_deg": pose[2]}}
    (folder / "gt_box.json").write_text(json.dumps(gt))


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> Path:
    base = tmp_path_factory.mktemp("real_frames")
    scans = base / "scans"
    scans.mkdir()
    _scan(scans / "box.ply")
    can = trimesh.creation.cylinder(radius=0.03, height=0.1)
    can.apply_translation([0, 0, 0.05])
    can.visual.vertex_colors = [30, 180, 40, 255]
    can.export(scans / "can.ply")  # the distractors' folder holds another object
    _frame(base / "frames", scans, "s_000001", (0.45, 0.3, 40.0))
    _frame(base / "frames", scans, "s_000002", (0.55, 0.25, 200.0))
    return base


def test_frames_are_found_and_grouped(tiny: Path) -> None:
    frames = rf.find_frames(tiny / "frames")
    assert [(f.name, f.obj) for f in frames] == [("s_000001", "box"), ("s_000002", "box")]
    assert list(rf.cases(frames)) == ["s_box"]
    assert frames[0].gt == (0.45, 0.3, 40.0)


def test_missing_pose_is_refused_with_the_file(tmp_path: Path) -> None:
    folder = tmp_path / "f_1"
    folder.mkdir()
    (folder / "scene.ply").write_bytes(b"")
    save_calibration(folder / "calib.yaml", Calibration(T_c2b=camera_T_c2b(), intrinsics=K))
    (folder / "gt_box.json").write_text(json.dumps({"gt": {"x_m": 0, "y_m": 0, "yaw_deg": 0}}))
    with pytest.raises(InputError, match=r"gt_box\.json"):
        rf.find_frames(tmp_path)


def test_object_points_and_hybrids_of_a_lab_frame(tiny: Path) -> None:
    """A frame the lab wrote: its object selection holds the object's pixels, and the twin
    (the same lab at the truth) sees the same object."""
    from posevox.lab.objects import load_mesh

    frame = rf.find_frames(tiny / "frames")[0]
    mesh = load_mesh(tiny / "scans" / "box.ply")
    var = rf.build_variants(frame, mesh, rf.twin_lab_config(frame, "baseline", tiny / "scans"))
    assert set(var.clouds) == set(rf.VARIANTS)
    assert var.real_on_silhouette_px / var.twin_silhouette_px > 0.8
    n_real, n_twin = len(var.object_points["real"]), len(var.object_points["twin"])
    assert 0.8 < n_real / n_twin < 1.25
    stats = rf.object_stats(var.object_points["real"], frame, mesh)
    assert stats["surface_dist_mm_median_p90"][0] < 5.0
    assert stats["z_m_p1_p50_p99"][2] == pytest.approx(0.12, abs=0.01)
    # the z-buffer keeps one point per pixel: no more points than pixels
    assert len(var.clouds["sim_in_real"]) <= K.width * K.height


def test_eval_writes_the_report_table_and_pictures(tiny: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    work = tiny / "work"
    args = ["--work", str(work), "--frames", str(tiny / "frames"), "--scans",
            str(tiny / "scans"), "--n", "16", "--epochs", "1"]
    assert rf.main(["eval", *args]) == 0
    rep = json.loads((work / "report_baseline.json").read_text())
    assert rep["recipe"] == "baseline" and len(rep["frames"]) == 2
    row = rep["frames"][0]
    assert set(row["variants"]) == set(rf.VARIANTS)
    for r in row["variants"].values():
        assert 0.0 <= r["confidence"] <= 1.0 and isinstance(r["reason"], str)
    assert Path(row["picture"]).is_file()
    # the box's blue handle on +x: turned half way, its colour lands on the other side
    for who in ("real", "twin"):
        flip = row["flip_test"][who]
        assert flip["truth"]["chroma"] < flip["flip"]["chroma"]
    assert rep["summary"]["whole"]["of"] == 2
    out = capsys.readouterr().out
    assert "| baseline | s_000001 | box |" in out
    # a second call reuses the data and the run
    mtime = (work / "runs" / "baseline" / "s_box" / "stats.json").stat().st_mtime
    assert rf.main(["eval", *args, "--no-pictures"]) == 0
    assert (work / "runs" / "baseline" / "s_box" / "stats.json").stat().st_mtime == mtime
    assert rf.main(["table", "--work", str(work)]) == 0
    # another training seed: its own run beside the seed-0 one, the same lab set
    assert rf.main(["train", *args, "--seed", "1"]) == 0
    cfg1 = json.loads((work / "runs" / "baseline_seed1" / "s_box" / "config.json").read_text())
    assert cfg1["seed"] == 1
    # as posevox predict answers (the yaw's shape check on): its own report beside the other
    assert rf.main(["eval", *args, "--check-turn"]) == 0
    turned = json.loads((work / "report_baseline+check_turn.json").read_text())
    assert turned["recipe"] == "baseline+check_turn" and len(turned["frames"]) == 2
    # both seeds' runs answered as one (posevox ensemble), refined: its own folder and report
    assert rf.main(["eval", *args, "--seeds", "0", "1", "--refine", "--no-pictures"]) == 0
    ens = json.loads((work / "report_baseline_ens0+1+refine.json").read_text())
    assert ens["recipe"] == "baseline_ens0+1+refine" and len(ens["frames"]) == 2
    assert (work / "runs" / "baseline_ens0+1" / "s_box" / "ensemble.json").is_file()
    # the no-loss check on the lab: the run on its own lab set's test split
    assert rf.main(["lab", *args]) == 0
    rows = json.loads((work / "lab_check.json").read_text())["rows"]
    # every seed's run, and the ensemble of both
    assert [r["run"] for r in rows] == ["baseline", "baseline_ens0+1", "baseline_seed1"]
    lab = rows[0]
    assert (lab["case"], lab["run"], lab["data"]) == ("s_box", "baseline", "baseline")
    assert lab["n"] >= 1 and 0.0 <= lab["within_1cm_5deg"] <= 1.0
    assert "| s_box | baseline | baseline |" in capsys.readouterr().out


def test_import_npz_makes_frames_with_the_registered_pose(tiny: Path) -> None:
    """A RealSense-style capture (rgb, depth_m, K, the segmented object's points) becomes a
    frame folder; the scan registered onto the segmented points recovers the true pose."""
    T_c2b = camera_T_c2b()
    lab = Lab(LabConfig.for_camera("d435", T_c2b=T_c2b, intrinsics=K,
                                   object=str(tiny / "scans" / "box.ply"), markers=False),
              nthreads=1)
    T_o2b = T_from_xyz_yaw(0.5, 0.3, 0.0, np.radians(250.0))  # the handle seen
    s = lab.capture(T_o2b, np.random.default_rng(2))
    P = s.points_c()
    obj = P[s.object_mask.reshape(-1) & np.isfinite(P[:, 2]), :3]
    src = tiny / "captures"
    src.mkdir()
    Kmat = np.array([[K.fx, 0, K.cx], [0, K.fy, K.cy], [0, 0, 1.0]])
    np.savez(src / "cap.npz", rgb=s.rgb, depth_m=s.depth_m, K=Kmat, object_points_cam_m=obj)
    # another capture of the cell, of something without a scan: a frame without a truth,
    # which the backgrounds recipe renders into
    np.savez(src / "other.npz", rgb=s.rgb, depth_m=s.depth_m, K=Kmat, object_points_cam_m=obj)
    made = rf.import_captures(src, tiny / "imported", tiny / "scans", {"cap": "box"})
    assert [m.name for m in made] == ["realsense_cap_000000", "realsense_other_000000"]
    assert not list(made[1].glob("gt_*.json")) and (made[1] / "calib.yaml").is_file()
    frames = rf.find_frames(tiny / "imported")
    assert [f.name for f in frames] == ["realsense_cap_000000"]
    frame = frames[0]
    bg = rf.other_scene_captures(tiny / "work", frame, scans=tiny / "scans")
    assert [f.name for f in bg.iterdir()] == ["realsense_other_000000.ply"]
    # the frame's own base frame (a table-plane fit) differs from the lab's: compare the pose
    # of the object in the camera frame
    T_o2c_true = np.linalg.inv(T_c2b) @ T_o2b
    T_o2c = np.linalg.inv(frame.T_c2b) @ frame.T_o2b
    assert np.linalg.norm(T_o2c[:3, 3] - T_o2c_true[:3, 3]) < 0.005
    cos = (np.trace(T_o2c[:3, :3].T @ T_o2c_true[:3, :3]) - 1) / 2
    assert np.degrees(np.arccos(np.clip(cos, -1, 1))) < 3.0


def test_a_capture_without_its_depth_is_refused_with_the_file(tmp_path: Path) -> None:
    src = tmp_path / "captures"
    src.mkdir()
    np.savez(src / "cap.npz", rgb=np.zeros((4, 4, 3), np.uint8), K=np.eye(3))
    with pytest.raises(InputError, match=r"cap\.npz: lacks depth_m, object_points_cam_m"):
        rf.import_captures(src, tmp_path / "out", tmp_path, {"cap": "box"})
    (src / "cap.npz").write_bytes(b"not a zip")
    with pytest.raises(InputError, match=r"cap\.npz: not a readable \.npz"):
        rf.import_captures(src, tmp_path / "out", tmp_path, {"cap": "box"})


def test_the_real_preset_is_the_robust_recipe() -> None:
    """The README's real-cell recipe (`train --preset real`) trains what this benchmark measured
    as the robust recipe."""
    from dataclasses import replace

    from posevox.runs.config import AugmentConfig
    from posevox.training.config import preset_config

    robust = replace(AugmentConfig(), **rf.RECIPES["robust"]["train"]["augment"])
    assert preset_config("real").augment == robust
    assert rf.RECIPES["robust"]["data_from"] == "baseline"


def test_backgrounds_recipe_renders_into_the_other_scenes(tiny: Path, tmp_path: Path) -> None:
    """The backgrounds recipe's captures are the frames of the other scenes only, the case's
    object cut out, in the case's camera frame; its lab set is rendered into them."""
    from posevox.data import Dataset
    from posevox.sensing.files import read_cloud

    frames_dir = tmp_path / "frames"
    for f in (tiny / "frames").iterdir():
        (frames_dir / f.name).mkdir(parents=True)
        for p in f.iterdir():
            (frames_dir / f.name / p.name).write_bytes(p.read_bytes())
    _frame(frames_dir, tiny / "scans", "t_000001", (0.35, 0.2, 90.0))
    frame = next(f for f in rf.find_frames(frames_dir) if f.name == "s_000001")
    work = tmp_path / "work"
    out = rf.other_scene_captures(work, frame, scans=tiny / "scans")
    assert sorted(p.name for p in out.iterdir()) == ["t_000001.ply"]  # not its own scene
    P = read_cloud(out / "t_000001.ply").points
    whole = read_cloud(frames_dir / "t_000001" / "scene.ply").points
    assert 0 < len(P) < len(whole)  # the box cut out, the bench kept
    T = frame.T_c2b  # both scenes' camera is the same here
    Pb = P[:, :3] @ T[:3, :3].T + T[:3, 3]
    near = np.hypot(Pb[:, 0] - 0.35, Pb[:, 1] - 0.2) < 0.02
    assert not (near & (Pb[:, 2] > 0.02)).any()
    data = rf.lab_dataset(work, frame.case, frame, "backgrounds", scans=tiny / "scans", n=4)
    ds = Dataset.open(data)
    assert len(ds.samples) == 4
    assert ds.info.extra["generator"]["lab"]["backgrounds_from"] == str(out)


def test_registration_tells_a_symmetric_body_turn_by_its_colours() -> None:
    """A box the same shape both ways round, printed on one side: shape alone cannot tell the
    pose from the pose turned 180 deg, the colours of the points can (the RealSense mustard's
    reference had its back to the camera before this)."""
    mesh = trimesh.creation.box((0.06, 0.04, 0.12))
    mesh.apply_translation([0.0, 0.0, 0.06])
    mesh = mesh.subdivide_to_size(0.004)
    V = np.asarray(mesh.vertices)
    colours = np.where(V[:, [0]] > 0.0, [[200, 30, 30, 255]], [[230, 230, 230, 255]])
    mesh.visual.vertex_colors = colours.astype(np.uint8)
    T_true = T_from_xyz_yaw(0.5, 0.3, 0.0, np.radians(110.0))
    pts, faces = trimesh.sample.sample_surface_even(mesh, 6000, seed=1)
    n_b = mesh.face_normals[faces] @ T_true[:3, :3].T
    seen = (n_b[:, 2] > 0.5) | (n_b[:, 0] > 0.3)  # the top and the side facing +x of the base
    p_o = np.asarray(pts)[seen]
    rgb = np.where(p_o[:, [0]] > 0.0, [[200, 30, 30]], [[230, 230, 230]]) / 255.0
    obj_b = np.c_[p_o @ T_true[:3, :3].T + T_true[:3, 3], rgb]
    def yaw_err(T: np.ndarray) -> float:
        return abs((np.degrees(np.arctan2(T[1, 0], T[0, 0])) - 110.0 + 180) % 360 - 180)

    T, how = rf.register_upright(mesh, obj_b)
    assert yaw_err(T) < 5.0 and how["chosen"].startswith("turned"), how
    assert np.linalg.norm(T[:2, 3] - T_true[:2, 3]) < 0.005
    # the shape alone (no colours) took the turned pose here: the colours decided
    T_shape, _ = rf.register_upright(mesh, obj_b[:, :3])
    assert yaw_err(T_shape) > 170.0
