"""posevox predict on what a user has (PLY, PCD, .npz, RGB-D PNGs with their depth scale, folders,
bags, dataset samples), one bad input never ending the batch, answers below the threshold said
as such, pictures of the answers, and export-cloud."""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "training"))
from synthetic_scenes import camera_T_c2b, scene_points_c, write_dataset

from posevox.cli.main import main
from posevox.sensing.cloud import PointCloud
from posevox.sensing.files import read_cloud, write_pcd, write_ply
from posevox.sensing.images import write_depth_png, write_rgb_png

K = np.array([[70.0, 0.0, 47.5], [0.0, 70.0, 35.5], [0.0, 0.0, 1.0]])
W, H = 96, 72


@pytest.fixture(scope="module")
def run_and_data(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    base = tmp_path_factory.mktemp("pred")
    data = write_dataset(base / "data", 14, seed=11)
    assert main(["train", str(data), "--out", str(base / "run"), "--epochs", "1"]) == 0
    return base / "run", data


def _depth_image(points_c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A (H, W) depth image (m, NaN = none) and colour of camera-frame points (z-buffered)."""
    P = points_c[np.isfinite(points_c[:, :3]).all(axis=1)]
    u = np.round(K[0, 0] * P[:, 0] / P[:, 2] + K[0, 2]).astype(int)
    v = np.round(K[1, 1] * P[:, 1] / P[:, 2] + K[1, 2]).astype(int)
    ok = (u >= 0) & (u < W) & (v >= 0) & (v < H)
    depth = np.full((H, W), np.nan, np.float32)
    rgb = np.zeros((H, W, 3), np.uint8)
    for i in np.argsort(-P[ok, 2]):  # nearest last
        depth[v[ok][i], u[ok][i]] = P[ok][i, 2]
        rgb[v[ok][i], u[ok][i]] = (P[ok][i, 3:6] * 255).astype(np.uint8)
    return depth, rgb


def _predict_json(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, list[dict]]:
    rc = main(["predict", *argv, "--json"])
    return rc, json.loads(capsys.readouterr().out)


def test_every_kind_of_input_and_a_bad_one(
    run_and_data: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run, _ = run_and_data
    T = camera_T_c2b()
    P = scene_points_c(np.random.default_rng(3), 0.45, 0.25, 60.0, T)
    ply, pcd = tmp_path / "scene.ply", tmp_path / "scene.pcd"
    write_ply(ply, P)
    write_pcd(pcd, P)
    depth, rgb = _depth_image(P)
    npz = tmp_path / "cap.npz"
    np.savez(npz, rgb=rgb, depth_m=np.nan_to_num(depth), K=K)
    # YCB-Video's layout and depth unit: NAME-color.png, NAME-depth.png in 0.1 mm
    ycb = tmp_path / "ycb"
    write_rgb_png(ycb / "000001-color.png", rgb)
    write_depth_png(ycb / "000001-depth.png", depth, 0.0001)
    folder = tmp_path / "folder"
    folder.mkdir()
    shutil.copy(ply, folder / "a.ply")
    (folder / "b.ply").write_bytes(b"ply\nformat binary_little_endian 1.0\nend_header\n")
    calib = tmp_path / "calib.yaml"
    calib.write_text("T_c2b: " + json.dumps(T.tolist()) + "\nintrinsics: "
                     + json.dumps({"width": W, "height": H, "fx": 70.0, "fy": 70.0, "cx": 47.5,
                                   "cy": 35.5}) + "\n")
    inputs = [ply, pcd, npz, ycb / "000001-depth.png", folder, tmp_path / "missing.ply"]
    rc, out = _predict_json(capsys, str(run), *map(str, inputs), "--calib", str(calib),
                            "--depth-scale", "0.0001", "--min-confidence", "0")
    assert rc == 2  # something could not be read
    by_name = {e["input"]: e for e in out}
    assert len(out) == 7
    for good in (ply, pcd, npz, ycb / "000001-depth.png", folder / "a.ply"):
        e = by_name[str(good)]
        assert "error" not in e and e["ok"] is True and e["x_m"] is not None, e
    assert by_name[str(pcd)]["x_m"] == pytest.approx(by_name[str(ply)]["x_m"], abs=1e-6)
    # the capture and its 0.1 mm PNG pair are one scene
    assert by_name[str(ycb / "000001-depth.png")]["x_m"] == pytest.approx(
        by_name[str(npz)]["x_m"], abs=0.005)
    assert "b.ply" in by_name[str(folder / "b.ply")]["error"]
    assert "no such file" in by_name[str(tmp_path / "missing.ply")]["error"]
    # the same PNG pair read at the default 1 mm is ten times too far: said, not guessed
    rc, out = _predict_json(capsys, str(run), str(ycb / "000001-depth.png"), "--calib",
                            str(calib))
    assert rc == 1 and out[0]["ok"] is False and "workspace" in out[0]["reason"]


def test_a_bag_topic_and_a_cloud_in_millimetres(
    run_and_data: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    pytest.importorskip("rosbags")
    from posevox.sensing.bags import write_bag_clouds

    run, data = run_and_data
    T = camera_T_c2b()
    rng = np.random.default_rng(5)
    clouds = [PointCloud(scene_points_c(rng, 0.3 + 0.2 * k, 0.25, 10.0, T),
                         stamp_ns=1_700_000_000_000_000_000 + k) for k in range(2)]
    bag = tmp_path / "rec.bag"
    write_bag_clouds(bag, "/cam/points", clouds)
    rc, out = _predict_json(capsys, str(run), str(bag), "--topic", "/cam/points",
                            "--dataset", str(data), "--min-confidence", "0")
    assert rc == 0 and [e["frame"] for e in out] == [0, 1]
    assert all(e["input"].startswith(f"{bag} /cam/points #") for e in out)
    mm = tmp_path / "mm.ply"
    P = clouds[0].points.copy()
    P[:, :3] *= 1000.0
    write_ply(mm, P)
    rc = main(["predict", str(run), str(mm), "--dataset", str(data)])
    text = capsys.readouterr().out
    assert rc == 1
    assert text.startswith(f"{mm}: no confident pose: no point in the workspace")
    assert "looks like millimetres" in text and "0.001" in text
    # a half-written MCAP (a killed recorder): its whole messages answered, the cut said
    pytest.importorskip("mcap")
    # 12 scenes of 8 x 2675 points (each point eight times): 500 kB messages, several chunks
    many = [PointCloud(np.tile(scene_points_c(rng, 0.3 + 0.04 * k, 0.25, 10.0 * k, T), (8, 1)),
                       stamp_ns=1_700_000_000_000_000_000 + k) for k in range(12)]
    write_bag_clouds(tmp_path / "rec2", "/cam/points", many, fmt="mcap")
    whole = next((tmp_path / "rec2").glob("*.mcap")).read_bytes()
    cut = tmp_path / "killed.mcap"
    cut.write_bytes(whole[: len(whole) * 2 // 3])
    rc = main(["predict", str(run), str(cut), "--dataset", str(data), "--min-confidence", "0",
               "--json"])
    printed = capsys.readouterr()
    out, err = json.loads(printed.out), printed.err
    assert rc == 0 and 1 <= len(out) < 12 and all("error" not in e for e in out)
    assert [e["frame"] for e in out] == list(range(len(out)))
    assert f"posevox predict: note: {cut}: not a complete MCAP" in err
    assert f"{cut}: cut at" in err


def test_threshold_samples_labels_and_pictures(
    run_and_data: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run, data = run_and_data
    rc = main(["predict", str(run), "--dataset", str(data), "--sample", "0,2",
               "--min-confidence", "1"])
    text = capsys.readouterr().out.splitlines()
    assert rc == 1 and len(text) == 2
    for line, i in zip(text, (0, 2)):
        assert line.startswith(f"{data} sample {i}: no confident pose (confidence ")
        assert "[label x " in line and "off by" in line
    rc, out = _predict_json(capsys, str(run), "--dataset", str(data), "--sample", "1",
                            "--min-confidence", "0", "--draw", str(tmp_path / "one.png"))
    assert rc == 0 and out[0]["ok"] is True and out[0]["threshold"] == 0.0
    assert set(out[0]["label"]) == {"x_m", "y_m", "yaw_deg"}
    assert (tmp_path / "one.png").read_bytes()[:4] == b"\x89PNG"
    assert out[0]["drawing"] == str(tmp_path / "one.png")
    rc, out = _predict_json(capsys, str(run), "--dataset", str(data), "--sample", "3-4",
                            "--draw", str(tmp_path / "many.jpg"))
    assert [e["drawing"] for e in out] == [str(tmp_path / f"many_000{k}.jpg") for k in (0, 1)]
    assert (tmp_path / "many_0001.jpg").read_bytes()[:2] == b"\xff\xd8"  # JPEG, as named
    rc = main(["predict", str(run), "--dataset", str(data), "--sample", "99"])
    assert rc == 2 and "out of range" in capsys.readouterr().err
    rc = main(["predict", str(run), "--dataset", str(data), "--sample", "0",
               "--draw", str(tmp_path / "x.gif")])
    assert rc == 2 and "unknown picture type" in capsys.readouterr().err


def test_another_objects_dataset_is_refused_unless_forced(
    run_and_data: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run, data = run_and_data
    other = tmp_path / "ladle"
    shutil.copytree(data, other)
    info = json.loads((other / "dataset.json").read_text())
    (other / "dataset.json").write_text(json.dumps({**info, "object": "ladle"}))
    for argv in (["predict", str(run), "--dataset", str(other), "--sample", "0"],
                 ["evaluate", str(run), str(other)]):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1
        assert "holds object 'ladle'" in err and "'synthetic'" in err and "--force" in err
        assert main([*argv, "--force"]) in (0, 1)
        capsys.readouterr()


def test_evaluate_reports_calibration(
    run_and_data: tuple[Path, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    run, data = run_and_data
    assert main(["evaluate", str(run), str(data), "--json", "--min-confidence", "0"]) == 0
    res = json.loads(capsys.readouterr().out)
    cal = res["calibration"]
    assert res["threshold"] == 0.0 and res["share_declined"] == 0.0
    assert cal["n"] == res["n"] and sum(b["n"] for b in cal["bins"]) == res["n"]
    assert res["share_right_above_threshold"] == pytest.approx(res["within_1cm_5deg"])
    assert 0.0 <= res["ece"] <= 1.0
    assert Path(res["files"]["reliability_png"]).read_bytes()[:4] == b"\x89PNG"
    assert main(["evaluate", str(run), str(data)]) == 0
    table = capsys.readouterr().out
    assert "calibration error (ECE)" in table and "declined" in table


def test_export_cloud_then_predict(
    run_and_data: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run, data = run_and_data
    for name in ("s.ply", "s.pcd"):
        out = tmp_path / name
        assert main(["export-cloud", str(data), "--sample", "2", "--out", str(out)]) == 0
        assert capsys.readouterr().out.strip() == str(out)
        assert np.allclose(read_cloud(out).points, read_cloud(data / "clouds" / "000002.ply")
                           .points, equal_nan=True)
    _, a = _predict_json(capsys, str(run), str(tmp_path / "s.ply"), "--dataset", str(data))
    _, b = _predict_json(capsys, str(run), "--dataset", str(data), "--sample", "2")
    assert a[0]["x_m"] == b[0]["x_m"] and a[0]["confidence"] == b[0]["confidence"]
    base = tmp_path / "b.ply"
    assert main(["export-cloud", str(data), "--sample", "2", "--out", str(base),
                 "--frame", "base"]) == 0
    pts = read_cloud(base).points
    ok = np.isfinite(pts[:, 0])
    assert np.all(pts[ok, 2] > -0.05)  # base frame: the bench at z = 0, nothing below it
    assert main(["export-cloud", str(data), "--sample", "99", "--out", str(base)]) == 2
    assert "out of range" in capsys.readouterr().err


def test_a_damaged_bag_answers_every_cloud_left_and_exits_2(
    run_and_data: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    pytest.importorskip("rosbags")
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "sensing"))
    from damaged_recordings import corrupt_ros1_chunk, rechunk_ros1, ros1_chunks

    from posevox.sensing.bags import write_bag_clouds

    run, data = run_and_data
    T = camera_T_c2b()
    rng = np.random.default_rng(7)
    clouds = [PointCloud(scene_points_c(rng, 0.3 + 0.04 * k, 0.25, 10.0 * k, T),
                         stamp_ns=1_700_000_000_000_000_000 + k) for k in range(8)]
    write_bag_clouds(tmp_path / "src.bag", "/cam/points", clouds)
    bag = tmp_path / "rec.bag"
    rechunk_ros1(tmp_path / "src.bag", bag, "lz4", chunk_bytes=150_000)  # 2 clouds a chunk
    chunks = ros1_chunks(bag, "lz4")
    assert [len(c.stamps) for c in chunks] == [2, 2, 2, 2]
    whole = bag.read_bytes()
    # cut short (a killed recorder): every whole cloud before the cut answered, exit 0
    cut = tmp_path / "cut.bag"
    cut.write_bytes(whole[: (chunks[2].data_pos + chunks[2].data_end) // 2])
    rc, out = _predict_json(capsys, str(run), str(cut), "--dataset", str(data),
                            "--min-confidence", "0")
    assert rc == 0 and [e["frame"] for e in out] == [0, 1, 2, 3]
    assert all("error" not in e for e in out)
    # one chunk corrupted: its two clouds lost, the others answered, exit 2, said on stderr
    corrupt_ros1_chunk(bag, chunks[1], "lz4")
    rc = main(["predict", str(run), str(bag), "--dataset", str(data), "--min-confidence", "0",
               "--json"])
    printed = capsys.readouterr()
    out = json.loads(printed.out)
    assert rc == 2 and [e["frame"] for e in out] == [0, 1, 4, 5, 6, 7]
    assert all("error" not in e for e in out)
    assert f"posevox predict: note: {bag}: chunk 1 at byte {chunks[1].pos}" in printed.err
    assert f"posevox predict: {bag}: a damaged recording, 2 clouds lost" in printed.err
