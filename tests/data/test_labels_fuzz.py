"""Property tests: mutated labels.csv and dataset.json give a named error or a valid dataset."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from posevox.data import Dataset, DatasetInfo, DatasetWriter
from posevox.errors import PoseVoxError
from posevox.frames import T_from_xyz_yaw


@pytest.fixture(scope="module")
def original(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("orig") / "ds"
    info = DatasetInfo(object="mug", T_c2b=T_from_xyz_yaw(0.5, -0.5, 0.8, 0.0))
    rng = np.random.default_rng(0)
    with DatasetWriter(root, info) as w:
        for k in range(4):
            w.add_cloud(
                rng.uniform(0, 1, (10, 6)).astype(np.float32),
                0.1 * k,
                0.2,
                30.0 * k,
                split=["train", "val", "test", "train"][k],
                stamp_ns=k,
            )
    return root


def _mutate(raw: bytes, data: st.DataObject) -> bytes:
    b = bytearray(raw)
    for _ in range(data.draw(st.integers(1, 5))):
        kind = data.draw(st.sampled_from(["set", "insert", "delete", "cut"]))
        pos = data.draw(st.integers(0, max(len(b) - 1, 0)))
        byte = data.draw(st.sampled_from([*b'\n,"-.0123456789e \r\xff\x00', *range(256)]))
        if kind == "set" and b:
            b[pos] = byte
        elif kind == "insert":
            b.insert(pos, byte)
        elif kind == "delete" and b:
            del b[pos]
        else:
            del b[pos:]
    return bytes(b)


def _check(root: Path, name: str) -> None:
    try:
        ds = Dataset.open(root)
    except PoseVoxError as err:
        msg = str(err)
        assert name in msg and "\n" not in msg, msg
        return
    assert len(ds) >= 1
    labels = ds.labels()
    assert np.isfinite(labels).all()
    assert ((labels[:, 2] >= 0) & (labels[:, 2] < 360)).all()
    for split in ("train", "val", "test"):
        ds.split_indices(split)


_SETTINGS = settings(
    max_examples=60,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
    database=None,
)


@pytest.mark.parametrize("name", ["labels.csv", "dataset.json"])
@_SETTINGS
@given(data=st.data())
def test_mutated(original: Path, tmp_path: Path, name: str, data: st.DataObject) -> None:
    root = tmp_path / "ds"
    if not root.exists():
        shutil.copytree(original, root)
    (root / name).write_bytes(_mutate((original / name).read_bytes(), data))
    _check(root, name)
