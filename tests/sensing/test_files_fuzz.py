"""Property tests: truncated and mutated PLY / PCD files give a named error or a valid cloud."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from posevox.errors import PoseVoxError
from posevox.sensing.files import read_cloud, write_pcd, write_ply


def _points() -> np.ndarray:
    rng = np.random.default_rng(0)
    P = rng.uniform(0, 1, (24, 6)).astype(np.float32)
    P[::5, :3] = np.nan
    return P


@pytest.fixture(scope="module")
def originals(tmp_path_factory: pytest.TempPathFactory) -> dict[str, bytes]:
    d = tmp_path_factory.mktemp("orig")
    P = _points()
    write_ply(d / "b.ply", P, shape=(4, 6))
    write_ply(d / "t.ply", P, text=True)
    for data in ("ascii", "binary", "binary_compressed"):
        write_pcd(d / f"{data}.pcd", P, data=data, shape=(4, 6))
    return {p.name: p.read_bytes() for p in sorted(d.iterdir())}


NAMES = ["b.ply", "t.ply", "ascii.pcd", "binary.pcd", "binary_compressed.pcd"]


def _check(path: Path) -> None:
    try:
        c = read_cloud(path)
    except PoseVoxError as err:
        msg = str(err)
        assert str(path) in msg and "\n" not in msg, msg
        return
    assert c.points.dtype == np.float32 and c.points.ndim == 2 and c.points.shape[1] == 6
    assert c.n_valid() > 0
    rgb = c.points[:, 3:]
    assert np.all((rgb >= 0) & (rgb <= 1))
    if c.shape is not None:
        assert c.shape[0] * c.shape[1] == c.points.shape[0]


_SETTINGS = settings(
    max_examples=40,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
    database=None,
)


@pytest.mark.parametrize("name", NAMES)
@_SETTINGS
@given(cut=st.floats(0.0, 1.0))
def test_truncated(originals: dict[str, bytes], tmp_path: Path, name: str, cut: float) -> None:
    raw = originals[name]
    path = tmp_path / name
    path.write_bytes(raw[: int(cut * len(raw))])
    _check(path)


@pytest.mark.parametrize("name", NAMES)
@_SETTINGS
@given(data=st.data())
def test_mutated(
    originals: dict[str, bytes], tmp_path: Path, name: str, data: st.DataObject
) -> None:
    raw = bytearray(originals[name])
    n_edits = data.draw(st.integers(1, 6))
    for _ in range(n_edits):
        kind = data.draw(st.sampled_from(["set", "insert", "delete"]))
        # Bias half the edits into the header, where one byte changes the meaning of all data.
        hi = len(raw) - 1 if data.draw(st.booleans()) else min(len(raw) - 1, 300)
        pos = data.draw(st.integers(0, max(hi, 0)))
        byte = data.draw(st.integers(0, 255))
        if kind == "set" and raw:
            raw[pos] = byte
        elif kind == "insert":
            raw.insert(pos, byte)
        elif raw:
            del raw[pos]
    path = tmp_path / name
    path.write_bytes(bytes(raw))
    _check(path)
