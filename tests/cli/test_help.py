"""Every command, positional argument and option says what it is in --help."""

from __future__ import annotations

import argparse

from posevox.cli.main import build_parser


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
