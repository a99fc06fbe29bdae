"""What is left of a damaged recording: the message streams a
:class:`~posevox.sensing.sources.BagSource` reads where ``rosbags`` cannot.

``rosbags`` reads a whole recording through its index. Where it refuses one (a ROS 1 bag cut
short has no index; a half-written MCAP no summary; a ROS 2 bag folder no ``metadata.yaml``) or
stops inside one (a chunk that does not decompress, a damaged sqlite3 row), the source goes on
with one of these streams, which read the file from its start without its index:

=====================  ====================================================================
recording              read
=====================  ====================================================================
ROS 1 ``.bag``         chunk by chunk, as ``rosbag reindex`` does (:mod:`.ros1_recover`)
MCAP (bare or ROS 2)   record by record with the ``mcap`` package; a chunk that fails its
                       CRC or does not decompress is skipped
ROS 2 sqlite3          row by row: a row that does not read is skipped
=====================  ====================================================================

Each stream yields :class:`BagMessage` in file order and says what it had to work around in
``notes`` (one line each: where a file was cut, which chunk or rows were skipped, with their
bag time span and message count where the file still tells them), counts the messages known
lost per topic in ``lost`` and sets ``damaged`` where a part could not be read. A cut is not
damage: every whole message before it is read (the message cut in two is the recorder's).
"""

from __future__ import annotations

import contextlib
import mmap
import sqlite3
import struct
import urllib.parse
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from posevox.errors import InputError, PoseVoxError
from posevox.extras import require
from posevox.sensing import ros1_recover
from posevox.sensing.files import describe_error

__all__ = [
    "BagMessage",
    "McapStream",
    "RecoveredStream",
    "Ros1Stream",
    "Sqlite3Stream",
    "lost_clouds",
    "open_stream",
]

_MCAP_MAGIC = b"\x89MCAP0\r\n"
# MCAP opcodes (https://mcap.dev/spec)
_SCHEMA, _CHANNEL, _MESSAGE, _CHUNK, _MESSAGE_INDEX = 0x03, 0x04, 0x05, 0x06, 0x07
_FOOTER, _DATA_END = 0x02, 0x0F
_MCAP_KNOWN = set(range(0x01, 0x10))

Key = tuple[str, int]  # (topic, bag time in ns): what a message already read is known by


@dataclass(frozen=True)
class BagMessage:
    """One message of a recording as stored: what ``--out-bag`` copies unchanged.

    Attributes:
        topic, msgtype: the topic and its message type (``sensor_msgs/msg/PointCloud2``).
        timestamp_ns: the recording's time of the message (bag time, not the header stamp).
        rawdata: the serialised message (ROS 1 or CDR, as the recording holds it).
        connection: the reader's connection (message definition, QoS), or None.
    """

    topic: str
    msgtype: str
    timestamp_ns: int
    rawdata: bytes | memoryview
    connection: Any = None


def _why(err: BaseException) -> str:
    return describe_error(err, limit=120)


def _seconds(ns: int) -> str:
    return f"{ns / 1e9:.3f}"


def _when(start_ns: int | None, end_ns: int | None, t0_ns: int | None) -> str:
    """A bag time span for a note: absolute and from the recording's first message."""
    if start_ns is None or end_ns is None:
        return "bag time unknown"
    text = f"bag time {_seconds(start_ns)}"
    if end_ns != start_ns:
        text += f" to {_seconds(end_ns)}"
    text += " s"
    if t0_ns is not None and start_ns >= t0_ns:
        a, b = (start_ns - t0_ns) / 1e9, (end_ns - t0_ns) / 1e9
        text += f", {a:.1f}" + (f" to {b:.1f}" if end_ns != start_ns else "") + " s in"
    return text


def _how_many(counts: dict[str, int] | None) -> str:
    if counts is None:
        return "its message count unknown"
    total = sum(counts.values())
    per = ", ".join(f"{n} on {t}" for t, n in sorted(counts.items()))
    return f"{total} message{'s' if total != 1 else ''}: {per}"


def lost_clouds(lost: int | None) -> str:
    """How many clouds a damaged recording lost, for a summary line: ``"3 clouds"``, or words
    saying the count is unknown (``lost`` 0 or None: the damaged parts no longer tell)."""
    if not lost:
        return "clouds (how many, the recording no longer tells)"
    return f"{lost} cloud{'s' if lost != 1 else ''}"


def _taken(skip: Counter[Key] | None, key: Key) -> bool:
    """Whether ``key`` was read already (before the source fell back), once for each time."""
    if skip is not None and skip[key] > 0:
        skip[key] -= 1
        return True
    return False


class RecoveredStream:
    """The messages of a recording read without its index (see the module docstring).

    Attributes:
        path: the recording; kind: ``"ros1"``, ``"mcap"`` or ``"sqlite3"``.
        topics: topic -> message type (``sensor_msgs/msg/PointCloud2``), found before reading.
        counts: topic -> the messages that can be read (0 where not known in advance).
        notes: what was worked around, one line each, added while reading.
        lost: topic -> messages known lost in damaged parts, added while reading.
        damaged: a part could not be read (its messages lost, counted or not).
    """

    kind = "recording"

    def __init__(self, path: Path) -> None:
        self.path = path
        self.topics: dict[str, str] = {}
        self.counts: dict[str, int] = {}
        self.notes: list[str] = []
        self.lost: dict[str, int] = {}
        self.damaged = False
        self.unknown_loss = False  # a part was lost whose message count nothing tells
        self.t0_ns: int | None = None

    def messages(self, skip: Counter[Key] | None = None) -> Iterator[BagMessage]:
        """Every message that can be read, in file order, less those in ``skip``."""
        raise NotImplementedError  # each kind of recording reads its own way

    def deserialize(self, m: BagMessage) -> Any:
        """The message object of ``m`` (a rosbags dataclass)."""
        raise NotImplementedError  # each kind of recording decodes its own way

    def close(self) -> None:
        """Release the files (reading again is not supported)."""

    def _lose(self, counts: dict[str, int] | None) -> None:
        self.damaged = True
        if counts is None:
            self.unknown_loss = True
            return
        for topic, n in counts.items():
            self.lost[topic] = self.lost.get(topic, 0) + n


def _ros1_typestore(connections: list[ros1_recover.Connection]) -> Any:
    """The types the bag's connections define (as rosbags' AnyReader builds them); rosbags'
    ROS 1 (Noetic) types where a connection has no definition it can parse."""
    stores = require("rosbags.typesys")
    typs: dict[str, Any] = {}
    whole = True
    for c in connections:
        try:
            typs.update(stores.get_types_from_msg(c.msgdef, c.msgtype))
        except Exception:  # no definition, or one rosbags cannot parse
            whole = False
    typestore = stores.get_typestore(stores.Stores.EMPTY if whole else stores.Stores.ROS1_NOETIC)
    with contextlib.suppress(Exception):  # a definition that clashes with Noetic's own
        typestore.register(typs)
    return typestore


def _rosbags_connection(c: ros1_recover.Connection) -> Any:
    interfaces = require("rosbags.interfaces")
    return interfaces.Connection(
        c.conn, c.topic, c.msgtype,
        interfaces.MessageDefinition(interfaces.MessageDefinitionFormat.MSG, c.msgdef),
        c.md5sum, 0, interfaces.ConnectionExtRosbag1(c.callerid, c.latching), None,
    )


class Ros1Stream(RecoveredStream):
    """A ROS 1 bag read chunk by chunk from its start (:func:`.ros1_recover.walk`).

    Args:
        path: the ``.bag`` file.
        cause: why ``rosbags`` did not read it (said in the note), or None.
        indexed: ``rosbags`` read its index (it stopped inside a chunk): no note on the index.

    Raises:
        InputError: not a ROS 1 bag, or no connection could be read.
    """

    kind = "ros1"

    def __init__(self, path: Path, cause: BaseException | None, *, indexed: bool) -> None:
        super().__init__(path)
        self.cause, self.indexed = cause, indexed
        self._conns: dict[int, ros1_recover.Connection] = {}
        found: Counter[str] = Counter()
        try:
            for item in ros1_recover.walk(path):
                if isinstance(item, ros1_recover.Connection):
                    self._conns[item.conn] = item
                elif isinstance(item, ros1_recover.Message) and item.conn in self._conns:
                    found[self._conns[item.conn].topic] += 1
        except (ros1_recover.BagFormatError, OSError) as err:
            raise InputError(f"{path}: not a readable ROS 1 bag ({err})") from err
        if not self._conns:
            raise InputError(f"{path}: not a readable ROS 1 bag ({_why(cause) if cause else ''}"
                             "; no connection record could be read)")
        self.topics = {c.topic: c.msgtype for c in self._conns.values()}
        self.counts = dict(found)
        self._typestore = _ros1_typestore(list(self._conns.values()))
        self._connections = {k: _rosbags_connection(c) for k, c in self._conns.items()}

    def messages(self, skip: Counter[Key] | None = None) -> Iterator[BagMessage]:
        read: Counter[str] = Counter()
        cut: ros1_recover.Cut | None = None
        for item in ros1_recover.walk(self.path):
            if isinstance(item, ros1_recover.Message):
                c = self._conns.get(item.conn)
                if c is None:
                    continue  # its connection record was in a damaged part
                if self.t0_ns is None:
                    self.t0_ns = item.time_ns
                read[c.topic] += 1
                if not _taken(skip, (c.topic, item.time_ns)):
                    yield BagMessage(c.topic, c.msgtype, item.time_ns, item.data,
                                     self._connections[item.conn])
            elif isinstance(item, ros1_recover.Connection):
                self._conns.setdefault(item.conn, item)
            elif isinstance(item, ros1_recover.Loss):
                self._loss_note(item)
            elif isinstance(item, ros1_recover.Cut):
                cut = item
            elif isinstance(item, ros1_recover.End):
                self._end_note(item, read, cut)

    def _topic_counts(self, counts: dict[int, int] | None) -> dict[str, int] | None:
        if counts is None:
            return None
        out: dict[str, int] = {}
        for conn, n in counts.items():
            c = self._conns.get(conn)
            topic = c.topic if c is not None else f"connection {conn}"
            out[topic] = out.get(topic, 0) + n
        return out

    def _loss_note(self, loss: ros1_recover.Loss) -> None:
        counts = self._topic_counts(loss.counts)
        self._lose(counts)
        where = (f"chunk {loss.chunk} at byte {loss.pos}" if loss.chunk is not None
                 else f"bytes from {loss.pos}")
        t0 = self.t0_ns if self.t0_ns is not None else loss.start_ns
        self.notes.append(
            f"{self.path}: {where} ({_when(loss.start_ns, loss.end_ns, t0)}; "
            f"{_how_many(counts)}) unreadable: {loss.why}; skipped, reading went on after it"
        )

    def _end_note(self, end: ros1_recover.End, read: Counter[str],
                  cut: ros1_recover.Cut | None) -> None:
        """The one note on how the bag was read: where it was cut, what came out."""
        if cut is None and (self.indexed or end.index == "ok"):
            return  # the index was whole: the notes on what was lost said all
        total = sum(read.values())
        what = f"{total} message{'s' if total != 1 else ''}" + (
            f" ({', '.join(f'{n} on {t}' for t, n in sorted(read.items()))})" if read else "")
        because = f"{_why(self.cause)}; " if self.cause is not None else ""
        how = "read chunk by chunk from its start, as `rosbag reindex` would"
        if cut is not None:
            inside = (f"inside chunk {cut.chunk}" if cut.chunk is not None
                      else "between two chunks")
            self.notes.append(
                f"{self.path}: cut short at {cut.size} bytes, {inside}, its index lost "
                f"({because}what a killed `rosbag record` or a full disk leaves): {how}: every "
                f"whole message before the cut was read, {what}")
        else:
            missing = "no index" if end.index == "none" else "a damaged index"
            self.notes.append(f"{self.path}: {missing} ({because.removesuffix('; ')}): {how}: "
                              f"{what} in {end.chunks} chunks")

    def deserialize(self, m: BagMessage) -> Any:
        return self._typestore.deserialize_ros1(bytes(m.rawdata), m.msgtype)


# ---------------------------------------------------------------- MCAP


@dataclass
class _McapChunk:
    """A damaged MCAP chunk, until its message index records have told its counts."""

    pos: int
    start_ns: int | None
    end_ns: int | None
    why: str
    counts: dict[int, int]


class McapStream(RecoveredStream):
    """MCAP files (a bare ``.mcap`` or a ROS 2 bag's) read record by record, no summary needed.

    Args:
        path: what was opened; files: its MCAP files in order.
        cause: why ``rosbags`` did not read it, or None.
        expected: topic -> message count from the bag's ``metadata.yaml`` where readable, to
            count what a damaged part held where the file itself no longer tells.

    Raises:
        InputError: the ``mcap`` package is missing, or not one message could be found.
    """

    kind = "mcap"

    def __init__(self, path: Path, files: list[Path], cause: BaseException | None,
                 expected: dict[str, int] | None = None) -> None:
        super().__init__(path)
        try:
            self._records = require("mcap.records")
            self._stream_reader = require("mcap.stream_reader")
            self._data_stream = require("mcap.data_stream")
        except PoseVoxError as err:
            raise InputError(
                f"{path}: a damaged or half-written MCAP ({_why(cause) if cause else ''}); pip "
                f"install mcap to read what it holds, or recover it with "
                f"`mcap recover {files[0]} -o fixed.mcap`"
            ) from err
        self.files, self.cause, self.expected = files, cause, expected or {}
        stores = require("rosbags.typesys")
        self.typestore = stores.get_typestore(stores.Stores.ROS2_HUMBLE)
        self._channels: dict[int, tuple[str, str]] = {}
        self._schemas: dict[int, str] = {}
        if cause is not None and _looks_truncated(cause):
            self.notes.append(f"{path}: not a complete MCAP ({_why(cause)}; what a killed "
                              "recorder leaves): read record by record")
        found: Counter[str] = Counter()
        for f in files:
            for kind, item in self._walk(f, quiet=True):
                if kind == "message":
                    found[self._channels.get(item.channel_id, ("", ""))[0]] += 1
        self.topics = {t: m for t, m in self._channels.values()}
        if not found and not self.topics:
            raise InputError(f"{path}: a half-written MCAP with no readable message"
                             + (f" ({_why(cause)})" if cause is not None else ""))
        self.counts = dict(found)

    def _register(self, schema: Any) -> None:
        if schema.name in self.typestore.types or schema.encoding != "ros2msg":
            return
        try:
            stores = require("rosbags.typesys")
            text = schema.data.decode("utf-8")
            self.typestore.register(stores.get_types_from_msg(text.split("\n====")[0], schema.name))
        except Exception:  # a definition rosbags cannot parse: its messages stay undecoded
            return

    def _record(self, op: int, body: bytes) -> Any:
        stream = self._data_stream.ReadDataStream(_BytesReader(body))
        r = self._records
        cls = {_SCHEMA: r.Schema, _CHANNEL: r.Channel, _CHUNK: r.Chunk,
               _MESSAGE_INDEX: r.MessageIndex}.get(op)
        if op == _MESSAGE:
            return r.Message.read(stream, len(body))
        return None if cls is None else cls.read(stream)

    def _inner(self, rec: Any) -> Iterator[tuple[str, Any]]:
        kind = type(rec).__name__
        if kind == "Schema":
            self._schemas[rec.id] = rec.name
            self._register(rec)
        elif kind == "Channel":
            self._channels.setdefault(rec.id, (rec.topic, self._schemas.get(rec.schema_id, "")))
        elif kind == "Message":
            yield "message", rec

    def _walk(self, f: Path, *, quiet: bool) -> Iterator[tuple[str, Any]]:
        """``("message", Message)`` for every message of ``f`` that can be read; the notes
        (unless ``quiet``) on what could not."""
        with open(f, "rb") as fh:
            if fh.read(len(_MCAP_MAGIC)) != _MCAP_MAGIC:
                if not quiet:
                    self.notes.append(f"{f}: not an MCAP file (no magic): nothing read")
                    self._lose(None)
                return
            with mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as mm:
                yield from self._records_of(f, mm, quiet)

    def _records_of(self, f: Path, mm: mmap.mmap, quiet: bool) -> Iterator[tuple[str, Any]]:
        """The loop of :meth:`_walk` over a mapped file."""
        size = len(mm)
        # a file that ends in its magic was closed: a record running past its end is damage
        complete = size >= 2 * len(_MCAP_MAGIC) and mm[-len(_MCAP_MAGIC):] == _MCAP_MAGIC
        pos = len(_MCAP_MAGIC)
        pending: _McapChunk | None = None
        while True:
            op = mm[pos] if pos < size else -1
            length = int(struct.unpack_from("<Q", mm, pos + 1)[0]) if pos + 9 <= size else 0
            end = pos + 9 + length
            if pos + 9 > size or op not in _MCAP_KNOWN or end > size:
                if pending is not None and not quiet:
                    self._chunk_note(f, pending)
                pending = None
                if not quiet:
                    self._stop(f, pos, size, cut=op in _MCAP_KNOWN or pos >= size,
                               complete=complete)
                break
            if op != _MESSAGE_INDEX and pending is not None:
                if not quiet:
                    self._chunk_note(f, pending)
                pending = None
            try:
                rec = self._record(op, mm[pos + 9 : end])
            except Exception as err:  # a record whose fields do not parse
                if not quiet:
                    self.notes.append(f"{f}: the record at byte {pos} is damaged "
                                      f"({_why(err)}); skipped")
                    self._lose(None)
                pos = end
                continue
            if op == _CHUNK:
                try:
                    inner = self._stream_reader.breakup_chunk(rec, validate_crc=True)
                except Exception as err:  # CRC mismatch, corrupt zstd/lz4 data
                    pending = _McapChunk(pos, rec.message_start_time,
                                         rec.message_end_time, _why(err), {})
                    inner = []
                for r in inner:
                    yield from self._inner(r)
            elif op == _MESSAGE_INDEX:
                if pending is not None:
                    pending.counts[rec.channel_id] = len(rec.records)
            elif op in (_SCHEMA, _CHANNEL, _MESSAGE):
                yield from self._inner(rec)
            elif op in (_DATA_END, _FOOTER):
                break
            pos = end
        if pending is not None and not quiet:
            self._chunk_note(f, pending)

    def _stop(self, f: Path, pos: int, size: int, *, cut: bool, complete: bool) -> None:
        """Where reading ``f`` stopped before its end: a cut, or a damaged record header."""
        if cut and not complete:
            self.notes.append(f"{f}: cut at {size} bytes: every whole message before the cut "
                              "was read")
            return
        self.notes.append(f"{f}: unreadable from byte {pos} of {size} (a damaged record "
                          "header): the rest of the file is lost")
        self._lose(None)

    def _chunk_note(self, f: Path, c: _McapChunk) -> None:
        counts: dict[str, int] | None = None
        if c.counts:
            counts = {}
            for cid, n in c.counts.items():
                topic = self._channels.get(cid, (f"channel {cid}", ""))[0]
                counts[topic] = counts.get(topic, 0) + n
        self._lose(counts)
        t0 = self.t0_ns if self.t0_ns is not None else c.start_ns
        self.notes.append(
            f"{f}: chunk at byte {c.pos} ({_when(c.start_ns, c.end_ns, t0)}; "
            f"{_how_many(counts)}) unreadable: {c.why}; skipped, reading went on after it"
        )

    def messages(self, skip: Counter[Key] | None = None) -> Iterator[BagMessage]:
        read: Counter[str] = Counter()
        for f in self.files:
            for _, rec in self._walk(f, quiet=False):
                topic, msgtype = self._channels.get(rec.channel_id, ("", ""))
                if self.t0_ns is None:
                    self.t0_ns = int(rec.log_time)
                read[topic] += 1
                if not _taken(skip, (topic, int(rec.log_time))):
                    yield BagMessage(topic, msgtype, int(rec.log_time), rec.data, None)
        if self.unknown_loss and self.expected:
            # metadata.yaml counts what the files held: the difference is what was lost
            for topic, n in self.expected.items():
                if n > read.get(topic, 0) + self.lost.get(topic, 0):
                    self.lost[topic] = n - read.get(topic, 0)

    def deserialize(self, m: BagMessage) -> Any:
        return self.typestore.deserialize_cdr(bytes(m.rawdata), m.msgtype)


class _BytesReader:
    """A ``read(n)`` over bytes (what ``mcap``'s ReadDataStream reads from)."""

    def __init__(self, data: bytes) -> None:
        self._data, self._pos = data, 0

    def read(self, n: int) -> bytes:
        out = self._data[self._pos : self._pos + n]
        self._pos += len(out)
        return out


def _looks_truncated(err: BaseException) -> bool:
    text = str(err).lower()
    return any(
        s in text
        for s in ("end magic", "footer", "summary", "metadata", "unexpected end", "truncat")
    )


# ---------------------------------------------------------------- sqlite3


class Sqlite3Stream(RecoveredStream):
    """A ROS 2 bag's sqlite3 files read row by row: a row that does not read is skipped.

    Args:
        path: the bag folder; files: its ``.db3`` files in order.
        cause: why ``rosbags`` did not read it, or None.
        indexed: ``rosbags`` opened it (it stopped on a row): no note on the folder.

    Raises:
        InputError: no file whose ``topics`` table can be read.
    """

    kind = "sqlite3"

    def __init__(self, path: Path, files: list[Path], cause: BaseException | None,
                 *, indexed: bool) -> None:
        super().__init__(path)
        self.files, self.cause, self.indexed = files, cause, indexed
        stores = require("rosbags.typesys")
        self.typestore = stores.get_typestore(stores.Stores.ROS2_HUMBLE)
        self._topic_of: dict[tuple[int, int], tuple[str, str]] = {}
        self._cons: list[sqlite3.Connection] = []
        for k, f in enumerate(files):
            try:
                con = sqlite3.connect(f"file:{urllib.parse.quote(str(f))}?mode=ro&immutable=1",
                                      uri=True)
                self._cons.append(con)
                cur = con.execute("SELECT * FROM topics")
                names = [d[0] for d in cur.description]
                for row in cur.fetchall():
                    r = dict(zip(names, row))
                    self._topic_of[(k, int(r["id"]))] = (str(r["name"]), str(r["type"]))
                for tid, n in con.execute(
                        "SELECT topic_id, count(*) FROM messages GROUP BY topic_id"):
                    topic = self._topic_of.get((k, int(tid)), ("", ""))[0]
                    self.counts[topic] = self.counts.get(topic, 0) + int(n)
            except sqlite3.Error as err:
                if not self._topic_of:
                    self.close()
                    why = f"{_why(cause)}; " if cause is not None else ""
                    raise InputError(f"{path}: not a readable ROS 2 bag ({why}{f}: "
                                     f"{_why(err)})") from err
        self.topics = {t: m for t, m in self._topic_of.values()}
        self._register_definitions()
        if not indexed:
            because = f" ({_why(cause)})" if cause is not None else ""
            self.notes.append(f"{path}: not readable whole{because}: read row by row from its "
                              f"sqlite3 file{'s' if len(files) > 1 else ''}")

    def _register_definitions(self) -> None:
        """The message definitions the files hold (rosbag2 from Iron on), else Humble's."""
        stores = require("rosbags.typesys")
        for con in self._cons:
            try:
                rows = con.execute("SELECT topic_type, encoding, encoded_message_definition "
                                   "FROM message_definitions").fetchall()
            except sqlite3.Error:
                continue
            for typ, encoding, text in rows:
                if typ in self.typestore.types or encoding != "ros2msg" or not text:
                    continue
                with contextlib.suppress(Exception):  # a definition rosbags cannot parse
                    self.typestore.register(
                        stores.get_types_from_msg(str(text).split("\n====")[0], typ))

    def messages(self, skip: Counter[Key] | None = None) -> Iterator[BagMessage]:
        for k, (f, con) in enumerate(zip(self.files, self._cons)):
            rows = self._rows(f, con)
            bad: list[tuple[int, str, int, str]] = []
            for rid, tid, stamp in rows:
                topic, msgtype = self._topic_of.get((k, tid), ("", ""))
                if self.t0_ns is None:
                    self.t0_ns = stamp
                try:
                    got = con.execute("SELECT data FROM messages WHERE id = ?", (rid,)).fetchone()
                except sqlite3.Error as err:
                    bad.append((rid, topic, stamp, _why(err)))
                    continue
                if bad:
                    self._rows_note(f, bad)
                    bad = []
                if got is not None and not _taken(skip, (topic, stamp)):
                    yield BagMessage(topic, msgtype, stamp, got[0], None)
            if bad:
                self._rows_note(f, bad)

    def _rows(self, f: Path, con: sqlite3.Connection) -> list[tuple[int, int, int]]:
        """(id, topic id, timestamp) of every message row, in time order; where the table
        cannot be listed whole, the rows up to the damage, in file order, and a note."""
        query = "SELECT id, topic_id, timestamp FROM messages"
        try:
            return [(int(a), int(b), int(c)) for a, b, c in
                    con.execute(query + " ORDER BY timestamp, id").fetchall()]
        except sqlite3.Error:
            pass  # listed again in file order, as far as it goes
        rows: list[tuple[int, int, int]] = []
        try:
            for a, b, c in con.execute(query):
                rows.append((int(a), int(b), int(c)))
        except sqlite3.Error as err:
            self.notes.append(f"{f}: its message table could be read only up to row "
                              f"{rows[-1][0] if rows else 0} ({_why(err)}): the rest of the "
                              "file is lost")
            self._lose(None)
        return sorted(rows, key=lambda r: (r[2], r[0]))

    def _rows_note(self, f: Path, bad: list[tuple[int, str, int, str]]) -> None:
        counts = dict(Counter(t for _, t, _, _ in bad))
        self._lose(counts)
        ids = f"row {bad[0][0]}" if len(bad) == 1 else f"rows {bad[0][0]} to {bad[-1][0]}"
        self.notes.append(
            f"{f}: {ids} ({_when(bad[0][2], bad[-1][2], self.t0_ns)}; {_how_many(counts)}) "
            f"unreadable ({bad[0][3]}); skipped, reading went on after"
            + (" it" if len(bad) == 1 else " them")
        )

    def deserialize(self, m: BagMessage) -> Any:
        return self.typestore.deserialize_cdr(bytes(m.rawdata), m.msgtype)

    def close(self) -> None:
        for con in self._cons:
            with contextlib.suppress(sqlite3.Error):
                con.close()
        self._cons.clear()


# ---------------------------------------------------------------- choosing


def _mcap_files(p: Path) -> list[Path]:
    if p.is_file() and p.suffix == ".mcap":
        return [p]
    if p.is_dir():
        return sorted(p.glob("*.mcap"))
    return []


def _expected_counts(p: Path) -> dict[str, int] | None:
    """topic -> message count from a ROS 2 bag's ``metadata.yaml``, where it reads."""
    meta = p / "metadata.yaml" if p.is_dir() else None
    if meta is None or not meta.is_file():
        return None
    try:
        import yaml

        info = yaml.safe_load(meta.read_text(encoding="utf-8"))["rosbag2_bagfile_information"]
        return {str(t["topic_metadata"]["name"]): int(t["message_count"])
                for t in info["topics_with_message_count"]}
    except Exception:  # a damaged metadata.yaml only loses the counts
        return None


def open_stream(path: Path, cause: BaseException, *, indexed: bool) -> RecoveredStream | None:
    """The stream that reads what is left of ``path`` after ``rosbags`` failed with ``cause``.

    Args:
        path: a ROS 1 ``.bag``, a ROS 2 bag folder or a bare ``.mcap``.
        cause: rosbags' error.
        indexed: rosbags had opened the recording and stopped while reading its messages.

    Returns:
        The stream, or None where no stream reads this kind of recording (the caller reports
        ``cause``).

    Raises:
        InputError: the recording is of a kind a stream reads, and not even that could read it.
    """
    if path.is_file() and path.suffix != ".mcap":
        with open(path, "rb") as fh:
            if fh.read(len(ros1_recover.MAGIC)) != ros1_recover.MAGIC:
                return None
        return Ros1Stream(path, cause, indexed=indexed)
    mcaps = _mcap_files(path)
    if mcaps:
        return McapStream(path, mcaps, cause, _expected_counts(path))
    if path.is_dir():
        db3 = sorted(path.glob("*.db3"))
        if db3:
            return Sqlite3Stream(path, db3, cause, indexed=indexed)
    return None
