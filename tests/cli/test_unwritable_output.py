"""An output path that cannot be written is one line naming it, for every command with --out,
before any long work starts."""

from __future__ import annotations

from pathlib import Path

import pytest

from posevox._io import check_writable
from posevox.cli.main import main
from posevox.errors import InputError


def _bad_outputs(tmp_path: Path) -> list[Path]:
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    out = [a_file / "below", Path("/proc/posevox_nope")]
    return out


def _one_line(err: str, command: str, path: Path) -> None:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith(f"posevox {command}: error: "), err
    assert str(path) in lines[0] and "cannot be written" in lines[0], err


def test_generate_show_train_refuse_an_unwritable_out(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = tmp_path / "data"
    assert main(["generate", "--object", "mug", "--n", "2", "--out", str(data), "--quiet"]) == 0
    capsys.readouterr()
    for bad in _bad_outputs(tmp_path):
        commands = {
            "generate": ["generate", "--object", "mug", "--n", "2", "--out", str(bad), "--quiet"],
            "show": ["show", str(data), "--out", str(bad / "s.png")],
            "train": ["train", str(data), "--out", str(bad)],
            "export-cloud": ["export-cloud", str(data), "--sample", "0", "--out",
                             str(bad / "c.ply")],
            # refused before the run is even opened
            "predict": ["predict", str(tmp_path / "run"), "--dataset", str(data), "--sample", "0",
                        "--draw", str(bad / "p.png")],
        }
        for name, argv in commands.items():
            assert main(argv) == 2, name
            target = {"show": bad / "s.png", "export-cloud": bad / "c.ply",
                      "predict": bad / "p.png"}.get(name, bad)
            _one_line(capsys.readouterr().err, name, target)
        assert not bad.exists()


def test_check_writable_creates_nothing(tmp_path: Path) -> None:
    target = tmp_path / "new" / "deeper"
    check_writable(target, "--out", folder=True)
    check_writable(target / "f.png", "--out")
    assert not (tmp_path / "new").exists() and list(tmp_path.iterdir()) == []
    f = tmp_path / "file"
    f.write_text("")
    with pytest.raises(InputError, match="exists and is not a folder"):
        check_writable(f, "--out", folder=True)
