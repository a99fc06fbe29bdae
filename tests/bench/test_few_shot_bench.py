"""bench/few_shot.py's bookkeeping: the per-object viewpoints, --keep-data keeping only a
dataset of the asked size, and --merge (one table from several reports)."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))

import few_shot as fs
import other_renderer as orr


def _cell(variant: str, k: int, within: float) -> dict[str, Any]:
    return {"variant": variant, "k": k, "within_1cm_5deg": within}


def test_high_viewpoint_sees_the_pitcher_whole_where_the_captures_camera_does_not() -> None:
    T, vp = fs.viewpoint("high")
    np.testing.assert_allclose(T[:3, 3], fs.VIEWPOINTS["high"]["eye_m"])
    assert vp["name"] == "high" and vp["max_range_m"] == 1.2
    assert fs.OBJECT_VIEWPOINT["pitcher"] == "high"
    assert fs.object_folder(Path("w"), "pitcher", "high") == Path("w/pitcher_high")
    assert fs.object_folder(Path("w"), "mug", "captures") == Path("w/mug")
    scan = orr.load_scan(fs.YCB / "019_pitcher_base.ply") if fs.YCB.exists() else None
    if scan is None:
        pytest.skip("../shared/assets/ycb not here")
    cam = fs.other_camera(T, vp["max_range_m"])
    x, y, _ = orr.sample_pose(scan, cam, np.random.default_rng(0))
    assert 0.0 < x < 1.0 and 0.0 < y < 0.5


def test_keep_data_rebuilds_a_pool_smaller_than_asked(tmp_path: Path,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    built: list[int] = []

    def build(root: Path, n: int) -> None:
        built.append(n)
        root.mkdir(parents=True, exist_ok=True)
        rows = "\n".join(f"c/{i}.ply,0.1,0.2,{i}" for i in range(n))
        (root / "labels.csv").write_text(f"cloud,x_m,y_m,yaw_deg\n{rows}\n")
        (root / "c").mkdir(exist_ok=True)
        for i in range(n):
            (root / "c" / f"{i}.ply").write_bytes(b"x")

    monkeypatch.setitem(fs.KEEP, "data", True)
    pool = tmp_path / "real_pool"
    fs._cached(pool, "key-a", 3, build)
    assert built == [3]
    fs._cached(pool, "key-b", 3, build)  # other code, same size: kept without a probe
    assert built == [3]
    fs._cached(pool, "key-c", 5, build)  # a larger pool asked: probed, then rebuilt
    assert built == [3, 1, 5]
    with open(pool / "labels.csv") as f:
        assert sum(1 for _ in f) == 6


def test_merge_takes_every_report_the_later_cell_winning(tmp_path: Path) -> None:
    a = tmp_path / "a.json"
    b = tmp_path / "b.json"
    a.write_text(json.dumps({"objects": {
        "mug": {"cells": [_cell("sim", 0, 0.85), _cell("real", 10, 0.0), _cell("ft", 30, 0.8)]}}}))
    b.write_text(json.dumps({"objects": {
        "mug": {"cells": [_cell("ft", 30, 0.9), _cell("real", 600, 0.85)]},
        "pitcher": {"cells": [_cell("sim", 0, 1.0)], "yaw": {"pitcher K=0": {"n": 200}}}}}))
    objs = fs.merge([a, b])
    mug = {(c["variant"], c["k"]): c for c in objs["mug"]["cells"]}
    assert mug[("ft", 30)]["within_1cm_5deg"] == 0.9 and mug[("ft", 30)]["report"] == str(b)
    assert set(mug) == {("sim", 0), ("real", 10), ("ft", 30), ("real", 600)}
    assert "yaw" in objs["pitcher"] and "yaw" not in objs["mug"]
    lines = fs.table(objs).splitlines()
    real = next(line for line in lines if line.startswith("mug") and " real " in line)
    ft = next(line for line in lines if line.startswith("mug") and " ft " in line)
    assert real.split()[2] == "-"  # real labels alone have no K = 0 cell
    assert ft.split()[2] == "85.0%"  # a fine-tune starts from the sim run's K = 0
    fs.plot(objs, tmp_path / "curve.png")
    assert (tmp_path / "curve.png").stat().st_size > 0


def test_merge_names_a_file_that_is_not_a_report(tmp_path: Path) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text("[1, 2]")
    with pytest.raises(SystemExit, match=r"bad\.json: not a bench/few_shot\.py report"):
        fs.merge([bad])
