"""Damaged recordings made in a test, as real life leaves them: a ROS 1 bag or an MCAP written
with small chunks (LZ4, bz2, zstd or none), then cut short (a killed recorder, a full disk) or
with one chunk corrupted (a bad sector, flipped bytes).

The recordings are written by the project's own writer (:func:`write_bag_clouds`) and then
re-chunked by rosbags' ROS 1 writer or the ``mcap`` package's writer, which take a chunk size
and a compression; where each chunk lies is read back with their readers.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from rosbags.rosbag1 import Reader as Reader1
from rosbags.rosbag1 import Writer as Writer1


@dataclass(frozen=True)
class Chunk:
    """Where a chunk of a recording lies and what it holds.

    Attributes:
        pos: the byte offset of the chunk record; data_pos, data_end: its (compressed) data.
        stamps: the bag times (ns) of its messages, in order.
        record_ends: for an uncompressed ROS 1 chunk, the file offset where each message's
            record ends (else empty); record_starts: where each starts.
    """

    pos: int
    data_pos: int
    data_end: int
    stamps: tuple[int, ...]
    record_starts: tuple[int, ...] = ()
    record_ends: tuple[int, ...] = ()


def rechunk_ros1(
    src: Path, dst: Path, compression: str = "none", chunk_bytes: int = 40_000
) -> None:
    """Copy the ROS 1 bag ``src`` to ``dst`` in chunks of about ``chunk_bytes`` (uncompressed),
    compressed with ``compression`` (``none``, ``lz4`` or ``bz2``), as ``rosbag record
    --chunksize --lz4 / --bz2`` writes them."""
    writer = Writer1(dst)
    if compression != "none":
        writer.set_compression(Writer1.CompressionFormat[compression.upper()])
    writer.chunk_threshold = chunk_bytes
    with Reader1(src) as reader, writer:
        conns = {c.id: writer.add_connection(c.topic, c.msgtype, msgdef=c.msgdef.data,
                                             md5sum=c.digest) for c in reader.connections}
        for c, t, raw in reader.messages():
            writer.write(conns[c.id], t, raw)


def ros1_chunks(path: Path, compression: str) -> list[Chunk]:
    """The chunks of an intact ROS 1 bag written with ``compression``, in file order (through
    rosbags' index)."""
    out = []
    with Reader1(path) as reader:
        entries = sorted((e for idx in reader.indexes.values() for e in idx),
                         key=lambda e: (e.chunk_pos, e.offset))
        for info in sorted(reader.chunk_infos, key=lambda c: c.pos):
            chunk = reader.chunks[info.pos]
            mine = [e for e in entries if e.chunk_pos == info.pos]
            starts: tuple[int, ...] = ()
            ends: tuple[int, ...] = ()
            if compression == "none":  # the records lie in the file as they are
                starts = tuple(chunk.datapos + e.offset for e in mine)
                ends = (*starts[1:], chunk.datapos + chunk.datasize)
            out.append(Chunk(info.pos, chunk.datapos, chunk.datapos + chunk.datasize,
                             tuple(e.time for e in mine), starts, ends))
    return out


def corrupt_ros1_chunk(path: Path, chunk: Chunk, compression: str) -> None:
    """Make one chunk unreadable as a bad sector would: an LZ4 chunk's frame magic, a byte in
    the middle of a bz2 chunk (its block CRC fails), the header length of an uncompressed
    chunk's second message record (that message alone becomes unreadable)."""
    blob = bytearray(path.read_bytes())
    if compression == "lz4":
        for k in range(4):
            blob[chunk.data_pos + k] ^= 0xA5
    elif compression == "bz2":
        blob[(chunk.data_pos + chunk.data_end) // 2] ^= 0xFF
    else:
        blob[chunk.record_starts[1] + 2] ^= 0x5A
    path.write_bytes(bytes(blob))


def rechunk_mcap(src: Path, dst: Path, compression: str, chunk_bytes: int = 40_000) -> None:
    """Copy the MCAP file ``src`` to ``dst`` with the ``mcap`` package's writer: chunks of
    about ``chunk_bytes``, ``compression`` ``lz4``, ``zstd`` or ``none``, chunk CRCs on (as
    ``ros2 bag record`` writes MCAP)."""
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer

    with open(src, "rb") as fi, open(dst, "wb") as fo:
        reader = make_reader(fi)
        kind = CompressionType[compression.upper()]
        writer = Writer(fo, chunk_size=chunk_bytes, compression=kind)
        writer.start(profile="ros2")
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        for schema, channel, msg in reader.iter_messages():
            assert schema is not None
            if schema.id not in schemas:
                schemas[schema.id] = writer.register_schema(schema.name, schema.encoding,
                                                            schema.data)
            if channel.id not in channels:
                channels[channel.id] = writer.register_channel(
                    channel.topic, channel.message_encoding, schemas[schema.id], channel.metadata)
            writer.add_message(channels[channel.id], msg.log_time, msg.data, msg.publish_time)
        writer.finish()


def mcap_chunks(path: Path) -> list[Chunk]:
    """The chunks of an intact MCAP file, in file order (through its summary)."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
        assert summary is not None
        out = []
        for c in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
            stamps: list[int] = []
            for offset in c.message_index_offsets.values():
                f.seek(offset + 1)
                length = int.from_bytes(f.read(8), "little")
                body = f.read(length)
                n = int.from_bytes(body[2:6], "little") // 16
                stamps += [int.from_bytes(body[6 + 16 * k: 14 + 16 * k], "little")
                           for k in range(n)]
            out.append(Chunk(c.chunk_start_offset, c.chunk_start_offset + 9,
                             c.chunk_start_offset + c.chunk_length, tuple(sorted(stamps))))
    return out


def corrupt_mcap_chunk(path: Path, chunk: Chunk) -> None:
    """Flip a byte in the middle of a chunk's records: its CRC (or its decompression) fails."""
    blob = bytearray(path.read_bytes())
    blob[(chunk.data_pos + chunk.data_end) // 2] ^= 0xFF
    path.write_bytes(bytes(blob))
