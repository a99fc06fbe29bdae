"""Every command, positional argument and option says what it is in --help."""

from __future__ import annotations

import argparse

import pytest

from posevox.cli.main import build_parser, main


def _missing(parser: argparse.ArgumentParser, name: str) -> list[str]:
    out: list[str] = []
    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            helps = {c.dest: c.help for c in a._choices_actions}
            for cmd, sub in a.choices.items():
                if not helps.get(cmd):
                    out.append(f"{name} {cmd}")
                out += _missing(sub, f"{name} {cmd}")
        elif isinstance(a, argparse._HelpAction) or a.help == argparse.SUPPRESS:
            continue  # -h, and options hidden on purpose (test hooks)
        elif not (a.help or "").strip():
            out.append(f"{name} {'/'.join(a.option_strings) or a.dest}")
    return out


def test_every_argument_has_help() -> None:
    assert _missing(build_parser(), "posevox") == []


def test_predict_help_says_its_exit_statuses(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as done:
        main(["predict", "--help"])
    assert done.value.code == 0
    text = capsys.readouterr().out
    tail = text[text.index("exit status"):].splitlines()
    assert [ln.split()[0] for ln in tail[1:]] == ["0", "1", "2"]
    assert "every answer confident" in tail[1] and "without a confident pose" in tail[2]
    assert "could not be read" in tail[3]
