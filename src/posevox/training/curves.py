"""What a training leaves to look at: ``log.csv`` (every epoch of both stages) and
``curves.png`` (per stage the train loss and the validation figure over the epochs)."""

from __future__ import annotations

import csv
import io
from pathlib import Path
from typing import Any

from posevox._io import atomic_write_text

__all__ = ["curves_figure", "plot_curves", "write_log"]


def write_log(run_dir: Path, rows: list[dict[str, Any]]) -> None:
    """``RUN/log.csv``: one row per epoch of either stage, every key any row has."""
    keys: list[str] = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=keys)
    w.writeheader()
    w.writerows(rows)
    atomic_write_text(run_dir / "log.csv", buf.getvalue())


def plot_curves(run_dir: Path, rows: list[dict[str, Any]]) -> None:
    """``RUN/curves.png`` (:func:`curves_figure`)."""
    import matplotlib.pyplot as plt

    fig = curves_figure(rows)
    fig.savefig(run_dir / "curves.png", dpi=90)
    plt.close(fig)


def curves_figure(rows: list[dict[str, Any]]) -> Any:
    """The figure of ``curves.png``: per stage the train loss and the validation figure over
    the epochs (whole epochs on the x axis, even for a run of one epoch)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter, LogLocator, MaxNLocator

    plain = FuncFormatter(lambda v, _: f"{v:g}")  # 0.3, not 3 x 10^-1
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    for ax, stage, metric, label in (
        (axes[0], 1, "val_e_xy_cm", "validation mean |error| x, y (cm)"),
        (axes[1], 2, "val_score", "validation score (e_xy/0.5 cm + e_yaw/2.5 deg)"),
    ):
        r = [row for row in rows if row["stage"] == stage]
        if not r:
            continue
        ep = [row["epoch"] for row in r]
        # the loss and the validation figure have their own units: one axis each
        ax.plot(ep, [row["train_loss"] for row in r], color="C0", marker=".")
        ax.set_ylabel("train loss", color="C0")
        ax.tick_params(axis="y", colors="C0", which="both", labelsize=7)
        ax.set_xlabel("epoch")
        # min_n_ticks=1: one or two epochs give integer ticks too (the default falls back to
        # 0.945, 0.960, ... where fewer than two integers are in view)
        ax.xaxis.set_major_locator(MaxNLocator(integer=True, min_n_ticks=1))
        ax.set_title(f"stage {stage}")
        axes_used = [ax]
        if all(metric in row for row in r):  # a fine-tuning run may have no validation split
            ax2 = ax.twinx()
            ax2.plot(ep, [row[metric] for row in r], color="C1", marker=".")
            ax2.set_ylabel(label, color="C1", fontsize=8)
            ax2.tick_params(axis="y", colors="C1", which="both", labelsize=7)
            axes_used.append(ax2)
        for a in axes_used:
            a.set_yscale("log")
            a.yaxis.set_major_formatter(plain)
            a.yaxis.set_minor_locator(LogLocator(subs=(2.0, 5.0)))
            a.yaxis.set_minor_formatter(plain)
    fig.tight_layout()
    return fig
