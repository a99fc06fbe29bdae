"""bench/latency_real.py on tiny data: a foreign bag that posevox reads back point for point, a
folder of copies of one frame, and ``posevox run``'s chain on both with every stage named."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "training"))

from synthetic_scenes import camera_T_c2b, organised_scene_c, write_dataset

import latency_real as lr
from posevox.calibration.io import Calibration, save_calibration
from posevox.sensing.camera import Intrinsics
from posevox.sensing.cloud import PointCloud
from posevox.sensing.files import write_ply
from posevox.sensing.sources import BagSource
from posevox.training import train

K = Intrinsics(width=96, height=72, fx=90.0, fy=90.0, cx=48.0, cy=36.0)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    pytest.importorskip("onnxruntime")
    base = tmp_path_factory.mktemp("latency_real")
    data = write_dataset(base / "data", 16, seed=3)
    run = train(data, base / "run", epochs=1, progress=False)
    T = camera_T_c2b()
    clouds = [PointCloud(organised_scene_c(T, K, seed=s), shape=(K.height, K.width))
              for s in range(2)]
    bag = lr.write_foreign_bag(base / "foreign.bag", clouds, 5)
    calib = base / "calib.yaml"
    save_calibration(calib, Calibration(T_c2b=T, intrinsics=K))
    frame = base / "frame"
    frame.mkdir()
    P = clouds[0].points
    write_ply(frame / "scene.ply", P[np.isfinite(P[:, 2])])
    save_calibration(frame / "calib.yaml", Calibration(T_c2b=T, intrinsics=K))
    np.save(base / "cloud0.npy", P)
    return {"run": run, "bag": bag, "calib": calib, "frame": frame, "base": base,
            "cloud0": base / "cloud0.npy"}


def test_the_foreign_bag_reads_back_point_for_point(tiny: dict[str, Path]) -> None:
    from rosbags.rosbag1 import Reader

    with Reader(tiny["bag"]) as r:
        assert [c.msgtype for c in r.connections] == ["sensor_msgs/msg/PointCloud2"]
        assert r.message_count == 5
        conn, _, data = next(r.messages())
    from rosbags.typesys import Stores, get_typestore

    msg: Any = get_typestore(Stores.ROS1_NOETIC).deserialize_ros1(data, conn.msgtype)
    # iai_kinect2's layout: 32-byte points, rgb a packed float32 at 16 after padding
    assert msg.point_step == 32 and msg.row_step == 32 * K.width
    assert [(f.name, f.offset, f.datatype) for f in msg.fields] == [
        ("x", 0, 7), ("y", 4, 7), ("z", 8, 7), ("rgb", 16, 7)]
    raw = tiny["bag"].read_bytes()
    assert b"compression=lz4" in raw and b"compression=none" not in raw  # LZ4 chunks
    src = BagSource(tiny["bag"], lr.BAG_TOPIC)
    frames = list(src)
    src.close()
    assert len(frames) == 5
    P = np.load(tiny["cloud0"])
    got = frames[2].cloud  # the first cloud again, at a fresh stamp
    assert got is not None and got.shape == (K.height, K.width)
    ok = np.isfinite(P[:, 2])
    assert np.array_equal(np.isfinite(got.points[:, 2]), ok)
    assert np.array_equal(got.points[ok, :3], P[ok, :3])
    assert np.abs(got.points[ok, 3:] - P[ok, 3:]).max() <= 0.5 / 255 + 1e-6
    stamps = [f.stamp_ns for f in frames]
    assert stamps[0] is not None and stamps[1] is not None
    assert stamps[1] - stamps[0] == 100_000_000


def _child(tiny: dict[str, Path], source: Path, calib: Path, topic: str | None,
           clock: str = "wall") -> dict[str, Any]:
    args = argparse.Namespace(
        clock=clock, source=str(source), topic=topic, calib=calib, run=str(tiny["run"]),
        refine=False, all_stages=True, backend="auto", prefetch=0,
        lines=tiny["base"] / f"lines_{source.name}.jsonl", frames=4, source_name=source.name,
        config="one", variant="after")
    return lr.child(args)


def test_posevox_run_on_a_foreign_bag_has_every_stage_named(tiny: dict[str, Path]) -> None:
    r = _child(tiny, tiny["bag"], tiny["calib"], lr.BAG_TOPIC)
    assert r["frames"] == 4
    med = r["median_ms"]
    assert set(lr.STAGES) <= set(med)
    assert med["read"] > 0 and med["to_base"] > 0 and med["sinks"] > 0
    # the loop's time holds the read, the chain and the sinks (each timed inside it)
    assert med["in_all"] >= med["chain"] + med["read"] - 1e-6
    assert abs(med["unnamed"]) < med["chain"]
    lines = (tiny["base"] / "lines_foreign.bag.jsonl").read_text().splitlines()
    assert len(lines) == 4
    ms = json.loads(lines[-1])["ms"]
    row = lr.frame_row(ms, 0.1, 50.0)
    assert row["unnamed"] == pytest.approx(
        ms["total"] - sum(ms.get(k, 0.0) for k in lr.NAMED), abs=1e-9)
    assert row["chain"] == pytest.approx(ms["total"] - ms["read"])


def test_a_folder_of_copies_of_one_frame_in_cpu_time(tiny: dict[str, Path]) -> None:
    folder, calib = lr.ycbv_source(tiny["base"] / "work", tiny["frame"], 4)
    assert len(list(folder.glob("*.ply"))) == 4
    r = _child(tiny, folder, calib, None, clock="cpu")
    assert r["frames"] == 4 and r["clock"] == "cpu"
    rows = lr.summarise([{**r, "round": 0}, {**r, "round": 1}])
    assert rows[0]["rounds"] == 2 and rows[0]["median_ms"]["chain"] == pytest.approx(
        r["median_ms"]["chain"], abs=1e-3)
    assert f"| {folder.name} | one | after | cpu | " in lr.table(rows)
