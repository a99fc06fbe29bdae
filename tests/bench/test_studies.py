"""The studies folded into the benchmarks they belong to, each run on a tiny run:
``sim_to_real.py peaks``, ``yaw_ambiguity.py --against-peak-mass``, ``grasp_budget.py trust`` and
``table1.py calibration``."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "training"))

from synthetic_scenes import write_dataset

import grasp_budget as gb
import sim_to_real as s2r
import table1 as t1
import yaw_ambiguity as ya
from posevox.data import Dataset
from posevox.nets.estimators import FastRotationNet
from posevox.training import train
from posevox.training.verdict import THRESHOLD_FLOOR


@pytest.fixture(scope="module")
def run_and_data(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    base = tmp_path_factory.mktemp("studies")
    data = write_dataset(base / "data", 20, seed=6)
    return train(data, base / "run", epochs=1, progress=False), data


def test_peaks_says_where_stage1_peaks_and_which_found_the_object(
    run_and_data: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run, data = run_and_data
    out = tmp_path / "peaks.json"
    s2r.peaks_main([str(run), str(data), "--k", "3", "--out", str(out)])
    r = json.loads(out.read_text())
    n_test = len(Dataset.open(data).split_indices("test"))
    assert r["k"] == 3 and r["n"] == n_test == len(r["per_sample"])
    assert sum(r["found_at_rank"].values()) == pytest.approx(1.0)
    for row in r["per_sample"]:
        assert len(row["masses"]) == len(row["dist_m"]) == len(row["conf2"]) == 3
        if row["rank_found"] is not None:  # the first peak within 2 cm of the label
            assert row["dist_m"][row["rank_found"]] <= s2r.PEAK_NEAR_M
            assert all(d > s2r.PEAK_NEAR_M for d in row["dist_m"][: row["rank_found"]])
    assert "per_sample" not in json.loads(capsys.readouterr().out)  # the summary only


def test_the_peak_mass_confidence_changes_the_confidence_only(
    run_and_data: tuple[Path, Path],
) -> None:
    import torch

    from posevox.runs import RunFolder

    run, data = run_and_data
    _, net2 = RunFolder.open(run).load_nets(torch.device("cpu"))
    assert isinstance(net2, FastRotationNet)
    g = torch.Generator().manual_seed(0)
    out = {"logits": 3 * torch.randn(4, 72, generator=g), "offset": torch.randn(4, 72, generator=g),
           "dxy_cm": torch.randn(4, 2, generator=g)}
    yaw, dxy, conf = net2.decode(out)
    with ya.peak_mass_confidence():
        yaw_o, dxy_o, conf_o = net2.decode(out)
    assert torch.equal(yaw, yaw_o) and torch.equal(dxy, dxy_o)  # only the confidence changes
    p = torch.softmax(out["logits"], dim=1)
    k = p.argmax(dim=1)
    mass = torch.stack([p[torch.arange(4), (k + d) % 72] for d in (-1, 0, 1)]).sum(dim=0)
    assert torch.allclose(conf_o, mass) and not torch.allclose(conf, conf_o)
    assert torch.equal(net2.decode(out)[2], conf)  # put back
    r = ya.against_peak_mass(run, data, "test")
    for key in ("n", "e_x_cm", "e_y_cm", "e_psi_deg", "yaw_err_deg", "within_1cm_5deg",
                "flip_share"):
        assert r["peak_mass"][key] == r["current"][key], key


def test_trust_scores_what_each_rule_lets_through(
    run_and_data: tuple[Path, Path], tmp_path: Path
) -> None:
    run, _ = run_and_data
    out = tmp_path / "trust.json"
    gb.trust_main(["--object", "mug", "--run", str(run), "--n", "3", "--out", str(out)])
    r = json.loads(out.read_text())
    assert r["n"] == 3 and len(r["predictions"]) == 3
    s = r["summary"]
    assert s["confident"] + s["not_confident"] == 3
    for mass in ("0", "0.5", "0.8"):
        assert sum(s[f"min_candidate_mass={mass}"]["rules"].values()) == 3


def test_calibration_finds_the_threshold_training_chose(
    run_and_data: tuple[Path, Path], tmp_path: Path
) -> None:
    run, data = run_and_data
    work = tmp_path / "zoo"
    work.mkdir()
    (work / "synthetic_run").symlink_to(run)
    (work / "synthetic_data").symlink_to(data)
    out = tmp_path / "calibration.json"
    assert t1.calibration_main(["--work", str(work), "--objects", "synthetic", "mug", "--out",
                                str(out), "--out-dir", str(tmp_path / "figures")]) == 0
    found, missing = json.loads(out.read_text())["objects"]
    assert "no finished run" in missing["skipped"]
    stats = json.loads((run / "stats.json").read_text())
    assert found["threshold"] == stats["confidence_threshold"] >= THRESHOLD_FLOOR
    t = found["test"]
    assert 0.0 <= t["share_declined"] <= 1.0 and t["n_above"] <= found["n_test"]
    assert Path(found["files"]["reliability_png"]).is_file()
