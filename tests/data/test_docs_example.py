"""The example in docs/dataset-format.md writes a dataset that posevox reads as documented."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from posevox.data import Dataset
from posevox.data.format import parse_info

DOC = Path(__file__).resolve().parents[2] / "docs" / "dataset-format.md"


def _blocks(lang: str) -> list[str]:
    return re.findall(rf"```{lang}\n(.*?)```", DOC.read_text(), flags=re.S)


def test_python_example_writes_a_valid_dataset(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    code = next(b for b in _blocks("python") if "PlyData" in b)
    monkeypatch.chdir(tmp_path)
    exec(compile(code, str(DOC), "exec"), {"__name__": "doc_example"})
    ds = Dataset.open(tmp_path / "my_dataset")
    assert len(ds) == 5 and ds.info.object == "mug"
    assert [s.yaw_deg for s in ds.samples] == [0.0, 30.0, 60.0, 90.0, 120.0]
    c = ds.load_cloud(4)
    assert c.has_colour and c.points.shape == (1000, 6) and c.stamp_ns == 1_700_000_000_000_000_004
    np.testing.assert_array_equal(ds.split_indices("test"), ds.split_indices("test", seed=0))


def test_json_and_csv_examples_parse() -> None:
    info = parse_info(_blocks("json")[0], str(DOC))
    assert info.intrinsics is not None and info.intrinsics.width == 512
    assert info.sensor["model"] == "Kinect v2"
    assert json.loads(_blocks("json")[0])["format"] == "posevox-dataset/1"
    from posevox.data.format import parse_labels

    clouds, pairs, negatives = _blocks("csv")
    assert [r.yaw_deg for r in parse_labels(clouds)[1]] == [87.5, 348.0]
    assert [r.split for r in parse_labels(clouds)[1]] == ["train", "val"]
    assert all(r.is_image_pair for r in parse_labels(pairs)[1])
    rows = parse_labels(negatives)[1]
    assert [r.present for r in rows] == [True, False] and np.isnan(rows[1].x_m)
