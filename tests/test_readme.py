"""The README's command-line walkthrough, run as written (on tiny data), so that it cannot drift."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

from posevox.cli.main import build_parser, main

README = Path(__file__).resolve().parents[1] / "README.md"


def walkthrough() -> list[list[str]]:
    """The commands of the first ``sh`` block after "## Command line", comments dropped."""
    text = README.read_text(encoding="utf-8")
    section = text[text.index("## Command line"):]
    block = re.search(r"```sh\n(.*?)```", section, re.S)
    assert block is not None, "README: no sh block under ## Command line"
    lines = [ln.split("#", 1)[0].strip() for ln in block.group(1).splitlines()]
    return [shlex.split(ln) for ln in lines if ln]


def _tiny(argv: list[str]) -> list[str]:
    """The same command on tiny data: fewer samples, one epoch."""
    out = list(argv)
    if out[0] == "generate":
        out[out.index("--n") + 1] = "10"
        out += ["--quiet"]
    if out[0] == "train":
        out += ["--epochs", "1"]
    return out


def test_walkthrough_commands_parse() -> None:
    cmds = walkthrough()
    assert len(cmds) >= 6
    parser = build_parser()
    for argv in cmds:
        assert argv[0] == "posevox", argv
        parser.parse_args(argv[1:])  # a renamed command or option fails here


def test_readme_walkthrough_runs_as_written(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.chdir(tmp_path)
    for argv in walkthrough():
        rc = main(_tiny(argv[1:]))
        captured = capsys.readouterr()
        # predict exits 1 when an answer is not confident (one epoch on 6 scenes cannot be)
        allowed = (0, 1) if argv[1] == "predict" else (0,)
        assert rc in allowed, f"{shlex.join(argv)}: exit {rc}\n{captured.err[-2000:]}"
    for made in ("mug.png", "runs/mug/stats.json", "cloud.ply", "pose.png"):
        assert (tmp_path / made).is_file(), made
    assert list((tmp_path / "runs" / "mug").glob("eval_mug_test*.png"))


def every_sh_command() -> list[list[str]]:
    """Every ``posevox`` command of every ``sh`` block in the README (continuation lines
    joined, comments dropped)."""
    text = README.read_text(encoding="utf-8")
    cmds = []
    for block in re.findall(r"```sh\n(.*?)```", text, re.S):
        joined = re.sub(r"\\\n\s*", " ", block)
        for ln in joined.splitlines():
            ln = ln.split("#", 1)[0].strip()
            if ln.startswith("posevox "):
                cmds.append(shlex.split(ln))
    return cmds


def test_every_readme_command_parses() -> None:
    """Not only the walkthrough: the real-cell recipe and the hardware workflow too, so that a
    renamed command or option cannot leave the README behind."""
    cmds = every_sh_command()
    assert len(cmds) > len(walkthrough())
    parser = build_parser()
    for argv in cmds:
        try:
            parser.parse_args(argv[1:])
        except SystemExit as err:  # argparse's way of refusing
            raise AssertionError(f"README: {shlex.join(argv)} does not parse") from err
