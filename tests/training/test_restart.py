"""A damaged run can be restarted (its files kept aside, never deleted); a run folder has one
writer at a time."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from synthetic_scenes import write_dataset

from posevox._io import FolderLock
from posevox.cli.main import main
from posevox.errors import ConfigError, LockError
from posevox.training import train


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_dataset(tmp_path_factory.mktemp("ds") / "data", 12, seed=4)


def test_truncated_checkpoint_gives_the_way_out(
    data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = tmp_path / "run"
    train(data, run, epochs=1, progress=False)
    ckpt = run / "checkpoint" / "stage2.safetensors"
    damaged = ckpt.read_bytes()[: ckpt.stat().st_size // 2]
    ckpt.write_bytes(damaged)
    old_config = (run / "config.json").read_bytes()
    args = ["train", str(data), "--out", str(run), "--epochs", "1", "--no-int8"]
    assert main([*args, "--resume"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "unreadable checkpoint" in err and "--restart" in err
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert "holds a run already" in err and "--restart" in err
    assert main([*args, "--restart"]) == 0
    # a fresh, complete run, and the damaged files kept beside it
    asides = sorted(run.glob("restarted-*"))
    assert len(asides) == 1
    kept = asides[0]
    assert (kept / "checkpoint" / "stage2.safetensors").read_bytes() == damaged
    assert (kept / "config.json").read_bytes() == old_config
    for f in ("config.json", "stage1.safetensors", "stage2.safetensors", "stats.json"):
        assert (run / f).is_file()
    assert (run / "checkpoint" / "stage2.safetensors").stat().st_size > len(damaged)
    with pytest.raises(SystemExit):  # argparse: they exclude each other
        main([*args, "--resume", "--restart"])
    assert "not allowed with argument" in capsys.readouterr().err


def test_a_run_being_written_is_refused(data: Path, tmp_path: Path) -> None:
    run = tmp_path / "busy"
    with FolderLock(run, "run"), pytest.raises(LockError) as err:
        train(data, run, epochs=1, progress=False)
    assert f"{run}: this run is being written by another process (pid {os.getpid()}" in str(
        err.value
    )
    assert not (run / "config.json").exists()


def test_resume_and_restart_exclude_each_other(data: Path, tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="exclude each other"):
        train(data, tmp_path / "r", epochs=1, resume=True, restart=True, progress=False)
