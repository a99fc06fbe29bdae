"""Scenes without the object (negatives): labels.csv's optional ``present`` column, both ways."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from posevox.data import Dataset, DatasetInfo, DatasetWriter
from posevox.errors import DatasetError
from posevox.frames import T_from_xyz_yaw
from posevox.sensing.camera import Intrinsics
from posevox.workspace import DEFAULT_WORKSPACE

INTR = Intrinsics(width=8, height=6, fx=7.0, fy=7.0, cx=3.5, cy=2.5)


def _info() -> DatasetInfo:
    return DatasetInfo(object="mug", T_c2b=T_from_xyz_yaw(0.5, -0.5, 0.8, 0.1), intrinsics=INTR,
                       workspace=DEFAULT_WORKSPACE)


def _pair(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    return (rng.integers(0, 256, (6, 8, 3), dtype=np.uint8),
            rng.uniform(0.5, 2.0, (6, 8)).astype(np.float32))


def _cloud(rng: np.random.Generator) -> np.ndarray:
    P = np.empty((20, 6), np.float32)
    P[:, :3] = rng.uniform(-1, 1, (20, 3))
    P[:, 3:] = 0.5
    return P


def test_writer_adds_the_column_at_the_first_negative(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    root = tmp_path / "ds"
    with DatasetWriter(root, _info()) as w:
        w.add_image_pair(*_pair(rng), 0.1, 0.2, 30.0, split="train")
        w.add_image_pair(*_pair(rng), 0.3, 0.2, 40.0, split="train")
        assert "present" not in (root / "labels.csv").read_text().splitlines()[0]
        w.add_image_pair(*_pair(rng), present=False, split="val")
        w.add_image_pair(*_pair(rng), 0.5, 0.1, 350.0, split="test")
    lines = (root / "labels.csv").read_text().splitlines()
    assert lines[0].split(",")[-1] == "present"
    assert lines[3].startswith("rgb/000002.png,depth/000002.png,,,,val,") and lines[3][-2:] == ",0"
    ds = Dataset.open(root)
    assert ds.present().tolist() == [True, True, False, True]
    assert ds.n_negatives() == 1
    labels = ds.labels()
    assert np.isnan(labels[2]).all() and np.isfinite(np.delete(labels, 2, axis=0)).all()
    assert labels[3].tolist() == [0.5, 0.1, 350.0]
    assert [s.split for s in ds.samples] == ["train", "train", "val", "test"]
    rgb, depth = ds.load_image_pair(2)
    assert rgb.shape == (6, 8, 3) and depth.shape == (6, 8)


def test_dataset_starting_with_a_negative_and_resume(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    root = tmp_path / "ds"
    with DatasetWriter(root, _info()) as w:
        w.add_cloud(_cloud(rng), present=False)
        w.add_cloud(_cloud(rng), 0.4, 0.3, 10.0)
    with DatasetWriter(root, _info(), mode="resume") as w:
        assert w.n_done == 2
        w.add_cloud(_cloud(rng), present=False)
    ds = Dataset.open(root)
    assert ds.present().tolist() == [False, True, False]
    s = ds.samples[0]
    assert not s.present and math.isnan(s.x_m) and math.isnan(s.y_m) and math.isnan(s.yaw_deg)
    assert ds.samples[1].present and ds.samples[1].x_m == 0.4


def test_positive_only_datasets_keep_their_columns(tmp_path: Path) -> None:
    rng = np.random.default_rng(2)
    with DatasetWriter(tmp_path / "ds", _info()) as w:
        w.add_cloud(_cloud(rng), 0.4, 0.3, 10.0)
    header = (tmp_path / "ds" / "labels.csv").read_text().splitlines()[0]
    assert header == "cloud,x_m,y_m,yaw_deg,split,stamp_ns"
    ds = Dataset.open(tmp_path / "ds")
    assert ds.present().tolist() == [True] and ds.n_negatives() == 0


def test_writer_refuses_a_label_on_a_negative_and_a_positive_without_one(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    with DatasetWriter(tmp_path / "ds", _info()) as w:
        with pytest.raises(DatasetError, match=r"present=False .* takes no label, got x_m"):
            w.add_cloud(_cloud(rng), 0.1, present=False)
        with pytest.raises(DatasetError, match="yaw_deg is missing"):
            w.add_cloud(_cloud(rng), 0.1, 0.2)
        with pytest.raises(DatasetError, match="present must be True or False"):
            w.add_cloud(_cloud(rng), present=0)  # type: ignore[arg-type]
        assert w.n_done == 0
    assert not (tmp_path / "ds" / "labels.csv").exists()


def _hand_written(root: Path, rows: str) -> None:
    root.mkdir(parents=True)
    _info_text = _info().to_text()
    (root / "dataset.json").write_text(_info_text)
    (root / "c").mkdir()
    rng = np.random.default_rng(4)
    from posevox.sensing.files import write_ply

    for k in range(3):
        write_ply(root / "c" / f"{k}.ply", _cloud(rng))
    (root / "labels.csv").write_text(rows)


def test_hand_written_present_column(tmp_path: Path) -> None:
    root = tmp_path / "ds"
    _hand_written(root, "cloud,present,x_m,y_m,yaw_deg\n"
                        "c/0.ply,1,0.1,0.2,30\nc/1.ply,0,,,\nc/2.ply,TRUE,0.3,0.2,-10\n")
    ds = Dataset.open(root)
    assert ds.present().tolist() == [True, False, True]
    assert ds.samples[2].yaw_deg == 350.0


@pytest.mark.parametrize(
    ("rows", "message"),
    [
        ("c/0.ply,0,0.1,,\n", "present = 0 (no object in the scene) but x_m given"),
        ("c/0.ply,0,0,0,0\n", "but x_m, y_m, yaw_deg given"),
        ("c/0.ply,yes,0.1,0.2,3\n", "present = 'yes' is not 1 or 0"),
        ("c/0.ply,1,,,\n", "x_m = '' is not a number"),
        ("c/0.ply,,,,\n", "x_m = '' is not a number"),
    ],
)
def test_bad_present_rows(tmp_path: Path, rows: str, message: str) -> None:
    root = tmp_path / "ds"
    _hand_written(root, "cloud,present,x_m,y_m,yaw_deg\n" + rows)
    with pytest.raises(DatasetError) as err:
        Dataset.open(root)
    assert str(err.value).startswith(f"{root / 'labels.csv'}:2: ")
    assert message in str(err.value)
