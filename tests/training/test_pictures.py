"""The training curves and the evaluation histograms: whole epochs and whole samples on their
axes, whatever the run's length or the split's size."""

from __future__ import annotations

from typing import Any

import matplotlib.pyplot as plt
import numpy as np
import pytest

from posevox.training.curves import curves_figure
from posevox.training.evaluate import _errors_figure


def _ticks_in_view(axis: Any, lim: tuple[float, float]) -> np.ndarray:
    t = np.asarray(axis.get_ticklocs(), float)
    return t[(t >= min(lim) - 1e-9) & (t <= max(lim) + 1e-9)]


@pytest.mark.parametrize("epochs", [1, 2, 3, 25])
def test_curves_have_whole_epochs_and_one_unit_per_axis(epochs: int) -> None:
    rows = [{"stage": st, "epoch": e, "train_loss": 8.0 / e,
             "val_e_xy_cm": 30.0 / e, "val_score": 90.0 / e}
            for st in (1, 2) for e in range(1, epochs + 1)]
    fig = curves_figure(rows)
    try:
        fig.canvas.draw()
        mains = [ax for ax in fig.axes if ax.get_xlabel() == "epoch"]
        assert len(mains) == 2
        for ax in mains:
            ticks = _ticks_in_view(ax.xaxis, ax.get_xlim())
            assert len(ticks) >= 1 and np.allclose(ticks, np.round(ticks)), ticks
        # loss and the validation figure each on an axis of its own, labelled
        labels = sorted(ax.get_ylabel() for ax in fig.axes)
        assert labels.count("train loss") == 2 and len(set(labels)) == 3
    finally:
        plt.close(fig)


@pytest.mark.parametrize("n", [1, 2, 7, 200])
def test_error_histograms_count_whole_samples(n: int) -> None:
    rng = np.random.default_rng(n)
    ex, ey = rng.uniform(0, 2, n), rng.uniform(0, 2, n)
    ds = rng.integers(0, 3, n)
    eyaw = rng.uniform(0, 10, n)
    fig = _errors_figure(ex, ey, ds, eyaw, "t")
    try:
        fig.canvas.draw()
        for ax in fig.axes:
            ticks = _ticks_in_view(ax.yaxis, ax.get_ylim())
            assert len(ticks) >= 1 and np.allclose(ticks, np.round(ticks)), (ax.get_xlabel(), ticks)
        sectors = next(ax for ax in fig.axes if ax.get_xlabel().startswith("sector"))
        ticks = _ticks_in_view(sectors.xaxis, sectors.get_xlim())
        assert np.allclose(ticks, np.round(ticks)), ticks
    finally:
        plt.close(fig)
