"""``--view [FILE.rrd | URL]``: the option every command that draws shares (the ``view`` extra).

No value serves Rerun's web viewer from the installed package (its address is printed; the
process then serves until Ctrl-C); a ``.rrd`` file is a recording to open later with ``rerun
FILE``; ``rerun+http://HOST:PORT/proxy`` streams to a viewer already running.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

__all__ = ["add_view_argument", "finish_view", "open_view"]

_SERVE = "serve"


def add_view_argument(p: argparse.ArgumentParser, what: str) -> None:
    """``--view [FILE.rrd | URL]`` and ``--view-port PORT`` on ``p``; ``what``: what is sent
    (for the help)."""
    p.add_argument(
        "--view", nargs="?", const=_SERVE, default=None, metavar="FILE.rrd|URL",
        help=f"show {what} in the Rerun viewer (pip install 'posevox[view]'): no value serves "
        "the web viewer from the installed package and prints its address (open it in a "
        "browser on this machine; Ctrl-C ends); FILE.rrd writes a recording (open it with: "
        "rerun FILE.rrd); rerun+http://HOST:PORT/proxy streams to a viewer already running")
    p.add_argument("--view-port", type=int, default=9090, metavar="PORT",
                   help="the served web viewer's HTTP port (default 9090)")


def open_view(args: argparse.Namespace, eye: Any = None) -> Any:
    """The :class:`posevox.viz.viewer.Viewer` ``args.view`` asks for, or None without
    ``--view``; a served one prints its address on stderr."""
    if args.view is None:
        return None
    from posevox.errors import InputError
    from posevox.viz.viewer import ViewConfig, open_viewer

    target = None if args.view == _SERVE else args.view
    try:
        viewer = open_viewer(target, ViewConfig(web_port=args.view_port), eye=eye)
    except RuntimeError as err:  # Rerun's: a port in use
        raise InputError(f"--view: cannot serve the viewer ({err}); another one running? "
                         "Give --view-port PORT, or --view FILE.rrd") from err
    if viewer.url is not None:
        print(f"viewer: {viewer.url}", file=sys.stderr, flush=True)
    return viewer


def finish_view(viewer: Any) -> None:
    """Close the recording; a served viewer keeps serving until Ctrl-C."""
    if viewer is None:
        return
    viewer.close()
    if viewer.path is not None:
        print(f"recording: {viewer.path} (open it with: rerun {viewer.path})", file=sys.stderr)
    if viewer.url is not None:
        print(f"viewer: {viewer.url} serves until Ctrl-C", file=sys.stderr, flush=True)
        viewer.wait()
