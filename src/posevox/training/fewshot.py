"""Learning a new cell from few real labels: dataset weights and fine-tuning a parent run.

Two tools, usable together (``posevox train SIM REAL --weight REAL=1 --finetune SIM_RUN``):

* **Dataset weights** (``weights``): dataset d makes ``w_d / sum(w)`` of every epoch's draws,
  whatever its size, so that ten real labels are not drowned by six hundred simulated ones.
  Within a dataset the draws go through shuffled cycles of all its samples (each sample comes
  round equally often, as in an ordinary epoch), from generators seeded by (seed, stage,
  dataset, cycle): a resumed run draws what an uninterrupted one would.
* **Fine-tuning** (``finetune=RUN``): start from a run trained on the simulation at the user's
  viewpoint and adapt it: the parent's grids, crop box, networks and augmentations are kept (its
  ``config.json``), its weights are the start, and the schedule is :data:`FINETUNE` (a tenth of
  the learning rate, a short cosine schedule, the last epoch kept).

The recipe (what is trained, how long, how the validation of a tiny set is handled) was
measured with ``bench/few_shot.py``; its figures and reasons are in ``docs/few-shot.md``.
What a run was made of goes into ``config.json`` (``fewshot``: the weights in dataset order,
the parent run, the recipe) and ``stats.json`` (``fewshot``: every dataset with its weight and
share of the draws, and the parent's datasets and validation figures).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from torch import nn

from posevox.config import config_to_dict
from posevox.errors import ConfigError, DatasetError, RunError
from posevox.runs import RunFolder, load_weights
from posevox.runs.config import FewShotConfig, TrainConfig
from posevox.training.samples import PointSet

__all__ = [
    "FINETUNE",
    "FINETUNE_EPOCHS",
    "FINETUNE_LR_SCALE",
    "check_splits",
    "empty_point_set",
    "epoch_order",
    "epoch_order_of",
    "few_shot_config",
    "open_parent",
    "parent_record",
    "resolve_weights",
    "set_trainable",
    "start_from_parent",
    "stats_record",
]

FINETUNE = FewShotConfig(trainable="all", stages=(1, 2), epoch_draws=600, keep="last")
"""The fine-tuning recipe (``bench/few_shot.py`` ablations, docs/few-shot.md): every layer,
both stages, epochs of at least 600 draws, the last epoch kept."""

FINETUNE_EPOCHS = (4, 8)
"""Stage 1 and stage 2 epochs of fine-tuning (of at least ``FINETUNE.epoch_draws`` draws)."""

FINETUNE_LR_SCALE = 0.1
"""Fine-tuning's learning rate: this times the parent's (then the parent's cosine decay)."""


def resolve_weights(
    data_dirs: Sequence[Path],
    weights: Mapping[str | Path, float] | Sequence[float] | None,
) -> tuple[float, ...] | None:
    """Each dataset's sampling weight, in the order of ``data_dirs``.

    Args:
        data_dirs: the datasets of the run.
        weights: a mapping from a dataset folder (as given or any path to the same folder) to
            its weight, the datasets not named weighing 1; or one weight per dataset; or None.

    Raises:
        ConfigError: a named folder is not one of the datasets, a weight is negative or not a
            number, or the count does not match.
    """
    if weights is None:
        return None
    dirs = [Path(d).resolve() for d in data_dirs]
    if isinstance(weights, Mapping):
        out = [1.0] * len(dirs)
        for k, w in weights.items():
            p = Path(k).resolve()
            if p not in dirs:
                raise ConfigError(
                    f"--weight {k}: not one of the datasets trained on "
                    f"({', '.join(str(d) for d in data_dirs)})"
                )
            out[dirs.index(p)] = _weight(w, str(k))
    else:
        if len(weights) != len(dirs):
            raise ConfigError(f"weights: {len(weights)} given for {len(dirs)} datasets")
        out = [_weight(w, str(d)) for w, d in zip(weights, data_dirs)]
    if sum(out) <= 0:
        raise ConfigError("weights: at least one dataset needs a positive weight")
    return tuple(out)


def _weight(w: Any, where: str) -> float:
    try:
        v = float(w)
    except (TypeError, ValueError) as err:
        raise ConfigError(f"--weight {where}: {w!r} is not a number") from err
    if not (math.isfinite(v) and v >= 0):
        raise ConfigError(f"--weight {where}: {w!r} must be a finite number >= 0")
    return v


def open_parent(cfg: TrainConfig) -> RunFolder | None:
    """The parent run of a fine-tuning config (None for a run trained from scratch).

    Raises:
        RunError: the parent is not a finished run (named), or its grids, crop box or networks
            differ from ``cfg``'s (the weights would not fit).
        ConfigError: a recipe that only fine-tuning can follow, without a parent.
    """
    fs = cfg.fewshot
    if fs is None:
        return None
    if fs.parent_run is None:
        if fs.trainable != "all" or set(fs.stages) != {1, 2} or fs.keep != "best":
            raise ConfigError(
                "fewshot: trainable, stages and keep='last' need a parent run to start from "
                "(--finetune RUN)"
            )
        return None
    parent = RunFolder.open(fs.parent_run)
    pc = parent.config
    same = (
        pc.voxel == cfg.voxel
        and pc.workspace == cfg.workspace
        and (pc.stage1.net, pc.stage1.width) == (cfg.stage1.net, cfg.stage1.width)
        and (pc.stage2.net, pc.stage2.width) == (cfg.stage2.net, cfg.stage2.width)
    )
    if not same:
        raise RunError(
            f"{parent.root / 'config.json'}: the parent run's grids, crop box or networks differ "
            "from this run's config: fine-tuning keeps the parent's"
        )
    return parent


def few_shot_config(
    base: TrainConfig | None,
    data_dirs: Sequence[Path],
    *,
    preset: str,
    seed: int,
    epochs: int | None,
    weights: Mapping[str | Path, float] | Sequence[float] | None,
    finetune: str | Path | None,
) -> TrainConfig:
    """The resolved config of a few-shot run.

    Args:
        base: a full config given by the caller (kept as it is but for ``fewshot``), or None:
            the preset's (from scratch) or, with ``finetune``, the parent's config with the
            :data:`FINETUNE` schedule (``epochs`` overrides both stages' epochs).
        data_dirs: the datasets, in order (``weights`` are matched to them).
        preset, seed, epochs: as :func:`posevox.training.train` takes them.
        weights: see :func:`resolve_weights`.
        finetune: the parent run folder, or None.

    Raises:
        ConfigError: bad weights; RunError: an unreadable parent run.
    """
    from posevox.training.config import preset_config

    w = resolve_weights(data_dirs, weights)
    if finetune is not None:
        parent = RunFolder.open(finetune)
        if base is None:
            pc = parent.config
            e1, e2 = (epochs, epochs) if epochs is not None else FINETUNE_EPOCHS
            base = replace(
                pc,
                seed=seed,
                stage1=replace(pc.stage1, epochs=e1, lr=pc.stage1.lr * FINETUNE_LR_SCALE),
                stage2=replace(pc.stage2, epochs=e2, lr=pc.stage2.lr * FINETUNE_LR_SCALE),
            )
        fs = base.fewshot or FINETUNE
        fs = replace(fs, weights=w, parent_run=str(parent.root))
    else:
        if base is None:
            base = preset_config(preset, seed=seed, epochs=epochs)
        fs = replace(base.fewshot or FewShotConfig(), weights=w)
    return replace(base, fewshot=fs)


def epoch_order(
    sizes: Sequence[int],
    weights: Sequence[float] | None,
    n_draws: int,
    *,
    seed: int,
    stage: int,
    epoch: int,
) -> NDArray[np.int64]:
    """One epoch's sample order over datasets concatenated in order (indices into the concat).

    Dataset d gets ``n_draws * w_d / sum(w)`` draws (largest remainders; ``weights`` None: in
    proportion to the sizes), taken from shuffled cycles of its samples: draw j of epoch e is
    position ``e * n_d_draws + j`` of dataset d's endless sequence of permutations, permutation
    c drawn from ``default_rng([seed, stage, d, c])``. The epoch is then shuffled with
    ``default_rng([seed, stage, epoch])``. Deterministic: a resumed run draws the same.
    """
    n = np.asarray(sizes, np.int64)
    w = n.astype(np.float64) if weights is None else np.asarray(weights, np.float64)
    w = np.where(n > 0, w, 0.0)
    if len(n) == 0 or w.sum() <= 0 or n_draws < 1:
        raise DatasetError("epoch_order: no dataset with samples and a positive weight")
    share = w / w.sum() * n_draws
    counts = np.floor(share).astype(np.int64)
    rest = n_draws - int(counts.sum())
    counts[np.argsort(-(share - counts), kind="stable")[:rest]] += 1
    starts = np.concatenate([[0], np.cumsum(n)[:-1]])
    parts = []
    for d, (nd, cd) in enumerate(zip(n, counts)):
        if cd == 0:
            continue
        pos = epoch * cd + np.arange(cd)
        cycles = pos // nd
        idx = np.empty(cd, np.int64)
        for c in np.unique(cycles):
            perm = np.random.default_rng([seed, stage, d, int(c)]).permutation(int(nd))
            sel = cycles == c
            idx[sel] = perm[pos[sel] % nd]
        parts.append(starts[d] + idx)
    order = np.concatenate(parts)
    return np.random.default_rng([seed, stage, epoch]).permutation(order).astype(np.int64)


def set_trainable(net: nn.Module, trainable: str) -> int:
    """Freeze what ``trainable`` leaves out ("all", "norm_head", "head"); returns the number of
    trainable parameters. The output layer is the net's ``head`` module; BatchNorm layers keep
    following the batches' statistics in training mode whatever is frozen."""
    norm_types = (nn.BatchNorm1d, nn.BatchNorm2d, nn.BatchNorm3d)
    head = getattr(net, "head", None)
    if not isinstance(head, nn.Module):
        raise ConfigError(f"{type(net).__name__}: no head module to fine-tune")
    head_ids = {id(p) for p in head.parameters()}
    norm_ids = {id(p) for m in net.modules() if isinstance(m, norm_types) for p in m.parameters()}
    for p in net.parameters():
        if trainable == "all":
            p.requires_grad_(True)
        elif trainable == "norm_head":
            p.requires_grad_(id(p) in head_ids or id(p) in norm_ids)
        elif trainable == "head":
            p.requires_grad_(id(p) in head_ids)
        else:
            raise ConfigError(f"trainable must be 'all', 'norm_head' or 'head', got {trainable!r}")
    return sum(p.numel() for p in net.parameters() if p.requires_grad)


def start_from_parent(
    net1: nn.Module, net2: nn.Module, parent: RunFolder, fs: FewShotConfig
) -> dict[str, int]:
    """Load the parent's weights into both nets and freeze what ``fs.trainable`` leaves out;
    returns each stage's trainable parameter count (0 for a stage not trained)."""
    load_weights(parent.root / "stage1.safetensors", net1)
    load_weights(parent.root / "stage2.safetensors", net2)
    out = {}
    for k, net in ((1, net1), (2, net2)):
        out[f"stage{k}"] = set_trainable(net, fs.trainable) if k in fs.stages else 0
    return out


def parent_record(parent: RunFolder) -> dict[str, Any]:
    """What stats.json keeps of the parent run: its folder, config key facts, datasets and
    validation figures (so that a fine-tuned run says what it came from)."""
    st = parent.stats
    return {
        "root": str(Path(parent.root).resolve()),
        "object": parent.object,
        "preset": parent.config.preset,
        "seed": parent.config.seed,
        "datasets": st.get("datasets"),
        "fewshot": config_to_dict(parent.config.fewshot) if parent.config.fewshot else None,
        "stage2_val": st.get("stage2"),
        "confidence_threshold": st.get("confidence_threshold"),
    }


def epoch_order_of(
    cfg: TrainConfig, sizes: Sequence[int]
) -> Callable[[int], Callable[[int], NDArray[np.int64]] | None]:
    """``order_of(stage)``: the epoch-order function of a stage for
    :func:`posevox.training.loop.train_stage` (None: the ordinary shuffle of every sample
    once), from ``cfg.fewshot``'s weights and ``epoch_draws`` and the datasets' train sizes in
    order."""
    fs = cfg.fewshot
    n_total = int(sum(sizes))

    def order_of(stage: int) -> Callable[[int], NDArray[np.int64]] | None:
        if fs is None or (fs.weights is None and fs.epoch_draws <= n_total):
            return None
        n_draws = max(fs.epoch_draws, n_total)
        return lambda epoch: epoch_order(
            sizes, fs.weights, n_draws, seed=cfg.seed, stage=stage, epoch=epoch
        )

    return order_of


def empty_point_set() -> PointSet:
    """A :class:`~posevox.training.samples.PointSet` of no sample (no validation split)."""
    return PointSet(
        np.zeros(0, np.int64),
        np.zeros((0, 6), np.float32),
        np.zeros(1, np.int64),
        np.zeros((0, 2)),
        np.zeros(0),
    )


def stats_record(
    fs: FewShotConfig,
    per_set: Sequence[dict[str, Any]],
    parent: RunFolder | None,
    n_trainable: dict[str, int] | None,
) -> dict[str, Any]:
    """stats.json's ``fewshot``: every dataset with its weight and share of the draws, the
    recipe, the parent run (:func:`parent_record`) and the trainable parameter counts."""
    n = np.array([d["n_train"] for d in per_set], np.float64)
    w = n if fs.weights is None else np.asarray(fs.weights, np.float64)
    share = w / w.sum()
    return {
        "datasets": [
            {
                "root": d["root"],
                "n_train": d["n_train"],
                "n_val": d["n_val"],
                "weight": None if fs.weights is None else fs.weights[k],
                "share_of_draws": round(float(share[k]), 6),
            }
            for k, d in enumerate(per_set)
        ],
        "recipe": config_to_dict(fs),
        "parent": None if parent is None else parent_record(parent),
        "trainable_parameters": n_trainable,
    }


def check_splits(
    roots: Sequence[Path],
    splits: Sequence[tuple[NDArray[np.int64], NDArray[np.int64]]],
    *,
    fine_tuning: bool,
) -> None:
    """The split rule of a few-shot run: a dataset may have no val split (ten real labels are
    all trained on) where another has one; a fine-tuning run, which keeps its last epoch, needs
    none at all. Two train samples in all (BatchNorm).

    Raises:
        DatasetError: naming the datasets.
    """
    n_train = sum(len(t) for t, _ in splits)
    n_val = sum(len(v) for _, v in splits)
    names = ", ".join(str(r) for r in roots)
    if n_train < 2:
        raise DatasetError(f"{names}: need >= 2 train samples in all, got {n_train}")
    if n_val < 1 and not fine_tuning:
        raise DatasetError(
            f"{names}: no val sample in any dataset (a run from scratch selects its epochs on "
            "validation; --finetune RUN keeps its last epoch and needs none)"
        )
