"""The ``posevox`` command: each subcommand parses its arguments and calls one library function.

Errors a user can cause (:class:`posevox.errors.PoseVoxError`) are printed as one line, without a
traceback, and the command exits with status 2; so are the file system's (an output path that
cannot be written, a full disk: :class:`OSError`, naming the path).
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from posevox import __version__
from posevox._io import os_error_message
from posevox.errors import PoseVoxError

__all__ = ["build_parser", "main"]

# Each module defines ``register(subparsers)``, adding its subcommands with
# ``set_defaults(func=...)`` where ``func(args) -> int`` is the exit status.
_COMMAND_MODULES = (
    "posevox.cli.data_cmds",
    "posevox.cli.cloud_cmds",
    "posevox.cli.estimator_cmds",
    "posevox.cli.reference_cmd",
    "posevox.cli.calib_cmds",
    "posevox.cli.label_cmds",
    "posevox.cli.grasp_cmds",
    "posevox.cli.demo_cmd",
    "posevox.cli.live_cmds",
)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every subcommand registered."""
    parser = argparse.ArgumentParser(
        prog="posevox",
        description="Model-free object pose estimation from RGB-D clouds with 3D convolutions.",
    )
    parser.add_argument("--version", action="version", version=f"posevox {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in _COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except PoseVoxError as err:
        print(f"posevox {args.command}: error: {err}", file=sys.stderr)
        return 2
    except OSError as err:
        # the file system refused (an unwritable --out, a full disk): one line, the path named
        print(f"posevox {args.command}: error: {os_error_message(err)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"posevox {args.command}: interrupted", file=sys.stderr)
        return 130
