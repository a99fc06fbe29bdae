"""Estimator.load / predict and the train, evaluate, predict commands on a tiny synthetic run;
bad input gives one-line errors or confidence-0 predictions, never a torch traceback."""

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
from posevox.errors import CloudError, ConfigError, InputError, RunError
from posevox.runtime import Estimator, InferenceConfig
from posevox.runtime.pipeline import STAGES, run_nets
from posevox.sensing.files import write_ply


@pytest.fixture(scope="module")
def run_and_data(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    base = tmp_path_factory.mktemp("rt")
    data = write_dataset(base / "data", 20, seed=5)
    assert main(["train", str(data), "--out", str(base / "run"), "--epochs", "1", "--no-int8"]) == 0
    return base / "run", data


def test_predict_gives_a_pose_and_refuses_bad_input(run_and_data: tuple[Path, Path]) -> None:
    run, _ = run_and_data
    est = Estimator.load(run)
    T = camera_T_c2b()
    P = scene_points_c(np.random.default_rng(0), 0.5, 0.25, 30.0, T)
    p = est.predict(P, T)
    assert math.isfinite(p.x_m) and 0 <= p.yaw_deg < 360 and 0 <= p.confidence <= 1
    nan = est.predict(np.full((100, 6), np.nan, np.float32), T)
    assert nan.confidence == 0.0 and "NaN" in nan.reason and math.isnan(nan.x_m)
    far = P.copy()
    far[:, 2] += 50.0  # everything 50 m away: nothing in the workspace
    empty = est.predict(far, T)
    assert empty.confidence == 0.0 and "workspace" in empty.reason
    with pytest.raises(CloudError, match="expected an"):
        est.predict(np.zeros((10, 5)), T)
    with pytest.raises(InputError, match="T_c2b"):
        est.predict(P, np.ones((4, 4)))


def test_stage1_peaks_choose_the_candidate_stage2_is_surest_of(
    run_and_data: tuple[Path, Path],
) -> None:
    run, _ = run_and_data
    with pytest.raises(ConfigError, match="stage1_peaks"):
        Estimator.load(run, InferenceConfig(stage1_peaks=0))
    one = Estimator.load(run, InferenceConfig(stage1_peaks=1))
    three = Estimator.load(run, InferenceConfig(stage1_peaks=3))
    T = camera_T_c2b()
    rng = np.random.default_rng(4)
    clouds = [scene_points_c(rng, x, 0.25, 40.0, T, distractor_xy=(d, 0.3))
              for x, d in ((0.3, 0.7), (0.7, 0.3))]
    cfg = one.config
    assert cfg.voxel.crop_box_m is not None
    for P in clouds:
        Pb = P[np.isfinite(P[:, 0])].copy()
        Pb[:, :3] = Pb[:, :3] @ T[:3, :3].T + T[:3, 3]
        grid, n_ws = one.workspace_voxels([Pb])
        res = {k: run_nets(est.net1, est.net2, grid, n_ws, [Pb], workspace=cfg.workspace,
                           crop_box_m=cfg.voxel.crop_box_m,
                           crop_shape_xyz=cfg.voxel.crop_shape_xyz,
                           count_mode=cfg.voxel.count_mode, refine_passes=cfg.refine_passes,
                           device=est.device, peaks=k)
               for k, est in ((1, one), (3, three))}
        score = {k: float(np.sqrt(r.conf1[0]) * r.conf2[0]) for k, r in res.items()}
        assert score[3] >= score[1] - 1e-9  # stage 1's own peak is among the three
        assert res[3].xy_m.shape == (1, 2) and res[3].yaw_probs is not None
        assert res[3].yaw_probs.shape == (1, 72)
        p = three.predict(P, T)
        assert math.isfinite(p.x_m) and 0.0 <= p.confidence <= 1.0


def test_stage2_skips_the_peaks_that_cannot_be_chosen(
    run_and_data: tuple[Path, Path], monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Stage 2 at the peaks that could still be chosen (pipeline._rivals) answers as stage 2 at
    every peak not negligible: the same candidate, pose and yaw; the position confidence
    within the bound the rule gives."""
    from posevox.runtime import pipeline

    # the rule on numbers: the first peak 0.9 at stage-2 confidence 0.5 scores 0.47; a peak
    # of 0.2 (sqrt 0.45) cannot beat it, one of 0.3 (sqrt 0.55) can; below the floor never
    conf1 = np.array([0.9, 0.3, 0.2, 0.9, 1e-4, 0.0])
    assert pipeline._rivals(conf1, np.array([0.5, 0.01]), 3).tolist() == [1]
    assert pipeline._rivals(conf1, np.array([0.4, 0.0]), 3).tolist() == [1, 2]
    run, _ = run_and_data
    est = Estimator.load(run, InferenceConfig(stage1_peaks=3))
    cfg = est.config
    assert cfg.voxel.crop_box_m is not None
    T = camera_T_c2b()
    rng = np.random.default_rng(5)
    every_peak = pipeline._rivals

    def all_rivals(c1: np.ndarray, c2: np.ndarray, k: int) -> np.ndarray:
        idx = np.arange(len(c1))
        return np.flatnonzero((idx % k != 0) & (c1 >= pipeline.PEAK_FLOOR))

    for x, d in ((0.3, 0.7), (0.7, 0.3), (0.5, 0.45)):
        P = scene_points_c(rng, x, 0.25, 40.0, T, distractor_xy=(d, 0.3))
        Pb = P[np.isfinite(P[:, 0])].copy()
        Pb[:, :3] = Pb[:, :3] @ T[:3, :3].T + T[:3, 3]
        grid, n_ws = est.workspace_voxels([Pb])
        got = {}
        for name, rule in (("rivals", every_peak), ("every", all_rivals)):
            monkeypatch.setattr(pipeline, "_rivals", rule)
            got[name] = run_nets(est.net1, est.net2, grid, n_ws, [Pb], workspace=cfg.workspace,
                                 crop_box_m=cfg.voxel.crop_box_m,
                                 crop_shape_xyz=cfg.voxel.crop_shape_xyz,
                                 count_mode=cfg.voxel.count_mode,
                                 refine_passes=cfg.refine_passes, device=est.device, peaks=3)
        a, b = got["rivals"], got["every"]
        np.testing.assert_allclose(a.xy_m, b.xy_m, atol=1e-6)
        np.testing.assert_allclose(a.yaw_deg, b.yaw_deg, atol=1e-4)
        np.testing.assert_allclose(a.conf2, b.conf2, atol=1e-5)
        assert np.all(a.conf1 >= b.conf1 - 1e-9)  # a skipped peak only raises the share
    monkeypatch.setattr(pipeline, "_rivals", every_peak)


def test_refining_passes_run_at_the_chosen_candidate_and_stop_when_still(
    run_and_data: tuple[Path, Path], monkeypatch: pytest.MonkeyPatch,
) -> None:
    from posevox.runtime import pipeline

    run, _ = run_and_data
    est = Estimator.load(run, InferenceConfig(stage1_peaks=3))
    cfg = est.config
    assert cfg.voxel.crop_box_m is not None and est.net2.refines
    T = camera_T_c2b()
    P = scene_points_c(np.random.default_rng(4), 0.3, 0.25, 40.0, T, distractor_xy=(0.7, 0.3))
    Pb = P[np.isfinite(P[:, 0])].copy()
    Pb[:, :3] = Pb[:, :3] @ T[:3, :3].T + T[:3, 3]
    grid, n_ws = est.workspace_voxels([Pb, Pb])
    rows: list[int] = []
    real_pass = pipeline._pass

    def counted(net2: object, points_b: list[object], centre: np.ndarray, *a: object) -> object:
        rows.append(len(centre))
        return real_pass(net2, points_b, centre, *a)  # type: ignore[arg-type]

    monkeypatch.setattr(pipeline, "_pass", counted)

    def chain(stop_cells: float) -> pipeline.ChainResult:
        rows.clear()
        monkeypatch.setattr(pipeline, "REFINE_STOP_CELLS", stop_cells)
        assert cfg.voxel.crop_box_m is not None
        return run_nets(est.net1, est.net2, grid, n_ws, [Pb, Pb], workspace=cfg.workspace,
                        crop_box_m=cfg.voxel.crop_box_m, crop_shape_xyz=cfg.voxel.crop_shape_xyz,
                        count_mode=cfg.voxel.count_mode, refine_passes=3, device=est.device,
                        peaks=3)

    every = chain(0.0)  # every pass: the first at each cloud's first candidate (and at the
    # others that could win), two more at the chosen ones
    assert len(rows) in (3, 4) and rows[0] == 2 and rows[-2:] == [2, 2]
    assert every.xy_m.shape == (2, 2) and every.crop_centre_xy_m is not None
    np.testing.assert_allclose(every.xy_m[0], every.xy_m[1])  # the same cloud twice
    assert not np.allclose(every.crop_centre_xy_m, every.xy1_m)  # the crops moved
    still = chain(1e9)  # no residual is ever big enough to move the crop: one pass
    assert len(rows) in (1, 2) and rows[0] == 2 and still.crop_centre_xy_m is not None
    np.testing.assert_allclose(still.crop_centre_xy_m, still.xy1_m)
    assert not np.allclose(still.xy_m, still.xy1_m)  # its residual is still added


def test_bare_bench_has_low_confidence(run_and_data: tuple[Path, Path]) -> None:
    run, _ = run_and_data
    est = Estimator.load(run)
    # A handful of stray points where there is no object: the crop holds few of the points the
    # object gives in training, so confidence is low whatever the nets say.
    rng = np.random.default_rng(1)
    Pb = np.hstack([rng.uniform([0.1, 0.1, 0.06], [0.9, 0.4, 0.3], (40, 3)), np.full((40, 3), 0.5)])
    p = est.predict_base([Pb.astype(np.float32)])[0]
    assert p.confidence < 0.3 and p.reason


def test_broken_runs_are_refused(run_and_data: tuple[Path, Path], tmp_path: Path) -> None:
    run, _ = run_and_data
    with pytest.raises(RunError, match="no such run"):
        Estimator.load(tmp_path / "nothing")
    partial = tmp_path / "partial"
    shutil.copytree(run, partial)
    (partial / "stage2.safetensors").unlink()
    with pytest.raises(RunError, match=r"missing stage2\.safetensors"):
        Estimator.load(partial)
    wrong = tmp_path / "wrong"
    shutil.copytree(run, wrong)
    cfg = json.loads((wrong / "config.json").read_text())
    cfg["stage2"]["width"] = 8
    (wrong / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(RunError, match="do not match"):
        Estimator.load(wrong)
    (wrong / "stage1.safetensors").write_bytes(b"not a safetensors file")
    with pytest.raises(RunError, match=r"stage1\.safetensors"):
        Estimator.load(wrong)


def test_cli_evaluate_and_predict(
    run_and_data: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run, data = run_and_data
    assert main(["evaluate", str(run), str(data), "--json"]) == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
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
    T = camera_T_c2b()
    cloud = tmp_path / "scene.ply"
    write_ply(cloud, scene_points_c(np.random.default_rng(2), 0.4, 0.2, 100.0, T))
    calib = tmp_path / "calib.yaml"
    calib.write_text("T_c2b: " + json.dumps(T.tolist()) + "\n")
    rc = main(["predict", str(run), str(cloud), "--calib", str(calib), "--json"])
    out = json.loads(capsys.readouterr().out)
    assert out[0]["file"] == str(cloud) and set(out[0]) >= {"x_m", "y_m", "yaw_deg", "confidence"}
    assert rc == (0 if out[0]["ok"] else 1)  # 1: no confident pose
    assert main(["predict", str(run), str(cloud), "--dataset", str(data)]) == rc
    assert "yaw" in capsys.readouterr().out
    # --peaks 1: stage 1's highest peak alone; an impossible count is a one-line error
    assert main(["predict", str(run), str(cloud), "--calib", str(calib), "--json",
                 "--peaks", "1"]) in (0, 1)
    one = json.loads(capsys.readouterr().out)
    assert set(one[0]) >= {"x_m", "y_m", "yaw_deg", "confidence"}
    assert main(["predict", str(run), str(cloud), "--calib", str(calib), "--peaks", "0"]) == 2
    assert "stage1_peaks" in capsys.readouterr().err
    calib.write_text("T_c2b: [[1, 0], [0, 1]]\n")
    assert main(["predict", str(run), str(cloud), "--calib", str(calib)]) == 2
    assert "T_c2b" in capsys.readouterr().err
    # a dataset whose workspace differs from the run's
    info = json.loads((data / "dataset.json").read_text())
    other = tmp_path / "other"
    shutil.copytree(data, other)
    info["workspace"] = {"min_m": [0, 0, 0.02], "max_m": [1, 0.5, 0.45]}
    (other / "dataset.json").write_text(json.dumps(info))
    assert main(["evaluate", str(run), str(other)]) == 2
    assert "workspace" in capsys.readouterr().err


def test_prediction_carries_threshold_ok_candidates_and_stage_times(
    run_and_data: tuple[Path, Path],
) -> None:
    run, _ = run_and_data
    T = camera_T_c2b()
    P = scene_points_c(np.random.default_rng(0), 0.5, 0.25, 30.0, T)
    est = Estimator.load(run)
    p = est.predict(P, T)
    # training chose the run's threshold on validation (posevox.training.verdict)
    chosen = json.loads((run / "stats.json").read_text())["confidence_threshold"]
    assert p.threshold == est.threshold == chosen >= 0.3
    assert p.ok == (p.confidence >= chosen)
    assert p.yaw_candidates_deg and p.yaw_candidates_deg[0][0] == p.yaw_deg
    masses = [m for _, m in p.yaw_candidates_deg]
    assert masses[1:] == sorted(masses[1:], reverse=True) and all(0 < m <= 1 for m in masses)
    assert set(p.ms) == set(STAGES) - {"refine", "turn_check", "verify"}  # none asked for
    assert all(v >= 0 for v in p.ms.values())
    js = p.to_json()
    assert js["ok"] == p.ok and js["threshold"] == round(chosen, 4)
    assert len(js["yaw_candidates_deg"]) >= 1
    strict = Estimator.load(run, InferenceConfig(min_confidence=1.0)).predict(P, T)
    lax = Estimator.load(run, InferenceConfig(min_confidence=0.0)).predict(P, T)
    assert not strict.ok and lax.ok and strict.confidence == lax.confidence
    nothing = est.predict(np.full((10, 6), np.nan, np.float32), T)
    assert not nothing.ok and not nothing.found and nothing.to_json()["yaw_candidates_deg"] == []
    with pytest.raises(InputError, match="min_confidence"):
        Estimator.load(run, InferenceConfig(min_confidence=1.5))


def test_run_threshold_comes_from_stats(run_and_data: tuple[Path, Path], tmp_path: Path) -> None:
    run, _ = run_and_data
    copy = tmp_path / "run"
    shutil.copytree(run, copy)
    stats = json.loads((copy / "stats.json").read_text())
    (copy / "stats.json").write_text(json.dumps({**stats, "confidence_threshold": 0.8}))
    assert Estimator.load(copy).threshold == 0.8
    (copy / "stats.json").write_text("[1, 2]")
    with pytest.raises(RunError, match=r"stats\.json"):
        Estimator.load(copy)


def test_confidence_splits_into_position_and_yaw(run_and_data: tuple[Path, Path]) -> None:
    run, _ = run_and_data
    T = camera_T_c2b()
    p = Estimator.load(run).predict(scene_points_c(np.random.default_rng(2), 0.4, 0.2, 80.0, T), T)
    assert 0 <= p.position_confidence <= 1 and 0 <= p.yaw_confidence <= 1
    assert p.confidence == pytest.approx(p.position_confidence * p.yaw_confidence, abs=1e-6)
    js = p.to_json()
    assert js["position_confidence"] == round(p.position_confidence, 4)


def test_the_body_centre_stands_where_the_body_is(run_and_data: tuple[Path, Path],
                                                  tmp_path: Path) -> None:
    """Prediction.centre_xy_m: the reference cloud's centre taken to the base frame with the
    pose; the synthetic object (a 6 x 4 cm box at its origin, a handle out to x = 7 cm) has its
    centre 1-3 cm along +x; a turned-round pose with the body kept gives the same centre; a run
    without a reference has none."""
    run, _ = run_and_data
    est = Estimator.load(run)
    assert est.centre_offset_o is not None
    cx, cy = est.centre_offset_o
    assert 0.005 < cx < 0.03 and abs(cy) < 0.01
    T = camera_T_c2b()
    p = est.predict(scene_points_c(np.random.default_rng(2), 0.4, 0.2, 80.0, T), T)
    c = p.centre_xy_m
    assert c is not None
    a = math.radians(p.yaw_deg)
    assert c == pytest.approx((p.x_m + math.cos(a) * cx - math.sin(a) * cy,
                               p.y_m + math.sin(a) * cx + math.cos(a) * cy))
    # the same body turned half way: its origin mirrored across the centre, the centre kept
    from dataclasses import replace

    flipped = replace(p, x_m=2 * c[0] - p.x_m, y_m=2 * c[1] - p.y_m,
                      yaw_deg=(p.yaw_deg + 180.0) % 360.0)
    assert flipped.centre_xy_m == pytest.approx(c, abs=1e-9)
    assert p.to_json()["centre_xy_m"] == [round(c[0], 6), round(c[1], 6)]
    bare = tmp_path / "run"
    shutil.copytree(run, bare)
    (bare / "reference.ply").unlink()
    q = Estimator.load(bare).predict(scene_points_c(np.random.default_rng(2), 0.4, 0.2, 80.0, T),
                                     T)
    assert q.centre_xy_m is None and q.to_json()["centre_xy_m"] is None


def test_kept_maps_are_what_the_stages_saw(run_and_data: tuple[Path, Path]) -> None:
    from posevox.runtime.pipeline import crop_batch

    run, _ = run_and_data
    plain, kept = Estimator.load(run), Estimator.load(run, InferenceConfig(keep_maps=True))
    T = camera_T_c2b()
    P = scene_points_c(np.random.default_rng(6), 0.35, 0.2, 70.0, T, distractor_xy=(0.7, 0.3))
    Pb = P[np.isfinite(P[:, 0])].copy()
    Pb[:, :3] = Pb[:, :3] @ T[:3, :3].T + T[:3, 3]
    a, b = plain.predict_base([Pb])[0], kept.predict_base([Pb])[0]
    assert a.maps is None and b.maps is not None
    for k in ("x_m", "y_m", "yaw_deg", "confidence", "reason", "yaw_candidates_deg"):
        assert getattr(a, k) == getattr(b, k), k  # keeping the maps changes no answer
    m = b.maps
    assert m.heat is not None and abs(float(m.heat.sum()) - 1.0) < 1e-4 and m.heat.min() >= 0
    # its cells tile the workspace from its corner
    ws = kept.workspace
    assert m.heat_min_xy_m == pytest.approx(ws.min_m[:2])
    for axis, n in ((0, m.heat.shape[1]), (1, m.heat.shape[0])):
        size = ws.max_m[axis] - ws.min_m[axis]
        assert (n - 1) * m.heat_cell_m[axis] < size <= n * m.heat_cell_m[axis] + 1e-9
    # the first peak is the heatmap's maximum, its confidence the mass of its 3 x 3 cells
    v, u = np.unravel_index(int(m.heat.argmax()), m.heat.shape)
    mass = float(m.heat[max(v - 1, 0):v + 2, max(u - 1, 0):u + 2].sum())
    assert m.peaks_xy_m.shape == (kept.stage1_peaks, 2)
    assert m.peaks_conf[0] == pytest.approx(mass, abs=1e-5)
    assert np.all((m.peaks_conf >= 0.0) & (m.peaks_conf <= 1.0))
    # stage 2's last crop stands where the maps say: re-cut there (among clutter everywhere,
    # so that any crop holds points) it holds the points stage 2 saw
    cfg = kept.config
    assert cfg.voxel.crop_box_m is not None
    rng = np.random.default_rng(7)
    clutter = np.hstack([rng.uniform(ws.min_m, ws.max_m, (4000, 3)), np.full((4000, 3), 0.5)])
    Q = np.vstack([Pb, clutter]).astype(np.float32)
    grid, n_ws = kept.workspace_voxels([Q])
    res = run_nets(kept.net1, kept.net2, grid, n_ws, [Q], workspace=ws,
                   crop_box_m=cfg.voxel.crop_box_m, crop_shape_xyz=cfg.voxel.crop_shape_xyz,
                   count_mode=cfg.voxel.count_mode, refine_passes=cfg.refine_passes,
                   device=kept.device, peaks=3, keep_maps=True)
    assert res.maps is not None
    c = res.maps[0]
    _, n_crop = crop_batch([Q], c.crop_centre_xy_m[None], c.crop_box_m, c.crop_z_min_m,
                           cfg.voxel.crop_shape_xyz, cfg.voxel.count_mode)
    assert n_crop[0] == res.n_crop[0] > 0 and c.crop_z_min_m == ws.min_m[2]
    half = np.asarray(c.crop_box_m[:2]) / 2
    assert np.all(np.abs(res.xy_m[0] - c.crop_centre_xy_m) <= half)  # the answer is in it


def test_a_plainly_wrong_calibration_gives_no_pose(run_and_data: tuple[Path, Path]) -> None:
    """Issue 29: the frame seen through a T_c2b turned 12 deg about the base y axis at its
    origin gets no pose, and the reason names the tilt found (not a wrong pose at a low
    confidence)."""
    run, _ = run_and_data
    est = Estimator.load(run)
    T = camera_T_c2b()
    rng = np.random.default_rng(7)
    # a bench as dense as a camera's (the scene's own 800 points lose to the object's sides
    # once most of a steep bench leaves the search band)
    bench_b = np.c_[rng.uniform([0, 0, 0], [1.0, 0.5, 0.0], (20_000, 3)), np.full((20_000, 3), 0.9)]
    T_b2c = np.linalg.inv(T)
    bench_c = np.c_[bench_b[:, :3] @ T_b2c[:3, :3].T + T_b2c[:3, 3], bench_b[:, 3:]]
    P = np.vstack([scene_points_c(rng, 0.5, 0.25, 30.0, T), bench_c]).astype(np.float32)
    c, s = math.cos(math.radians(12.0)), math.sin(math.radians(12.0))
    R_y = np.array([[c, 0, s, 0], [0, 1, 0, 0], [-s, 0, c, 0], [0, 0, 0, 1]])
    p = est.predict(P, R_y @ T)
    assert not p.found and not p.ok and p.confidence == 0.0
    assert "T_c2b looks wrong" in p.reason and "tilted 12.0 deg" in p.reason
    assert p.level is not None and p.level.calibration_off
    assert est.predict(P, T).level is not None  # the right calibration still answers
    assert est.predict(P, T).found


def test_the_shape_trust_is_fitted_and_shares_the_confidence(
        run_and_data: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Issue 29: ``posevox trust`` fits when the reference vouches for a refined pose;
    ``predict --refine`` then gives the confidence's parts and which one decided, and the
    confidence is the larger of the nets' and the shape's on the one threshold."""
    run, data = run_and_data
    if not (run / "reference.ply").exists():
        pytest.skip("the tiny run fused no reference cloud")
    copy = tmp_path / "run"
    shutil.copytree(run, copy)
    stats = json.loads((copy / "stats.json").read_text())
    stats.pop("trust", None)
    (copy / "stats.json").write_text(json.dumps(stats))
    assert main(["trust", str(copy), str(data)]) == 0
    out = capsys.readouterr().out
    assert "shape trust written" in out and "flip" in out and "answer" in out
    rec = json.loads((copy / "stats.json").read_text())["trust"]
    assert 0.5 <= rec["threshold"] <= 1.0 and rec["model"]["features"][0] == "fit_mm"
    est = Estimator.load(copy, InferenceConfig(refine=True))
    assert est.shape_trust is not None and est.verifier is not None
    T = camera_T_c2b()
    cloud = scene_points_c(np.random.default_rng(3), 0.45, 0.22, 70.0, T)
    p = est.predict(cloud, T)
    # the shape is asked only where the nets alone decline (it cannot change a trust)
    assert (p.evidence is None) == (p.nets_confidence >= p.threshold)
    if p.evidence is None:
        assert p.decided_by == "nets" and p.confidence == p.nets_confidence
        est = Estimator.load(copy, InferenceConfig(refine=True, verify=True))  # everywhere
        p = est.predict(cloud, T)
    assert p.evidence is not None and math.isfinite(p.shape_confidence)
    assert est.shape_trust is not None
    shape_scaled = est.shape_trust.on_scale_of(p.shape_confidence, p.threshold)
    assert p.confidence == pytest.approx(max(p.nets_confidence, shape_scaled), abs=1e-9)
    assert p.decided_by == ("" if not p.ok else "nets" if p.nets_confidence >= p.threshold
                            else "shape")
    js = p.to_json()
    assert set(js["confidence_parts"]) == {"nets", "shape"} and "fit_mm" in js["evidence"]
    assert "verify" in p.ms
    # the threshold re-chosen on labelled "real" frames (the tiny set stands for them)
    before = est.threshold
    assert main(["trust", str(copy), "--real", str(data)]) == 0
    said = capsys.readouterr().out
    assert "real frames" in said and "prove" in said
    st = json.loads((copy / "stats.json").read_text())
    assert st["confidence_threshold_validation"] == pytest.approx(before)
    assert st["confidence_threshold"] == st["real_threshold"]["threshold"]
    again = Estimator.load(copy, InferenceConfig(refine=True))
    assert again.threshold == pytest.approx(st["real_threshold"]["threshold"])
    assert again.scale_threshold == pytest.approx(before)  # the shape's scale stays
    quick = Estimator.load(copy, InferenceConfig(refine=True, shape=False))  # --no-shape
    assert quick.shape_trust is None and quick.verifier is None
    r = quick.predict(scene_points_c(np.random.default_rng(3), 0.45, 0.22, 70.0, T), T)
    assert r.evidence is None and r.confidence == pytest.approx(r.nets_confidence)
    assert "verify" not in r.ms
    plain = Estimator.load(copy)  # without the refinement the shape has no say
    q = plain.predict(scene_points_c(np.random.default_rng(3), 0.45, 0.22, 70.0, T), T)
    assert q.evidence is None and math.isnan(q.shape_confidence)
    assert q.confidence == pytest.approx(q.nets_confidence)
