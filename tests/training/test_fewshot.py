"""Few real labels: dataset weights, fine-tuning a parent run end to end, what the run records."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from safetensors.numpy import load_file
from synthetic_scenes import write_dataset

from posevox.cli.main import main as cli_main
from posevox.errors import ConfigError, DatasetError, RunError
from posevox.runs import RunFolder
from posevox.training import train
from posevox.training.fewshot import FINETUNE, epoch_order, resolve_weights


@pytest.fixture(scope="module")
def sim(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_dataset(tmp_path_factory.mktemp("sim") / "sim", 20, seed=3)


@pytest.fixture(scope="module")
def parent(sim: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return train(sim, tmp_path_factory.mktemp("runs") / "parent", epochs=1, progress=False)


@pytest.fixture(scope="module")
def real(tmp_path_factory: pytest.TempPathFactory) -> Path:
    # ten labels, every one of them for training: no val split, as a user with K = 10 has
    return write_dataset(tmp_path_factory.mktemp("real") / "real10", 10, seed=7, splits=(1, 1))


def test_epoch_order_follows_the_weights_and_cycles_each_dataset() -> None:
    sizes = [30, 4]
    orders = [epoch_order(sizes, (1.0, 1.0), 40, seed=0, stage=2, epoch=e) for e in range(3)]
    for o in orders:
        assert len(o) == 40 and ((o >= 30).sum() == 20)  # half of every epoch from the small set
    small = np.concatenate(orders)
    small = small[small >= 30] - 30
    # shuffled cycles: every one of the 4 samples comes 15 times in 60 draws
    assert np.bincount(small, minlength=4).tolist() == [15, 15, 15, 15]
    again = epoch_order(sizes, (1.0, 1.0), 40, seed=0, stage=2, epoch=1)
    assert np.array_equal(again, orders[1])  # a resumed epoch draws the same
    assert not np.array_equal(orders[0], orders[1])
    none = epoch_order([5, 5], (0.0, 1.0), 10, seed=0, stage=1, epoch=0)
    assert (none >= 5).all()


def test_weights_name_datasets_or_are_refused(tmp_path: Path) -> None:
    a, b = tmp_path / "a", tmp_path / "b"
    assert resolve_weights([a, b], {str(b): 3}) == (1.0, 3.0)
    assert resolve_weights([a, b], [2, 0.5]) == (2.0, 0.5)
    assert resolve_weights([a, b], None) is None
    with pytest.raises(ConfigError, match=r"elsewhere.*not one of the datasets"):
        resolve_weights([a, b], {str(tmp_path / "elsewhere"): 1})
    with pytest.raises(ConfigError, match="must be a finite number >= 0"):
        resolve_weights([a, b], {str(a): -1})
    with pytest.raises(ConfigError, match="positive weight"):
        resolve_weights([a, b], [0, 0])


def test_weighted_run_records_each_dataset_share(sim: Path, real: Path, tmp_path: Path) -> None:
    run = train([sim, real], tmp_path / "mix", epochs=1, weights={real: 1.0}, progress=False)
    stats = json.loads((run / "stats.json").read_text())
    shares = {Path(d["root"]).name: d["share_of_draws"] for d in stats["fewshot"]["datasets"]}
    assert shares == {"sim": 0.5, "real10": 0.5}
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["fewshot"]["weights"] == [1.0, 1.0] and cfg["fewshot"]["parent_run"] is None


def test_finetune_on_ten_labels_runs_end_to_end(
    sim: Path, real: Path, parent: Path, tmp_path: Path
) -> None:
    pc = RunFolder.open(parent).config
    cfg = replace(
        pc,
        stage1=replace(pc.stage1, epochs=1, lr=pc.stage1.lr / 10),
        stage2=replace(pc.stage2, epochs=2, lr=pc.stage2.lr / 10),
        fewshot=replace(FINETUNE, epoch_draws=12, trainable="norm_head"),
    )
    run = train(real, tmp_path / "ft", config=cfg, finetune=parent, progress=False)
    done = RunFolder.open(run)  # a finished run the runtime loads
    assert done.config.fewshot is not None
    assert done.config.fewshot.parent_run == str(parent)
    assert done.config.voxel == pc.voxel and done.config.refine_passes == pc.refine_passes
    st = done.stats
    assert st["fewshot"]["parent"]["root"] == str(parent.resolve())
    assert st["fewshot"]["datasets"][0]["n_val"] == 0
    assert (
        st["stage1"]["jitter_sigma_m"] == RunFolder.open(parent).stats["stage1"]["jitter_sigma_m"]
    )
    log = (run / "log.csv").read_text().strip().splitlines()
    assert len(log) == 1 + 1 + 2  # one stage-1 and two stage-2 epochs
    # norm_head: the convolutions are the parent's, the heads moved
    p2 = load_file(str(parent / "stage2.safetensors"))
    f2 = load_file(str(run / "stage2.safetensors"))
    conv = next(
        k for k in p2 if k.startswith("conv3d.0") and k.endswith("weight") and p2[k].ndim == 5
    )
    assert np.array_equal(p2[conv], f2[conv])
    assert not np.array_equal(p2["head.weight"], f2["head.weight"])
    # resumed with another recipe: refused
    with pytest.raises(RunError, match="different config"):
        train(
            real,
            run,
            config=replace(cfg, fewshot=FINETUNE),
            finetune=parent,
            resume=True,
            progress=False,
        )


def test_finetune_default_recipe_and_cli(
    sim: Path,
    real: Path,
    parent: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from posevox.training import fewshot

    monkeypatch.setattr(fewshot, "FINETUNE", replace(fewshot.FINETUNE, epoch_draws=8))
    out = tmp_path / "cli_ft"
    rc = cli_main(
        [
            "train",
            str(sim),
            str(real),
            "--out",
            str(out),
            "--epochs",
            "1",
            "--weight",
            f"{real}=2",
            "--finetune",
            str(parent),
        ]
    )
    assert rc == 0
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["fewshot"]["weights"] == [1.0, 2.0] and cfg["fewshot"]["keep"] == "last"
    pc = json.loads((parent / "config.json").read_text())
    assert cfg["stage2"]["lr"] == pytest.approx(pc["stage2"]["lr"] * 0.1)
    capsys.readouterr()
    assert cli_main(["train", str(real), "--out", str(tmp_path / "x"), "--weight", "2"]) == 2
    assert "--weight 2: expected DATA=W" in capsys.readouterr().err


def test_finetune_refuses_another_workspace_and_a_missing_parent(
    parent: Path, tmp_path: Path
) -> None:
    from posevox.data import DatasetInfo, DatasetWriter
    from posevox.workspace import Workspace

    other = tmp_path / "other_ws"
    ws = Workspace((0.0, 0.0, 0.02), (1.0, 0.5, 0.42))
    info = DatasetInfo(object="synthetic", T_c2b=np.eye(4), workspace=ws)
    with DatasetWriter(other, info) as w:
        for _ in range(3):
            w.add_cloud(np.zeros((5, 6), np.float32), 0.4, 0.25, 0.0, split="train")
    with pytest.raises(DatasetError, match="differs from the parent run's"):
        train(other, tmp_path / "r", finetune=parent, progress=False)
    with pytest.raises(RunError, match="no such run folder"):
        train(other, tmp_path / "r2", finetune=tmp_path / "nowhere", progress=False)
