"""INT8 graphs made and checked at the end of training (issue 18).

``posevox train`` (unless ``--no-int8``) and ``posevox export RUN --onnx --int8`` quantise the
run's nets (:func:`posevox.runtime.quantize.quantize_run`) and then answer the run's
validation split twice through the runtime, once on the float ONNX graphs and once on the INT8
ones, the same samples in the same order (:func:`check_int8`). The INT8 graphs **pass** where
they lose at most :data:`MAX_RIGHT_LOSS` of the answers within 1 cm and 5 degrees (or
:data:`MAX_RIGHT_LOSS_SAMPLES` samples, whichever is more: two answers crossing the 5 degree
line either way are that line's noise, not the quantisation's) and trust at most
:data:`MAX_MORE_TRUSTED_WRONG` more wrong answers (confidence at or above the run's threshold,
not within). The check is recorded in ``RUN/onnx/export.json`` under ``int8.check``; the
``auto`` backend (``posevox run``, ``predict``, ``evaluate``) serves INT8 graphs that passed or
were never checked (a user's choice), never ones that failed
(:func:`posevox.runtime.backends.int8_served`). On one core the INT8 graphs take the one-run
chain from 8.6 to 5.4 ms (docs/live.md).
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from posevox._io import atomic_write_json
from posevox.data import Dataset
from posevox.errors import MissingExtraError, RunError
from posevox.extras import require
from posevox.runs import RunFolder
from posevox.training.verdict import Answers, answers_on

__all__ = ["MAX_MORE_TRUSTED_WRONG", "MAX_RIGHT_LOSS", "MAX_RIGHT_LOSS_SAMPLES", "check_int8",
           "int8_passes", "int8_unavailable", "make_int8"]

MAX_RIGHT_LOSS = 0.02
"""The most of the validation answers within 1 cm and 5 degrees the INT8 graphs may lose."""

MAX_RIGHT_LOSS_SAMPLES = 2
"""... or this many samples, where that is more (a small validation split)."""

MAX_MORE_TRUSTED_WRONG = 1
"""The most wrong answers the INT8 graphs may trust beyond the float graphs' (or 1 % of the
samples, where that is more)."""


def int8_unavailable(run_dir: str | Path) -> str | None:
    """Why the run cannot have INT8 graphs here (None where it can): the onnx extra missing,
    or nets other than the fast ones."""
    try:
        require("onnx")
        require("onnxruntime")
    except MissingExtraError as err:
        return str(err)
    cfg = RunFolder.open(run_dir).config
    if cfg.stage1.net != "fast" or cfg.stage2.net != "fast":
        return "only the fast nets have INT8 graphs"
    return None


def _summary(a: Answers, threshold: float) -> dict[str, Any]:
    right = a.right
    trusted = a.confidence >= threshold
    found = np.isfinite(a.e_xy_cm)

    def mean(v: NDArray[np.float64]) -> float | None:
        return round(float(np.mean(v[found])), 4) if found.any() else None

    return {"n": len(right), "right": int(right.sum()),
            "share_right": round(float(right.mean()), 4) if len(right) else 0.0,
            "trusted_wrong": int((trusted & ~right).sum()), "trusted": int(trusted.sum()),
            "e_x_cm": mean(a.e_x_cm), "e_y_cm": mean(a.e_y_cm),
            "yaw_err_deg": mean(a.yaw_err_deg)}


def int8_passes(f: dict[str, Any], q: dict[str, Any]) -> tuple[bool, str]:
    """Whether INT8 answers ``q`` keep the float answers ``f`` (each as :func:`check_int8`
    summarises them: ``n``, ``right``, ``trusted_wrong``), and the rule as a sentence."""
    n = int(f["n"])
    lost_ok = max(MAX_RIGHT_LOSS_SAMPLES, int(np.floor(MAX_RIGHT_LOSS * n)))
    wrong_ok = max(MAX_MORE_TRUSTED_WRONG, int(np.floor(0.01 * n)))
    ok = f["right"] - q["right"] <= lost_ok and q["trusted_wrong"] - f["trusted_wrong"] <= wrong_ok
    return bool(ok), (f"at most {lost_ok} of {n} fewer within 1 cm & 5 deg and at most "
                      f"{wrong_ok} more trusted wrong answers than the float graphs, on validation")


def check_int8(run_dir: str | Path, sets: Sequence[Dataset] | None = None,
               val_indices: Sequence[NDArray[np.int64]] | None = None) -> dict[str, Any]:
    """The run's float and INT8 graphs on its validation split, through
    :meth:`posevox.runtime.Estimator.predict` (the run's threshold, no refinement), and whether
    the INT8 graphs pass (see the module docstring). Written into ``RUN/onnx/export.json``.

    Args:
        run_dir: a run with current float and INT8 graphs.
        sets, val_indices: the datasets and each one's validation samples (default: the run's
            training datasets, as ``stats.json`` names them, and their val splits).

    Returns:
        ``passed`` (bool), ``float`` and ``int8`` (``n``, ``right``, ``share_right``,
        ``trusted_wrong``, ``trusted``, mean ``e_x_cm``, ``e_y_cm``, ``yaw_err_deg``), ``rule``,
        ``threshold``, ``seconds``.

    Raises:
        RunError: the graphs are missing or stale, or no dataset or validation sample to check
            on.
    """
    from posevox.runtime import Estimator

    t0 = time.perf_counter()
    run = RunFolder.open(run_dir)
    if sets is None or val_indices is None:
        sets, val_indices = _val_sets(run)
    if not sum(len(v) for v in val_indices):
        raise RunError(f"{run.root}: no validation sample to check the INT8 graphs on")
    threshold = run.threshold
    out: dict[str, Any] = {"threshold": round(float(threshold), 6)}
    for key, backend in (("float", "onnx"), ("int8", "onnx-int8")):
        est = Estimator.load(run.root, backend=backend)
        parts = [answers_on(est, ds, idx) for ds, idx in zip(sets, val_indices)]
        out[key] = _summary(Answers.concat(parts), threshold)
    out["passed"], out["rule"] = int8_passes(out["float"], out["int8"])
    out["seconds"] = round(time.perf_counter() - t0, 2)
    _record(run, out)
    return out


def _val_sets(run: RunFolder) -> tuple[list[Dataset], list[NDArray[np.int64]]]:
    """The run's training datasets and each one's validation samples (as training split
    them)."""
    sets = [Dataset.open(r) for r in _dataset_roots(run)]
    return sets, [np.asarray(ds.split_indices("val", seed=0), np.int64) for ds in sets]


def _dataset_roots(run: RunFolder) -> list[Path]:
    from posevox.runtime.quantize import training_datasets

    roots = training_datasets(run)
    missing = [r for r in roots if not (r / "dataset.json").is_file()]
    if missing:
        raise RunError(f"{run.root}: its training datasets are not here to check the INT8 graphs "
                       f"on ({', '.join(map(str, missing))})")
    return roots


def _record(run: RunFolder, check: dict[str, Any]) -> None:
    path = run.root / "onnx" / "export.json"
    meta: dict[str, Any] = json.loads(path.read_text(encoding="utf-8"))
    meta.setdefault("int8", {})["check"] = check
    atomic_write_json(path, meta)


def make_int8(run_dir: str | Path, data: list[str | Path] | None = None, n: int = 64,
              check: bool = True) -> dict[str, Any]:
    """Quantise the run (:func:`posevox.runtime.quantize.quantize_run` on ``n`` training
    samples of ``data``, default the run's datasets) and, with ``check``, check the INT8 graphs
    on the run's validation split (:func:`check_int8`).

    Returns:
        ``written`` (the files), ``check`` (:func:`check_int8`'s result, or None) and
        ``line``: one line saying what was made and whether ``auto`` serves it.

    Raises:
        RunError, MissingExtraError: as :func:`~posevox.runtime.quantize.quantize_run` and
            :func:`check_int8`.
    """
    from posevox.runtime.quantize import quantize_run

    t0 = time.perf_counter()
    sets, val = _val_sets(RunFolder.open(run_dir)) if check else (None, None)
    if val is not None and not sum(len(v) for v in val):
        return {"written": [], "check": None, "line": (
            "no INT8 graphs: no validation split to check them on (posevox export RUN --onnx "
            "--int8 --no-check makes them unchecked)")}
    written = quantize_run(run_dir, data, n)
    res = None
    if check:
        try:
            res = check_int8(run_dir, sets, val)
        except Exception as err:
            # graphs nobody could check are not served in place of the float ones
            _record(RunFolder.open(run_dir), {"passed": False, "error": str(err)})
            raise
    secs = time.perf_counter() - t0
    if res is None:
        line = (f"INT8 graphs made in {secs:.0f} s, not checked: posevox run serves them "
                "(check them with posevox evaluate RUN DATA)")
    else:
        f, q = res["float"], res["int8"]
        what = ("passed: posevox run serves them (--backend onnx for the float graphs)"
                if res["passed"] else
                "failed: posevox run serves the float graphs (--backend onnx-int8 forces them)")
        line = (f"INT8 graphs made and checked in {secs:.0f} s: on validation "
                f"{100 * q['share_right']:.1f} % within 1 cm & 5 deg (float "
                f"{100 * f['share_right']:.1f} %), {q['trusted_wrong']} trusted wrong (float "
                f"{f['trusted_wrong']}); {what}")
    return {"written": written, "check": res, "line": line}
