"""bench/cell_vs_lab.py on tiny data: a 12-sample lab set of a small mesh, a one-epoch run,
two placements in the physics cell, every capture scored and the pairs compared."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))

import cell_vs_lab as cvl
from posevox.frames import T_from_xyz_yaw


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from posevox.lab.generate import GenerateConfig, generate_dataset
    from posevox.lab.lab import LabConfig
    from posevox.training import train

    base = tmp_path_factory.mktemp("cell_vs_lab")
    body = trimesh.creation.box([0.06, 0.05, 0.10])
    body.apply_translation([0, 0, 0.05])
    body.visual.vertex_colors = [200, 40, 40, 255]
    mesh = base / "block.ply"
    body.export(mesh)
    data = generate_dataset(GenerateConfig(lab=LabConfig(object=str(mesh)), n=12, seed=3,
                                           split="paper"), base / "data", progress=False,
                            nthreads=1)
    return Path(train(data, base / "run", epochs=1, progress=False))


def test_settle_measures_lean_rise_and_drift() -> None:
    a = T_from_xyz_yaw(0.5, 0.2, 0.0, np.radians(30.0))
    b = a.copy()
    b[:3, 3] += [0.003, 0.004, 0.002]
    s = cvl.settle(a, b)
    assert s["lean_deg"] == pytest.approx(0.0, abs=1e-3)
    assert s["rise_mm"] == pytest.approx(2.0) and s["drift_mm"] == pytest.approx(5.0)


def test_study_scores_every_capture(tiny_run: Path, tmp_path: Path,
                                    monkeypatch: pytest.MonkeyPatch,
                                    capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setenv("POSEVOX_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "cvl.json"
    assert cvl.main([str(tiny_run), "--placements", "2", "--out", str(out)]) == 0
    rep = json.loads(out.read_text())
    assert rep["object"].endswith("block.ply") and rep["camera_from"].endswith("data")
    assert len(rep["rows"]) == 2 and set(rep["summary"]) == set(cvl.CAPTURES)
    for row in rep["rows"]:
        # the block stands on its face: physics moves it a few millimetres at most
        assert row["settle"]["lean_deg"] < 2.0 and abs(row["settle"]["rise_mm"]) < 5.0
        for c in cvl.CAPTURES:
            r = row[c]
            assert 0.0 <= r["confidence"] <= 1.0 and r["object_px"] > 0
            assert r["flip_trusted"] == (r["flip"] and r["trusted"])
    assert [p["factor"] for p in rep["pairs"]] == [f for _, _, f in cvl.PAIRS]
    assert "cell_marked" in capsys.readouterr().out
    # a run whose data the lab did not make is refused in one line
    (tiny_run / "stats.json").write_text(json.dumps({"datasets": []}))
    assert cvl.main([str(tiny_run), "--placements", "1", "--out", str(out)]) == 2
    assert "not made by the lab" in capsys.readouterr().err
