"""Training: files written, same seed -> same weights, --resume after a kill -> the same run,
bad runs refused; evaluation metrics and files."""

from __future__ import annotations

import importlib
import json
from pathlib import Path

import numpy as np
import pytest
from safetensors.numpy import load_file
from synthetic_scenes import write_dataset

from posevox.errors import DatasetError, RunError
from posevox.frames import sector_distance, yaw_to_sector
from posevox.training import evaluate, train
from posevox.training.evaluate import metrics

EPOCHS = 2
train_mod = importlib.import_module("posevox.training.train")


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_dataset(tmp_path_factory.mktemp("ds") / "data", 24, seed=3)


def _weights(run: Path) -> dict[str, np.ndarray]:
    out = {}
    for s in (1, 2):
        out.update(
            {f"{s}.{k}": v for k, v in load_file(str(run / f"stage{s}.safetensors")).items()}
        )
    return out


def test_train_writes_run_and_is_deterministic(data: Path, tmp_path: Path) -> None:
    a = train(data, tmp_path / "a", epochs=EPOCHS, seed=1, progress=False)
    for f in (
        "config.json",
        "stage1.safetensors",
        "stage2.safetensors",
        "stats.json",
        "log.csv",
        "curves.png",
    ):
        assert (a / f).exists(), f
    cfg = json.loads((a / "config.json").read_text())
    assert cfg["preset"] == "fast" and cfg["voxel"]["crop_box_m"] is not None  # resolved box
    rows = (a / "log.csv").read_text().strip().splitlines()
    assert len(rows) == 1 + 2 * EPOCHS
    b = train(data, tmp_path / "b", epochs=EPOCHS, seed=1, progress=False)
    wa, wb = _weights(a), _weights(b)
    assert wa.keys() == wb.keys()
    assert all(np.array_equal(wa[k], wb[k]) for k in wa)
    with pytest.raises(RunError, match="holds a run already"):
        train(data, a, epochs=EPOCHS, seed=1, progress=False)
    with pytest.raises(RunError, match="different config") as err:
        train(data, a, epochs=EPOCHS + 1, seed=1, resume=True, progress=False)
    # the field named by its dotted path, both values, and the way out
    assert (f"stage1.epochs: the run has {EPOCHS}, these arguments give {EPOCHS + 1}"
            in str(err.value))
    assert "--restart" in str(err.value) and "\n" not in str(err.value)


def test_resume_after_a_kill_gives_the_same_weights(
    data: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    full = train(data, tmp_path / "full", epochs=EPOCHS, seed=2, progress=False)
    real = train_mod.val_stage2
    calls = {"n": 0}

    def killed(
        *args: object, **kwargs: object
    ) -> object:  # the job dies during stage 2's second epoch
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(train_mod, "val_stage2", killed)
    with pytest.raises(KeyboardInterrupt):
        train(data, tmp_path / "cut", epochs=EPOCHS, seed=2, progress=False)
    monkeypatch.setattr(train_mod, "val_stage2", real)
    assert not (tmp_path / "cut" / "stage2.safetensors").exists()
    cut = train(data, tmp_path / "cut", epochs=EPOCHS, seed=2, resume=True, progress=False)
    wf, wc = _weights(full), _weights(cut)
    assert all(np.array_equal(wf[k], wc[k]) for k in wf)
    assert len((cut / "log.csv").read_text().splitlines()) == 1 + 2 * EPOCHS


def test_metrics_follow_the_paper() -> None:
    xy_t = np.array([[0.1, 0.2], [0.3, 0.4]])
    xy_p = np.array([[0.11, 0.2], [0.3, 0.37]])
    yaw_t = np.array([358.0, 90.0])
    yaw_p = np.array([3.0, 101.0])  # sectors 72 -> 0 vs 1 (one apart), 18 vs 20 (two apart)
    m = metrics(xy_t, yaw_t, xy_p, yaw_p)
    assert m["e_x_cm"] == pytest.approx(0.5)
    assert m["e_y_cm"] == pytest.approx(1.5)
    expect_psi = 5 * sector_distance(yaw_to_sector(yaw_t), yaw_to_sector(yaw_p)).mean()
    assert m["e_psi_deg"] == pytest.approx(expect_psi) == pytest.approx(7.5)
    assert m["yaw_err_deg"] == pytest.approx(8.0)
    assert m["within_1cm_5deg"] == pytest.approx(0.5)


def test_evaluate_writes_json_and_png(data: Path, tmp_path: Path) -> None:
    run = train(data, tmp_path / "run", epochs=1, progress=False)
    res = evaluate(run, data, "test", progress=False)
    for k in (
        "n",
        "e_x_cm",
        "e_y_cm",
        "e_psi_deg",
        "yaw_err_deg",
        "within_1cm_5deg",
        "ms_per_sample",
    ):
        assert k in res
    assert res["n"] == len(res["per_sample"]["index"]) > 0
    assert Path(res["files"]["json"]).exists() and Path(res["files"]["png"]).exists()
    assert 0.0 <= res["within_1cm_5deg"] <= 1.0


def test_train_on_two_cameras_and_evaluate_on_each(tmp_path: Path) -> None:
    from posevox.data import DatasetInfo, DatasetWriter
    from posevox.lab.camera import CameraConfig, camera_pose
    from posevox.workspace import Workspace

    cams = {
        "near_steep": CameraConfig(distance_m=0.9, elevation_deg=60.0, azimuth_deg=90.0),
        "far_side": CameraConfig(distance_m=1.4, elevation_deg=35.0, azimuth_deg=30.0),
    }
    dirs = [
        write_dataset(tmp_path / name, 12, seed=k, T_c2b=camera_pose(cam))
        for k, (name, cam) in enumerate(cams.items())
    ]
    # one epoch on 24 scenes: without the preset's object lift, whose draws this short a run
    # cannot average out, so that a camera read with the other's T_c2b shows as tens of cm
    from dataclasses import replace

    from posevox.runs.config import AugmentConfig
    from posevox.training import preset_config

    cfg = replace(preset_config("fast", epochs=1), augment=AugmentConfig())
    run = train(dirs, tmp_path / "run", config=cfg, progress=False)
    stats = json.loads((run / "stats.json").read_text())
    assert [d["root"] for d in stats["datasets"]] == [str(d.resolve()) for d in dirs]
    assert stats["dataset"]["n_train"] == sum(d["n_train"] for d in stats["datasets"]) > 0
    assert stats["datasets"][0]["T_c2b"] != stats["datasets"][1]["T_c2b"]
    for d in dirs:  # the run reads each camera's clouds with that camera's T_c2b
        res = evaluate(run, d, "test", progress=False)
        assert res["n"] > 0 and np.isfinite(res["e_x_cm"]) and res["e_x_cm"] < 30.0
    # a dataset of another workspace is refused, naming both datasets
    other = tmp_path / "other_ws"
    ws = Workspace((0.0, 0.0, 0.05), (0.8, 0.5, 0.45))
    with DatasetWriter(other, DatasetInfo(object="synthetic", T_c2b=camera_pose(cams["far_side"]),
                                          workspace=ws)) as w:
        w.add_cloud(np.zeros((5, 6), np.float32), 0.4, 0.25, 0.0, split="train")
    with pytest.raises(DatasetError, match=r"other_ws.*differs.*near_steep"):
        train([dirs[0], other], tmp_path / "run2", epochs=1, progress=False)


def test_concat_point_sets_keeps_every_cloud() -> None:
    from posevox.training.samples import PointSet, concat_point_sets

    rng = np.random.default_rng(0)

    def ps(sizes: list[int]) -> PointSet:
        offs = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        n = len(sizes)
        return PointSet(
            np.arange(n, dtype=np.int64),
            rng.random((int(offs[-1]), 6)).astype(np.float32),
            offs,
            rng.random((n, 2)),
            rng.random(n) * 360,
        )

    a, b = ps([3, 0, 5]), ps([4, 2])
    c = concat_point_sets([a, b])
    assert len(c) == 5 and concat_point_sets([a]) is a
    for i, (src, j) in enumerate([(a, 0), (a, 1), (a, 2), (b, 0), (b, 1)]):
        assert np.array_equal(c.cloud(i), src.cloud(j))
        assert np.array_equal(c.xy_m[i], src.xy_m[j]) and c.yaw_deg[i] == src.yaw_deg[j]
