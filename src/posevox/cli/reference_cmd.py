"""Subcommand ``reference``: add the fused reference cloud to a run trained before it existed."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

__all__ = ["register"]


def register(sub: Any) -> None:
    """Add ``reference`` to ``sub``."""
    p = sub.add_parser(
        "reference",
        help="fuse a run's reference cloud from its training views (for --refine)",
        description="Fuse the object's reference cloud from the run's labelled training views "
        "and write RUN/reference.ply, which `predict --refine` and `evaluate --refine` register "
        "against. `posevox train` writes it itself; this adds it to an older run.",
    )
    p.add_argument("run", type=Path, help="a trained run folder (posevox train)")
    p.add_argument(
        "data", type=Path, nargs="*",
        help="the run's dataset folder(s) (default: those its stats.json names)",
    )
    p.set_defaults(func=_reference)


def _reference(args: argparse.Namespace) -> int:
    from posevox.geometry import read_reference
    from posevox.training import fuse_reference

    path = fuse_reference(args.run, args.data or None)
    ref = read_reference(path)
    print(f"{path}: {len(ref)} points from {ref.info.get('n_views', '?')} views")
    return 0
