"""DatasetWriter: round trips, the three modes, a killed job, and what overwrite may remove."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from posevox.data import Dataset, DatasetInfo, DatasetWriter, remove_dataset_files
from posevox.errors import DatasetError
from posevox.frames import T_from_xyz_yaw
from posevox.sensing.camera import Intrinsics
from posevox.workspace import DEFAULT_WORKSPACE

INTR = Intrinsics(width=8, height=6, fx=7.0, fy=7.0, cx=3.5, cy=2.5)


def _info(**kw: object) -> DatasetInfo:
    args: dict = dict(
        object="mug",
        T_c2b=T_from_xyz_yaw(0.5, -0.5, 0.8, 0.1),
        intrinsics=INTR,
        workspace=DEFAULT_WORKSPACE,
        sensor={"noise": True},
        extra={"generator": {"seed": 3}},
    )
    args.update(kw)
    return DatasetInfo(**args)


def _pair(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    rgb = rng.integers(0, 256, (6, 8, 3), dtype=np.uint8)
    depth = rng.uniform(0.5, 2.0, (6, 8)).astype(np.float32)
    depth[0, :3] = np.nan
    return rgb, depth


def _cloud(rng: np.random.Generator, n: int = 40) -> np.ndarray:
    P = np.empty((n, 6), np.float32)
    P[:, :3] = rng.uniform(-1, 1, (n, 3))
    P[:, 3:] = rng.integers(0, 256, (n, 3)) / np.float32(255)
    P[::6, :3] = np.nan
    return P


def test_image_pairs_round_trip(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    pairs = [_pair(rng) for _ in range(3)]
    with DatasetWriter(tmp_path / "ds", _info()) as w:
        assert w.n_done == 0
        for k, (rgb, depth) in enumerate(pairs):
            w.add_image_pair(
                rgb, depth, 0.1 + k / 10, 0.2, -10.0 * k, split="train", stamp_ns=10**18 + k
            )
        assert w.n_done == 3
    ds = Dataset.open(tmp_path / "ds")
    assert ds.info.matches(_info()) == []
    assert [s.rgb for s in ds.samples] == ["rgb/000000.png", "rgb/000001.png", "rgb/000002.png"]
    assert [s.yaw_deg for s in ds.samples] == [0.0, 350.0, 340.0]
    assert [s.stamp_ns for s in ds.samples] == [10**18, 10**18 + 1, 10**18 + 2]
    assert [s.x_m for s in ds.samples] == [0.1 + k / 10 for k in range(3)]
    for k, (rgb, depth) in enumerate(pairs):
        got_rgb, got_depth = ds.load_image_pair(k)
        np.testing.assert_array_equal(got_rgb, rgb)
        np.testing.assert_array_equal(np.isnan(got_depth), np.isnan(depth))
        ok = np.isfinite(depth)
        assert np.abs(got_depth[ok] - depth[ok]).max() <= 0.0005 + 1e-6  # 1 mm units, rounded
        c = ds.load_cloud(k)
        assert c.shape == (6, 8) and c.stamp_ns == 10**18 + k


@pytest.mark.parametrize("fmt", ["ply", "pcd"])
def test_clouds_round_trip_exactly(tmp_path: Path, fmt: str) -> None:
    rng = np.random.default_rng(1)
    clouds = [_cloud(rng) for _ in range(3)]
    with DatasetWriter(tmp_path / "ds", _info(intrinsics=None)) as w:
        for k, P in enumerate(clouds):
            w.add_cloud(P, 0.5, 0.25, 400.0, fmt=fmt, shape=(5, 8) if k == 0 else None)
    ds = Dataset.open(tmp_path / "ds")
    assert ds.samples[0].cloud == f"clouds/000000.{fmt}" and ds.samples[0].yaw_deg == 40.0
    for k, P in enumerate(clouds):
        c = ds.load_cloud(k)
        np.testing.assert_array_equal(c.points[:, :3], P[:, :3])
        np.testing.assert_allclose(c.points[:, 3:], P[:, 3:], atol=1e-7)
    assert ds.load_cloud(0).shape == (5, 8) and ds.load_cloud(1).shape is None
    assert not ds.has_split_column()  # the split column is written but empty


def test_new_refuses_non_empty_folder(tmp_path: Path) -> None:
    (tmp_path / "ds").mkdir()
    (tmp_path / "ds" / "mine.txt").write_text("keep me")
    with pytest.raises(DatasetError, match=r"ds: not empty; use --resume or --overwrite"):
        DatasetWriter(tmp_path / "ds", _info())
    assert (tmp_path / "ds" / "mine.txt").read_text() == "keep me"
    assert sorted(os.listdir(tmp_path / "ds")) == ["mine.txt"]
    (tmp_path / "file").write_text("")
    with pytest.raises(DatasetError, match="is not a folder"):
        DatasetWriter(tmp_path / "file", _info())
    with pytest.raises(DatasetError, match="mode must be one of"):
        DatasetWriter(tmp_path / "x", _info(), mode="append")


def test_resume_continues_and_checks_the_info(tmp_path: Path) -> None:
    rng = np.random.default_rng(2)
    root = tmp_path / "ds"
    with DatasetWriter(root, _info()) as w:
        w.add_image_pair(*_pair(rng), 0.1, 0.1, 1.0)
        w.add_image_pair(*_pair(rng), 0.2, 0.1, 2.0)
    before = (root / "labels.csv").read_bytes()
    with pytest.raises(DatasetError, match=r"dataset\.json: does not match .* generator"):
        DatasetWriter(root, _info(extra={"generator": {"seed": 4}}), mode="resume")
    assert (root / "labels.csv").read_bytes() == before
    with DatasetWriter(root, _info(), mode="resume") as w:
        assert w.n_done == 2
        w.add_image_pair(*_pair(rng), 0.3, 0.1, 3.0)
        with pytest.raises(DatasetError, match="give a split for every sample or for none"):
            w.add_image_pair(*_pair(rng), 0.3, 0.1, 3.0, split="val")
        with pytest.raises(DatasetError, match="cannot add a cloud sample"):
            w.add_cloud(_cloud(rng), 0.3, 0.1, 3.0)
    ds = Dataset.open(root)
    assert [s.x_m for s in ds.samples] == [0.1, 0.2, 0.3]
    with pytest.raises(DatasetError, match=r"no dataset to resume"):
        DatasetWriter(tmp_path / "other", _info(), mode="resume")


def test_resume_drops_a_half_written_row_and_stray_files(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    root = tmp_path / "ds"
    with DatasetWriter(root, _info()) as w:
        for k in range(3):
            w.add_image_pair(*_pair(rng), 0.1 * k, 0.1, 1.0)
    # What a kill leaves at worst: the next sample's files, and part of its row.
    (root / "rgb" / "000003.png").write_bytes(b"half")
    with open(root / "labels.csv", "a") as f:
        f.write("rgb/000003.png,depth/000003.png,0.3,0.")
    with DatasetWriter(root, _info(), mode="resume") as w:
        assert w.n_done == 3
        w.add_image_pair(*_pair(rng), 0.9, 0.1, 1.0)
    ds = Dataset.open(root)
    assert len(ds) == 4 and ds.samples[3].x_m == 0.9
    assert ds.load_cloud(3).shape == (6, 8)  # the stray file was replaced


_KILLED_JOB = """
import sys, time
import numpy as np
from posevox.data import DatasetInfo, DatasetWriter
info = DatasetInfo(object="mug", T_c2b=np.eye(4))
rng = np.random.default_rng(0)
with DatasetWriter(sys.argv[1], info, mode=sys.argv[2]) as w:
    for k in range(w.n_done, 100000):
        P = rng.uniform(-1, 1, (2000, 6)).astype(np.float32)
        w.add_cloud(np.abs(P), 0.001 * k, 0.2, k)
"""


def test_a_killed_job_leaves_a_valid_dataset(tmp_path: Path) -> None:
    root = tmp_path / "ds"
    script = tmp_path / "job.py"
    script.write_text(_KILLED_JOB)
    proc = subprocess.Popen([sys.executable, str(script), str(root), "new"])
    labels = root / "labels.csv"
    try:
        # killed once it wrote 8 rows, however long that takes; the limit only stops a hang
        deadline = time.monotonic() + 600
        while not (labels.exists() and labels.read_text().count("\n") > 8):
            assert proc.poll() is None and time.monotonic() < deadline, "the job wrote no rows"
            time.sleep(0.02)
    finally:  # killed in any case: no job left running when an assertion failed
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    ds = Dataset.open(root)  # every finished sample is there and valid
    n = len(ds)
    assert n >= 8
    assert [s.x_m for s in ds.samples] == [0.001 * k for k in range(n)]
    ds.load_cloud(n - 1)
    with DatasetWriter(root, DatasetInfo(object="mug", T_c2b=np.eye(4)), mode="resume") as w:
        assert w.n_done == n


def test_overwrite_removes_only_the_dataset(tmp_path: Path) -> None:
    rng = np.random.default_rng(4)
    root = tmp_path / "ds"
    with DatasetWriter(root, _info()) as w:
        for k in range(3):
            w.add_image_pair(*_pair(rng), 0.1 * k, 0.1, 1.0)
    (root / "depth" / "000003.png").write_bytes(b"stray from a killed job")
    (root / "rgb" / ".000003.png.abcd.tmp").write_bytes(b"tmp")
    with DatasetWriter(root, _info(object="ladle", intrinsics=None), mode="overwrite") as w:
        assert w.n_done == 0
        w.add_cloud(_cloud(rng), 0.5, 0.2, 10.0)
    assert sorted(os.listdir(root)) == ["clouds", "dataset.json", "labels.csv"]
    ds = Dataset.open(root)
    assert ds.info.object == "ladle" and len(ds) == 1


def test_overwrite_refuses_foreign_files_and_removes_nothing(tmp_path: Path) -> None:
    rng = np.random.default_rng(5)
    root = tmp_path / "ds"
    with DatasetWriter(root, _info()) as w:
        w.add_image_pair(*_pair(rng), 0.1, 0.1, 1.0)
    (root / "rgb" / "holiday.jpg").write_bytes(b"a photo")
    (root / "README.txt").write_text("my notes")
    listing = sorted(str(p.relative_to(root)) for p in root.rglob("*"))
    with pytest.raises(DatasetError, match=r"README\.txt, rgb/holiday\.jpg\); refusing"):
        DatasetWriter(root, _info(), mode="overwrite")
    assert sorted(str(p.relative_to(root)) for p in root.rglob("*")) == listing
    Dataset.open(root)
    plain = tmp_path / "photos"
    plain.mkdir()
    (plain / "a.png").write_bytes(b"")
    with pytest.raises(DatasetError, match=r"photos: not empty and holds no posevox-dataset/1"):
        remove_dataset_files(plain)
    assert (plain / "a.png").exists()


def test_overwrite_of_a_missing_or_empty_folder_is_new(tmp_path: Path) -> None:
    for root in (tmp_path / "missing", tmp_path / "empty"):
        if root.name == "empty":
            root.mkdir()
        with DatasetWriter(root, _info(), mode="overwrite") as w:
            w.add_image_pair(*_pair(np.random.default_rng(0)), 0.1, 0.1, 1.0)
        assert len(Dataset.open(root)) == 1


def test_bad_samples_are_refused_before_anything_is_written(tmp_path: Path) -> None:
    rng = np.random.default_rng(6)
    root = tmp_path / "ds"
    w = DatasetWriter(root, _info())
    rgb, depth = _pair(rng)
    with pytest.raises(DatasetError, match=r"rgb must be \(6, 8, 3\) uint8"):
        w.add_image_pair(rgb[:5], depth, 0.1, 0.1, 0.0)
    with pytest.raises(DatasetError, match=r"depth_m must be float \(6, 8\)"):
        w.add_image_pair(rgb, np.ones((6, 8), np.uint16), 0.1, 0.1, 0.0)
    with pytest.raises(DatasetError, match="x_m = nan is not a finite number"):
        w.add_image_pair(rgb, depth, float("nan"), 0.1, 0.0)
    with pytest.raises(DatasetError, match="split 'dev' is not one of"):
        w.add_image_pair(rgb, depth, 0.1, 0.1, 0.0, split="dev")
    with pytest.raises(DatasetError, match="cloud format must be 'ply' or 'pcd'"):
        w.add_cloud(_cloud(rng), 0.1, 0.1, 0.0, fmt="xyz")
    with pytest.raises(DatasetError, match="no points"):
        w.add_cloud(np.zeros((0, 6), np.float32), 0.1, 0.1, 0.0)
    # the open writer holds the folder's lock; closing lets go of it (and removes the file)
    assert w.n_done == 0 and sorted(os.listdir(root)) == [".posevox.lock", "dataset.json"]
    w.close()
    w.close()
    assert sorted(os.listdir(root)) == ["dataset.json"]
    with pytest.raises(DatasetError, match="writer is closed"):
        w.add_image_pair(rgb, depth, 0.1, 0.1, 0.0)
    no_intr = DatasetWriter(tmp_path / "d2", _info(intrinsics=None))
    with pytest.raises(DatasetError, match="no intrinsics"):
        no_intr.add_image_pair(rgb, depth, 0.1, 0.1, 0.0)
    no_intr.close()
