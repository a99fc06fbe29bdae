"""The inference options of ``predict``, ``evaluate``, ``run`` and ``ros-node``, declared once:
:func:`add_inference_options` adds them to a parser, :func:`inference_config` turns the parsed
arguments into a :class:`posevox.runtime.config.InferenceConfig`.

``--config FILE`` reads the options from a JSON or YAML file (one that ``evaluate`` or
``run --out`` wrote beside its results, or a few options of one's own); an option given on the
command line overrides the file's. Every option here defaults to "not given" (None), so that
the file, then the command's defaults (:data:`posevox.runtime.config.LIVE_DEFAULTS` for the live
commands), fill in the rest.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path
from typing import Any

from posevox.errors import InputError

__all__ = ["BACKENDS", "LEVEL_CHOICES", "add_inference_options", "inference_config"]

# posevox.runtime.config's, not imported here: the CLI starts without torch (a test checks that
# they agree)
BACKENDS = ("auto", "torch", "onnx", "onnx-int8")
LEVEL_CHOICES = ("run", "on", "off")

_REFINE_HELP = (
    "refine each pose by upright ICP against the run's reference cloud (kept where it fits the "
    "points the fit did not use better, within 2.5 cm and 10 deg of the networks'; needs "
    "RUN/reference.ply)"
)


def add_inference_options(p: argparse.ArgumentParser, *, live: bool = False) -> None:
    """The inference options on ``p``; ``live``: the command streams frames (``run``,
    ``ros-node``: the rule-out and the reused bench fit on by default)."""
    g = p.add_argument_group("inference (see --config)")
    g.add_argument("--config", type=Path, default=None, metavar="FILE",
                   help="inference options from a JSON or YAML file (e.g. the one evaluate or "
                   "run --out wrote beside its results); options given here override it")
    g.add_argument("--backend", choices=BACKENDS, default=None,
                   help="what runs the nets: auto (default: ONNX Runtime where installed, the "
                   "run's INT8 graphs where they passed their check, else torch), torch, onnx "
                   "(posevox export --onnx), onnx-int8 (posevox export --onnx --int8)")
    g.add_argument("--peaks", type=int, default=None, metavar="N",
                   help="stage 1's highest heatmap peaks that stage 2 checks, the answer the one "
                   "it is surest of (1-16; default 3; 1: the highest peak alone). Finds the "
                   "object where another one took stage 1's highest peak")
    g.add_argument("--min-confidence", type=float, default=None, metavar="C",
                   help="trust answers from this confidence on (default: the run's threshold, "
                   "chosen on validation)")
    g.add_argument("--refine", action=argparse.BooleanOptionalAction, default=None,
                   help=_REFINE_HELP + " (default off)")
    g.add_argument("--shape", action=argparse.BooleanOptionalAction, default=None,
                   help="with --refine, the answer's shape against the run's reference cloud has "
                   "its say in the confidence where the run has a shape trust (posevox trust; "
                   "default on); --no-shape: the nets' confidence alone, without the shape "
                   "check's cost (about 10 ms a real frame)")
    g.add_argument("--turn-check", action=argparse.BooleanOptionalAction, default=None,
                   help="check each yaw against the run's reference cloud: an answer whose pose "
                   "turned 180 deg about the body fits the points clearly better is not trusted "
                   "('turn_note' says what was compared; two ICP fits an answer; default off)")
    g.add_argument("--level", choices=LEVEL_CHOICES, default=None,
                   help="re-level each frame on the bench plane as the run was trained (run, "
                   "the default), or switch it on or off")
    g.add_argument("--level-refit", type=int, default=None, metavar="N",
                   help="fit the bench plane afresh at least every N frames and whenever the "
                   "kept plane no longer fits the frame (moved by 1 mm or 0.1 deg, its inliers' "
                   "spread or share changed); the answer's level.reuse says which (default "
                   + ("30" if live else "1") + "; 1: every frame afresh)")
    g.add_argument("--rule-out", action=argparse.BooleanOptionalAction, default=None,
                   help="no stage-2 pass where stage 1's peaks hold less than the threshold (no "
                   "answer there can be trusted): such a frame gets stage 1's position, no yaw "
                   "and the reason (default " + ("on" if live else "off") + ")")
    g.add_argument("--all-stages", dest="rule_out", action="store_false", default=None,
                   help="stage 2 on every frame (the same as --no-rule-out)")
    g.add_argument("--cells", action=argparse.BooleanOptionalAction, default=None,
                   help="the nets read the grids as their occupied cells where they can (the "
                   "same answers, faster; default on)")
    g.add_argument("--ray-cut", action=argparse.BooleanOptionalAction, default=None,
                   help="read only the pixels of an organised cloud whose rays can meet the "
                   "workspace (at the --calib pose; the same points; default off)")


# option dest -> InferenceConfig field
_FIELDS = {"backend": "backend", "peaks": "stage1_peaks", "min_confidence": "min_confidence",
           "refine": "refine", "turn_check": "check_turn", "level": "level",
           "rule_out": "rule_out", "cells": "cells", "ray_cut": "ray_cut", "shape": "shape"}


def inference_config(args: argparse.Namespace, *, live: bool = False, **fixed: Any) -> Any:
    """The :class:`~posevox.runtime.config.InferenceConfig` the options ask for: the command's
    defaults, then ``--config FILE``'s, then the options given; ``fixed``: fields the command
    sets itself (``keep_maps=True`` for a viewer).

    Raises:
        InputError: ``--level-refit`` below 1.
        ConfigError: a bad value, or a bad ``--config`` file (naming it).
    """
    from posevox.runtime.config import LIVE_DEFAULTS, InferenceConfig, read_inference_config
    from posevox.runtime.level_reuse import LevelReuse

    cfg = LIVE_DEFAULTS if live else InferenceConfig()
    if args.config is not None:
        cfg = read_inference_config(args.config, cfg)
    given = {field: getattr(args, dest) for dest, field in _FIELDS.items()
             if getattr(args, dest, None) is not None}
    n = args.level_refit
    if n is not None:
        if n < 1:
            raise InputError(f"--level-refit must be >= 1, got {n}")
        given["level_reuse"] = None if n == 1 else replace(cfg.level_reuse or LevelReuse(),
                                                           every=n)
    return replace(cfg, **given, **fixed)
