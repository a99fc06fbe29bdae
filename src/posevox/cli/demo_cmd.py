"""``posevox demo``: the main job on the simulated lab."""

from __future__ import annotations

import argparse
from typing import Any

__all__ = ["register"]


def register(sub: Any) -> None:
    """Add the ``demo`` subcommand."""
    p = sub.add_parser(
        "demo",
        help="generate a simulated dataset, train, evaluate and predict (the main job)",
        description="Generate a dataset on the simulated lab, train the estimator, evaluate it "
        "with the paper's Table I metrics and predict on fresh scenes. Resumable.",
    )
    p.add_argument("--out", default="out/demo", help="output folder (default: out/demo)")
    p.add_argument("--object", default="watering_pot",
                   help="a built-in object or a coloured mesh file")
    p.add_argument("--n", type=int, default=1000,
                   help="samples to generate (default 1000: the paper's 600/200/200)")
    p.add_argument("--seed", type=int, default=0,
                   help="seed of the samples and of training (default 0)")
    p.add_argument("--preset", default="fast", choices=["fast", "paper"],
                   help="fast: the CPU recipe (default); paper: the paper's nets and recipe")
    p.add_argument("--epochs", type=int, default=None, help="override both stages' epochs")
    p.add_argument("--markers", action=argparse.BooleanOptionalAction, default=True,
                   help="the MoCap markers are on the object (default: on)")
    p.add_argument("--scenes", type=int, default=3, help="fresh scenes to predict on")
    p.add_argument("--live", type=int, default=5, metavar="N",
                   help="frames of the lab's camera the live chain answers at the end, as "
                   "posevox run --source sim:OBJECT does (default 5; 0: none)")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from posevox.demo import DemoConfig, run_demo

    cfg = DemoConfig(
        object=args.object, n=args.n, seed=args.seed, preset=args.preset, epochs=args.epochs,
        markers=args.markers, n_scenes=args.scenes, n_live=args.live,
    )
    run_demo(cfg, args.out)
    return 0
