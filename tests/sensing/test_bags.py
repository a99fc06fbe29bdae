"""ROS recordings: round trips in the three storage formats, other layouts, and bad input."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from posevox.errors import CloudError, InputError, PoseVoxError
from posevox.sensing.bags import (
    BAG_FORMATS,
    POINTCLOUD2,
    bag_topics,
    iter_bag_clouds,
    read_bag_clouds,
    write_bag_clouds,
)
from posevox.sensing.cloud import PointCloud

pytest.importorskip("rosbags")
from rosbags.rosbag1 import Writer as Writer1
from rosbags.typesys import Stores, get_typestore

TOPIC = "/kinect2/sd/points"
T0_NS = 1_700_000_000_123_456_789


def _clouds(n: int, h: int = 6, w: int = 8, seed: int = 0) -> list[PointCloud]:
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        P = rng.random((h * w, 6)).astype(np.float32)
        P[:, :3] = P[:, :3] * 2 - 1
        P[::5, :3] = np.nan  # Kinect holes: is_dense false
        out.append(PointCloud(P, shape=(h, w), stamp_ns=T0_NS + k * 33_333_333))
    return out


def _path(tmp_path: Path, fmt: str) -> Path:
    return tmp_path / ("rec.bag" if fmt == "ros1" else f"rec_{fmt}")


@pytest.mark.parametrize("fmt", BAG_FORMATS)
def test_round_trip_each_storage(tmp_path: Path, fmt: str) -> None:
    clouds = _clouds(3)
    path = _path(tmp_path, fmt)
    assert write_bag_clouds(path, TOPIC, clouds, fmt=fmt) == 3
    assert bag_topics(path)[TOPIC].msgtype == POINTCLOUD2
    assert bag_topics(path)[TOPIC].count == 3
    got = read_bag_clouds(path, TOPIC)
    assert len(got) == 3
    for a, b in zip(clouds, got):
        assert b.stamp_ns == a.stamp_ns
        assert b.shape == (6, 8)
        assert b.has_colour
        np.testing.assert_array_equal(a.points[:, :3], b.points[:, :3])  # exact, NaN in place
        assert np.abs(a.points[:, 3:] - b.points[:, 3:]).max() <= 0.5 / 255 + 1e-6


def test_bare_mcap_file_reads(tmp_path: Path) -> None:
    path = _path(tmp_path, "mcap")
    write_bag_clouds(path, TOPIC, _clouds(2), fmt="mcap")
    mcap = next(path.glob("*.mcap"))
    assert [c.stamp_ns for c in iter_bag_clouds(mcap, TOPIC)] == [T0_NS, T0_NS + 33_333_333]


def test_one_full_kinect_frame(tmp_path: Path) -> None:
    (cloud,) = _clouds(1, h=424, w=512)
    write_bag_clouds(tmp_path / "k.bag", TOPIC, [cloud])
    (got,) = read_bag_clouds(tmp_path / "k.bag", TOPIC)
    assert got.points.shape == (424 * 512, 6) and got.shape == (424, 512)
    np.testing.assert_array_equal(cloud.points[:, :3], got.points[:, :3])


# -- other layouts, written as raw PointCloud2 messages -------------------------------------------


def _msg(
    typestore: Any,
    fields: list[tuple[str, int, int]],
    data: np.ndarray,
    *,
    h: int,
    w: int,
    point_step: int,
    row_step: int,
    big: bool = False,
    stamp_ns: int = T0_NS,
    ros1: bool = True,
) -> Any:
    t = typestore.types
    stamp = t["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9)
    header = (
        t["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id="cam")
        if ros1
        else t["std_msgs/msg/Header"](stamp=stamp, frame_id="cam")
    )
    pf = [
        t["sensor_msgs/msg/PointField"](name=n, offset=o, datatype=d, count=1) for n, o, d in fields
    ]
    return t["sensor_msgs/msg/PointCloud2"](
        header=header,
        height=h,
        width=w,
        fields=pf,
        is_bigendian=big,
        point_step=point_step,
        row_step=row_step,
        data=np.ascontiguousarray(data).view(np.uint8).reshape(-1),
        is_dense=False,
    )


def _write_raw(path: Path, msgs: list, topic: str = TOPIC, msgtype: str = POINTCLOUD2) -> None:
    ts = get_typestore(Stores.ROS1_NOETIC)
    with Writer1(path) as writer:
        conn = writer.add_connection(topic, msgtype, typestore=ts)
        for k, m in enumerate(msgs):
            writer.write(conn, T0_NS + k, ts.serialize_ros1(m, msgtype))


def test_float64_big_endian_padded_rows_rgba(tmp_path: Path) -> None:
    ts = get_typestore(Stores.ROS1_NOETIC)
    h, w, step = 3, 4, 40
    row_step = w * step + 8  # padded rows
    xyz = np.arange(h * w * 3, dtype=np.float64).reshape(h, w, 3) / 10
    raw = np.zeros((h, row_step), np.uint8)
    rgba = np.uint32(0xFF204080)  # a=255 r=0x20 g=0x40 b=0x80
    for i in range(h):
        for j in range(w):
            base = j * step
            raw[i, base : base + 24] = np.frombuffer(xyz[i, j].astype(">f8").tobytes(), np.uint8)
            raw[i, base + 32 : base + 36] = np.frombuffer(
                np.array([rgba], ">u4").tobytes(), np.uint8
            )
    fields = [("x", 0, 8), ("y", 8, 8), ("z", 16, 8), ("rgba", 32, 6)]
    _write_raw(
        tmp_path / "o.bag",
        [_msg(ts, fields, raw, h=h, w=w, point_step=step, row_step=row_step, big=True)],
    )
    (c,) = read_bag_clouds(tmp_path / "o.bag", TOPIC)
    np.testing.assert_allclose(c.points[:, :3], xyz.reshape(-1, 3).astype(np.float32))
    np.testing.assert_allclose(c.points[0, 3:], np.array([0x20, 0x40, 0x80]) / 255, atol=1e-6)
    assert c.shape == (3, 4)


def test_unorganised_without_colour_and_separate_rgb(tmp_path: Path) -> None:
    ts = get_typestore(Stores.ROS1_NOETIC)
    xyz = np.random.default_rng(1).random((10, 3)).astype(np.float32)
    plain = _msg(
        ts, [("x", 0, 7), ("y", 4, 7), ("z", 8, 7)], xyz, h=1, w=10, point_step=12, row_step=120
    )
    rec = np.zeros(
        10,
        dtype=[
            ("x", "<f4"),
            ("y", "<f4"),
            ("z", "<f4"),
            ("r", "u1"),
            ("g", "u1"),
            ("b", "u1"),
            ("pad", "u1"),
        ],
    )
    rec["x"], rec["y"], rec["z"] = xyz.T
    rec["r"], rec["g"], rec["b"] = 255, 0, 51
    sep = _msg(
        ts,
        [("x", 0, 7), ("y", 4, 7), ("z", 8, 7), ("r", 12, 2), ("g", 13, 2), ("b", 14, 2)],
        rec,
        h=1,
        w=10,
        point_step=16,
        row_step=160,
    )
    _write_raw(tmp_path / "u.bag", [plain, sep])
    a, b = read_bag_clouds(tmp_path / "u.bag", TOPIC)
    assert a.shape is None and not a.has_colour and np.all(a.points[:, 3:] == 0.5)
    np.testing.assert_array_equal(a.points[:, :3], xyz)
    assert b.has_colour
    np.testing.assert_allclose(b.points[:, 3:], np.tile([1.0, 0.0, 0.2], (10, 1)), atol=1e-6)


# -- bad input ------------------------------------------------------------------------------------


def test_missing_topic_is_named(tmp_path: Path) -> None:
    write_bag_clouds(tmp_path / "r.bag", TOPIC, _clouds(1))
    with pytest.raises(InputError, match=r"r\.bag: no topic '/other'.*/kinect2/sd/points"):
        read_bag_clouds(tmp_path / "r.bag", "/other")


def test_topic_of_another_type(tmp_path: Path) -> None:
    ts = get_typestore(Stores.ROS1_NOETIC)
    with Writer1(tmp_path / "s.bag") as writer:
        conn = writer.add_connection("/chatter", "std_msgs/msg/String", typestore=ts)
        writer.write(
            conn,
            1,
            ts.serialize_ros1(ts.types["std_msgs/msg/String"](data="hi"), "std_msgs/msg/String"),
        )
    with pytest.raises(
        InputError, match="holds std_msgs/msg/String, expected sensor_msgs/msg/PointCloud2"
    ):
        read_bag_clouds(tmp_path / "s.bag", "/chatter")


def test_cloud_without_z_names_message_index(tmp_path: Path) -> None:
    ts = get_typestore(Stores.ROS1_NOETIC)
    good = _msg(
        ts,
        [("x", 0, 7), ("y", 4, 7), ("z", 8, 7)],
        np.zeros((4, 3), np.float32),
        h=1,
        w=4,
        point_step=12,
        row_step=48,
    )
    bad = _msg(
        ts,
        [("x", 0, 7), ("y", 4, 7)],
        np.zeros((4, 3), np.float32),
        h=1,
        w=4,
        point_step=12,
        row_step=48,
    )
    _write_raw(tmp_path / "z.bag", [good, bad])
    with pytest.raises(CloudError, match=r"z\.bag: /kinect2/sd/points message 1: .*no z field"):
        read_bag_clouds(tmp_path / "z.bag", TOPIC)


def test_short_data_is_refused(tmp_path: Path) -> None:
    ts = get_typestore(Stores.ROS1_NOETIC)
    short = _msg(
        ts,
        [("x", 0, 7), ("y", 4, 7), ("z", 8, 7)],
        np.zeros((3, 3), np.float32),
        h=1,
        w=4,
        point_step=12,
        row_step=48,
    )
    _write_raw(tmp_path / "s.bag", [short])
    with pytest.raises(CloudError, match="message 0: data has 36 bytes, expected at least 48"):
        read_bag_clouds(tmp_path / "s.bag", TOPIC)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="no such recording"):
        read_bag_clouds(tmp_path / "nope.bag", TOPIC)


def _payload_file(path: Path) -> Path:
    return path if path.is_file() else next(p for p in path.iterdir() if p.name != "metadata.yaml")


@pytest.mark.parametrize("fmt", BAG_FORMATS)
@settings(
    max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(data=st.data())
def test_truncated_and_mutated_bags_raise_named_errors(
    tmp_path_factory: pytest.TempPathFactory, fmt: str, data: st.DataObject
) -> None:
    root = tmp_path_factory.mktemp("bag")
    path = _path(root, fmt)
    write_bag_clouds(path, TOPIC, _clouds(2, h=2, w=3), fmt=fmt)
    target = _payload_file(path)
    blob = bytearray(target.read_bytes())
    if data.draw(st.booleans(), label="truncate"):
        blob = blob[: data.draw(st.integers(0, len(blob) - 1), label="cut")]
    else:
        for _ in range(data.draw(st.integers(1, 8), label="n_mutations")):
            i = data.draw(st.integers(0, len(blob) - 1), label="at")
            blob[i] = data.draw(st.integers(0, 255), label="byte")
    target.write_bytes(bytes(blob))
    try:
        clouds = read_bag_clouds(path, TOPIC)
    except PoseVoxError as err:
        assert str(path) in str(err) and "\n" not in str(err)
    else:  # a mutation that keeps the file valid must still give well-formed clouds
        for c in clouds:
            assert c.points.ndim == 2 and c.points.shape[1] == 6 and c.points.dtype == np.float32
