"""Refinement through a run: ``train`` writes the reference, ``Estimator(..., refine=True)`` and
``--refine`` use it, a run without one gets a one-line error naming the command that adds it,
and ``evaluate --refine --json`` gives the same keys as without."""

from __future__ import annotations

import json
import math
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "training"))
from synthetic_scenes import camera_T_c2b, scene_points_c, write_dataset

from posevox.cli.main import main
from posevox.errors import RunError
from posevox.geometry import read_reference
from posevox.runs import RunFolder
from posevox.runtime import Estimator, InferenceConfig, RefineConfig
from posevox.runtime.pipeline import STAGES
from posevox.sensing.files import write_ply


@pytest.fixture(scope="module")
def run_and_data(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    base = tmp_path_factory.mktemp("refine")
    data = write_dataset(base / "data", 20, seed=11)
    assert main(["train", str(data), "--out", str(base / "run"), "--epochs", "1", "--no-int8"]) == 0
    return base / "run", data


def test_train_writes_the_reference_in_the_object_frame(run_and_data: tuple[Path, Path]) -> None:
    run, _ = run_and_data
    path = RunFolder.open(run).reference_path
    assert path == run / "reference.ply"
    ref = read_reference(path)
    # the synthetic object: a 6 x 4 x 12 cm box with a handle to x = 7 cm, seen above the
    # workspace floor (z >= 5 cm)
    assert len(ref) > 50 and int(ref.info["n_views"]) == 12
    assert ref.points_o[:, 0].max() < 0.08 and ref.points_o[:, 0].min() > -0.04
    assert ref.points_o[:, 2].min() >= 0.05 and ref.points_o[:, 2].max() < 0.13
    assert np.allclose(np.linalg.norm(ref.normals_o, axis=1), 1.0, atol=1e-3)


def test_refined_predictions_say_so(run_and_data: tuple[Path, Path]) -> None:
    run, _ = run_and_data
    T = camera_T_c2b()
    P = scene_points_c(np.random.default_rng(2), 0.45, 0.25, 70.0, T)
    plain = Estimator.load(run).predict(P, T)
    assert not plain.refined and plain.refine_note == "" and "refine" not in plain.ms
    p = Estimator.load(run, InferenceConfig(refine=True)).predict(P, T)
    assert p.refine_note and "refine" in p.ms and list(p.ms) == [s for s in STAGES if s in p.ms]
    if p.refined:
        moved = math.hypot(p.x_m - plain.x_m, p.y_m - plain.y_m)
        assert moved <= RefineConfig().max_shift_m and p.yaw_candidates_deg[0][0] == p.yaw_deg
    else:
        assert (p.x_m, p.y_m, p.yaw_deg) == (plain.x_m, plain.y_m, plain.yaw_deg)
        assert p.refine_note.startswith("not refined:")
    js = p.to_json()
    assert js["refined"] == p.refined and js["refine_note"] == p.refine_note


def test_a_run_without_reference_gets_a_one_line_error(
    run_and_data: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run, data = run_and_data
    old = tmp_path / "old_run"
    shutil.copytree(run, old)
    (old / "reference.ply").unlink()
    Estimator.load(old)  # without refinement an old run loads as before
    with pytest.raises(RunError, match=r"no reference\.ply.*posevox reference"):
        Estimator.load(old, InferenceConfig(refine=True))
    assert main(["evaluate", str(old), str(data), "--refine", "--json"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "posevox reference" in err
    # the command the error names adds the reference (from the datasets stats.json names)
    assert main(["reference", str(old)]) == 0
    assert Estimator.load(old, InferenceConfig(refine=True)).refiner is not None
    (old / "reference.ply").write_bytes(b"ply\nbroken")
    with pytest.raises(RunError, match=r"reference\.ply"):
        Estimator.load(old, InferenceConfig(refine=True))


def test_evaluate_and_predict_with_refine(
    run_and_data: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run, data = run_and_data
    assert main(["evaluate", str(run), str(data), "--json"]) == 0
    plain = json.loads(capsys.readouterr().out)
    assert main(["evaluate", str(run), str(data), "--json", "--refine"]) == 0
    refined = json.loads(capsys.readouterr().out)
    assert set(plain) == set(refined)
    assert plain["refine"] is False and plain["refined_share"] == 0.0 and plain["ms_refine"] == 0
    assert refined["refine"] is True and 0.0 <= refined["refined_share"] <= 1.0
    assert refined["ms_refine"] > 0
    T = camera_T_c2b()
    cloud = tmp_path / "c.ply"
    write_ply(cloud, scene_points_c(np.random.default_rng(4), 0.5, 0.2, 10.0, T))
    rc = main(["predict", str(run), str(cloud), "--dataset", str(data), "--json", "--refine"])
    out = json.loads(capsys.readouterr().out)
    assert rc == (0 if out[0]["ok"] else 1)  # 1: no confident pose (a tiny run)
    assert out[0]["refine_note"] and isinstance(out[0]["refined"], bool)


def test_an_object_below_the_workspace_floor_gets_no_reference(
    run_and_data: tuple[Path, Path], tmp_path: Path
) -> None:
    from posevox.training.reference import write_run_reference
    from posevox.training.samples import PointSet

    # a 3 cm high puck seen 4 times: nothing of it reaches the workspace (z >= 5 cm)
    rng = np.random.default_rng(0)
    pts = np.hstack([rng.uniform([0.4, 0.2, 0.0], [0.5, 0.3, 0.03], (400, 3)),
                     np.full((400, 3), 0.5)]).astype(np.float32)
    ps = PointSet(np.arange(4), pts[pts[:, 2] >= 0.05], np.zeros(5, np.int64),
                  np.tile([0.45, 0.25], (4, 1)), np.zeros(4))
    info = write_run_reference(tmp_path, ps, camera_T_c2b()[:3, 3])
    assert info["written"] is False and "no point" in info["why_not"]
    assert not (tmp_path / "reference.ply").exists()
    # a run that recorded why gets that reason, not the old-run advice
    run, _ = run_and_data
    flat = tmp_path / "flat_run"
    shutil.copytree(run, flat)
    (flat / "reference.ply").unlink()
    stats = json.loads((flat / "stats.json").read_text())
    stats["reference"] = info
    (flat / "stats.json").write_text(json.dumps(stats))
    with pytest.raises(RunError, match="training could not fuse one: fuse_views: no point"):
        Estimator.load(flat, InferenceConfig(refine=True))
