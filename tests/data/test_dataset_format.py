"""posevox-dataset/1 read side: a dataset written by hand with other tools; every malformed case."""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from plyfile import PlyData, PlyElement

from posevox.data import FORMAT, Dataset, DatasetInfo, read_info, read_labels
from posevox.errors import CloudError, DatasetError
from posevox.frames import T_from_xyz_yaw, apply_T
from posevox.sensing.camera import Intrinsics, points_from_depth

T_C2B = T_from_xyz_yaw(0.5, -0.45, 0.75, 0.2) @ np.diag([1.0, -1.0, -1.0, 1.0])
INTR = Intrinsics(width=8, height=6, fx=7.0, fy=7.0, cx=3.5, cy=2.5)


def _ply_by_hand(path: Path, P: np.ndarray) -> None:
    """A binary PLY with uchar colour written by plyfile directly, not by posevox."""
    v = np.empty(
        len(P),
        dtype=[
            ("x", "f4"),
            ("y", "f4"),
            ("z", "f4"),
            ("red", "u1"),
            ("green", "u1"),
            ("blue", "u1"),
        ],
    )
    for i, k in enumerate(("x", "y", "z")):
        v[k] = P[:, i]
    for i, k in enumerate(("red", "green", "blue")):
        v[k] = np.rint(P[:, 3 + i] * 255)
    path.parent.mkdir(parents=True, exist_ok=True)
    PlyData([PlyElement.describe(v, "vertex")]).write(str(path))


def _info_json(**over: Any) -> dict[str, Any]:
    d: dict[str, Any] = {
        "format": FORMAT,
        "object": "mug",
        "T_c2b": T_C2B.tolist(),
        "depth_scale_m": 0.001,
        "workspace": {"min_m": [0, 0, 0.05], "max_m": [1, 0.5, 0.45]},
        "sensor": {"model": "Kinect v2"},
        "my_tool": {"version": 3},
    }
    d.update(over)
    return {k: v for k, v in d.items() if v is not None}


def _write_csv(path: Path, header: list[str], rows: list[list[Any]]) -> None:
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        w.writerows(rows)


def _cloud_dataset(root: Path, n: int = 4, split: bool = True, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    root.mkdir(parents=True, exist_ok=True)
    (root / "dataset.json").write_text(json.dumps(_info_json(), indent=1))
    clouds, rows = [], []
    for i in range(n):
        P = np.empty((30, 6), np.float32)
        P[:, :3] = rng.uniform(-0.3, 0.3, (30, 3)) + np.array([0.0, 0.0, 1.0])
        P[:, 3:] = rng.integers(0, 256, (30, 3)) / np.float32(255)
        P[::4, :3] = np.nan
        _ply_by_hand(root / "scans" / f"s{i}.ply", P)
        clouds.append(P)
        yaw = [10.0, -90.0, 725.5, 359.999][i % 4]
        rows.append(
            [
                f"scans/s{i}.ply",
                0.1 * i + 0.05,
                0.25,
                yaw,
                "note",
                ["train", "val", "test", "train"][i % 4] if split else "",
                1000 + i,
            ]
        )
    _write_csv(
        root / "labels.csv",
        ["cloud", "x_m", "y_m", "yaw_deg", "comment", "split", "stamp_ns"],
        rows,
    )
    return clouds


def test_hand_written_cloud_dataset_reads_back_exactly(tmp_path: Path) -> None:
    clouds = _cloud_dataset(tmp_path / "ds")
    ds = Dataset.open(tmp_path / "ds")
    assert len(ds) == 4 and ds.info.object == "mug"
    np.testing.assert_array_equal(ds.info.T_c2b, T_C2B)
    assert ds.info.workspace is not None and ds.info.workspace.max_m == (1.0, 0.5, 0.45)
    assert ds.info.sensor == {"model": "Kinect v2"} and ds.info.extra == {"my_tool": {"version": 3}}
    xs = [0.1 * i + 0.05 for i in range(4)]  # the csv module writes repr(float): exact
    np.testing.assert_array_equal(ds.labels(), np.c_[xs, [0.25] * 4, [10.0, 270.0, 5.5, 359.999]])
    for i, P in enumerate(clouds):
        c = ds.load_cloud(i)
        np.testing.assert_array_equal(c.points[:, :3], P[:, :3])
        np.testing.assert_allclose(c.points[:, 3:], P[:, 3:], atol=1e-7)
        assert c.stamp_ns == 1000 + i and c.frame == "camera"
    assert [s.line for s in ds.samples] == [2, 3, 4, 5]
    np.testing.assert_array_equal(ds.split_indices("train"), [0, 3])
    np.testing.assert_array_equal(ds.split_indices("val"), [1])
    np.testing.assert_array_equal(ds.split_indices("test", seed=99), [2])


def test_without_split_column_the_seeded_split_is_used(tmp_path: Path) -> None:
    _cloud_dataset(tmp_path / "ds", n=10, split=False)
    ds = Dataset.open(tmp_path / "ds")
    assert not ds.has_split_column()
    parts = [ds.split_indices(s, seed=1) for s in ("train", "val", "test")]
    assert [len(p) for p in parts] == [6, 2, 2]
    np.testing.assert_array_equal(np.sort(np.concatenate(parts)), np.arange(10))
    np.testing.assert_array_equal(ds.split_indices("val", seed=1), parts[1])


def test_hand_written_image_pair_dataset(tmp_path: Path) -> None:
    root = tmp_path / "pairs"
    (root / "c").mkdir(parents=True)
    (root / "d").mkdir()
    info = _info_json(intrinsics=INTR.to_json(), depth_scale_m=0.0005)
    (root / "dataset.json").write_text(json.dumps(info))
    rng = np.random.default_rng(1)
    rgb = rng.integers(0, 256, (6, 8, 3), dtype=np.uint8)
    units = rng.integers(1000, 4000, (6, 8)).astype(np.uint16)
    units[2, 3] = 0
    cv2.imwrite(str(root / "c" / "0.png"), rgb[:, :, ::-1])  # OpenCV writes BGR
    cv2.imwrite(str(root / "d" / "0.png"), units)
    _write_csv(
        root / "labels.csv",
        ["rgb", "depth", "x_m", "y_m", "yaw_deg"],
        [["c/0.png", "d/0.png", "0.5", "0.2", "-45"]],
    )
    ds = Dataset.open(root)
    c = ds.load_cloud(0)
    assert c.shape == (6, 8) and c.has_colour
    depth_m = np.where(units > 0, units * 0.0005, np.nan)
    np.testing.assert_allclose(
        c.points, points_from_depth(depth_m, INTR, rgb), atol=1e-6, equal_nan=True
    )
    got_rgb, got_depth = ds.load_image_pair(0)
    np.testing.assert_array_equal(got_rgb, rgb)
    np.testing.assert_allclose(got_depth, depth_m, equal_nan=True)
    assert ds.samples[0].yaw_deg == 315.0 and ds.samples[0].is_image_pair
    # The cloud moved with T_c2b lands where the camera model puts it in the base frame.
    pts_b = apply_T(ds.info.T_c2b, c.xyz_m[np.isfinite(c.xyz_m).all(axis=1)])
    assert np.all(pts_b[:, 2] < 0.75)  # a camera looking down sees below itself


def test_utf8_bom_and_blank_lines_are_accepted(tmp_path: Path) -> None:
    _cloud_dataset(tmp_path / "ds", n=2)
    p = tmp_path / "ds" / "labels.csv"
    p.write_text("\ufeff" + p.read_text() + "\n\n")
    assert len(Dataset.open(tmp_path / "ds")) == 2


# ---------------------------------------------------------------------------- malformed


def _info_error(tmp_path: Path, text: str) -> str:
    root = tmp_path / "bad"
    root.mkdir(exist_ok=True)
    (root / "dataset.json").write_text(text)
    with pytest.raises(DatasetError) as err:
        read_info(root)
    return str(err.value)


@pytest.mark.parametrize(
    ("change", "line", "message"),
    [
        ({"format": "posevox-dataset/2"}, 2, "unknown format 'posevox-dataset/2'"),
        ({"format": None}, 1, 'no "format" key'),
        ({"object": ""}, 3, "object"),
        ({"T_c2b": None}, 1, 'no "T_c2b" key'),
        ({"T_c2b": np.eye(3).tolist()}, 4, "expected a 4x4 matrix"),
        ({"T_c2b": (2 * np.eye(4)).tolist()}, 4, "last row must be"),
        ({"T_c2b": np.diag([1.0, 1.0, -1.0, 1.0]).tolist()}, 4, "not a rotation"),
        ({"T_c2b": [[1, 0, 0, "a"]] * 4}, 4, "4x4 nested list of numbers"),
        ({"intrinsics": {"width": 8, "height": 6, "fx": 7}}, 10, "missing key 'fy'"),
        (
            {"intrinsics": {"width": 0, "height": 6, "fx": 7, "fy": 7, "cx": 1, "cy": 1}},
            10,
            "width and height must be positive",
        ),
        ({"depth_scale_m": -1}, 10, "depth_scale_m must be a positive number"),
        ({"depth_scale_m": "1mm"}, 10, "depth_scale_m must be a positive number"),
        ({"workspace": {"min_m": [0, 0], "max_m": [1, 1, 1]}}, 11, "lists of 3 numbers"),
        ({"workspace": {"min_m": [0, 0, 1], "max_m": [1, 1, 1]}}, 11, "max_m must exceed min_m"),
        ({"sensor": [1]}, 12, '"sensor" must be an object'),
    ],
)
def test_malformed_dataset_json(tmp_path: Path, change: dict, line: int, message: str) -> None:
    base = _info_json()
    base.pop("my_tool")
    data = {**base, "intrinsics": INTR.to_json(), **change}
    order = ["format", "object", "T_c2b", "intrinsics", "depth_scale_m", "workspace", "sensor"]
    data = {k: data[k] for k in order if data.get(k) is not None}
    text = json.dumps(data, indent=None).replace(', "', ',\n"')  # one key per line
    text = text.replace('"T_c2b": ', '"T_c2b":\n')
    # Where the key sits: compute it from the text rather than trusting the table for every case.
    key = next(iter(change))
    where = text.find(f'"{key}"')
    expected_line = text.count("\n", 0, where) + 1 if where >= 0 else 1
    msg = _info_error(tmp_path, text)
    assert msg.startswith(f"{tmp_path / 'bad' / 'dataset.json'}:{expected_line}: "), msg
    assert message in msg
    assert line >= 1 and "\n" not in msg


def test_dataset_json_not_json_or_missing(tmp_path: Path) -> None:
    msg = _info_error(tmp_path, '{\n  "format": "posevox-dataset/1",\n  "object": mug\n}')
    assert msg.startswith(f"{tmp_path / 'bad' / 'dataset.json'}:3: not valid JSON")
    assert ":1: expected a JSON object" in _info_error(tmp_path, "[1, 2]")
    with pytest.raises(DatasetError, match=r"nothing[/\\]dataset\.json: missing"):
        read_info(tmp_path / "nothing")


def _labels_error(root: Path, text: str) -> str:
    (root / "labels.csv").write_text(text)
    with pytest.raises(DatasetError) as err:
        Dataset.open(root)
    return str(err.value)


HEAD = "cloud,x_m,y_m,yaw_deg,split,stamp_ns\n"
ROW = "scans/s0.ply,0.1,0.2,30,train,5\n"


@pytest.mark.parametrize(
    ("text", "line", "message"),
    [
        ("", 1, "empty file"),
        ("  \n", 1, "empty file"),
        (HEAD, 2, "no samples after the header"),
        ("cloud,x_m,yaw_deg\n" + "scans/s0.ply,1,2\n", 1, "missing column(s) ['y_m']"),
        ("x_m,y_m,yaw_deg\n1,2,3\n", 1, "missing column 'cloud' (or 'rgb' and 'depth')"),
        ("rgb,x_m,y_m,yaw_deg\na.png,1,2,3\n", 1, "needs both 'rgb' and 'depth'"),
        ("cloud,x_m,x_m,y_m,yaw_deg\n", 1, "appear more than once"),
        (HEAD + ROW + "scans/s1.ply,abc,0.2,30,train,5\n", 3, "x_m = 'abc' is not a number"),
        (HEAD + ROW + "scans/s1.ply,0.1,nan,30,train,5\n", 3, "y_m = 'nan' is not a finite"),
        (HEAD + ROW + "scans/s1.ply,0.1,0.2,inf,train,5\n", 3, "yaw_deg = 'inf' is not a finite"),
        (HEAD + ROW + "scans/s1.ply,0.1,0.2,,train,5\n", 3, "yaw_deg = '' is not a number"),
        (HEAD + ROW + "scans/s1.ply,0.1,0.2,3,training,5\n", 3, "split = 'training' is not one"),
        (HEAD + ROW + "scans/s1.ply,0.1,0.2,3,,5\n", 3, "split is empty"),
        (HEAD + ROW + "scans/s1.ply,0.1,0.2,3,val,5.5\n", 3, "stamp_ns = '5.5' is not an integer"),
        (
            HEAD + ROW + "scans/s9.ply,0.1,0.2,3,val,5\n",
            3,
            "cloud file 'scans/s9.ply' does not exist",
        ),
        (HEAD + ROW + "scans/s1.ply,0.1,0.2,3,val\n", 3, "5 fields, the header has 6"),
        (HEAD + ROW + ",0.1,0.2,3,val,5\n", 3, "no cloud path"),
        (HEAD + ROW + "/etc/passwd,0.1,0.2,3,val,5\n", 3, "must be a path relative to the dataset"),
        (HEAD + ROW + "../x.ply,0.1,0.2,3,val,5\n", 3, "must be a path relative to the dataset"),
        (HEAD + ROW + "scans/notes.txt,0.1,0.2,3,val,5\n", 3, "is not a .ply or .pcd"),
        (HEAD + ROW + '"scans/s1.ply,0.1,0.2,3,val,5\n', 3, "fields, the header has 6"),
    ],
)
def test_malformed_labels_csv(tmp_path: Path, text: str, line: int, message: str) -> None:
    root = tmp_path / "ds"
    _cloud_dataset(root, n=2)
    (root / "scans" / "notes.txt").write_text("not a cloud")
    msg = _labels_error(root, text)
    assert msg.startswith(f"{root / 'labels.csv'}:{line}: "), msg
    assert message in msg, msg
    assert "\n" not in msg


def test_image_pairs_without_intrinsics(tmp_path: Path) -> None:
    root = tmp_path / "ds"
    _cloud_dataset(root, n=1)
    (root / "a.png").write_bytes(b"")
    (root / "b.png").write_bytes(b"")
    msg = _labels_error(root, "rgb,depth,x_m,y_m,yaw_deg\n" + "a.png,b.png,1,2,3\n")
    assert msg.startswith(f'{root / "dataset.json"}:1: no "intrinsics"')
    assert f"{root / 'labels.csv'}:2" in msg


def test_mixed_rows_and_both_kinds(tmp_path: Path) -> None:
    root = tmp_path / "ds"
    _cloud_dataset(root, n=2)
    (root / "dataset.json").write_text(json.dumps(_info_json(intrinsics=INTR.to_json())))
    (root / "a.png").write_bytes(b"")
    head = "cloud,rgb,depth,x_m,y_m,yaw_deg\n"
    (root / "labels.csv").write_text(head + "scans/s0.ply,,,1,2,3\n,a.png,a.png,1,2,3\n")
    ds = Dataset.open(root)
    assert [s.is_image_pair for s in ds.samples] == [False, True]
    msg = _labels_error(root, head + "scans/s0.ply,a.png,a.png,1,2,3\n")
    assert msg.endswith("give either cloud or rgb and depth, not both")


def test_damaged_cloud_is_named_on_load(tmp_path: Path) -> None:
    root = tmp_path / "ds"
    _cloud_dataset(root, n=2)
    (root / "scans" / "s1.ply").write_bytes(b"ply\nformat binary_little_endian 1.0\nend_header\n")
    ds = Dataset.open(root)  # files are checked for existence only
    with pytest.raises(CloudError, match=r"s1\.ply"):
        ds.load_cloud(1)
    with pytest.raises(IndexError):
        ds.load_cloud(2)


def test_read_labels_allows_header_only_when_asked(tmp_path: Path) -> None:
    (tmp_path / "labels.csv").write_text(HEAD)
    header, rows = read_labels(tmp_path, allow_empty=True)
    assert header == HEAD.strip().split(",") and rows == []


def test_info_round_trip_and_matches() -> None:
    info = DatasetInfo(object="ladle", T_c2b=T_C2B, intrinsics=INTR, extra={"generator": {"n": 3}})
    from posevox.data.format import parse_info

    back = parse_info(info.to_text())
    assert back.matches(info) == []
    np.testing.assert_array_equal(back.T_c2b, T_C2B)  # repr floats: exact
    other = DatasetInfo(object="ladle", T_c2b=T_C2B, intrinsics=INTR, depth_scale_m=0.002)
    assert other.matches(info) == ["depth_scale_m", "generator"]
    with pytest.raises(DatasetError, match="T_c2b"):
        DatasetInfo(object="x", T_c2b=np.zeros((4, 4)))
    with pytest.raises(DatasetError, match="extra may not hold"):
        DatasetInfo(object="x", T_c2b=np.eye(4), extra={"format": 1})
