"""Writers lock the folder they write; readers refuse a labels.csv that names a file twice."""

from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from posevox._io import LOCK_FILE, FolderLock
from posevox.data import Dataset, DatasetInfo, DatasetWriter
from posevox.errors import DatasetError, LockError
from posevox.sensing.camera import Intrinsics

SRC = str(Path(__file__).resolve().parents[2] / "src")


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": SRC + os.pathsep + os.environ.get("PYTHONPATH", "")}


def _info() -> DatasetInfo:
    T = np.eye(4)
    T[2, 3] = 1.0
    return DatasetInfo(object="box", T_c2b=T, intrinsics=Intrinsics(8, 6, 5.0, 5.0, 3.5, 2.5))


def _pair(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    rgb = rng.integers(0, 256, (6, 8, 3), dtype=np.uint8)
    return rgb, rng.uniform(0.5, 1.5, (6, 8)).astype(np.float32)


def test_a_second_writer_is_refused_naming_the_first(tmp_path: Path) -> None:
    root = tmp_path / "ds"
    rng = np.random.default_rng(0)
    with DatasetWriter(root, _info()) as w:
        w.add_image_pair(*_pair(rng), 0.1, 0.2, 30.0)
        for mode in ("resume", "overwrite", "new"):
            with pytest.raises(LockError) as err:
                DatasetWriter(root, _info(), mode=mode)
            msg = str(err.value)
            assert "\n" not in msg
            assert f"{root}: this dataset is being written by another process" in msg
            assert f"pid {os.getpid()}" in msg and "since " in msg
        w.add_image_pair(*_pair(rng), 0.3, 0.2, 40.0)  # the first writer is unharmed
    assert not (root / LOCK_FILE).exists()
    with DatasetWriter(root, _info(), mode="resume") as w2:  # free again once closed
        assert w2.n_done == 2
    assert len(Dataset.open(root)) == 2


def test_a_lock_left_by_a_killed_process_is_taken_over(tmp_path: Path) -> None:
    root = tmp_path / "run"
    code = textwrap.dedent(
        f"""
        import os, signal, sys
        from posevox._io import FolderLock
        lock = FolderLock({str(root)!r}, "run")
        print(os.getpid(), flush=True)
        os.kill(os.getpid(), signal.SIGKILL)
        """
    )
    proc = subprocess.run([sys.executable, "-c", code], env=_env(), capture_output=True, text=True)
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    dead_pid = int(proc.stdout.split()[0])
    assert json.loads((root / LOCK_FILE).read_text())["pid"] == dead_pid  # left behind
    with FolderLock(root, "run") as lock:
        assert lock.stale is not None and lock.stale["pid"] == dead_pid
        assert json.loads((root / LOCK_FILE).read_text())["pid"] == os.getpid()
    assert not (root / LOCK_FILE).exists()


def test_without_flock_the_holder_pid_decides(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import fcntl
    import socket

    def no_flock(fd: int, op: int) -> None:
        raise OSError(errno.ENOLCK, "No locks available")

    monkeypatch.setattr(fcntl, "flock", no_flock)
    root = tmp_path / "nfs"
    root.mkdir()
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True)
    host = socket.gethostname()
    (root / LOCK_FILE).write_text(json.dumps({"pid": int(dead.stdout), "host": host}))
    with FolderLock(root, "dataset") as lock:  # a dead pid on this host: stale
        assert lock.stale is not None and lock.stale["pid"] == int(dead.stdout)
        with pytest.raises(LockError, match=f"pid {os.getpid()} on {host}"):
            FolderLock(root, "dataset")  # a live one: busy


def test_generate_resume_refused_while_another_holds_the_folder(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from posevox.cli.main import main

    out = tmp_path / "ds"
    args = ["generate", "--object", "mug", "--n", "2", "--out", str(out), "--quiet"]
    assert main(args) == 0
    before = (out / "labels.csv").read_text()
    capsys.readouterr()
    # flock locks belong to an open file, so a second open in this process is refused too
    with FolderLock(out, "dataset"):
        assert main([*args, "--resume"]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1, lines
    assert lines[0].startswith("posevox generate: error: ")
    assert f"pid {os.getpid()}" in lines[0] and "being written by another process" in lines[0]
    assert (out / "labels.csv").read_text() == before


def test_two_concurrent_generate_resume_leave_each_sample_once(tmp_path: Path) -> None:
    from posevox.cli.main import main

    out = tmp_path / "ds"
    n = 8
    args = ["generate", "--object", "mug", "--n", str(n), "--out", str(out), "--quiet",
            "--seed", "1"]
    assert main(args) == 0
    full = (out / "labels.csv").read_text()
    # what a run stopped after two samples leaves
    (out / "labels.csv").write_text("".join(full.splitlines(keepends=True)[:3]))
    procs = [
        subprocess.Popen([sys.executable, "-m", "posevox", *args, "--resume"], env=_env(),
                         stderr=subprocess.PIPE, text=True)
        for _ in range(2)
    ]
    # the limit only stops a hang (the test took 27 s at load average 7.5 on the 2 cores)
    results = [(p.wait(timeout=1800), p.stderr.read() if p.stderr else "") for p in procs]
    for rc, err in results:
        assert rc in (0, 2), err
        if rc == 2:
            assert "being written by another process" in err, err
    assert any(rc == 0 for rc, _ in results)
    assert (out / "labels.csv").read_text() == full  # each sample once, as an unbroken run
    assert len(Dataset.open(out)) == n


def test_reader_refuses_a_file_named_twice(tmp_path: Path) -> None:
    root = tmp_path / "ds"
    rng = np.random.default_rng(1)
    with DatasetWriter(root, _info()) as w:
        for k in range(3):
            w.add_image_pair(*_pair(rng), 0.1 * k, 0.2, 10.0 * k)
    lines = (root / "labels.csv").read_text().splitlines(keepends=True)
    (root / "labels.csv").write_text("".join([*lines, lines[2].replace("20.0", "21.0")]))
    with pytest.raises(DatasetError) as err:
        Dataset.open(root)
    msg = str(err.value)
    assert msg.startswith(f"{root / 'labels.csv'}:5: rgb file 'rgb/000001.png' is already named "
                          "on line 3")
    # the same file behind another spelling of its path
    (root / "labels.csv").write_text(
        "".join([*lines, lines[1].replace("rgb/000000.png", "./rgb//000000.png", 1)])
    )
    with pytest.raises(DatasetError, match=r"labels.csv:5: rgb file 'rgb/000000.png' is already"):
        Dataset.open(root)
    # resuming such a dataset is refused too, before anything is appended
    with pytest.raises(DatasetError, match="already named on line 2"):
        DatasetWriter(root, _info(), mode="resume")
