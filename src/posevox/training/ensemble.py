"""``posevox ensemble OUT RUN RUN ...``: several runs of one object answered as one
(:mod:`posevox.runs.ensemble`), with its own confidence threshold.

The members must be trained alike on the same datasets (another seed each, say): the
ensemble's threshold and verdict are chosen on their common validation split, which none of
them trained on, through the run-time call (:func:`posevox.training.verdict.judge_run`), as
training chooses a run's.
"""

from __future__ import annotations

import os
import shutil
import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from posevox._io import atomic_path, atomic_write_json
from posevox.config import save_config
from posevox.data import Dataset
from posevox.errors import RunError
from posevox.runs import REFERENCE_FILE, RunFolder
from posevox.runs.ensemble import ENSEMBLE_FORMAT, check_members
from posevox.runs.folder import ENSEMBLE_FILE
from posevox.runs.weights import weights_sha256

__all__ = ["make_ensemble"]

# stats.json keys of a member that describe its own training, not the ensemble
_MEMBER_ONLY = ("stage1", "stage2", "train_seconds", "seconds", "device", "world_size",
                "refine_passes_val_e_xy_cm", "confidence_threshold", "threshold", "verdict")


def _check_out(out: Path) -> None:
    if out.is_file():
        raise RunError(f"{out}: is a file, not a folder for the ensemble")
    if (out / "stage1.safetensors").exists():
        raise RunError(f"{out}: holds a trained run; give the ensemble a folder of its own")
    if out.is_dir() and any(out.iterdir()) and not (out / ENSEMBLE_FILE).exists():
        raise RunError(f"{out}: not empty; give the ensemble a new folder")


def _val_within(run: RunFolder) -> float | None:
    v = (run.stats.get("verdict") or {}).get("val") or {}
    w = v.get("within_1cm_5deg")
    return float(w) if isinstance(w, (int, float)) else None


def make_ensemble(out: str | Path, runs: Sequence[str | Path],
                  say: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Write the ensemble folder ``out`` of ``runs`` (finished runs of one object, trained alike
    on the same datasets) and choose its threshold on their validation split.

    Making it again in the same folder replaces it (the members' runs are never touched).
    ``say``: told what is under way before the validation answers (the long part).
    ``stats.json`` is written last: a folder left half-made is not taken for a finished one.

    Returns:
        ``members`` (their folders), ``val`` (the ensemble's validation figures),
        ``members_val_within`` (each member's share within 1 cm & 5 deg, from its stats),
        ``confidence_threshold`` and ``seconds``.

    Raises:
        RunError: fewer than two runs, a run that is not finished or is an ensemble, members
            trained otherwise or on other data (named), or ``out`` holds something else.
    """
    from posevox.runtime import Estimator
    from posevox.runtime.backends import load_nets
    from posevox.runtime.quantize import training_datasets
    from posevox.training.verdict import judge_run

    t0 = time.perf_counter()
    out = Path(out)
    members = [RunFolder.open(r) for r in runs]
    check_members(members)
    roots = training_datasets(members[0])
    for m in members[1:]:
        if training_datasets(m) != roots:
            raise RunError(f"{m.root}: trained on other datasets than {members[0].root}; the "
                           "members of an ensemble share their data (and so a validation split "
                           "none of them trained on)")
    _check_out(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "stats.json").unlink(missing_ok=True)  # made again: never the old threshold
    first = members[0]
    passes = min(m.config.refine_passes for m in members)  # chosen per run on validation
    config = replace(first.config, refine_passes=passes)
    save_config(config, out / "config.json")
    if first.reference_path.exists():
        with atomic_path(out / REFERENCE_FILE) as tmp:
            shutil.copyfile(first.reference_path, tmp)
    else:  # made again from runs without one: no stale reference
        (out / REFERENCE_FILE).unlink(missing_ok=True)
    entries = [{"path": os.path.relpath(m.root.resolve(), out.resolve()),
                "weights_sha256": weights_sha256(m.root)} for m in members]
    atomic_write_json(out / ENSEMBLE_FILE, {"format": ENSEMBLE_FORMAT, "members": entries,
                                            "combine": "mean of the stages' outputs"})
    # stats.json last: until it is written, the folder is not a finished run (RunFolder.open)
    base = {k: v for k, v in first.stats.items() if k not in _MEMBER_ONLY}
    ens = RunFolder(out, config, dict(base))
    net1, net2, _ = load_nets(ens, torch.device("cpu"), "torch")
    sets = [Dataset.open(r) for r in roots]
    val = [np.asarray(ds.split_indices("val", seed=0), np.int64) for ds in sets]
    if say is not None:
        say(f"answering the {sum(map(len, val))} validation samples with all {len(members)} "
            "runs to choose the ensemble's threshold")
    judged = judge_run(Estimator(ens, net1, net2), sets,
                       [np.asarray(ds.split_indices("train", seed=0), np.int64) for ds in sets],
                       val)
    within = [_val_within(m) for m in members]
    stats = {**base, "confidence_threshold": judged["confidence_threshold"],
             "threshold": judged["threshold"], "verdict": judged["verdict"],
             "ensemble": {"members": [str(m.root) for m in members],
                          "members_val_within_1cm_5deg": within},
             "seconds": round(time.perf_counter() - t0, 2)}
    atomic_write_json(out / "stats.json", stats)
    return {"members": [str(m.root) for m in members], "val": judged["verdict"].get("val", {}),
            "members_val_within": within, "confidence_threshold": judged["confidence_threshold"],
            "seconds": stats["seconds"]}
