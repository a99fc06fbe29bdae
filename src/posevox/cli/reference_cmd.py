"""Subcommands ``reference`` and ``trust``: add the fused reference cloud, and the shape's say in
the confidence, to a run trained before they existed."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

__all__ = ["register"]


def register(sub: Any) -> None:
    """Add ``reference`` and ``trust`` to ``sub``."""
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

    t = sub.add_parser(
        "trust",
        help="fit when the run's reference cloud vouches for a refined pose (the confidence's "
        "shape part)",
        description="Measure on the run's validation split how well its reference cloud "
        "explains each refined answer, a start near the truth and five wrong starts (turned "
        "half way, a quarter, 15-45 deg, 2.5 cm off, elsewhere), fit the probability that a "
        "pose is right from that, and write it into RUN/stats.json: `predict --refine` and "
        "`run --refine` then trust an answer where the networks or the shape are sure "
        "(confidence_parts, decided_by). `posevox train` does it itself where the run has a "
        "reference cloud.",
    )
    t.add_argument("run", type=Path, help="a trained run or ensemble with a reference cloud")
    t.add_argument("data", type=Path, nargs="*",
                   help="the run's dataset folder(s) (default: those its stats.json names)")
    t.add_argument("--seed", type=int, default=0, help="seed of the wrong starts (default 0)")
    t.add_argument("--real", type=Path, nargs="+", metavar="DATA", default=None,
                   help="instead: re-choose the run's threshold on labelled real frames "
                   "(posevox-dataset/1 folders, e.g. from posevox label or label --register): "
                   "the lowest at which every real answer above it is within 1 cm and 10 deg, "
                   "answered refined; says how much the frames prove (59 right answers above it "
                   "prove 95 %%, 299 prove 99 %%)")
    t.add_argument("--no-refine", action="store_true",
                   help="with --real: answer unrefined (as predict without --refine)")
    t.set_defaults(func=_trust)


def _reference(args: argparse.Namespace) -> int:
    from posevox.geometry import read_reference
    from posevox.training import fuse_reference

    path = fuse_reference(args.run, args.data or None)
    ref = read_reference(path)
    print(f"{path}: {len(ref)} points from {ref.info.get('n_views', '?')} views")
    return 0


def _trust(args: argparse.Namespace) -> int:
    from posevox.training.trust import rechoose_on_real, trust_run

    if args.real:
        rec = rechoose_on_real(args.run, args.real, refine=not args.no_refine)
        how = ("lowered: they prove it" if rec["lowered"] else
               "raised above a wrong real answer" if rec["threshold"] > rec["was"] else
               f"kept: lowering it to {rec['lowest_safe']:.2f} needs {rec['frames_for_95']} "
               "right answers above it, none wrong")
        print(f"{args.run}: threshold {rec['was']:.2f} -> {rec['threshold']:.2f} on {rec['n']} "
              f"real frames ({rec['right']} right; {how}): {rec['trusted_right']} right answers "
              f"trusted (before: {rec['trusted_before']}, {rec['trusted_wrong_before']} of them "
              f"not right); the right answers above {rec['lowest_safe']:.2f} prove "
              f"{100 * rec['proven_share']:.1f} % right with 95 % confidence "
              f"({rec['frames_for_99']} prove 99 %)")
        return 0

    res = trust_run(args.run, args.data or None, seed=args.seed,
                    say=lambda line: print(line, flush=True))
    print(f"{args.run}: shape trust written ({res['info']['text']}; {res['seconds']:.0f} s)")
    for kind, k in res["info"]["by_kind"].items():
        print(f"  {kind:9s} {k['n']:5d} rows, {k['right']:5d} right, shape vouches for "
              f"{k['vouched']:5d} ({k['vouched_wrong']} of them wrong)")
    return 0
