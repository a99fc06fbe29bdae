"""INT8 graphs made and checked at the end of training (issue 18).

``posevox train`` (unless ``--no-int8``) and ``posevox export RUN --onnx --int8`` quantise the
run's nets (:func:`posevox.runtime.quantize.quantize_run`) and then answer the run's
validation split twice through the runtime, once on the float ONNX graphs and once on the INT8
ones, the same samples in the same order (:func:`check_int8`). The INT8 graphs **pass** where
they lose at most :data:`MAX_RIGHT_LOSS` of the answers within 1 cm and 5 degrees (or
:data:`MAX_RIGHT_LOSS_SAMPLES` samples, whichever is more: two answers crossing the 5 degree
line either way are that line's noise, not the quantisation's), trust at most
:data:`MAX_MORE_TRUSTED_WRONG` more wrong answers (confidence at or above the run's threshold,
not within), and keep the position and yaw errors: the median and the mean of the x, y error
and of the yaw error, on the samples both answered, each within :data:`MAX_ERROR_RATIO` of the
float graphs' (or :data:`POSITION_SLACK_CM` and :data:`YAW_SLACK_DEG` above it, where that is
more: errors of a few tenths of a millimetre move by that between two trainings). The within
share alone let through INT8 graphs that tripled the position error of a run trained on another
renderer's stereo-camera mug set (median 0.124 -> 0.374 cm, within 89.5 -> 87.5 %, issue 30).
The check is recorded in ``RUN/onnx/export.json`` under ``int8.check``; the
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

__all__ = ["MAX_ERROR_RATIO", "MAX_MORE_TRUSTED_WRONG", "MAX_RIGHT_LOSS", "MAX_RIGHT_LOSS_SAMPLES",
           "POSITION_SLACK_CM", "YAW_SLACK_DEG", "check_int8", "int8_passes", "int8_unavailable",
           "make_int8"]

MAX_RIGHT_LOSS = 0.02
"""The most of the validation answers within 1 cm and 5 degrees the INT8 graphs may lose."""

MAX_RIGHT_LOSS_SAMPLES = 2
"""... or this many samples, where that is more (a small validation split)."""

MAX_MORE_TRUSTED_WRONG = 1
"""The most wrong answers the INT8 graphs may trust beyond the float graphs' (or 1 % of the
samples, where that is more)."""

MAX_ERROR_RATIO = 1.10
"""The INT8 graphs' median and mean position and yaw errors may be at most this times the
float graphs' ..."""

POSITION_SLACK_CM = 0.02
"""... or this much above them (cm), where that is more."""

YAW_SLACK_DEG = 0.2
"""... and this for the yaw errors (degrees)."""

_ERRORS = (("median_e_xy_cm", "median position error", "cm", "position"),
           ("mean_e_xy_cm", "mean position error", "cm", "position"),
           ("median_yaw_err_deg", "median yaw error", "deg", "yaw"),
           ("mean_yaw_err_deg", "mean yaw error", "deg", "yaw"))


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


def _summary(a: Answers, threshold: float, both: NDArray[np.bool_] | None = None
             ) -> dict[str, Any]:
    """The check's figures of one graph kind's answers; the error medians and means over the
    samples ``both`` graph kinds answered (default: those these answers found)."""
    right = a.right
    trusted = a.confidence >= threshold
    found = np.isfinite(a.e_xy_cm)
    both = found if both is None else both

    def mean(v: NDArray[np.float64], on: NDArray[np.bool_] = found) -> float | None:
        return round(float(np.mean(v[on])), 4) if on.any() else None

    def median(v: NDArray[np.float64]) -> float | None:
        return round(float(np.median(v[both])), 4) if both.any() else None

    return {"n": len(right), "right": int(right.sum()),
            "share_right": round(float(right.mean()), 4) if len(right) else 0.0,
            "trusted_wrong": int((trusted & ~right).sum()), "trusted": int(trusted.sum()),
            "e_x_cm": mean(a.e_x_cm), "e_y_cm": mean(a.e_y_cm),
            "yaw_err_deg": mean(a.yaw_err_deg), "n_errors": int(both.sum()),
            "median_e_xy_cm": median(a.e_xy_cm), "mean_e_xy_cm": mean(a.e_xy_cm, both),
            "median_yaw_err_deg": median(a.yaw_err_deg),
            "mean_yaw_err_deg": mean(a.yaw_err_deg, both)}


def int8_passes(f: dict[str, Any], q: dict[str, Any]) -> tuple[bool, str, str]:
    """Whether INT8 answers ``q`` keep the float answers ``f`` (each as :func:`check_int8`
    summarises them: ``n``, ``right``, ``trusted_wrong`` and, where recorded, the median and
    mean position and yaw errors on the samples both answered), the rule as a sentence, and
    which criterion decided: the ones that failed, or the one closest to its bound."""
    n = int(f["n"])
    lost_ok = max(MAX_RIGHT_LOSS_SAMPLES, int(np.floor(MAX_RIGHT_LOSS * n)))
    wrong_ok = max(MAX_MORE_TRUSTED_WRONG, int(np.floor(0.01 * n)))
    # each criterion: (what, the INT8 figure, its bound, how close: figure / bound)
    rows: list[tuple[str, float, float]] = [
        ("answers within 1 cm & 5 deg", f["right"] - q["right"], lost_ok),
        ("trusted wrong answers", q["trusted_wrong"] - f["trusted_wrong"], wrong_ok)]
    texts = [f"{q['right']} within 1 cm & 5 deg (float {f['right']}, at most {lost_ok} fewer)",
             f"{q['trusted_wrong']} trusted wrong (float {f['trusted_wrong']}, at most "
             f"{wrong_ok} more)"]
    for key, name, unit, kind in _ERRORS:
        if f.get(key) is None or q.get(key) is None:
            continue  # a check recorded before the errors were, or no sample answered by both
        slack = POSITION_SLACK_CM if kind == "position" else YAW_SLACK_DEG
        bound = max(MAX_ERROR_RATIO * f[key], f[key] + slack)
        rows.append((name, q[key], bound))
        texts.append(f"{name} {q[key]:.3f} {unit} (float {f[key]:.3f}, at most {bound:.3f})")
    fails = [t for (_, v, b), t in zip(rows, texts) if v > b]
    if fails:
        decided = "failed on " + "; ".join(fails)
    else:
        k = int(np.argmax([v / b if b > 0 else (0.0 if v <= 0 else np.inf) for _, v, b in rows]))
        decided = f"passed; the closest to its bound: {texts[k]}"
    rule = (f"at most {lost_ok} of {n} fewer within 1 cm & 5 deg, at most {wrong_ok} more "
            f"trusted wrong answers, and the median and mean position and yaw errors within "
            f"{100 * (MAX_ERROR_RATIO - 1):.0f} % of the float graphs' (or "
            f"{POSITION_SLACK_CM} cm, {YAW_SLACK_DEG} deg), on validation")
    return not fails, rule, decided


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
        ``trusted_wrong``, ``trusted``, mean ``e_x_cm``, ``e_y_cm``, ``yaw_err_deg``; on the
        ``n_errors`` samples both answered, ``median_e_xy_cm``, ``mean_e_xy_cm``,
        ``median_yaw_err_deg``, ``mean_yaw_err_deg``), ``rule``, ``decided`` (which criterion
        decided, :func:`int8_passes`), ``threshold``, ``seconds``.

    Raises:
        RunError: the graphs are missing or stale, or no dataset or validation sample to check
            on.
    """
    from posevox.runtime import Estimator, InferenceConfig

    t0 = time.perf_counter()
    run = RunFolder.open(run_dir)
    if sets is None or val_indices is None:
        sets, val_indices = _val_sets(run)
    if not sum(len(v) for v in val_indices):
        raise RunError(f"{run.root}: no validation sample to check the INT8 graphs on")
    threshold = run.threshold
    out: dict[str, Any] = {"threshold": round(float(threshold), 6)}
    got = {}
    for key, backend in (("float", "onnx"), ("int8", "onnx-int8")):
        est = Estimator.load(run.root, InferenceConfig(backend=backend))
        got[key] = Answers.concat([answers_on(est, ds, idx) for ds, idx in zip(sets, val_indices)])
    both = np.isfinite(got["float"].e_xy_cm) & np.isfinite(got["int8"].e_xy_cm)
    for key, a in got.items():
        out[key] = _summary(a, threshold, both)
    out["passed"], out["rule"], out["decided"] = int8_passes(out["float"], out["int8"])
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
              check: bool = True, **quantize: Any) -> dict[str, Any]:
    """Quantise the run (:func:`posevox.runtime.quantize.quantize_run` on ``n`` training
    samples of ``data``, default the run's datasets; ``quantize``: its other options) and, with
    ``check``, check the INT8 graphs on the run's validation split (:func:`check_int8`).

    Graphs with every convolution in 8 bits come first; where they fail the check, graphs with
    stage 2's front in float (``quantize_run(float_front=True)``: on the README's real-cell
    runs the 8-bit patches cost the position, docs/live.md) are made and checked instead, and
    the check records the first attempt (``first``). A caller that gives ``float_front`` gets
    that one attempt.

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
    written = quantize_run(run_dir, data, n, **quantize)
    res = None
    if check:
        res = _checked(run_dir, sets, val)
        if not res["passed"] and "float_front" not in quantize:
            first = res
            written = quantize_run(run_dir, data, n, float_front=True, **quantize)
            res = _checked(run_dir, sets, val)
            res["first"] = {"float_front": False, "passed": False, "decided": first["decided"],
                            "int8": first["int8"]}
            _record(RunFolder.open(run_dir), res)
    secs = time.perf_counter() - t0
    if res is None:
        line = (f"INT8 graphs made in {secs:.0f} s, not checked: posevox run serves them "
                "(check them with posevox evaluate RUN DATA)")
    else:
        f, q = res["float"], res["int8"]
        what = ("posevox run serves them (--backend onnx for the float graphs)"
                if res["passed"] else
                "posevox run serves the float graphs (--backend onnx-int8 forces them)")
        errs = "" if q.get("median_e_xy_cm") is None or f.get("median_e_xy_cm") is None else (
            f", median x, y error {q['median_e_xy_cm']:.3f} cm (float "
            f"{f['median_e_xy_cm']:.3f}), median yaw error {q['median_yaw_err_deg']:.2f} deg "
            f"(float {f['median_yaw_err_deg']:.2f})")
        how = "" if "first" not in res else (
            " (with stage 2's front in float: the all-8-bit graphs "
            f"{res['first']['decided']})")
        line = (f"INT8 graphs{how} made and checked in {secs:.0f} s: on validation "
                f"{100 * q['share_right']:.1f} % within 1 cm & 5 deg (float "
                f"{100 * f['share_right']:.1f} %), {q['trusted_wrong']} trusted wrong (float "
                f"{f['trusted_wrong']}){errs}; {res['decided']}: {what}")
    return {"written": written, "check": res, "line": line}


def _checked(run_dir: str | Path, sets: Any, val: Any) -> dict[str, Any]:
    """:func:`check_int8`, recording a failure to check as a failed check (graphs nobody could
    check are not served in place of the float ones)."""
    try:
        return check_int8(run_dir, sets, val)
    except Exception as err:
        _record(RunFolder.open(run_dir), {"passed": False, "error": str(err)})
        raise
