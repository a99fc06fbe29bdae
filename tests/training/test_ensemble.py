"""``posevox ensemble``: several runs of one object answered as one (the mean of their stages'
outputs), with a threshold of its own, refusing members that cannot be averaged."""

from __future__ import annotations

import contextlib
import io
import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from synthetic_scenes import camera_T_c2b, scene_points_c, write_dataset

from posevox.cli.main import main
from posevox.errors import RunError
from posevox.nets.stage import EngineStage1Net, EngineStage2Net
from posevox.runs import RunFolder
from posevox.runtime import Estimator, InferenceConfig
from posevox.runtime.ensemble import MeanNet
from posevox.training.ensemble import make_ensemble


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, Path]:
    base = tmp_path_factory.mktemp("ensemble")
    data = write_dataset(base / "data", 20, seed=5)
    for seed in (0, 1):
        assert main(["train", str(data), "--out", str(base / f"run{seed}"), "--epochs", "1",
                     "--seed", str(seed), "--no-int8"]) == 0
    return base / "run0", base / "run1", data


def _clouds(n: int = 3) -> list[np.ndarray]:
    T = camera_T_c2b()
    rng = np.random.default_rng(4)
    return [scene_points_c(rng, 0.4 + 0.05 * i, 0.25, 30.0 + 40 * i, T) for i in range(n)]


def test_the_ensemble_is_the_mean_of_its_runs(two_runs: tuple[Path, Path, Path],
                                               tmp_path: Path) -> None:
    run0, run1, _ = two_runs
    out = tmp_path / "ens"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(["ensemble", str(out), str(run0), str(run1)]) == 0
    assert "ensemble of 2 runs written" in buf.getvalue() and "threshold" in buf.getvalue()
    run = RunFolder.open(out)
    assert run.is_ensemble and not (out / "stage1.safetensors").exists()
    assert run.stats["ensemble"]["members"] == [str(run0), str(run1)]
    assert 0.0 < run.threshold <= 1.0 and run.stats["verdict"]["level"]
    est = Estimator.load(out, InferenceConfig(backend="torch"), device="cpu")
    assert isinstance(est.net1, EngineStage1Net) and isinstance(est.net1.engine, MeanNet)
    assert est.backend == "torch"
    assert abs(est.threshold - run.stats["confidence_threshold"]) < 1e-9
    # each stage's output is the members' mean, on the same input
    m = [Estimator.load(r, InferenceConfig(backend="torch"), device="cpu") for r in (run0, run1)]
    d, h, w = m[0].net1.dhw
    x = torch.rand(1, 4, d, h, w)
    mine, theirs = est.net1(x), [e.net1(x) for e in m]
    for k in mine:
        assert torch.allclose(mine[k], (theirs[0][k] + theirs[1][k]) / 2, atol=1e-6)
    for P in _clouds():
        p = est.predict(P, camera_T_c2b())
        assert np.isfinite(p.x_m) and 0.0 <= p.confidence <= 1.0


def test_a_run_with_itself_answers_as_the_run(two_runs: tuple[Path, Path, Path],
                                              tmp_path: Path) -> None:
    run0, _, _ = two_runs
    make_ensemble(tmp_path / "twice", [run0, run0])
    ens = Estimator.load(tmp_path / "twice", InferenceConfig(backend="torch"), device="cpu")
    one = Estimator.load(run0, InferenceConfig(backend="torch"), device="cpu")
    for P in _clouds():
        a, b = ens.predict(P, camera_T_c2b()), one.predict(P, camera_T_c2b())
        assert abs(a.x_m - b.x_m) < 1e-6 and abs(a.y_m - b.y_m) < 1e-6
        assert abs(a.yaw_deg - b.yaw_deg) < 1e-4 and abs(a.confidence - b.confidence) < 1e-5


def test_members_that_cannot_be_averaged_are_refused(two_runs: tuple[Path, Path, Path],
                                                     tmp_path: Path) -> None:
    run0, run1, _ = two_runs
    with pytest.raises(RunError, match="at least two runs"):
        make_ensemble(tmp_path / "one", [run0])
    other = tmp_path / "other"
    shutil.copytree(run1, other)
    cfg = json.loads((other / "config.json").read_text())
    cfg["min_points"] = cfg["min_points"] + 5
    (other / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(RunError, match="min_points differs"):
        make_ensemble(tmp_path / "mixed", [run0, other])
    elsewhere = tmp_path / "elsewhere"
    shutil.copytree(run1, elsewhere)
    stats = json.loads((elsewhere / "stats.json").read_text())
    stats["datasets"][0]["root"] = str(tmp_path / "other_data")
    (elsewhere / "stats.json").write_text(json.dumps(stats))
    with pytest.raises(RunError, match="trained on other datasets"):
        make_ensemble(tmp_path / "apart", [run0, elsewhere])
    with pytest.raises(RunError, match="holds a trained run"):
        make_ensemble(run1, [run0, run1])
    # stage 2's passes are chosen per run on validation: they may differ, the fewest serve
    more = tmp_path / "more"
    shutil.copytree(run1, more)
    cfg = json.loads((more / "config.json").read_text())
    cfg["refine_passes"] = RunFolder.open(run0).config.refine_passes + 2
    (more / "config.json").write_text(json.dumps(cfg))
    make_ensemble(tmp_path / "e1", [more, run0])
    assert RunFolder.open(tmp_path / "e1").config.refine_passes == \
        RunFolder.open(run0).config.refine_passes
    with pytest.raises(RunError, match="is an ensemble itself"):
        make_ensemble(tmp_path / "e2", [run0, tmp_path / "e1"])


def test_a_member_trained_again_is_refused(two_runs: tuple[Path, Path, Path],
                                           tmp_path: Path) -> None:
    run0, run1, _ = two_runs
    copy = tmp_path / "copy"
    shutil.copytree(run1, copy)
    make_ensemble(tmp_path / "ens", [run0, copy])
    Estimator.load(tmp_path / "ens", InferenceConfig(backend="torch"), device="cpu")  # fine as made
    shutil.copy(run0 / "stage2.safetensors", copy / "stage2.safetensors")
    with pytest.raises(RunError, match="trained again since the ensemble was made"):
        Estimator.load(tmp_path / "ens", InferenceConfig(backend="torch"), device="cpu")
    with pytest.raises(RunError, match="no weights of its own"):
        RunFolder.open(tmp_path / "ens").load_nets(torch.device("cpu"))
    shutil.rmtree(copy)  # a member gone: the error names the ensemble's file and the member
    with pytest.raises(RunError, match=r"ensemble\.json: member .*copy: .*no such run folder"):
        Estimator.load(tmp_path / "ens", InferenceConfig(backend="torch"), device="cpu")


def test_export_writes_each_members_graphs(two_runs: tuple[Path, Path, Path],
                                          tmp_path: Path) -> None:
    pytest.importorskip("onnx")
    pytest.importorskip("onnxruntime")
    run0, run1, _ = two_runs
    members = [tmp_path / "m0", tmp_path / "m1"]
    for src, dst in zip((run0, run1), members):
        shutil.copytree(src, dst)
    make_ensemble(tmp_path / "ens", members)
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(["export", str(tmp_path / "ens"), "--onnx"]) == 0
    for m in members:
        assert (m / "onnx" / "stage1.onnx").is_file() and str(m) in buf.getvalue()
    est = Estimator.load(tmp_path / "ens", InferenceConfig(backend="onnx"))
    assert est.backend == "onnx" and isinstance(est.net2, EngineStage2Net)
    assert isinstance(est.net2.engine, MeanNet)
    ref = Estimator.load(tmp_path / "ens", InferenceConfig(backend="torch"), device="cpu")
    for P in _clouds(2):
        a, b = est.predict(P, camera_T_c2b()), ref.predict(P, camera_T_c2b())
        assert abs(a.x_m - b.x_m) < 1e-3 and abs(a.y_m - b.y_m) < 1e-3


def test_the_live_chain_takes_an_ensemble_beside_a_run(two_runs: tuple[Path, Path, Path],
                                                       tmp_path: Path) -> None:
    from posevox.runtime.chain import Chain

    run0, run1, _ = two_runs
    make_ensemble(tmp_path / "ens", [run0, run1])
    T = camera_T_c2b()
    cfg = InferenceConfig(backend="torch", refine=True)
    chain = Chain.load([f"both={tmp_path / 'ens'}", f"one={run0}"], T, cfg, device="cpu")
    alone = Estimator.load(tmp_path / "ens", cfg, device="cpu")
    for P in _clouds(2):
        both, one = chain.predict(P.astype(np.float32), T)
        ref = alone.predict(P, T)
        assert abs(both.x_m - ref.x_m) < 1e-6 and abs(both.yaw_deg - ref.yaw_deg) < 1e-4
        assert np.isfinite(one.x_m)


# ------------------------------------------------------------------ one way through the runtime

YCBV = Path(__file__).resolve().parents[2] / ".." / "shared" / "real" / "ycbv_dev" / "0001_000001"
SAME = ("x_m", "y_m", "yaw_deg", "confidence", "reason", "n_points", "yaw_candidates_deg",
        "refined", "refine_note", "turn_note", "threshold")


def _frame(kind: str, tmp_path: Path) -> tuple[Path, Path]:
    """A folder holding one frame as a PLY, and its calibration file."""
    folder = tmp_path / "frames"
    folder.mkdir()
    if kind == "lab":
        # another camera than the training one's (the refinement's normals face the frame's),
        # the object where the tiny runs answer (so that the refinement has points to fit)
        T = camera_T_c2b()
        T[:3, 3] += [-0.25, 0.1, 0.1]
        T[:3, :3] = _look_at(T[:3, 3], np.array([0.5, 0.25, 0.0]))
        P = scene_points_c(np.random.default_rng(12), 0.46, 0.375, 220.0, T)
        from posevox.sensing.files import write_ply

        write_ply(folder / "scene.ply", P.astype(np.float32))
        calib = tmp_path / "calib.yaml"
        calib.write_text("T_c2b: " + json.dumps(T.tolist()) + "\n")
        return folder, calib
    if not YCBV.is_dir():
        pytest.skip(f"{YCBV}: no real frame here (../shared/real/ycbv_dev is not in this clone)")
    (folder / "scene.ply").symlink_to(YCBV.resolve() / "scene.ply")
    return folder, YCBV / "calib.yaml"


def _look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """The rotation of a camera at ``eye`` looking at ``target`` (optical z forward, y down)."""
    z = (target - eye) / np.linalg.norm(target - eye)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z], axis=1)


@pytest.mark.parametrize("kind", ["lab", "real"])
def test_predict_and_run_give_a_frame_the_same_answer(
        two_runs: tuple[Path, Path, Path], tmp_path: Path, kind: str,
        capsys: pytest.CaptureFixture[str]) -> None:
    """The same frame through ``posevox predict`` and ``posevox run`` on a folder, refined or
    not, with a run and with an ensemble: the same answer (one pipeline, one config)."""
    run0, run1, _ = two_runs
    folder, calib = _frame(kind, tmp_path)
    make_ensemble(tmp_path / "ens", [run0, run1])
    # the same options for both (the live commands' own defaults add the rule-out and the
    # reused bench fit, which change no trusted answer), read by both from one file
    config = tmp_path / "inference.yaml"
    config.write_text("backend: torch\nrule_out: false\nlevel_reuse: null\n")
    for run in (run0, tmp_path / "ens"):
        for refine in ("--no-refine", "--refine"):
            opts = ["--calib", str(calib), "--config", str(config), refine]
            assert main(["predict", str(run), str(folder / "scene.ply"), "--json", *opts]) in (0, 1)
            (pred,) = json.loads(capsys.readouterr().out)
            out = tmp_path / f"{run.name}{refine}.jsonl"
            assert main(["run", str(run), "--source", str(folder), "--out", str(out),
                         "--quiet", *opts]) == 0
            (line,) = [json.loads(t) for t in out.read_text().splitlines()]
            assert {k: pred[k] for k in SAME} == {k: line[k] for k in SAME}, (run, refine)
            assert pred["refined"] in (True, False) and (refine == "--refine") == bool(
                pred["refine_note"])
            # the options are written beside the lines, and read back as they were
            saved = json.loads(out.with_name(f"{out.stem}.inference.json").read_text())
            assert saved["refine"] is (refine == "--refine") and saved["rule_out"] is False
    capsys.readouterr()
