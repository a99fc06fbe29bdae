"""Point cloud files: PLY (through ``plyfile``) and PCD (through ``pypcd4``), read and written.

Both readers return a :class:`~posevox.sensing.cloud.PointCloud` in the frame the file was written
in (for posevox datasets: the camera optical frame), x y z in metres, colour in [0, 1].

Colour conventions read:

- PLY: ``red green blue`` vertex properties (uchar 0-255, or float in [0, 1]), or a packed ``rgb``
  / ``rgba`` property (float32 or uint32 bits, ``0x00RRGGBB`` / ``0xAARRGGBB``) as PCL wrote it.
- PCD: an ``rgb`` field packed in a float32 (PCL's ``PointXYZRGB``) or a uint32, an ``rgba`` field
  packed in a uint32 (``PointXYZRGBA``), or separate ``r g b`` fields.

Organised clouds keep their grid: a PCD's ``WIDTH`` x ``HEIGHT`` (when ``HEIGHT > 1``, as PCL's
``isOrganized``) and a PLY's ``obj_info num_cols`` / ``num_rows`` (PCL's PLY writer) become
:attr:`PointCloud.shape` ``(height, width)``. NaN points (no return) are kept, so the grid stays.

Every problem with a file (missing, unknown extension, truncated, corrupted, no x/y/z, no points,
only NaN points) raises :class:`~posevox.errors.CloudError` with a one-line message naming the
file; library exceptions are wrapped, never passed on.
"""

from __future__ import annotations

import io
import os
import struct
import warnings
from pathlib import Path
from typing import Any, cast

import numba
import numpy as np
from numpy.typing import NDArray

from posevox._io import atomic_path, atomic_write_bytes
from posevox.errors import CloudError
from posevox.sensing.cloud import PointCloud, check_xyzrgb

__all__ = [
    "CLOUD_SUFFIXES",
    "describe_error",
    "read_cloud",
    "read_pcd",
    "read_ply",
    "write_cloud",
    "write_pcd",
    "write_ply",
]

CLOUD_SUFFIXES = (".ply", ".pcd")

_PCD_DATA = ("ascii", "binary", "binary_compressed")
_PCD_TYPES = {("F", 4), ("F", 8), ("U", 1), ("U", 2), ("U", 4), ("U", 8), ("I", 1), ("I", 2),
              ("I", 4), ("I", 8)}
# LZF encodes a back-reference of at most 264 bytes in 3 bytes, so an honest stream never expands
# by more than about 88 times; a header claiming more is corrupt (and would allocate gigabytes).
_LZF_MAX_RATIO = 100


def read_cloud(path: str | os.PathLike[str]) -> PointCloud:
    """Read a ``.ply`` or ``.pcd`` point cloud file.

    Args:
        path: the file; its suffix (case-insensitive) picks the reader.

    Returns:
        A :class:`PointCloud` with ``frame="camera"``: points (N, 6) float32, x y z in metres
        (NaN = no return, kept), r g b in [0, 1] (0.5 grey and ``has_colour=False`` where the file
        has no colour); ``shape`` (H, W) for an organised cloud.

    Raises:
        CloudError: the file is missing, of an unknown type, unreadable, has no x/y/z, no points,
            or only NaN points.
    """
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix == ".ply":
        return read_ply(p)
    if suffix == ".pcd":
        return read_pcd(p)
    raise CloudError(f"{p}: unknown point cloud file type {p.suffix!r} (expected .ply or .pcd)")


def describe_error(err: BaseException, limit: int = 160) -> str:
    """A library exception as one short line: its type and its message with whitespace collapsed."""
    text = " ".join(str(err).split())
    if len(text) > limit:
        text = text[: limit - 3] + "..."
    return f"{type(err).__name__}: {text}" if text else type(err).__name__


def _check_readable(p: Path) -> None:
    if not p.exists():
        raise CloudError(f"{p}: no such file")
    if p.is_dir():
        raise CloudError(f"{p}: is a folder, not a point cloud file")
    if not os.access(p, os.R_OK):
        raise CloudError(f"{p}: cannot read (permission denied)")


def _read_bytes(p: Path) -> bytes:
    try:
        return p.read_bytes()
    except FileNotFoundError as err:
        raise CloudError(f"{p}: no such file") from err
    except IsADirectoryError as err:
        raise CloudError(f"{p}: is a folder, not a point cloud file") from err
    except OSError as err:
        raise CloudError(f"{p}: cannot read ({err.strerror or err})") from err


def _finish(
    p: Path,
    xyz: NDArray[Any],
    rgb01: NDArray[Any] | None,
    shape: tuple[int, int] | None,
) -> PointCloud:
    """Assemble a checked PointCloud from (N, 3) coordinates and optional (N, 3) colour."""
    n = xyz.shape[0]
    if n == 0:
        raise CloudError(f"{p}: the cloud has no points")
    points = np.empty((n, 6), dtype=np.float32)
    # one pass (about 1 ms for a 640 x 480 cloud; the masked NumPy passes took 20): infinity
    # is no more a measurement than NaN (both mean "no return" downstream), a colour's NaN is
    # grey and it is clipped to [0, 1]
    rgb = np.empty((0, 3), np.float32) if rgb01 is None else rgb01
    if not _assemble_nb(xyz, rgb, rgb01 is not None, points):
        raise CloudError(f"{p}: all {n} points are NaN (no valid return)")
    if shape is not None and shape[0] * shape[1] != n:
        shape = None
    return PointCloud(points=points, frame="camera", shape=shape, has_colour=rgb01 is not None)


@numba.njit(cache=True, nogil=True)
def _assemble_nb(xyz: NDArray[Any], rgb: NDArray[Any], has_rgb: bool,
                 out: NDArray[np.float32]) -> bool:
    """Fill ``out`` (N, 6) float32 (see :func:`_finish`); True where a point is valid."""
    any_valid = False
    for i in range(xyz.shape[0]):
        ok = True
        for k in range(3):
            v = np.float32(xyz[i, k])
            if np.isfinite(v):
                out[i, k] = v
            else:
                out[i, k] = np.nan
                ok = False
        any_valid = any_valid or ok
        for k in range(3):
            if has_rgb:
                c = np.float32(rgb[i, k])
                if np.isnan(c):
                    c = np.float32(0.5)
                out[i, 3 + k] = min(max(c, np.float32(0.0)), np.float32(1.0))
            else:
                out[i, 3 + k] = 0.5
    return any_valid


def _unpack_rgb(values: NDArray[Any]) -> NDArray[np.float32]:
    """(N,) packed 0x??RRGGBB (float32 bits or integers) -> (N, 3) float32 in [0, 1]."""
    if values.dtype == np.float32:
        u = values.view(np.uint32)
    elif values.dtype == np.float64:
        # A float64 field holding a packed float32 colour (seen in some ascii writers).
        u = values.astype(np.float32).view(np.uint32)
    else:
        u = values.astype(np.int64).astype(np.uint32)
    r = (u >> 16) & 0xFF
    g = (u >> 8) & 0xFF
    b = u & 0xFF
    return np.stack([r, g, b], axis=1).astype(np.float32) / 255.0


def _channels01(cols: list[NDArray[Any]]) -> NDArray[np.float32]:
    """Separate colour channels -> (N, 3) in [0, 1]: integers are 0-255, floats are 0-1."""
    out = np.stack([c.astype(np.float32) for c in cols], axis=1)
    if all(np.issubdtype(c.dtype, np.integer) for c in cols):
        out = out / 255.0
    return out.astype(np.float32)


# ---------------------------------------------------------------------------------------- PLY


def read_ply(path: str | os.PathLike[str]) -> PointCloud:
    """Read a PLY file (ascii or binary) with a ``vertex`` element holding x, y, z.

    See :func:`read_cloud` for the returned cloud and the errors. Faces, if any, are ignored.
    """
    p = Path(path)
    _check_readable(p)
    plyfile = _plyfile()
    try:
        # From the path, not a buffer: only then does plyfile memory-map binary data (a buffer
        # takes its per-value path, 1.6 s instead of milliseconds for a 640 x 480 cloud).
        ply = plyfile.PlyData.read(str(p))
        names = [e.name for e in ply.elements]
        if "vertex" not in names:
            raise CloudError(f"{p}: no 'vertex' element (elements: {names})")
        vertex = ply["vertex"].data
        props = set(vertex.dtype.names or ())
        missing = [k for k in ("x", "y", "z") if k not in props]
        if missing:
            raise CloudError(f"{p}: the vertex element has no {'/'.join(missing)} property")
        for k in ("x", "y", "z"):
            if vertex.dtype[k].kind not in "fiu":
                raise CloudError(f"{p}: property {k} is not a number")
        # np.array copies out of the memory map, so the file is not held open afterwards.
        xyz = np.stack([np.array(vertex[k]) for k in ("x", "y", "z")], axis=1)
        rgb01: NDArray[Any] | None = None
        if {"red", "green", "blue"} <= props:
            rgb01 = _channels01([np.asarray(vertex[k]) for k in ("red", "green", "blue")])
        elif {"r", "g", "b"} <= props:
            rgb01 = _channels01([np.asarray(vertex[k]) for k in ("r", "g", "b")])
        elif "rgb" in props or "rgba" in props:
            rgb01 = _unpack_rgb(np.asarray(vertex["rgb" if "rgb" in props else "rgba"]))
        shape = _ply_shape(list(ply.obj_info), xyz.shape[0])
    except CloudError:
        raise
    except Exception as err:  # plyfile raises many kinds on damaged files; the message names it
        raise CloudError(f"{p}: not a readable PLY file ({describe_error(err)})") from err
    return _finish(p, xyz, rgb01, shape)


def _ply_shape(obj_info: list[str], n: int) -> tuple[int, int] | None:
    """PCL's PLY writer records an organised grid as ``obj_info num_cols W`` / ``num_rows H``."""
    cols = rows = None
    for line in obj_info:
        parts = str(line).split()
        if len(parts) == 2 and parts[0] in ("num_cols", "num_rows") and parts[1].isdigit():
            if parts[0] == "num_cols":
                cols = int(parts[1])
            else:
                rows = int(parts[1])
    if cols and rows and rows > 1 and cols * rows == n:
        return (rows, cols)
    return None


def write_ply(
    path: str | os.PathLike[str],
    points_xyzrgb: NDArray[np.floating],
    *,
    shape: tuple[int, int] | None = None,
    text: bool = False,
) -> None:
    """Write a cloud as a PLY file (binary little-endian unless ``text``), atomically.

    Args:
        path: the file to write.
        points_xyzrgb: (N, 3) or (N, 6) float, x y z in metres (NaN kept), r g b in [0, 1]
            (written as uchar ``red green blue``; grey where only xyz are given).
        shape: (H, W) of an organised cloud (H * W = N), written as PCL's ``obj_info num_rows`` /
            ``num_cols`` so :func:`read_ply` restores it.
        text: write ascii PLY instead of binary.
    """
    p = Path(path)
    P = check_xyzrgb(points_xyzrgb, where=str(p))
    _check_shape(p, shape, P.shape[0])
    plyfile = _plyfile()
    v = np.empty(
        P.shape[0],
        dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"),
               ("red", "u1"), ("green", "u1"), ("blue", "u1")],
    )
    v["x"], v["y"], v["z"] = P[:, 0], P[:, 1], P[:, 2]
    c = _rgb_u8(P)
    v["red"], v["green"], v["blue"] = c[:, 0], c[:, 1], c[:, 2]
    obj_info = [f"num_cols {shape[1]}", f"num_rows {shape[0]}"] if shape else []
    ply = plyfile.PlyData(
        [plyfile.PlyElement.describe(v, "vertex")],
        text=text,
        byte_order="<",
        comments=["posevox point cloud: camera frame, metres"],
        obj_info=obj_info,
    )
    buf = io.BytesIO()
    ply.write(buf)
    atomic_write_bytes(p, buf.getvalue())


def _plyfile() -> Any:
    import plyfile

    return plyfile


def _rgb_u8(P: NDArray[np.float32]) -> NDArray[np.uint8]:
    c = np.nan_to_num(P[:, 3:6], nan=0.5)
    return np.clip(np.rint(c * 255.0), 0, 255).astype(np.uint8)


def _check_shape(p: Path, shape: tuple[int, int] | None, n: int) -> None:
    if shape is None:
        return
    if len(shape) != 2 or shape[0] <= 0 or shape[1] <= 0 or shape[0] * shape[1] != n:
        raise CloudError(f"{p}: shape {shape} does not fit {n} points")


# ---------------------------------------------------------------------------------------- PCD


def _pcd_header(p: Path, data: bytes) -> tuple[dict[str, list[str]], int]:
    """Parse a PCD header; returns the entries (upper-case keys) and the offset of the data."""
    entries: dict[str, list[str]] = {}
    offset = 0
    for lineno in range(1, 64):
        end = data.find(b"\n", offset)
        if end < 0:
            raise CloudError(f"{p}: PCD header ends before its DATA line (line {lineno})")
        raw = data[offset:end]
        offset = end + 1
        try:
            line = raw.decode("ascii").strip()
        except UnicodeDecodeError as err:
            raise CloudError(f"{p}: PCD header line {lineno} is not text") from err
        if not line or line.startswith("#"):
            continue
        key, *values = line.split()
        entries[key.upper()] = values
        if key.upper() == "DATA":
            return entries, offset
    raise CloudError(f"{p}: no DATA line in the first 63 header lines (not a PCD file?)")


def _pcd_layout(p: Path, h: dict[str, list[str]]) -> tuple[str, int, int, int, int]:
    """Check a parsed header; returns (data, points, width, height, bytes per point)."""
    for key in ("FIELDS", "SIZE", "TYPE", "WIDTH", "DATA"):
        if key not in h:
            raise CloudError(f"{p}: PCD header has no {key} line")
    fields, n_f = h["FIELDS"], len(h["FIELDS"])
    count = h.get("COUNT", ["1"] * n_f)
    if not (len(h["SIZE"]) == len(h["TYPE"]) == len(count) == n_f) or n_f == 0:
        raise CloudError(f"{p}: PCD header FIELDS, SIZE, TYPE and COUNT disagree in length")
    try:
        sizes = [int(s) for s in h["SIZE"]]
        counts = [int(c) for c in count]
        width = int(h["WIDTH"][0])
        height = int(h.get("HEIGHT", ["1"])[0])
        points = int(h["POINTS"][0]) if "POINTS" in h else width * height
    except (ValueError, IndexError) as err:
        raise CloudError(f"{p}: PCD header has a malformed number ({err})") from err
    for t, s in zip(h["TYPE"], sizes):
        if (t, s) not in _PCD_TYPES:
            raise CloudError(f"{p}: PCD field type {t}{s} is not supported")
    if any(c < 1 for c in counts) or width < 0 or height < 0 or points < 0:
        raise CloudError(f"{p}: PCD header has a negative or zero COUNT, WIDTH, HEIGHT or POINTS")
    if width * height != points:
        raise CloudError(f"{p}: PCD WIDTH x HEIGHT = {width * height} but POINTS = {points}")
    for k in ("x", "y", "z"):
        if k not in fields:
            raise CloudError(f"{p}: PCD has no {k} field (fields: {' '.join(fields)})")
        if counts[fields.index(k)] != 1:
            raise CloudError(f"{p}: PCD field {k} has COUNT != 1")
    if len(set(fields)) != n_f and "_" not in fields:
        raise CloudError(f"{p}: PCD header names a field twice")
    mode = h["DATA"][0].lower() if h["DATA"] else ""
    if mode not in _PCD_DATA:
        raise CloudError(f"{p}: PCD DATA {mode!r} is not ascii, binary or binary_compressed")
    if points == 0:
        raise CloudError(f"{p}: the cloud has no points")
    return mode, points, width, height, sum(s * c for s, c in zip(sizes, counts))


def read_pcd(path: str | os.PathLike[str]) -> PointCloud:
    """Read a PCD file (``DATA ascii``, ``binary`` or ``binary_compressed``, PCD v0.7).

    See :func:`read_cloud` for the returned cloud and the errors. The header is checked here
    before ``pypcd4`` decodes the data, so that a damaged file gives a clear message (and a
    corrupted size never allocates gigabytes).
    """
    p = Path(path)
    data = _read_bytes(p)
    header, start = _pcd_header(p, data)
    mode, points, width, height, point_bytes = _pcd_layout(p, header)
    body = len(data) - start
    if mode == "binary" and body < points * point_bytes:
        raise CloudError(
            f"{p}: truncated PCD: {points} points need {points * point_bytes} bytes, "
            f"the file has {body}"
        )
    if mode == "binary_compressed":
        if body < 8:
            raise CloudError(f"{p}: truncated PCD: no compressed block sizes")
        packed, unpacked = struct.unpack("<II", data[start : start + 8])
        if unpacked != points * point_bytes:
            raise CloudError(
                f"{p}: corrupt PCD: uncompressed size {unpacked} != {points} points x "
                f"{point_bytes} bytes"
            )
        if packed > body - 8:
            raise CloudError(f"{p}: truncated PCD: compressed block of {packed} bytes, "
                             f"{body - 8} left")
        if unpacked > _LZF_MAX_RATIO * packed + 1024:
            raise CloudError(f"{p}: corrupt PCD: compressed block sizes are implausible")
    if mode == "ascii":
        # PCL splits ascii rows on any run of spaces, tabs and CRs and skips blank lines;
        # pypcd4 wants single spaces, so the rows are normalised first.
        rows = [b" ".join(r.split()) for r in data[start:].splitlines() if r.strip()]
        data = data[:start] + b"\n".join(rows) + (b"\n" if rows else b"")
    import pypcd4

    try:
        with warnings.catch_warnings():
            # numpy warns on an ascii body with no rows; the row count check below reports it.
            warnings.simplefilter("ignore", UserWarning)
            pc = pypcd4.PointCloud.from_fileobj(cast(Any, io.BytesIO(data)))
        rec = np.atleast_1d(pc.pc_data)
        if rec.shape[0] != points:
            raise CloudError(f"{p}: truncated PCD: {rec.shape[0]} of {points} points present")
        xyz = np.stack([np.asarray(rec[k]) for k in ("x", "y", "z")], axis=1)
        names = set(rec.dtype.names or ())
        rgb01: NDArray[Any] | None = None
        if "rgb" in names:
            rgb01 = _unpack_rgb(np.asarray(rec["rgb"]))
        elif "rgba" in names:
            rgb01 = _unpack_rgb(np.asarray(rec["rgba"]))
        elif {"r", "g", "b"} <= names:
            rgb01 = _channels01([np.asarray(rec[k]) for k in ("r", "g", "b")])
    except CloudError:
        raise
    except Exception as err:  # pypcd4 / numpy / lzf / pydantic errors on damaged data
        raise CloudError(f"{p}: not a readable PCD file ({describe_error(err)})") from err
    shape = (height, width) if height > 1 else None
    return _finish(p, xyz, rgb01, shape)


def write_pcd(
    path: str | os.PathLike[str],
    points: NDArray[np.floating],
    *,
    data: str = "binary",
    shape: tuple[int, int] | None = None,
) -> None:
    """Write a cloud as a PCD v0.7 file with fields ``x y z rgb``, atomically.

    Args:
        path: the file to write.
        points: (N, 3) or (N, 6) float, x y z in metres (NaN kept), r g b in [0, 1].
        data: ``"binary"`` (default), ``"binary_compressed"`` or ``"ascii"``.
        shape: (H, W) of an organised cloud (H * W = N), written as ``WIDTH W`` / ``HEIGHT H``.

    Colour is packed the PCL way, ``0x00RRGGBB`` in the bits of a float32 ``rgb`` field; in
    ascii files, where a float would print as a rounded denormal, the same bits are written as
    a uint32 (``TYPE U``), which PCL reads into the same field.
    """
    p = Path(path)
    if data not in _PCD_DATA:
        raise CloudError(f"{p}: PCD data must be one of {_PCD_DATA}, got {data!r}")
    P = check_xyzrgb(points, where=str(p))
    _check_shape(p, shape, P.shape[0])
    import pypcd4

    c = _rgb_u8(P).astype(np.uint32)
    packed = (c[:, 0] << 16) | (c[:, 1] << 8) | c[:, 2]
    rgb_col = packed if data == "ascii" else packed.view(np.float32)
    pc = pypcd4.PointCloud.from_points(
        [P[:, 0], P[:, 1], P[:, 2], rgb_col],
        ("x", "y", "z", "rgb"),
        (np.float32, np.float32, np.float32, rgb_col.dtype),
    )
    if shape is not None:
        pc.metadata = pc.metadata.derive(width=shape[1], height=shape[0])
    with atomic_path(p) as tmp, open(tmp, "wb") as f:
        pc.save(f, encoding=pypcd4.Encoding(data))
        f.flush()
        os.fsync(f.fileno())


def write_cloud(
    path: str | os.PathLike[str],
    points: NDArray[np.floating],
    *,
    shape: tuple[int, int] | None = None,
) -> None:
    """Write a ``.ply`` (binary) or ``.pcd`` (binary) file, chosen by the suffix of ``path``."""
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix == ".ply":
        write_ply(p, points, shape=shape)
    elif suffix == ".pcd":
        write_pcd(p, points, shape=shape)
    else:
        raise CloudError(f"{p}: unknown point cloud file type {p.suffix!r} (expected .ply or .pcd)")
