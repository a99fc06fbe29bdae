"""Damaged recordings read for every cloud still in them: a ROS 1 bag cut short (at several
lengths, with and without its index, in LZ4, bz2 and uncompressed chunks) gives every whole
cloud before the cut and one note; a corrupted chunk loses only its clouds, named with its time
span and count; the same for MCAP (bare and in a ROS 2 bag) and ROS 2 sqlite3 rows."""

from __future__ import annotations

import shutil
import struct
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from posevox.errors import InputError, PoseVoxError
from posevox.sensing.bags import write_bag_clouds
from posevox.sensing.cloud import PointCloud
from posevox.sensing.sources import BagSource, open_source

pytest.importorskip("rosbags")
sys.path.insert(0, str(Path(__file__).resolve().parent))
from damaged_recordings import (
    corrupt_mcap_chunk,
    corrupt_ros1_chunk,
    mcap_chunks,
    rechunk_mcap,
    rechunk_ros1,
    ros1_chunks,
)

T0 = 1_700_000_000_000_000_000
TOPIC = "/cam/points"
N = 12


def _clouds(n: int = N, n_points: int = 500, seed: int = 0) -> list[PointCloud]:
    """Clouds of 16 kB messages: three to a 40 kB chunk."""
    rng = np.random.default_rng(seed)
    return [PointCloud(rng.random((n_points, 6)).astype(np.float32) * 2 - 0.5,
                       stamp_ns=T0 + k * 100_000_000) for k in range(n)]


def _ros1(tmp_path: Path, compression: str) -> Path:
    src, bag = tmp_path / "src.bag", tmp_path / f"{compression}.bag"
    write_bag_clouds(src, TOPIC, _clouds())
    rechunk_ros1(src, bag, compression)
    src.unlink()
    return bag


def _read(path: Path) -> tuple[BagSource, dict[int, np.ndarray]]:
    """The clouds of a recording by stamp (every frame must be a cloud), and the source."""
    src = open_source(path)
    assert isinstance(src, BagSource)
    got: dict[int, np.ndarray] = {}
    stamps = []
    for frame in src:
        assert frame.cloud is not None, frame.error
        assert frame.cloud.stamp_ns is not None
        stamps.append(frame.cloud.stamp_ns)
        got[frame.cloud.stamp_ns] = frame.cloud.points
        # the frame's index is its position in the recording, lost clouds counted
        assert frame.index == (frame.cloud.stamp_ns - T0) // 100_000_000
    src.close()
    assert stamps == sorted(stamps), "frames out of order"
    assert len(stamps) == len(got), "a cloud read twice"
    return src, got


def _same(got: dict[int, np.ndarray], whole: dict[int, np.ndarray]) -> None:
    for stamp, points in got.items():
        np.testing.assert_array_equal(points, whole[stamp])


def _when(stamps: tuple[int, ...]) -> str:
    return f"bag time {min(stamps) / 1e9:.3f} to {max(stamps) / 1e9:.3f} s"


def _unindex(blob: bytearray) -> bytearray:
    """The bag header's index_pos set to 0: what ``rosbag record`` leaves until it closes."""
    at = blob.index(b"index_pos=", 13) + len(b"index_pos=")
    blob[at : at + 8] = bytes(8)
    return blob


@pytest.mark.parametrize("compression", ["none", "lz4", "bz2"])
@pytest.mark.parametrize("killed", [False, True], ids=["cut", "killed"])
def test_a_cut_ros1_bag_gives_every_whole_cloud_before_the_cut(
    tmp_path: Path, compression: str, killed: bool
) -> None:
    bag = _ros1(tmp_path, compression)
    chunks = ros1_chunks(bag, compression)
    assert len(chunks) >= 4
    _, whole = _read(bag)
    assert len(whole) == N
    blob = bytearray(bag.read_bytes())
    if killed:
        blob = _unindex(blob)
    c1, c2, c3 = chunks[1], chunks[2], chunks[3]
    cuts = [(c1.data_pos + c1.data_end) // 2,  # inside a chunk's data
            c1.data_end + 10,  # inside the index data after it
            c2.pos + 5,  # inside a chunk header
            c3.data_end - 1,  # a byte short of a chunk's end
            chunks[-1].data_end - 1]
    for cut in cuts:
        path = tmp_path / f"cut_{cut}.bag"
        path.write_bytes(bytes(blob[:cut]))
        src, got = _read(path)
        _same(got, whole)
        whole_chunks = [s for c in chunks if c.data_end <= cut for s in c.stamps]
        if compression == "none":  # every message whose record is whole
            want = [s for c in chunks for s, end in zip(c.stamps, c.record_ends) if end <= cut]
        else:  # a compressed chunk cut in two gives what its stream decompresses to
            cut_chunk = next((c for c in chunks if c.data_pos < cut < c.data_end), None)
            more = list(cut_chunk.stamps) if cut_chunk is not None else []
            want = sorted(got)
            assert set(want) - set(whole_chunks) <= set(more)
        assert sorted(got) == want and set(whole_chunks) <= set(got), (cut, len(got))
        assert sorted(got) == sorted(whole)[: len(got)]
        assert len(src.notes) == 1, src.notes
        note = src.notes[0]
        assert note.startswith(f"{path}: cut short at {cut} bytes")
        assert "as `rosbag reindex` would: every whole message before the cut was read" in note
        assert f"{len(got)} messages ({len(got)} on {TOPIC})" in note
        assert not src.damaged and src.lost == 0


def test_a_chunk_the_recorder_never_closed_is_read_to_the_end(tmp_path: Path) -> None:
    # rosbag record writes a chunk's sizes when it closes the chunk: killed, they stay 0
    bag = _ros1(tmp_path, "none")
    chunks = ros1_chunks(bag, "none")
    _, whole = _read(bag)
    c = chunks[2]
    cut = c.record_ends[1] + 7  # two whole messages of the chunk, the third cut
    blob = _unindex(bytearray(bag.read_bytes()))[:cut]
    head_len = struct.unpack_from("<I", blob, c.pos)[0]
    header = blob[c.pos + 4 : c.pos + 4 + head_len]
    at = header.index(b"size=") + 5
    blob[c.pos + 4 + at : c.pos + 8 + at] = bytes(4)
    blob[c.pos + 4 + head_len : c.pos + 8 + head_len] = bytes(4)  # data_len
    path = tmp_path / "killed.bag"
    path.write_bytes(bytes(blob))
    src, got = _read(path)
    assert sorted(got) == sorted(whole)[: 3 * 2 + 2]
    _same(got, whole)
    assert "cut short" in src.notes[0] and "inside chunk 2" in src.notes[0]


@pytest.mark.parametrize("compression", ["none", "lz4", "bz2"])
@pytest.mark.parametrize("indexed", [True, False], ids=["index", "no-index"])
def test_a_damaged_chunk_loses_only_its_clouds(
    tmp_path: Path, compression: str, indexed: bool
) -> None:
    bag = _ros1(tmp_path, compression)
    chunks = ros1_chunks(bag, compression)
    _, whole = _read(bag)
    k = 2
    corrupt_ros1_chunk(bag, chunks[k], compression)
    if not indexed:  # the index gone too: the counts come from the index data after the chunk
        blob = _unindex(bytearray(bag.read_bytes()))
        end = max(c.data_end for c in chunks)
        nxt = blob.find(b"\x04\x00\x00\x00op=\x07", end)  # the index's first connection
        bag.write_bytes(bytes(blob[: nxt - 4]))
    lost = chunks[k].stamps if compression != "none" else chunks[k].stamps[1:2]
    src, got = _read(bag)
    assert sorted(got) == [s for s in sorted(whole) if s not in lost]
    _same(got, whole)
    assert src.damaged and src.lost == len(lost)
    (note,) = [n for n in src.notes if "unreadable" in n]
    n = len(lost)
    assert note.startswith(f"{bag}: chunk {k} at byte {chunks[k].pos} ({_when(chunks[k].stamps)}")
    assert f"{n} message{'s' if n > 1 else ''}: {n} on {TOPIC}) unreadable: " in note
    assert note.endswith("skipped, reading went on after it")
    if not indexed:
        assert any(n.startswith(f"{bag}: no index (") for n in src.notes)


@pytest.mark.parametrize("indexed", [True, False], ids=["index", "no-index"])
def test_a_damaged_chunk_header_loses_that_chunk(tmp_path: Path, indexed: bool) -> None:
    bag = _ros1(tmp_path, "lz4")
    chunks = ros1_chunks(bag, "lz4")
    _, whole = _read(bag)
    blob = bytearray(bag.read_bytes())
    blob[chunks[1].pos + 3] ^= 0x40  # the chunk record's header length
    if not indexed:
        blob = _unindex(blob)
    bag.write_bytes(bytes(blob))
    src, got = _read(bag)
    assert sorted(got) == [s for s in sorted(whole) if s not in chunks[1].stamps]
    _same(got, whole)
    assert src.lost == 3
    (note,) = [n for n in src.notes if "unreadable" in n]
    assert note.startswith(f"{bag}: chunk 1 at byte {chunks[1].pos} ({_when(chunks[1].stamps)}")
    assert f"; 3 messages: 3 on {TOPIC}) unreadable: " in note


def test_what_is_not_a_bag_is_refused_with_its_name(tmp_path: Path) -> None:
    junk = tmp_path / "junk.bag"
    junk.write_bytes(b"not a bag at all\n" * 10)
    with pytest.raises(InputError, match=r"junk\.bag: not a readable ROS 1 bag"):
        open_source(junk)
    header_only = tmp_path / "empty.bag"
    header_only.write_bytes(b"#ROSBAG V2.0\n" + bytes(30))
    with pytest.raises(InputError, match=r"empty\.bag: not a readable ROS 1 bag"):
        open_source(header_only)


@pytest.mark.parametrize("compression", ["none", "lz4", "bz2"])
@settings(max_examples=15, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_any_damage_is_read_without_a_traceback(
    tmp_path_factory: pytest.TempPathFactory, compression: str, data: st.DataObject
) -> None:
    root = tmp_path_factory.mktemp("bag")
    bag = _ros1(root, compression)
    blob = bytearray(bag.read_bytes())
    for _ in range(data.draw(st.integers(0, 6), label="n_flips")):
        i = data.draw(st.integers(13, len(blob) - 1), label="at")
        blob[i] ^= data.draw(st.integers(1, 255), label="xor")
    if data.draw(st.booleans(), label="cut"):
        blob = blob[: data.draw(st.integers(0, len(blob) - 1), label="cut_at")]
    bag.write_bytes(bytes(blob))
    try:
        src = open_source(bag)
    except PoseVoxError as err:
        assert str(bag) in str(err) and "\n" not in str(err)
        return
    frames = list(src)
    src.close()
    assert len(frames) <= N
    for f in frames:
        assert (f.cloud is None) != (f.error is None)
        if f.cloud is not None:
            assert f.cloud.points.ndim == 2 and f.cloud.points.shape[1] == 6
    for note in src.notes:
        assert note.startswith(str(bag)) and "\n" not in note


# ---------------------------------------------------------------- ROS 2: MCAP and sqlite3


def _mcap(tmp_path: Path, compression: str) -> Path:
    pytest.importorskip("mcap")
    folder = tmp_path / "src"
    write_bag_clouds(folder, TOPIC, _clouds(), fmt="mcap")
    out = tmp_path / f"{compression}.mcap"
    rechunk_mcap(next(folder.glob("*.mcap")), out, compression)
    shutil.rmtree(folder)
    return out


@pytest.mark.parametrize("compression", ["lz4", "zstd", "none"])
def test_a_damaged_mcap_chunk_loses_only_its_clouds(tmp_path: Path, compression: str) -> None:
    path = _mcap(tmp_path, compression)
    chunks = mcap_chunks(path)
    assert len(chunks) >= 4
    _, whole = _read(path)
    assert len(whole) == N
    corrupt_mcap_chunk(path, chunks[2])
    src, got = _read(path)
    assert sorted(got) == [s for s in sorted(whole) if s not in chunks[2].stamps]
    _same(got, whole)
    assert src.damaged and src.lost == len(chunks[2].stamps) == 3
    (note,) = src.notes
    assert note.startswith(f"{path}: chunk at byte {chunks[2].pos} ({_when(chunks[2].stamps)}")
    assert f"3 messages: 3 on {TOPIC}) unreadable: " in note


def test_a_damaged_chunk_of_a_ros2_mcap_bag(tmp_path: Path) -> None:
    pytest.importorskip("mcap")
    folder = tmp_path / "rec"
    write_bag_clouds(folder, TOPIC, _clouds(), fmt="mcap")
    inner = next(folder.glob("*.mcap"))
    rechunk_mcap(inner, tmp_path / "re.mcap", "zstd")
    shutil.move(tmp_path / "re.mcap", inner)
    chunks = mcap_chunks(inner)
    _, whole = _read(folder)
    corrupt_mcap_chunk(inner, chunks[1])
    src, got = _read(folder)
    assert src.kind == "mcap"
    assert sorted(got) == [s for s in sorted(whole) if s not in chunks[1].stamps]
    assert src.lost == 3 and any(f"chunk at byte {chunks[1].pos}" in n for n in src.notes)


def test_a_cut_mcap_gives_every_whole_cloud_before_the_cut(tmp_path: Path) -> None:
    path = _mcap(tmp_path, "lz4")
    chunks = mcap_chunks(path)
    _, whole = _read(path)
    blob = path.read_bytes()
    for cut in (chunks[1].data_end + 3, (chunks[2].pos + chunks[2].data_end) // 2,
                chunks[-1].data_end - 1):
        cut_path = tmp_path / f"cut_{cut}.mcap"
        cut_path.write_bytes(blob[:cut])
        src, got = _read(cut_path)
        want = [s for c in chunks if c.data_end <= cut for s in c.stamps]
        assert sorted(got) == want
        _same(got, whole)
        assert not src.damaged and any(f"cut at {cut} bytes" in n for n in src.notes)


def _db3_page_of(db3: Path, raw: bytes) -> int:
    """The sqlite page holding the middle of a message's payload (an overflow page)."""
    blob = db3.read_bytes()
    page = struct.unpack(">H", blob[16:18])[0]
    at = blob.index(raw[len(raw) // 2 : len(raw) // 2 + 64])
    return at // page * page


def test_a_damaged_sqlite3_row_loses_only_its_cloud(tmp_path: Path) -> None:
    from rosbags.highlevel import AnyReader

    folder = tmp_path / "rec"
    write_bag_clouds(folder, TOPIC, _clouds(6, n_points=2000), fmt="sqlite3")
    _, whole = _read(folder)
    db3 = next(folder.glob("*.db3"))
    with AnyReader([folder]) as reader:
        raws = [bytes(raw) for _, _, raw in reader.messages()]
    start = _db3_page_of(db3, raws[3])
    blob = bytearray(db3.read_bytes())
    for k in range(4):  # the overflow page's pointer to the next one
        blob[start + k] ^= 0xFF
    db3.write_bytes(bytes(blob))
    src, got = _read(folder)
    lost = sorted(whole)[3]
    assert sorted(got) == [s for s in sorted(whole) if s != lost]
    _same(got, whole)
    assert src.damaged and src.lost == 1
    (note,) = src.notes
    assert note.startswith(f"{db3}: row 4 (bag time {lost / 1e9:.3f} s, 0.3 s in; 1 message")


def test_a_ros2_bag_without_metadata_is_read_row_by_row(tmp_path: Path) -> None:
    # what a killed `ros2 bag record` (Humble) leaves: the database, no metadata.yaml
    folder = tmp_path / "rec"
    write_bag_clouds(folder, TOPIC, _clouds(4), fmt="sqlite3")
    _, whole = _read(folder)
    (folder / "metadata.yaml").unlink()
    src, got = _read(folder)
    assert sorted(got) == sorted(whole) and len(src) == 4
    _same(got, whole)
    assert not src.damaged and "read row by row" in src.notes[0]
