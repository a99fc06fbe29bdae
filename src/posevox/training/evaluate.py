"""Evaluation on a dataset split: the paper's Table I metrics and more.

* e_x, e_y: mean absolute error of x and y, centimetres (the paper's definition).
* e_psi: 5 x the mean circular sector distance between the true and the predicted 5-degree
  sectors (``frames.yaw_to_sector`` of each yaw, ``frames.sector_distance``), degrees.
* yaw_err_deg: the mean absolute circular difference of the continuous yaws.
* within_1cm_5deg: the share of samples with the x, y error (Euclidean) at most 1 cm and the
  yaw error at most 5 degrees.
* flip_share: the share of yaw errors above 90 degrees (front/back flips), with the mean
  confidence on flipped and not flipped samples.
* ms_per_sample: mean (and median) cloud-to-pose time of :meth:`Estimator.predict` on the
  camera-frame cloud (reading the files is not counted).
* refine, refined_share, ms_refine: whether the poses were refined against the run's reference
  cloud (``refine=True``), the share of samples whose refined pose was kept, and the mean time
  of the refinement stage (0 without it). The keys are the same either way.
* calibration (:func:`posevox.training.verdict.calibration`): the expected calibration error
  of the confidence read as the probability of being right (within 1 cm and 5 degrees), a
  reliability diagram, and at the run's threshold (or ``min_confidence``) the share right among
  the answers above it and the share declined. Scenes without the object count here (every
  answer on them is wrong) and not in the Table I metrics.

A sample without prediction (no point in the workspace) counts with the workspace centre and
yaw 0 as its answer, so that failures weigh in the means; ``n_no_prediction`` says how many.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from posevox._io import atomic_write_json
from posevox.errors import DatasetError
from posevox.frames import angle_diff_deg, sector_distance, yaw_to_sector
from posevox.progress import tqdm
from posevox.training.verdict import Answers, calibration, plot_reliability

if TYPE_CHECKING:
    from posevox.runtime import InferenceConfig, Prediction

__all__ = ["evaluate", "format_table", "metrics"]

# The paper's Table I (e_x cm, e_y cm, e_psi deg, training samples).
PAPER_TABLE1 = {
    "detergent": (1.029, 0.975, 3.43, 1200),
    "watering_pot": (1.140, 0.987, 1.75, 600),
    "mug": (1.190, 1.182, 5.98, 600),
    "ladle": (1.092, 1.123, 3.35, 600),
}


def metrics(
    xy_true_m: NDArray[np.float64],
    yaw_true_deg: NDArray[np.float64],
    xy_pred_m: NDArray[np.float64],
    yaw_pred_deg: NDArray[np.float64],
) -> dict[str, Any]:
    """Table I metrics of (n, 2) / (n,) true and predicted positions (metres) and yaws (degrees)."""
    ex = np.abs(xy_pred_m[:, 0] - xy_true_m[:, 0]) * 100.0
    ey = np.abs(xy_pred_m[:, 1] - xy_true_m[:, 1]) * 100.0
    ds = sector_distance(yaw_to_sector(yaw_true_deg), yaw_to_sector(yaw_pred_deg))
    eyaw = np.abs(angle_diff_deg(yaw_pred_deg, yaw_true_deg))
    within = (np.hypot(ex, ey) <= 1.0) & (eyaw <= 5.0)
    return {
        "n": len(ex),
        "e_x_cm": float(ex.mean()),
        "e_y_cm": float(ey.mean()),
        "e_psi_deg": float(5.0 * ds.mean()),
        "yaw_err_deg": float(eyaw.mean()),
        "yaw_err_median_deg": float(np.median(eyaw)),
        "e_xy_median_cm": float(np.median(np.hypot(ex, ey))),
        "sector_exact": float((ds == 0).mean()),
        "within_1cm_5deg": float(within.mean()),
        "within_1cm": float((np.hypot(ex, ey) <= 1.0).mean()),
        "within_5deg": float((eyaw <= 5.0).mean()),
    }


def _plot(
    path: Path, ex: NDArray[Any], ey: NDArray[Any], ds: NDArray[Any], eyaw: NDArray[Any], title: str
) -> None:
    import matplotlib.pyplot as plt

    fig = _errors_figure(ex, ey, ds, eyaw, title)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _errors_figure(
    ex: NDArray[Any], ey: NDArray[Any], ds: NDArray[Any], eyaw: NDArray[Any], title: str
) -> Any:
    """The paper's Fig. 5: histograms of the x, y, sector and yaw errors (whole samples on the
    count axes)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 4, figsize=(15, 3.4))
    axes[0].hist(ex, bins=30, color="C0")
    axes[0].set_xlabel("x error (cm)")
    axes[1].hist(ey, bins=30, color="C1")
    axes[1].set_xlabel("y error (cm)")
    k = np.arange(0, max(int(ds.max()) if len(ds) else 0, 4) + 1)
    axes[2].bar(k, [(ds == v).sum() for v in k], color="C2")
    axes[2].set_xlabel("sector distance (5 degree classes)")
    axes[3].hist(eyaw, bins=30, color="C3")
    axes[3].set_xlabel("yaw error (degrees)")
    from matplotlib.ticker import MaxNLocator

    for ax in axes:
        ax.set_ylabel("samples")
        # counts: no half samples (min_n_ticks=1: also where one sample is the most in a bin)
        ax.yaxis.set_major_locator(MaxNLocator(integer=True, min_n_ticks=1))
    axes[2].xaxis.set_major_locator(MaxNLocator(integer=True, min_n_ticks=1))
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def format_table(result: dict[str, Any]) -> str:
    """A terminal table of one evaluation, beside the paper's Table I row for its object."""
    paper = PAPER_TABLE1.get(str(result.get("object")))
    rows = [
        ("e_x (cm)", result["e_x_cm"], paper[0] if paper else None),
        ("e_y (cm)", result["e_y_cm"], paper[1] if paper else None),
        ("e_psi (deg)", result["e_psi_deg"], paper[2] if paper else None),
        ("yaw error, continuous (deg)", result["yaw_err_deg"], None),
        ("within 1 cm and 5 deg (%)", 100 * result["within_1cm_5deg"], None),
        ("ms per sample (mean)", result["ms_per_sample"], None),
        ("mean confidence", result["mean_confidence"], None),
        ("calibration error (ECE)", result["calibration"]["ece"], None),
    ]
    if result.get("refine"):
        rows += [
            ("refined by ICP (%)", 100 * result["refined_share"], None),
            ("ms refinement (mean)", result["ms_refine"], None),
        ]
    lines = [
        f"{result.get('object', '?')}, split {result['split']}, n = {result['n']}"
        + (f", backend {result['backend']}" if result.get("backend") else ""),
        f"{'metric':<30}{'posevox':>10}{'paper':>10}",
    ]
    for name, ours, theirs in rows:
        t = f"{theirs:>10.3f}" if theirs is not None else f"{'-':>10}"
        lines.append(f"{name:<30}{ours:>10.3f}{t}")
    cal = result["calibration"]
    above = cal["share_right_above"]
    lines.append(
        f"confidence threshold {cal['threshold']:.2f}: "
        + ("no answer above it" if above is None else
           f"{100 * above:.1f} % right among the {cal['n_above']} answers above it")
        + f", {100 * cal['share_declined']:.1f} % declined"
    )
    return "\n".join(lines)


def evaluate(
    run_dir: str | Path,
    data_dir: str | Path,
    split: str = "test",
    *,
    config: InferenceConfig | None = None,
    out_dir: str | Path | None = None,
    progress: bool = True,
    force: bool = False,
    on_sample: Callable[[int, NDArray[np.float32], NDArray[np.float64], Prediction, Any], None]
    | None = None,
) -> dict[str, Any]:
    """Evaluate a trained run on a split of a dataset; writes ``eval_<dataset>_<split>.json``,
    ``.png`` (the paper's Fig. 5: error distributions) and ``_reliability.png`` (the confidence's
    reliability diagram) into ``out_dir`` (default: the run).

    Returns a dict with n, e_x_cm, e_y_cm, e_psi_deg, yaw_err_deg, within_1cm_5deg (fraction),
    ms_per_sample, calibration and more (see the module docstring), and under ``inference``
    the options it answered with. ``config``: how the run answers
    (:class:`~posevox.runtime.config.InferenceConfig`: e.g. ``refine``, whose files are then
    named ``eval_<dataset>_<split>_refine``; ``min_confidence``, the threshold of the
    calibration figures; ``backend``, ``result["backend"]`` saying which ran). ``force``:
    evaluate although the dataset names another object than the run's. ``on_sample``: called
    after each sample's prediction (outside its timing) with the sample's index, its
    camera-frame cloud, ``T_c2b``, the :class:`Prediction` (with the stages' maps) and its
    :class:`~posevox.data.SampleRecord`, e.g. to show it in a viewer.

    Raises:
        RunError: the run is incomplete, the dataset's workspace differs from the run's, its
            object does (without ``force``), or ``refine`` on a run without a reference cloud.
        DatasetError: the dataset is unreadable or the split empty.
    """
    from posevox.runtime import Estimator, InferenceConfig

    run, data = Path(run_dir), Path(data_dir)
    cfg = InferenceConfig() if config is None else config
    if on_sample is not None:
        cfg = replace(cfg, keep_maps=True)
    refine = cfg.refine
    est = Estimator.load(run, cfg)
    ds, idx, present = _split_samples(est, data, split, force)
    xy_true = np.array([[ds.samples[i].x_m, ds.samples[i].y_m] for i in idx])
    yaw_true = np.array([ds.samples[i].yaw_deg for i in idx])
    pred = _predict_split(est, ds, idx, split, progress, on_sample)
    answers = Answers.from_predictions(pred.xy, pred.yaw, pred.conf, xy_true, yaw_true, present)
    if est.yaw_free and est.centre_offset_o is not None and pred.centre is not None:
        # a body of revolution's answer is its axis: trusted and judged on it alone
        from posevox.training.position import axis_labels

        axis = axis_labels(xy_true, yaw_true, est.centre_offset_o)
        answers = Answers.from_predictions(pred.centre, pred.yaw, pred.conf, axis,
                                           np.where(np.isfinite(pred.yaw), pred.yaw, 0.0),
                                           present)
    cal = calibration(answers.confidence, answers.right, est.threshold)
    absent = _absent(pred.conf[~present], est.threshold)
    # the Table I metrics are of scenes with the object
    idx, xy_true, yaw_true, pred = idx[present], xy_true[present], yaw_true[present], \
        pred.subset(present)
    result: dict[str, Any] = {
        **_scores(xy_true, yaw_true, pred, refine),
        **_centre_scores(est.centre_offset_o, xy_true, yaw_true, pred),
        "calibration": cal,
        "threshold": cal["threshold"],
        "ece": cal["ece"],
        "share_right_above_threshold": cal["share_right_above"],
        "share_declined": cal["share_declined"],
        "n_negatives": int((~present).sum()),
        "negatives": absent,
        "object": ds.info.object,
        "split": split,
        "dataset": str(data.resolve()),
        "run": str(run.resolve()),
        "preset": est.config.preset,
        "backend": est.backend,
        "inference": cfg.to_json(),
    }
    out = Path(out_dir) if out_dir is not None else run
    stem = f"eval_{data.name}_{split}" + ("_refine" if refine else "")
    _write(out, stem, result, idx, xy_true, yaw_true, pred, f"{ds.info.object} {split}")
    return result


@dataclass
class _Predicted:
    """The run's answers on samples of a split: x, y (n, 2) metres and yaw (n,) degrees (no
    answer: the workspace centre and yaw 0, with confidence 0), the confidence, the time of
    each prediction and of its refinement (ms), whether the refined pose was kept."""

    xy: NDArray[np.float64]
    yaw: NDArray[np.float64]
    conf: NDArray[np.float64]
    ms: NDArray[np.float64]
    ms_refine: NDArray[np.float64]
    refined: NDArray[np.bool_]
    n_none: int
    centre: NDArray[np.float64] | None = None  # (n, 2) Prediction.centre_xy_m, NaN: none

    def subset(self, keep: NDArray[np.bool_]) -> _Predicted:
        return _Predicted(self.xy[keep], self.yaw[keep], self.conf[keep], self.ms[keep],
                          self.ms_refine[keep], self.refined[keep], self.n_none,
                          None if self.centre is None else self.centre[keep])


def _split_samples(est: Any, data: Path, split: str, force: bool
                   ) -> tuple[Any, NDArray[np.int64], NDArray[np.bool_]]:
    """The dataset, the split's sample indices and which of them hold the object.

    Raises:
        RunError: the workspace or (without ``force``) the object differs from the run's.
        DatasetError: the split is empty or holds no sample with the object.
    """
    from posevox.data import Dataset

    ds = Dataset.open(data)
    est.check_workspace(ds.info.workspace, str(data / "dataset.json"))
    if not force:
        est.run.check_object(ds.info.object, str(data / "dataset.json"))
    idx = np.asarray(ds.split_indices(split, seed=0), np.int64)
    if len(idx) == 0:
        raise DatasetError(f"{data}: split {split!r} has no samples")
    present = np.array([ds.samples[i].present for i in idx], bool)
    if not present.any():
        raise DatasetError(f"{data}: split {split!r} has no sample with the object")
    return ds, idx, present


def _predict_split(est: Any, ds: Any, idx: NDArray[np.int64], split: str, progress: bool,
                   on_sample: Callable[..., None] | None) -> _Predicted:
    """Predict every sample ``idx`` of ``ds``, timing each :meth:`Estimator.predict` alone."""
    n = len(idx)
    T = ds.info.T_c2b
    xy_pred, yaw_pred, conf = np.zeros((n, 2)), np.zeros(n), np.zeros(n)
    ms, ms_refine, refined = np.zeros(n), np.zeros(n), np.zeros(n, bool)
    centre_pred = np.full((n, 2), np.nan)
    none = 0
    ws = est.workspace
    centre = np.array([(ws.min_m[0] + ws.max_m[0]) / 2, (ws.min_m[1] + ws.max_m[1]) / 2])
    est.predict(ds.load_cloud(int(idx[0])).points, T)  # warm-up (first-call allocations, numba)
    for j, i in enumerate(tqdm(idx, desc=f"evaluating {split}", leave=False, disable=not progress)):
        pts = ds.load_cloud(int(i)).points
        t0 = time.perf_counter()
        p = est.predict(pts, T)
        ms[j] = (time.perf_counter() - t0) * 1e3
        if on_sample is not None:
            on_sample(int(i), pts, T, p, ds.samples[i])
        if np.isnan(p.x_m):
            none += 1
            xy_pred[j], yaw_pred[j] = centre, 0.0
        else:
            xy_pred[j], yaw_pred[j] = (p.x_m, p.y_m), p.yaw_deg
        conf[j] = p.confidence
        if (c := p.centre_xy_m) is not None:
            centre_pred[j] = c
        refined[j] = p.refined
        ms_refine[j] = p.ms.get("refine", 0.0)
    return _Predicted(xy_pred, yaw_pred, conf, ms, ms_refine, refined, none, centre_pred)


def _centre_scores(offset_o: tuple[float, float] | None, xy_true: NDArray[np.float64],
                   yaw_true: NDArray[np.float64], p: _Predicted) -> dict[str, Any]:
    """Where the body stands (``Prediction.centre_xy_m``) against the label's body centre (its
    origin plus the run's centre offset turned by its yaw): the position a yaw nobody sees
    (a can, a front-back flip) leaves in place; {} for a run without a centre."""
    if offset_o is None or p.centre is None:
        return {}
    from posevox.training.position import axis_labels

    truth = axis_labels(xy_true, yaw_true, offset_o)
    e = 100.0 * np.hypot(*(p.centre - truth).T)
    e = np.where(np.isfinite(e), e, np.inf)  # no answer: counted as a miss
    return {"centre_offset_o_m": [round(float(v), 6) for v in offset_o],
            "e_centre_median_cm": float(np.median(e)),
            "e_centre_mean_cm": float(np.mean(e[np.isfinite(e)])) if np.isfinite(e).any()
            else None,
            "centre_within_1cm": float((e <= 1.0).mean())}


def _absent(c_neg: NDArray[np.float64], threshold: float) -> dict[str, float] | None:
    """Scenes without the object: how often their confidence stays below the threshold."""
    if not len(c_neg):
        return None
    return {
        "below_threshold": float((c_neg < threshold).mean()),
        "confidence_max": float(c_neg.max()),
        "confidence_p99": float(np.percentile(c_neg, 99)),
        "confidence_mean": float(c_neg.mean()),
    }


def _scores(xy_true: NDArray[np.float64], yaw_true: NDArray[np.float64], p: _Predicted,
            refine: bool) -> dict[str, Any]:
    """The Table I metrics, the times and what the confidence says about right, wrong and
    flipped answers, on the scenes with the object."""
    eyaw = np.abs(angle_diff_deg(p.yaw, yaw_true))
    exy = np.hypot(*(np.abs(p.xy - xy_true).T * 100.0))
    ok = (exy <= 1.0) & (eyaw <= 5.0)
    flip = eyaw > 90.0
    conf = p.conf
    return {
        **metrics(xy_true, yaw_true, p.xy, p.yaw),
        "ms_per_sample": float(p.ms.mean()),
        "ms_per_sample_median": float(np.median(p.ms)),
        "n_no_prediction": p.n_none,
        "refine": refine,
        "refined_share": float(p.refined.mean()),
        "ms_refine": float(p.ms_refine.mean()),
        "mean_confidence": float(conf.mean()),
        "mean_confidence_within": float(conf[ok].mean()) if ok.any() else None,
        "mean_confidence_outside": float(conf[~ok].mean()) if (~ok).any() else None,
        # front/back flips (yaw error > 90 degrees): does the confidence flag them?
        "flip_share": float(flip.mean()),
        "mean_confidence_flipped": float(conf[flip].mean()) if flip.any() else None,
        "mean_confidence_not_flipped": float(conf[~flip].mean()) if (~flip).any() else None,
    }


def _write(out: Path, stem: str, result: dict[str, Any], idx: NDArray[np.int64],
           xy_true: NDArray[np.float64], yaw_true: NDArray[np.float64], p: _Predicted,
           title: str) -> None:
    """Add the per-sample errors and the file names to ``result``; write ``STEM.json``, the
    error histograms ``STEM.png`` and the reliability diagram ``STEM_reliability.png``."""
    m, cal = result, result["calibration"]
    eyaw = np.abs(angle_diff_deg(p.yaw, yaw_true))
    ex = np.abs(p.xy[:, 0] - xy_true[:, 0]) * 100
    ey = np.abs(p.xy[:, 1] - xy_true[:, 1]) * 100
    dsec = sector_distance(yaw_to_sector(yaw_true), yaw_to_sector(p.yaw))
    result["per_sample"] = {
        "index": idx.tolist(),
        "e_x_cm": ex.round(4).tolist(),
        "e_y_cm": ey.round(4).tolist(),
        "yaw_err_deg": eyaw.round(3).tolist(),
        "confidence": p.conf.round(4).tolist(),
        "refined": p.refined.tolist(),
    }
    result["files"] = {
        "json": str(out / f"{stem}.json"),
        "png": str(out / f"{stem}.png"),
        "reliability_png": str(out / f"{stem}_reliability.png"),
    }
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out / f"{stem}.json", result)
    _plot(
        out / f"{stem}.png",
        ex,
        ey,
        dsec,
        eyaw,
        f"{title}: e_x {m['e_x_cm']:.3f} cm, e_y {m['e_y_cm']:.3f} cm, "
        f"e_psi {m['e_psi_deg']:.2f} deg, yaw {m['yaw_err_deg']:.2f} deg",
    )
    plot_reliability(out / f"{stem}_reliability.png", cal,
                     f"{title}: is the confidence the chance of being right?")
