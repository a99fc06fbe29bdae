"""Sources: every kind opens, yields its frames in order with stamps; a frame that cannot be read
is yielded with its reason and the stream goes on; a source that cannot be opened is one line."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from posevox.errors import InputError
from posevox.sensing.bags import BAG_FORMATS, write_bag_clouds
from posevox.sensing.camera import Intrinsics
from posevox.sensing.cloud import PointCloud
from posevox.sensing.files import write_pcd, write_ply
from posevox.sensing.images import write_depth_png, write_rgb_png
from posevox.sensing.sources import (
    BagSource,
    CloudFolderSource,
    NpzSource,
    RGBDFolderSource,
    SourceFrame,
    open_source,
    prefetch,
)

pytest.importorskip("rosbags")
from rosbags.rosbag1 import Writer as Writer1
from rosbags.typesys import Stores, get_typestore

T0 = 1_700_000_000_000_000_000
TOPIC = "/cam/points"


def _clouds(n: int, n_points: int = 48, seed: int = 0) -> list[PointCloud]:
    rng = np.random.default_rng(seed)
    return [
        PointCloud(rng.random((n_points, 6)).astype(np.float32), stamp_ns=T0 + k * 100_000_000)
        for k in range(n)
    ]


def _pts(frame: SourceFrame) -> np.ndarray:
    assert frame.cloud is not None, frame.error
    return frame.cloud.points


@pytest.mark.parametrize("fmt", BAG_FORMATS)
def test_each_recording_kind_in_order(tmp_path: Path, fmt: str) -> None:
    clouds = _clouds(5)
    path = tmp_path / ("r.bag" if fmt == "ros1" else f"r_{fmt}")
    write_bag_clouds(path, TOPIC, clouds, fmt=fmt)
    with open_source(path) as src:  # the only PointCloud2 topic is taken
        assert isinstance(src, BagSource) and src.kind == fmt and len(src) == 5
        frames = list(src)
    assert [f.index for f in frames] == list(range(5))
    assert [f.stamp_ns for f in frames] == [c.stamp_ns for c in clouds]
    for f, c in zip(frames, clouds):
        assert f.error is None and f.cloud is not None and f.message is not None
        np.testing.assert_array_equal(f.cloud.points[:, :3], c.points[:, :3])
    if fmt == "mcap":  # the bare .mcap inside the bag folder opens on its own too
        bare = next(path.glob("*.mcap"))
        assert [f.stamp_ns for f in open_source(bare)] == [c.stamp_ns for c in clouds]


def _msg(ts: object, fields: list[str], n: int, stamp_ns: int) -> object:
    t = ts.types  # type: ignore[attr-defined]
    stamp = t["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9)
    pf = [
        t["sensor_msgs/msg/PointField"](name=name, offset=4 * k, datatype=7, count=1)
        for k, name in enumerate(fields)
    ]
    data = np.random.default_rng(0).random((n, len(fields))).astype(np.float32)
    return t["sensor_msgs/msg/PointCloud2"](
        header=t["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id="cam"),
        height=1, width=n, fields=pf, is_bigendian=False, point_step=4 * len(fields),
        row_step=4 * len(fields) * n, data=data.view(np.uint8).reshape(-1), is_dense=True,
    )


def _mixed_bag(path: Path) -> None:
    """Clouds on TOPIC (message 1 lacks z), a String topic between them."""
    ts = get_typestore(Stores.ROS1_NOETIC)
    pc2 = "sensor_msgs/msg/PointCloud2"
    with Writer1(path) as w:
        cc = w.add_connection(TOPIC, pc2, typestore=ts)
        sc = w.add_connection("/chatter", "std_msgs/msg/String", typestore=ts)
        for k in range(3):
            fields = ["x", "y"] if k == 1 else ["x", "y", "z"]
            w.write(cc, T0 + 10 * k, ts.serialize_ros1(_msg(ts, fields, 8, T0 + 10 * k), pc2))
            s = ts.types["std_msgs/msg/String"](data=f"hi {k}")
            w.write(sc, T0 + 10 * k + 5, ts.serialize_ros1(s, "std_msgs/msg/String"))


def test_bad_message_is_a_frame_with_its_reason_and_the_stream_goes_on(tmp_path: Path) -> None:
    _mixed_bag(tmp_path / "m.bag")
    src = open_source(tmp_path / "m.bag", topic=TOPIC)
    other: list[str] = []
    src.passthrough = lambda m: other.append(m.topic)
    frames = list(src)
    assert [f.index for f in frames] == [0, 1, 2]
    assert frames[0].cloud is not None and frames[2].cloud is not None
    err = frames[1].error
    assert frames[1].cloud is None and err is not None
    assert "m.bag" in err and "message 1" in err and "no z" in err
    assert frames[1].stamp_ns == T0 + 10  # the header still parses
    assert other == ["/chatter"] * 3


def test_topics_are_listed_when_wrong(tmp_path: Path) -> None:
    _mixed_bag(tmp_path / "m.bag")
    with pytest.raises(InputError, match=r"no topic '/nope' \(topics: /cam/points \(sensor_msgs"):
        open_source(tmp_path / "m.bag", topic="/nope")
    with pytest.raises(InputError, match="holds std_msgs/msg/String"):
        open_source(tmp_path / "m.bag", topic="/chatter")
    two = tmp_path / "two.bag"
    ts = get_typestore(Stores.ROS1_NOETIC)
    with Writer1(two) as w:
        for t in ("/a", "/b"):
            c = w.add_connection(t, "sensor_msgs/msg/PointCloud2", typestore=ts)
            w.write(c, T0, ts.serialize_ros1(_msg(ts, ["x", "y", "z"], 4, T0),
                                             "sensor_msgs/msg/PointCloud2"))
    with pytest.raises(InputError, match="several PointCloud2 topics; choose one with --topic"):
        open_source(two)
    with pytest.raises(InputError, match="no such file"):
        open_source(tmp_path / "missing.bag")
    (tmp_path / "junk.bag").write_bytes(b"#ROSBAG V2.0\n" + b"\x00" * 50)
    with pytest.raises(InputError, match=r"junk\.bag: not a readable"):
        open_source(tmp_path / "junk.bag")


def test_half_written_mcap_yields_what_is_readable(tmp_path: Path) -> None:
    pytest.importorskip("mcap")
    clouds = _clouds(12, n_points=20_000)  # 640 kB messages: several chunks
    write_bag_clouds(tmp_path / "rec", TOPIC, clouds, fmt="mcap")
    whole = next((tmp_path / "rec").glob("*.mcap")).read_bytes()
    cut = tmp_path / "killed.mcap"
    cut.write_bytes(whole[: len(whole) * 2 // 3])  # no summary, no footer, a chunk cut in two
    src = open_source(cut)
    frames = list(src)
    assert 3 <= len(frames) < 12
    assert [f.stamp_ns for f in frames] == [c.stamp_ns for c in clouds[: len(frames)]]
    for f, c in zip(frames, clouds):
        assert f.cloud is not None
        np.testing.assert_array_equal(f.cloud.points[:, :3], c.points[:, :3])
    assert any("end magic" in n for n in src.notes) and any("cut at" in n for n in src.notes)
    # a ROS 2 bag folder whose recorder died before writing metadata.yaml
    (tmp_path / "rec" / "metadata.yaml").unlink()
    assert len(list(open_source(tmp_path / "rec"))) == 12
    tiny = tmp_path / "tiny.mcap"
    tiny.write_bytes(whole[:300])
    with pytest.raises(InputError, match=r"tiny\.mcap: a half-written MCAP with no readable"):
        open_source(tiny)


def test_cloud_folder_sorted_by_name_with_stamps_and_a_bad_file(tmp_path: Path) -> None:
    folder = tmp_path / "clouds"
    folder.mkdir()
    clouds = _clouds(3)
    # numbers compare as numbers: 9 before 10
    write_ply(folder / "cloud_9.ply", clouds[0].points)
    write_pcd(folder / "cloud_10.pcd", clouds[1].points)
    (folder / "cloud_11.ply").write_bytes(b"ply\nformat ascii 1.0\nelement vertex 3\n")  # cut
    write_ply(folder / "1700000000.500000000.ply", clouds[2].points)
    (folder / "notes.txt").write_text("ignored")
    src = open_source(folder)
    assert isinstance(src, CloudFolderSource) and len(src) == 4
    frames = list(src)
    assert [f.name for f in frames] == [
        "1700000000.500000000.ply", "cloud_9.ply", "cloud_10.pcd", "cloud_11.ply"
    ]
    assert frames[0].stamp_ns == 1_700_000_000_500_000_000 and frames[1].stamp_ns is None
    assert frames[3].cloud is None and "cloud_11.ply" in (frames[3].error or "")
    np.testing.assert_allclose(_pts(frames[2])[:, :3], clouds[1].points[:, :3], atol=1e-6)
    with pytest.raises(InputError, match="no such file or folder"):
        open_source(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="no frames here"):
        open_source(tmp_path / "empty")


def test_rgbd_pairs_and_npz_captures(tmp_path: Path) -> None:
    intr = Intrinsics(width=16, height=12, fx=20.0, fy=20.0, cx=7.5, cy=5.5)
    folder = tmp_path / "pairs"
    (folder / "rgb").mkdir(parents=True)
    (folder / "depth").mkdir()
    rng = np.random.default_rng(0)
    depths = []
    for k in range(3):
        d = rng.uniform(0.8, 1.2, (12, 16)).astype(np.float32)
        depths.append(d)
        write_rgb_png(folder / "rgb" / f"{k:06d}.png", rng.integers(0, 255, (12, 16, 3), np.uint8))
        write_depth_png(folder / "depth" / f"{k:06d}.png", d)
    with pytest.raises(InputError, match="no intrinsics"):
        open_source(folder)
    (folder / "intrinsics.json").write_text(json.dumps(intr.to_json()))
    src = open_source(folder)
    assert isinstance(src, RGBDFolderSource) and len(src) == 3
    frames = list(src)
    assert all(f.cloud is not None and f.cloud.shape == (12, 16) for f in frames)
    np.testing.assert_allclose(_pts(frames[1])[:, 2], depths[1].reshape(-1), atol=6e-4)

    caps = tmp_path / "caps"
    caps.mkdir()
    for k in range(2):
        np.savez(caps / f"cap_{k}.npz", rgb=rng.integers(0, 255, (12, 16, 3), np.uint8),
                 depth_m=depths[k], K=intr.K, stamp_ns=np.int64(T0 + k))
    np.savez(caps / "cap_2.npz", rgb=np.zeros((12, 16, 3), np.uint8))  # no depth_m, no K
    src = open_source(caps)
    assert isinstance(src, NpzSource)
    frames = list(src)
    assert [f.stamp_ns for f in frames[:2]] == [T0, T0 + 1]
    assert frames[2].cloud is None and "cap_2.npz" in (frames[2].error or "")
    np.testing.assert_allclose(_pts(frames[0])[:, 2], depths[0].reshape(-1), atol=1e-6)


def test_prefetch_keeps_order_and_raises_where_the_reader_failed() -> None:
    def frames(n: int, fail_at: int | None = None):  # type: ignore[no-untyped-def]
        for i in range(n):
            if i == fail_at:
                raise InputError(f"frame {i}: broken")
            yield SourceFrame(i, str(i), i)

    assert [f.index for f in prefetch(frames(20), depth=3)] == list(range(20))
    seen = []
    with pytest.raises(InputError, match="frame 5: broken"):
        for f in prefetch(frames(20, fail_at=5)):
            seen.append(f.index)
    assert seen == [0, 1, 2, 3, 4]
    for f in prefetch(frames(1000)):  # stopping early ends the reader
        if f.index == 3:
            break


def test_sim_source_moves_the_object_and_knows_the_truth() -> None:
    from posevox.lab.stream import LabSource
    from posevox.runtime.inputs import open_input

    sim = open_input("sim:mug", sim_frames=3)
    assert isinstance(sim, LabSource) and len(sim) == 3
    with pytest.raises(InputError, match="sim:mug: the lab's camera is opened by posevox"):
        open_source("sim:mug")  # the sensing layer does not know the lab
    src = LabSource("mug", n_frames=12, rate_hz=10.0, rest_s=0.4, move_s=0.4)
    assert src.kind == "sim" and src.T_c2b is not None and len(src) == 12
    frames = list(src)
    truths = np.array([f.truth["mug"] for f in frames])  # type: ignore[index]
    stamps = np.array([f.stamp_ns for f in frames])
    assert np.all(np.diff(stamps) == 100_000_000)  # 10 Hz
    moved = np.abs(np.diff(truths[:, 0])) + np.abs(np.diff(truths[:, 1]))
    assert (moved == 0).sum() >= 4 and (moved > 0).sum() >= 3  # rests and moves
    inside = (truths[:, 0] > 0) & (truths[:, 0] < 1) & (truths[:, 1] > 0) & (truths[:, 1] < 0.5)
    assert inside.all()
    c = frames[0].cloud
    assert c is not None and c.shape == (424, 512) and np.isfinite(c.points[:, 2]).sum() > 50_000
    with pytest.raises(InputError, match="sim: name an object"):
        open_input("sim:")
