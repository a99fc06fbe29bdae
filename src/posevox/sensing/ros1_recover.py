"""A ROS 1 bag read record by record from its start, as ``rosbag reindex`` reads it: for a bag
whose index is missing or damaged (a killed ``rosbag record``, a full disk) or whose chunks are.

The format (http://wiki.ros.org/Bags/Format/2.0): after the line ``#ROSBAG V2.0``, records, each
``header_len`` (uint32 little-endian), a header of fields (``field_len`` uint32 then
``name=value``), ``data_len`` (uint32) and the data. The header's one-byte ``op`` says the kind:

====  ============  ==========================================================================
op    record        what the walker takes from it
====  ============  ==========================================================================
0x03  bag header    ``index_pos`` (0 until the recorder closes the bag); padded to 4096 bytes
0x05  chunk         ``compression`` (none, bz2, lz4), ``size`` (uncompressed bytes); the data is
                    connection and message-data records
0x07  connection    ``conn``, ``topic``; the data is a header: ``type``, ``md5sum``,
                    ``message_definition``, ``callerid``, ``latching``
0x02  message data  ``conn``, ``time`` (uint32 s, uint32 ns); the data is the ROS 1 serialised
                    message
0x04  index data    after each chunk, one per connection: ``conn``, ``count``; the data is
                    ``count`` (time, offset) pairs
0x06  chunk info    in the index at ``index_pos``: ``chunk_pos``, ``start_time``, ``end_time``;
                    the data is (conn, count) pairs
====  ============  ==========================================================================

:func:`walk` trusts no length. A chunk that cannot be decompressed or parsed gives a
:class:`Loss`, with its time span and message count where the index data after it or the index
at the end still tell them, and reading goes on: after a damaged record inside a chunk at the
chunk's next valid record, after a damaged chunk header at the next valid record of the file
(:func:`find_record` scans for one). A chunk is decompressed as a stream, so the whole messages
before a corrupt byte, or before the end of a cut file, come out. A cut file ends with a
:class:`Cut`. Nothing here deserialises a message: :class:`Message` holds the ROS 1 bytes, which
``rosbags``' ``Typestore.deserialize_ros1`` decodes.

Damage that leaves every length and header intact (a flipped bit in a message's payload, in an
uncompressed or LZ4 chunk, which carry no checksum) cannot be seen here: the message comes out
with the flipped bit, and only decoding it may tell.
"""

from __future__ import annotations

import bisect
import bz2
import mmap
import os
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from posevox.extras import require

__all__ = [
    "MAGIC",
    "BagFormatError",
    "Connection",
    "Cut",
    "End",
    "Item",
    "Loss",
    "Message",
    "decompress_chunk",
    "find_record",
    "parse_header",
    "walk",
]

MAGIC = b"#ROSBAG V2.0\n"

OP_MSG_DATA = 0x02
OP_BAG_HEADER = 0x03
OP_INDEX_DATA = 0x04
OP_CHUNK = 0x05
OP_CHUNK_INFO = 0x06
OP_CONNECTION = 0x07
# the fields a record of each kind must have: what tells a real header from bytes that look so
_REQUIRED = {
    OP_MSG_DATA: ("conn", "time"),
    OP_BAG_HEADER: ("index_pos", "conn_count", "chunk_count"),
    OP_INDEX_DATA: ("ver", "conn", "count"),
    OP_CHUNK: ("compression", "size"),
    OP_CHUNK_INFO: ("ver", "chunk_pos", "start_time", "end_time", "count"),
    OP_CONNECTION: ("conn", "topic"),
}
_SIZES = {"conn": 4, "time": 8, "index_pos": 8, "conn_count": 4, "chunk_count": 4, "ver": 4,
          "count": 4, "size": 4, "chunk_pos": 8, "start_time": 8, "end_time": 8}
# a header holds a message definition at most (some are tens of kB); more is a damaged length
_MAX_HEADER = 1 << 24
_OP_FIELD = b"\x04\x00\x00\x00op="
# the op field lies this far into a header at most (chunk info: chunk_pos, count, end_time)
_OP_REACH = 72
_FEED = 1 << 16  # bytes fed to a decompressor at a time, so that its output before damage stays
# index data left unread between two chunks is this large at most per message of the chunk
# before (one (time, offset) pair) plus this per connection (its header): nothing lost there
_INDEX_PER_MESSAGE, _INDEX_PER_CONNECTION = 12, 96

Buffer = bytes | mmap.mmap


class BagFormatError(ValueError):
    """The file is not a ROS 1 bag of format 2.0 (no magic line, no bag header)."""


@dataclass(frozen=True)
class Connection:
    """A connection record: a topic with its message type and definition.

    Attributes:
        conn: the bag's connection id (message-data records name it).
        topic: the topic name.
        msgtype: the type as ROS 2 and rosbags name it (``sensor_msgs/msg/PointCloud2``).
        md5sum, msgdef, callerid, latching: as the record holds them (empty or None if absent).
    """

    conn: int
    topic: str
    msgtype: str
    md5sum: str
    msgdef: str
    callerid: str | None = None
    latching: int | None = None


@dataclass(frozen=True)
class Message:
    """A message-data record.

    Attributes:
        conn: its connection id.
        time_ns: the bag time (ns since the epoch: the record's ``time``, not the header stamp).
        data: the ROS 1 serialised message.
        chunk: the 0-based number of the chunk that held it, in file order.
    """

    conn: int
    time_ns: int
    data: bytes | memoryview
    chunk: int


@dataclass(frozen=True)
class Loss:
    """A part of the bag that could not be read.

    Attributes:
        pos: the byte offset of the damaged chunk (or record).
        chunk: the 0-based number of the chunk (file order), or None where no chunk is known
            to have been there.
        counts: messages lost per connection id (the index's count less those read), or None
            where neither the index data after the chunk nor the index at the end tells.
        start_ns, end_ns: the bag times of the chunk's first and last message, where known.
        why: what was wrong, one line.
    """

    pos: int
    chunk: int | None
    counts: dict[int, int] | None
    start_ns: int | None
    end_ns: int | None
    why: str


@dataclass(frozen=True)
class Cut:
    """The file ends inside a record (a recorder that never closed the bag, a full disk).

    Attributes:
        size: the file's size in bytes; pos: where the cut record starts.
        chunk: the number of the chunk cut in two, or None (cut between chunks).
        kept: the whole messages read from that chunk.
    """

    size: int
    pos: int
    chunk: int | None
    kept: int


@dataclass(frozen=True)
class End:
    """The walk's last item.

    Attributes:
        chunks: chunk records met; messages: messages read.
        index: ``"ok"`` (the index at ``index_pos`` read whole), ``"none"`` (``index_pos`` 0:
            never written) or ``"damaged"`` (past the end of the file, or unreadable).
    """

    chunks: int
    messages: int
    index: str


Item = Connection | Message | Loss | Cut | End


@dataclass(frozen=True)
class _Record:
    pos: int
    header: dict[str, bytes]
    data_pos: int
    data_len: int

    @property
    def end(self) -> int:
        return self.data_pos + self.data_len

    @property
    def op(self) -> int:
        return self.header["op"][0]


@dataclass(frozen=True)
class _ChunkInfo:
    pos: int
    start_ns: int
    end_ns: int
    counts: dict[int, int]


@dataclass
class _Index:
    chunks: list[_ChunkInfo] = field(default_factory=list)
    state: str = "none"


@dataclass
class _Pending:
    """A damaged chunk, until the index data after it has told its counts."""

    number: int
    pos: int
    why: str
    read: dict[int, int] = field(default_factory=dict)
    times: list[int] = field(default_factory=list)
    index_counts: dict[int, int] = field(default_factory=dict)
    index_times: list[int] = field(default_factory=list)


def _u32(b: Buffer | memoryview, at: int = 0) -> int:
    return int(struct.unpack_from("<I", b, at)[0])


def _time_ns(b: bytes) -> int:
    sec, nsec = struct.unpack("<II", b)
    return int(sec) * 1_000_000_000 + int(nsec)


def parse_header(buf: bytes | memoryview) -> dict[str, bytes]:
    """The fields of a record header (``field_len`` uint32, ``name=value``, repeated).

    Raises:
        ValueError: a field runs past the header or has no ``=``.
    """
    fields: dict[str, bytes] = {}
    pos, n = 0, len(buf)
    while pos < n:
        if pos + 4 > n:
            raise ValueError("a header field length runs past the header")
        size = _u32(buf, pos)
        pos += 4
        if size > n - pos:
            raise ValueError("a header field runs past the header")
        name, sep, value = bytes(buf[pos : pos + size]).partition(b"=")
        if not sep:
            raise ValueError("a header field without '='")
        fields[name.decode("latin-1")] = value
        pos += size
    return fields


def _valid(fields: dict[str, bytes]) -> bool:
    """Whether parsed fields are a header of a known kind, each fixed-size field of its size."""
    op = fields.get("op", b"")
    if len(op) != 1 or op[0] not in _REQUIRED:
        return False
    for name in _REQUIRED[op[0]]:
        value = fields.get(name)
        if value is None or (name in _SIZES and len(value) != _SIZES[name]):
            return False
    return op[0] != OP_CHUNK or fields["compression"] in (b"none", b"bz2", b"lz4")


def _record_at(buf: Buffer, pos: int, end: int) -> _Record | str:
    """The record whose header starts at ``pos`` of ``buf[:end]``, or why not; ``"cut"`` where
    its header runs past ``end`` (its data may: the caller sees ``rec.end > end``)."""
    if pos + 4 > end:
        return "cut"
    hlen = _u32(buf, pos)
    if hlen > _MAX_HEADER:
        return f"a record header of {hlen} bytes at byte {pos}"
    if pos + 8 + hlen > end:
        return "cut"
    try:
        fields = parse_header(memoryview(buf[pos + 4 : pos + 4 + hlen]))
    except ValueError as err:
        return f"{err} at byte {pos}"
    if not _valid(fields):
        return f"no valid record header at byte {pos}"
    return _Record(pos, fields, pos + 8 + hlen, _u32(buf, pos + 4 + hlen))


def find_record(buf: Buffer, start: int, end: int) -> int | None:
    """The offset of the first valid record header in ``buf[start:end]``, or None.

    A header is taken where its ``op`` field lies inside it, its fields parse exactly to its
    length and it has the fields its kind needs (of their sizes): corrupt bytes and compressed
    data do not pass.
    """
    at = buf.find(_OP_FIELD, start, end)
    while at >= 0:
        for h in range(at - 4, max(start, at - _OP_REACH) - 1, -1):
            rec = _record_at(buf, h, end)
            if isinstance(rec, _Record) and rec.data_pos - 4 > at:
                return h
        at = buf.find(_OP_FIELD, at + 1, end)
    return None


def _read_index(buf: Buffer, index_pos: int, size: int) -> _Index:
    """The chunk-info records of the index at ``index_pos``, as far as they are whole."""
    if index_pos == 0:
        return _Index(state="none")
    if index_pos >= size:
        return _Index(state="damaged")
    index = _Index(state="ok")
    pos = index_pos
    while pos < size:
        rec = _record_at(buf, pos, size)
        if isinstance(rec, str) or rec.end > size or rec.op not in (OP_CONNECTION, OP_CHUNK_INFO):
            index.state = "damaged"
            break
        if rec.op == OP_CHUNK_INFO:
            data = buf[rec.data_pos : rec.end]
            counts = {_u32(data, 8 * k): _u32(data, 8 * k + 4) for k in range(len(data) // 8)}
            h = rec.header
            index.chunks.append(_ChunkInfo(int(struct.unpack("<Q", h["chunk_pos"])[0]),
                                           _time_ns(h["start_time"]), _time_ns(h["end_time"]),
                                           counts))
        pos = rec.end
    return index


def decompress_chunk(compression: str, data: bytes, size: int | None) -> tuple[bytes, str | None]:
    """Decompress a chunk's data as a stream: what came out before any damage is kept.

    Args:
        compression: the chunk's ``compression`` field: ``none``, ``bz2`` or ``lz4``.
        data: the chunk's (compressed) bytes, perhaps cut short.
        size: the uncompressed size the chunk's header gives, or None (not to be checked).

    Returns:
        The bytes decompressed and, where these are not the whole chunk, why (one line).
    """
    if compression == "none":
        if size is not None and len(data) != size:
            return data, f"{len(data)} bytes, its header says {size}"
        return data, None
    if compression == "bz2":
        dec: Any = bz2.BZ2Decompressor()
    elif compression == "lz4":
        dec = require("lz4.frame").LZ4FrameDecompressor()
    else:
        return b"", f"unknown compression {compression!r}"
    parts: list[bytes] = []
    why = None
    for at in range(0, len(data), _FEED):
        try:
            parts.append(dec.decompress(data[at : at + _FEED]))
        except Exception as err:  # a corrupt stream: the library's own error, of any kind
            text = " ".join(str(err).split())[:100]
            why = f"its {compression} data is corrupt ({type(err).__name__}: {text})"
            break
        if dec.eof:
            break
    out = b"".join(parts)
    if why is None and not dec.eof:
        why = f"its {compression} data ends early ({len(out)} bytes came out)"
    elif why is None and size is not None and len(out) != size:
        why = f"it decompressed to {len(out)} bytes, its header says {size}"
    return out, why


def _connection(header: dict[str, bytes], data: bytes | memoryview) -> Connection:
    info = parse_header(data)
    typ = info.get("type", b"").decode("utf-8", "replace")
    pkg, _, name = typ.partition("/")
    latching = info.get("latching", b"")
    return Connection(
        conn=_u32(header["conn"]),
        topic=header["topic"].decode("utf-8", "replace"),
        msgtype=f"{pkg}/msg/{name}" if name and "/" not in name else typ,
        md5sum=info.get("md5sum", b"").decode("latin-1"),
        msgdef=info.get("message_definition", b"").decode("utf-8", "replace"),
        callerid=info["callerid"].decode("utf-8", "replace") if "callerid" in info else None,
        latching=int(latching) if latching.isdigit() else None,
    )


def _record_item(rec: _Record, data: bytes | memoryview, chunk: int) -> Connection | Message:
    """The connection or message of a record whose data is ``data``.

    Raises:
        ValueError: another kind of record, or a connection whose data does not parse.
    """
    if rec.op == OP_MSG_DATA:
        return Message(_u32(rec.header["conn"]), _time_ns(rec.header["time"]), data, chunk)
    if rec.op == OP_CONNECTION:
        return _connection(rec.header, data)
    raise ValueError(f"a record of op {rec.op:#04x} inside a chunk")


def _chunk_items(buf: bytes, chunk: int) -> Iterator[Connection | Message | str]:
    """The records of a decompressed chunk; a string says where one was damaged (reading goes
    on at the next valid record) or cut (at the end)."""
    view = memoryview(buf)
    pos, n = 0, len(buf)
    while pos < n:
        rec = _record_at(buf, pos, n)
        if isinstance(rec, _Record) and rec.end <= n:
            try:
                yield _record_item(rec, view[rec.data_pos : rec.end], chunk)
            except ValueError as err:
                why = f"{err} at byte {pos} of the chunk"
            else:
                pos = rec.end
                continue
        elif isinstance(rec, _Record) or rec == "cut":
            why = f"a record cut at byte {pos} of the chunk"
        else:
            why = f"{rec} of the chunk"
        yield why
        nxt = find_record(buf, pos + 1, n)
        if nxt is None:
            return
        pos = nxt


class _Walk:
    """One walk over a bag mapped in memory; :func:`walk` drives it.

    Losses are counted one of two ways. Where the index at the end is whole, it knows every
    chunk's position and counts: a chunk's loss is its counts less the messages read from the
    bytes between its position and the next chunk's, said once reading has passed them (so a
    chunk whose header broke, then read record by record, loses only what did not come out).
    Where it is not, a damaged chunk's counts come from the index data that follows it.
    """

    def __init__(self, buf: Buffer, size: int, index: _Index) -> None:
        self.buf, self.size, self.index = buf, size, index
        self.spans = sorted(index.chunks, key=lambda c: c.pos) if index.state == "ok" else []
        self.starts = [c.pos for c in self.spans]
        self.span_read: list[dict[int, int]] = [{} for _ in self.spans]
        self.span_why: list[str | None] = [None] * len(self.spans)
        self.reported = 0
        self.settled: set[int] = set()
        self.chunks = 0
        self.messages = 0
        self.seen: set[int] = set()
        self.pending: _Pending | None = None
        self.after_chunk = 0  # messages of the chunk read last (its index data follows it)
        self.resume: int | None = None

    def span(self, pos: int) -> int:
        """The index's chunk whose bytes hold ``pos`` (-1: before the first, or no index)."""
        return bisect.bisect_right(self.starts, pos) - 1

    def damaged(self, pos: int, stop: int, why: str) -> None:
        """With the index: say why for the chunks whose bytes ``pos`` to ``stop`` touch."""
        first = max(self.span(pos), 0)
        for i in range(first, len(self.spans)):
            if i > first and self.starts[i] >= stop:
                break
            self.span_why[i] = self.span_why[i] or why

    def emit(self, item: Connection | Message, pos: int) -> Iterator[Connection | Message]:
        """Yield ``item`` (read from the record at ``pos``) once, counting a message."""
        if isinstance(item, Connection):
            if item.conn in self.seen:
                return
            self.seen.add(item.conn)
        elif self.spans:
            self.messages += 1
            read = self.span_read[max(self.span(pos), 0)]
            read[item.conn] = read.get(item.conn, 0) + 1
        else:
            self.messages += 1
            if self.pending is not None:
                self.pending.read[item.conn] = self.pending.read.get(item.conn, 0) + 1
                self.pending.times.append(item.time_ns)
        yield item

    def passed(self, pos: int | None) -> Iterator[Loss]:
        """With the index: the losses of the chunks whose bytes end at or before ``pos`` (all
        of them for None)."""
        while self.reported < len(self.spans):
            i = self.reported
            if pos is not None and (i + 1 >= len(self.spans) or pos < self.starts[i + 1]):
                return
            self.reported += 1
            if i in self.settled:
                continue  # its loss was said where the chunk was read
            c, read = self.spans[i], self.span_read[i]
            counts = {k: n - read.get(k, 0) for k, n in c.counts.items() if n > read.get(k, 0)}
            if counts:
                why = self.span_why[i] or "it was never reached (a damaged length before it)"
                yield Loss(c.pos, i, counts, c.start_ns, c.end_ns, why)

    def chunk(self, rec: _Record) -> Iterator[Item]:
        """The records of a chunk, its :class:`Loss` where it is damaged (said where the damage
        lies, before the messages after it) and a :class:`Cut` where the file ends inside it;
        sets ``self.resume`` to where reading goes on (None after a cut)."""
        number = self.span(rec.pos) if self.spans else self.chunks
        self.chunks += 1
        usize = _u32(rec.header["size"])
        # a chunk never closed (its sizes are written last) runs to the end of the file
        cut = rec.end > self.size or (rec.data_len == 0 and usize == 0)
        stop = self.size if cut else rec.end
        later = [c for c in self.starts if c > rec.pos]
        if rec.end > self.size and later:
            cut, stop = False, later[0]  # the index knows chunks after it: a damaged length
        self.resume = None if cut else stop
        compression = rec.header["compression"].decode("latin-1")
        out, why = decompress_chunk(compression, self.buf[rec.data_pos : stop],
                                    None if cut else usize)
        items = [i for i in _chunk_items(out, number)
                 if not (cut and isinstance(i, str) and i.startswith("a record cut"))]
        marks = [k for k, i in enumerate(items) if isinstance(i, str)]
        why = why or (str(items[marks[0]]) if marks else None)
        read: dict[int, int] = {}
        times: list[int] = []
        for i in items:
            if isinstance(i, Message):
                read[i.conn] = read.get(i.conn, 0) + 1
                times.append(i.time_ns)
        loss = None if cut or why is None else self.chunk_loss(rec, number, read, times, why)
        at = marks[0] if marks else len(items)
        for k, item in enumerate(items):
            if k == at and loss is not None:
                yield loss
            if not isinstance(item, str):
                yield from self.emit(item, rec.pos)
        if loss is not None and at == len(items):
            yield loss
        if cut:
            yield Cut(self.size, rec.pos, number, sum(read.values()))
            return
        self.after_chunk = sum(read.values())

    def chunk_loss(self, rec: _Record, number: int, read: dict[int, int], times: list[int],
                   why: str) -> Loss | None:
        """The loss of a damaged chunk whose header read: its counts from the index (then its
        chunk is settled there) or the index data right after it, less what came out."""
        i = self.span(rec.pos)
        if self.spans and i >= 0 and self.starts[i] == rec.pos:
            info = self.spans[i]
            self.settled.add(i)
            total = info.counts
            start: int | None = info.start_ns
            end: int | None = info.end_ns
        elif self.spans:
            self.damaged(rec.pos, rec.pos + 1, why)  # not the index's chunk: counted by span
            return None
        else:
            total, stamps = self.index_after(rec.end)
            start, end = (min(stamps), max(stamps)) if stamps else (None, None)
        if start is None and times:
            start, end = min(times), max(times)
        counts = None
        if total:
            counts = {c: n - read.get(c, 0) for c, n in total.items() if n > read.get(c, 0)}
            if not counts:
                return None  # every message of the chunk came out before the damage
        return Loss(rec.pos, number, counts, start, end, why)

    def index_after(self, pos: int) -> tuple[dict[int, int], list[int]]:
        """The counts per connection and the times of the index data records at ``pos``."""
        counts: dict[int, int] = {}
        stamps: list[int] = []
        while True:
            r = _record_at(self.buf, pos, self.size)
            if isinstance(r, str) or r.op != OP_INDEX_DATA or r.end > self.size:
                return counts, stamps
            n = _u32(r.header["count"])
            counts[_u32(r.header["conn"])] = n
            data = self.buf[r.data_pos : r.end]
            stamps += [_time_ns(data[12 * k : 12 * k + 8]) for k in range(min(n, len(data) // 12))]
            pos = r.end

    def index_data(self, rec: _Record) -> None:
        """Without the index: the counts and times of the damaged chunk before."""
        if self.pending is None:
            return
        data = self.buf[rec.data_pos : min(rec.end, self.size)]
        count = _u32(rec.header["count"])
        self.pending.index_counts[_u32(rec.header["conn"])] = count
        for k in range(min(len(data) // 12, count)):
            self.pending.index_times.append(_time_ns(data[12 * k : 12 * k + 8]))

    def flush(self) -> Iterator[Loss]:
        """Without the index: the loss of the damaged chunk last met, now that the index data
        after it has been read."""
        p, self.pending = self.pending, None
        if p is None or not p.why:
            return
        times = p.index_times or p.times
        counts = None
        if p.index_counts:
            counts = {c: n - p.read.get(c, 0) for c, n in p.index_counts.items()
                      if n > p.read.get(c, 0)}
            if not counts:
                return  # every message of the chunk came out before the damage
        yield Loss(p.pos, p.number, counts, min(times) if times else None,
                   max(times) if times else None, p.why)

    def broken(self, pos: int, why: str) -> Iterator[Item]:
        """After a record that does not parse at ``pos``: what was lost, up to the next valid
        record (set as ``self.resume``; None where there is none)."""
        nxt = find_record(self.buf, pos + 1, self.size)
        self.resume = nxt
        if nxt is None and why == "cut":
            yield from self.flush()
            yield Cut(self.size, pos, None, 0)
            return
        why = "a damaged length" if why == "cut" else why
        stop = self.size if nxt is None else nxt
        if self.spans:
            self.damaged(pos, stop, why)
            return
        if self.index.state == "ok":
            return  # the index knows no chunk at all
        nxt_op = None if nxt is None else _op_at(self.buf, nxt, self.size)
        if self.pending is None and nxt_op != OP_MSG_DATA:
            room = (_INDEX_PER_MESSAGE * self.after_chunk
                    + _INDEX_PER_CONNECTION * max(1, len(self.seen)))
            if stop - pos <= room or nxt_op == OP_CHUNK_INFO:
                return  # the damaged bytes held index data of the chunk before: no message
        if self.pending is not None and nxt_op not in (OP_INDEX_DATA, None):
            yield from self.flush()
        if self.pending is None:
            # a chunk whose header broke: its index data (or an uncompressed chunk's own
            # records) may follow and tell what was in it
            self.pending = _Pending(self.chunks, pos, why)
            self.chunks += 1
        if nxt is None:
            yield from self.flush()


def _op_at(buf: Buffer, pos: int, size: int) -> int:
    rec = _record_at(buf, pos, size)
    return rec.op if isinstance(rec, _Record) else -1


def walk(path: str | os.PathLike[str]) -> Iterator[Item]:
    """Every record of a ROS 1 bag that can still be read, in file order.

    Yields each :class:`Connection` once (before its first message), the :class:`Message`\\ s,
    a :class:`Loss` for each damaged part (after what came out of it), at most one :class:`Cut`
    and last an :class:`End`.

    Raises:
        BagFormatError: no ``#ROSBAG V2.0`` line or no readable bag header.
        OSError: the file cannot be opened.
    """
    p = Path(path)
    with open(p, "rb") as fh:
        size = os.fstat(fh.fileno()).st_size
        if size < len(MAGIC) + 8 or fh.read(len(MAGIC)) != MAGIC:
            raise BagFormatError("not a ROS 1 bag of format 2.0 (no '#ROSBAG V2.0' line)")
        with mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as buf:
            yield from _walk(buf, size)


def _walk(buf: Buffer, size: int) -> Iterator[Item]:
    head = _record_at(buf, len(MAGIC), size)
    if isinstance(head, str) or head.op != OP_BAG_HEADER:
        raise BagFormatError("no readable bag header after the '#ROSBAG V2.0' line")
    index_pos = int(struct.unpack("<Q", head.header["index_pos"])[0])
    index = _read_index(buf, index_pos, size)
    stop = index_pos if index.state == "ok" else size
    w = _Walk(buf, size, index)
    pos = head.end
    while pos < stop:
        yield from w.passed(pos)
        rec = _record_at(buf, pos, size)
        if isinstance(rec, str):
            items = list(w.broken(pos, rec))
            yield from items
            if w.resume is None or any(isinstance(i, Cut) for i in items):
                break
            pos = w.resume
            continue
        if rec.op != OP_CHUNK and rec.end > size:
            yield from w.flush()
            yield Cut(size, pos, None, 0)  # cut after the last chunk (in its index data)
            break
        if rec.op == OP_INDEX_DATA:
            w.index_data(rec)
            pos = rec.end
            continue
        if rec.op != OP_MSG_DATA and not (rec.op == OP_CONNECTION and w.pending is not None):
            yield from w.flush()
        if rec.op == OP_CHUNK:
            cut = False
            for item in w.chunk(rec):
                cut = cut or isinstance(item, Cut)
                yield item
            if cut or w.resume is None:
                break
            pos = w.resume
            continue
        # outside a chunk: the index's connections, or the records of an uncompressed chunk
        # whose own header broke; taken only where another record follows (or the end), as
        # an LZ4 chunk's first bytes hold its first record's header unchanged
        follows = rec.end >= stop or not isinstance(_record_at(buf, rec.end, size), str)
        if rec.op in (OP_CONNECTION, OP_MSG_DATA) and follows:
            number = w.pending.number if w.pending is not None else max(w.span(pos), -1)
            try:
                item = _record_item(rec, buf[rec.data_pos : rec.end], number)
            except ValueError:
                pass
            else:
                yield from w.emit(item, pos)
        pos = rec.end
    yield from w.flush()
    yield from w.passed(None)
    yield End(w.chunks, w.messages, index.state)
