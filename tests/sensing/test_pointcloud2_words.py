"""``cloud_from_pointcloud2``'s one-pass decode of float32 x, y, z and a packed colour on 4-byte
words (iai_kinect2's and PCL's layouts) gives what the structured-dtype path gives for the same
points in a layout it alone reads, to the bit: NaN, padded rows, rgb and rgba, no colour."""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from posevox.sensing.bags import _words, cloud_from_pointcloud2


def _msg(fields: list[tuple[str, int, int]], rec: np.ndarray, h: int, w: int, step: int,
         row_step: int) -> Any:
    data = np.zeros(h * row_step, np.uint8)
    for r in range(h):  # rows laid out with their padding
        data[r * row_step: r * row_step + w * step] = rec[r * w:(r + 1) * w].view(np.uint8)
    return SimpleNamespace(
        header=SimpleNamespace(stamp=SimpleNamespace(sec=1, nanosec=2)), height=h, width=w,
        fields=[SimpleNamespace(name=n, offset=o, datatype=d, count=1) for n, o, d in fields],
        is_bigendian=False, point_step=step, row_step=row_step, data=data)


def _points(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    xyz = rng.normal(0, 1, (n, 3)).astype(np.float32)
    xyz[rng.random(n) < 0.2, 2] = np.nan  # no return
    xyz[rng.random(n) < 0.05, 0] = np.inf
    packed = rng.integers(0, 2**32, n, dtype=np.uint64).astype(np.uint32)
    return xyz, packed


def _layout(names: list[str], offsets: list[int], step: int, colour: str | None
            ) -> tuple[np.dtype, list[tuple[str, int, int]]]:
    dt = np.dtype({"names": names, "formats": ["<f4", "<f4", "<f4"] + (["<u4"] if colour else []),
                   "offsets": offsets, "itemsize": step})
    types = [7, 7, 7] + ([7] if colour else [])
    return dt, list(zip(names, offsets, types))


@pytest.mark.parametrize("colour", ["rgb", "rgba", None])
@pytest.mark.parametrize("pad", [0, 8])
def test_word_decode_is_the_structured_decode(colour: str | None, pad: int) -> None:
    h, w = 5, 7
    xyz, packed = _points(h * w, seed=pad + len(colour or ""))
    names = ["x", "y", "z"] + ([colour] if colour else [])
    out = []
    # iai_kinect2's 32-byte points (the one-pass path), then 30-byte ones (not on words)
    for step, offsets in ((32, [0, 4, 8, 16]), (30, [0, 4, 8, 13])):
        dt, fields = _layout(names, offsets[:len(names)], step, colour)
        rec = np.zeros(h * w, dt)
        rec["x"], rec["y"], rec["z"] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
        if colour:
            rec[colour] = packed
        msg = _msg(fields, rec, h, w, step, w * step + pad)
        on_words = _words(msg.data, {n: (o, d, 1) for n, o, d in fields}, colour, step,
                          msg.row_step) is not None
        assert on_words == (step == 32)
        out.append(cloud_from_pointcloud2(msg))
    fast, slow = out
    assert fast.points.tobytes() == slow.points.tobytes()
    assert fast.shape == slow.shape == (h, w)
    assert fast.has_colour == slow.has_colour == (colour is not None)
    assert fast.stamp_ns == slow.stamp_ns == 1_000_000_002
    bad = ~np.isfinite(xyz).all(axis=1)
    assert np.isnan(fast.points[bad, :3]).all() and np.isfinite(fast.points[~bad, :3]).all()
    if colour:
        assert fast.points[0, 3] == np.float32((packed[0] >> 16) & 0xFF) / np.float32(255.0)
