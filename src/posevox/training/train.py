"""Training of both stages: ``train(data_dirs, run_dir, preset="fast")``.

Stage 1 learns x, y on the workspace grid. Stage 2 then learns yaw (and, in the fast preset, the
residual x, y) on crops centred on the true position plus Gaussian jitter as large as stage 1's
real validation errors (x ``augment.jitter_scale``), so that training crops look like run-time
crops. Validation runs every epoch; for stage 2 it runs the real chain (crops at stage 1's
validation predictions). The best epoch's weights are kept. Several datasets (e.g. of other
camera placements) train one run: each goes to the base frame with its own ``T_c2b``, and their
train and val splits are concatenated.

Files in RUN: ``config.json`` (the resolved :class:`TrainConfig`), ``stage1.safetensors``,
``stage2.safetensors``, ``stats.json``, ``log.csv``, ``curves.png``, ``checkpoint/`` (one file per
stage, rewritten atomically after every epoch: model, best weights, Adam state, RNG state, log),
``cache/`` (base-frame points of the samples; rebuilt at will).

Determinism: every random draw of epoch e of stage s comes from ``default_rng([seed, s, e])``
and torch's seeded generator, so a resumed run draws what an uninterrupted run would have drawn.

``train`` reads as its recipe, each step a function of its own: the config
(:func:`resolve_config`), the splits (:func:`split_datasets`), the samples in the base frame
(:func:`read_training_data`), the run folder, the networks, stage 1 (:func:`train_stage1`: x,
y, then the jitter stage 2 trains with), stage 2 (:func:`train_stage2`), the refining passes
(:func:`choose_refine_passes`) and the run's files, threshold and verdict
(:func:`finish_run`). The epoch loop is :mod:`posevox.training.loop`, the batches
:mod:`posevox.training.batches`, the validation :mod:`posevox.training.validate`.

Several GPUs: under ``torchrun`` (RANK and WORLD_SIZE set) each process trains on its shard of
every epoch (DistributedSampler) inside DistributedDataParallel; all ranks validate on the whole
validation set (cheap, and keeps their decisions identical); only rank 0 writes files.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from posevox._io import FolderLock, atomic_write_json
from posevox.config import config_to_dict, save_config
from posevox.errors import ConfigError, DatasetError, RunError
from posevox.nets import RotationNet, TranslationNet
from posevox.progress import tqdm
from posevox.runs import RUN_FILES, build_nets, save_weights, set_aside_run
from posevox.runs.config import TrainConfig
from posevox.runtime.pipeline import crop_batch
from posevox.training import fewshot
from posevox.training.batches import rows_of, stage1_batch, stage2_batch
from posevox.training.config import preset_config
from posevox.training.curves import plot_curves, write_log
from posevox.training.loop import Dist, LoopContext, train_stage
from posevox.training.position import resolve_position, to_axis
from posevox.training.reference import try_reference, write_run_reference
from posevox.training.samples import (
    PointSet,
    auto_crop_box,
    concat_point_sets,
    load_point_set,
    object_radius,
)
from posevox.training.validate import negatives_set, val_stage1, val_stage2, validate1
from posevox.training.verdict import judge_trained
from posevox.workspace import Workspace

__all__ = [
    "RUN_FILES",
    "TrainingData",
    "build_nets",
    "choose_refine_passes",
    "finish_run",
    "read_training_data",
    "resolve_config",
    "split_datasets",
    "train",
    "train_stage1",
    "train_stage2",
]

Splits = list[tuple[NDArray[np.int64], NDArray[np.int64]]]
"""Per dataset, its train and val sample indices."""


def train(
    data_dirs: str | Path | Sequence[str | Path],
    run_dir: str | Path,
    preset: str = "fast",
    epochs: int | None = None,
    seed: int = 0,
    resume: bool = False,
    *,
    restart: bool = False,
    config: TrainConfig | None = None,
    progress: bool = True,
    weights: Mapping[str | Path, float] | Sequence[float] | None = None,
    finetune: str | Path | None = None,
) -> Path:
    """Train both stages on one or several posevox-dataset/1 folders; returns ``run_dir``.

    Args:
        data_dirs: a dataset folder, or several (e.g. of other camera placements): each keeps
            its own ``T_c2b`` (its points go to the base frame before anything else), their
            workspaces must agree, and the train and val splits are taken per dataset and
            concatenated in the order given.
        run_dir: the output folder (created).
        preset: "fast" (CPU, the default) or "paper".
        epochs: overrides both stages' epochs.
        seed: seed of every random draw.
        resume: continue a killed run in ``run_dir`` from its last finished epoch.
        restart: start again in a ``run_dir`` that holds a run (finished, killed or damaged):
            its files are moved into ``run_dir/restarted-<time>/`` first, never deleted.
        config: a full :class:`TrainConfig` instead of ``preset`` / ``epochs`` / ``seed``.
        progress: show progress bars and per-epoch lines.
        weights: each dataset's sampling weight (``{folder: w}``, the others weighing 1, or one
            per dataset): dataset d makes ``w_d / sum(w)`` of every epoch's draws
            (:mod:`posevox.training.fewshot`).
        finetune: a finished run to start from (e.g. trained on the simulation at the user's
            viewpoint): its grids, crop box and networks are kept, its weights are the start,
            and the schedule is :data:`posevox.training.fewshot.FINETUNE` (``epochs``
            overrides it). Its datasets may have no validation split (the last epoch is kept).

    Raises:
        DatasetError: a dataset is unreadable or has no train / val samples, or the datasets'
            workspaces differ (the message names both).
        RunError: ``run_dir`` holds another run (without ``resume`` or ``restart``) or a
            different config.
        LockError: another process is writing ``run_dir`` (named in the message).
    """
    run_dir = Path(run_dir)
    if resume and restart:
        raise ConfigError("train: resume and restart exclude each other")
    sets = _open_datasets(data_dirs)
    cfg = resolve_config(sets, config, preset=preset, seed=seed, epochs=epochs, weights=weights,
                         finetune=finetune)
    parent = fewshot.open_parent(cfg)
    splits = split_datasets(sets, cfg, parent)
    torch.set_num_threads(cfg.num_threads)
    torch.use_deterministic_algorithms(True, warn_only=True)
    dist = Dist()
    run_dir.mkdir(parents=True, exist_ok=True)
    lock = None
    try:
        # one writer per run folder (only rank 0 writes)
        lock = FolderLock(run_dir, "run") if dist.main else None
        if restart:
            _set_aside(run_dir, dist, progress)
        data = read_training_data(sets, splits, cfg, run_dir / "cache")
        cfg, data, fused, position = find_position(cfg, data, parent)
        if cfg.voxel.crop_box_m is None:
            box = auto_crop_box(data.train, data.floor_m)
            cfg = replace(cfg, voxel=replace(cfg.voxel, crop_box_m=box))
        _start_run_folder(run_dir, cfg, resume, dist)
        net1, net2, n_trainable = _initial_nets(cfg, parent, dist)
        stats = _dataset_stats(sets, splits, data, cfg, parent, n_trainable)
        stats["position"] = position
        keep_last = cfg.fewshot is not None and cfg.fewshot.keep == "last"
        ctx = LoopContext(cfg, run_dir, dist, [], resume, progress, keep_last)
        stats["stage1"], xy1_val, jitter = train_stage1(ctx, net1, data, parent)
        res2 = train_stage2(ctx, net1, net2, data, xy1_val, jitter)
        cfg = choose_refine_passes(ctx, net1, net2, data, xy1_val, stats)
        finish_run(replace(ctx, cfg=cfg), net1, net2, data, xy1_val, res2, stats, sets, splits,
                   parent, fused)
    finally:
        if lock is not None:
            lock.release()
        dist.close()
    return run_dir


# ----------------------------------------------------------------------------- the recipe


def resolve_config(
    sets: Sequence[Any],
    config: TrainConfig | None,
    *,
    preset: str = "fast",
    seed: int = 0,
    epochs: int | None = None,
    weights: Mapping[str | Path, float] | Sequence[float] | None = None,
    finetune: str | Path | None = None,
) -> TrainConfig:
    """The run's config: ``config``, else the preset's; with ``weights`` or ``finetune`` the
    few-shot recipe (:func:`posevox.training.fewshot.few_shot_config`); the datasets'
    workspace (a fine-tuning run keeps its parent's, and refuses datasets of another).

    Raises:
        DatasetError: the datasets' workspace differs from the parent run's.
    """
    cfg = config if config is not None else preset_config(preset, seed=seed, epochs=epochs)
    if weights is not None or finetune is not None:
        cfg = fewshot.few_shot_config(
            config,
            [Path(ds.root) for ds in sets],
            preset=preset,
            seed=seed,
            epochs=epochs,
            weights=weights,
            finetune=finetune,
        )
    fs = cfg.fewshot
    ws0 = next((ds.info.workspace for ds in sets if ds.info.workspace is not None), None)
    if ws0 is not None and ws0 != cfg.workspace:
        if fs is not None and fs.parent_run is not None:
            raise DatasetError(
                f"{sets[0].root}: workspace {ws0.to_json()} differs from the parent run's "
                f"{cfg.workspace.to_json()} ({fs.parent_run}): fine-tuning keeps its workspace"
            )
        cfg = replace(cfg, workspace=Workspace(ws0.min_m, ws0.max_m))
    return cfg


def split_datasets(sets: Sequence[Any], cfg: TrainConfig, parent: Any) -> Splits:
    """Each dataset's train and val indices (its split column, else the seeded 60/20/20).

    Raises:
        DatasetError: fewer than 2 train and 1 val samples (a few-shot run: its own rules,
            :func:`posevox.training.fewshot.check_splits`), or a weight per dataset missing.
    """
    fs = cfg.fewshot
    if fs is not None and fs.weights is not None and len(fs.weights) != len(sets):
        raise DatasetError(f"{len(fs.weights)} weights for {len(sets)} datasets")
    splits = []
    for ds in sets:
        tr_idx = np.asarray(ds.split_indices("train", seed=0), np.int64)
        va_idx = np.asarray(ds.split_indices("val", seed=0), np.int64)
        if fs is None and (len(tr_idx) < 2 or len(va_idx) < 1):
            raise DatasetError(
                f"{ds.root}: need >= 2 train and >= 1 val samples, got {len(tr_idx)} and "
                f"{len(va_idx)}"
            )
        if len(tr_idx) < 1:
            raise DatasetError(f"{ds.root}: no train sample")
        splits.append((tr_idx, va_idx))
    if fs is not None:
        fewshot.check_splits([ds.root for ds in sets], splits, fine_tuning=parent is not None)
    return splits


@dataclass
class TrainingData:
    """The samples of a training, in the (levelled) base frame.

    Attributes:
        train: every train sample of every dataset, in order.
        val_all: every validation sample; ``val`` those with the object, ``val_neg`` those
            without it.
        val_absent: the validation scenes without the object that stage 1's null answer is
            checked on (:func:`posevox.training.validate.negatives_set`), or None.
        pos_rows: the train rows with the object (stage 2's); ``rows1``: stage 1's (all, with
            the null answer).
        radius_m: the object's radius about its axis, metres.
        floor_m: the workspace's floor, base frame z, metres.
        n_train_per_set: the train samples of each dataset, in order.
    """

    train: PointSet
    val_all: PointSet
    val: PointSet
    val_neg: PointSet
    val_absent: PointSet | None
    pos_rows: NDArray[np.int64]
    rows1: NDArray[np.int64]
    radius_m: float
    floor_m: float
    n_train_per_set: list[int]


def read_training_data(sets: Sequence[Any], splits: Splits, cfg: TrainConfig,
                       cache: Path | None) -> TrainingData:
    """Read (or take from ``cache``) the base-frame points of every train and val sample.

    Raises:
        DatasetError: fewer than 2 train and 1 val samples hold the object (a few-shot run:
            one train sample).
    """

    def load(ds: Any, idx: NDArray[np.int64], desc: str) -> PointSet:
        return load_point_set(
            ds, idx, cfg.workspace, cache, desc=desc, bench_band_m=cfg.augment.bench_band_m,
            bench_max_points=cfg.augment.bench_max_points, level=cfg.level,
        )

    train_ps = concat_point_sets(
        [load(ds, tr, "reading train samples") for ds, (tr, _) in zip(sets, splits)]
    )
    val_parts = [
        load(ds, va, "reading val samples") for ds, (_, va) in zip(sets, splits) if len(va)
    ]
    val_all = concat_point_sets(val_parts) if val_parts else fewshot.empty_point_set()
    assert val_all.present is not None
    val_ps = val_all.subset(val_all.positives)
    val_neg = val_all.subset(np.flatnonzero(~val_all.present))
    pos_rows = train_ps.positives
    if len(pos_rows) < 1 or (cfg.fewshot is None and (len(pos_rows) < 2 or len(val_ps) < 1)):
        raise DatasetError(
            f"{sets[0].root}: need >= 2 train and >= 1 val samples with the object, got "
            f"{len(pos_rows)} and {len(val_ps)}"
        )
    floor = cfg.workspace.min_m[2]
    radius = cfg.negatives.object_radius_m or object_radius(train_ps, floor)
    # the paper's stage 1 has no answer for a scene without the object: it never sees one
    rows1 = np.arange(len(train_ps), dtype=np.int64) if cfg.negatives.null_logit else pos_rows
    val_absent = (
        negatives_set(val_ps, val_neg, radius)
        if cfg.negatives.null_logit and len(val_ps) + len(val_neg)
        else None
    )
    return TrainingData(train_ps, val_all, val_ps, val_neg, val_absent, pos_rows, rows1,
                        radius, floor, [len(tr) for tr, _ in splits])


def find_position(cfg: TrainConfig, data: TrainingData, parent: Any
                  ) -> tuple[TrainConfig, TrainingData, tuple[Any, dict[str, Any]],
                             dict[str, Any]]:
    """Fuse the object from the training views (labelled at the origin) and resolve what the
    networks learn to find (:mod:`posevox.training.position`): ``cfg`` resolved, the data
    labelled at the axis where it is ``"axis"``, the fused reference and its stats entry, and
    the ``position`` stats entry."""
    views = data.train.subset(data.pos_rows).above(data.floor_m)
    assert views.camera_b is not None
    fused = try_reference(views, views.camera_b)
    cfg, position = resolve_position(cfg, fused[0], parent)
    if cfg.position == "axis":
        assert cfg.axis_o_m is not None
        a = cfg.axis_o_m
        train, val = to_axis(data.train, a), to_axis(data.val, a)
        # the object's radius is about the axis now, and so are the scenes made empty round it
        radius = cfg.negatives.object_radius_m or object_radius(train, data.floor_m)
        data = replace(data, train=train, val_all=to_axis(data.val_all, a), val=val,
                       radius_m=radius, val_absent=None if data.val_absent is None
                       else negatives_set(val, data.val_neg, radius))
    return cfg, data, fused, position


def train_stage1(ctx: LoopContext, net1: TranslationNet, data: TrainingData, parent: Any
                 ) -> tuple[dict[str, Any], NDArray[np.float64], NDArray[np.float64]]:
    """Stage 1 (x, y on the workspace grid), its weights written; a few-shot run that does not
    train it keeps the parent's.

    Returns:
        Its stats (training, validation, the validation RMS error and the jitter), its (n, 2)
        validation answers in metres, and the (2,) x, y jitter sigma in metres stage 2 trains
        with: ``augment.jitter_scale`` times that RMS error, clipped (a parent's where stage 1
        was not trained or gave no finite error).
    """
    cfg, dist, fs = ctx.cfg, ctx.dist, ctx.cfg.fewshot
    res1: dict[str, Any] = {"trained": False, "seconds": 0.0}
    if fs is None or 1 in fs.stages:
        batch1, order1 = rows_of(data.rows1, fewshot.epoch_order_of(cfg, data.n_train_per_set)(1),
                                 len(data.train))
        res1 = train_stage(
            ctx, 1, net1, cfg.stage1,
            lambda idx, rng: stage1_batch(data.train, batch1(idx), cfg, rng, data.radius_m),
            net1.loss,
            lambda: validate1(net1, data.val, data.val_absent, cfg, dist.device),
            "val_e_xy_cm", len(data.rows1), order1,
        )
    if dist.main:
        save_weights(ctx.run_dir / "stage1.safetensors", net1)
    xy1_val = val_stage1(net1, data.val, cfg, dist.device)
    err = xy1_val - data.val.xy_m
    rms = np.sqrt((err**2).mean(axis=0)) if len(err) else np.full(2, np.nan)
    a = cfg.augment
    jitter = np.clip(a.jitter_scale * rms, a.jitter_min_m, a.jitter_max_m)
    if parent is not None and not (np.isfinite(jitter).all() and res1.get("trained", True)):
        jitter = np.asarray(parent.stats["stage1"]["jitter_sigma_m"], np.float64)
    stats = {
        **res1,
        **validate1(net1, data.val, data.val_absent, cfg, dist.device),
        "val_rms_m": rms.tolist(),
        "jitter_sigma_m": jitter.tolist(),
    }
    return stats, xy1_val, jitter


def train_stage2(ctx: LoopContext, net1: TranslationNet, net2: RotationNet, data: TrainingData,
                 xy1_val: NDArray[np.float64], jitter: NDArray[np.float64]) -> dict[str, Any]:
    """Stage 2 (yaw and the residual x, y) on crops about the true position moved by
    ``jitter`` (x, y sigma, metres), validated through the chain at stage 1's answers
    ``xy1_val``; its training record (or ``trained: False``)."""
    cfg, fs = ctx.cfg, ctx.cfg.fewshot
    if fs is not None and 2 not in fs.stages:
        return {"trained": False, "seconds": 0.0}
    batch2, order2 = rows_of(data.pos_rows, fewshot.epoch_order_of(cfg, data.n_train_per_set)(2),
                             len(data.train))
    return train_stage(
        ctx, 2, net2, cfg.stage2,
        lambda idx, rng: stage2_batch(data.train, batch2(idx), cfg, rng, jitter, data.radius_m),
        net2.loss,
        lambda: val_stage2(net1, net2, data.val, xy1_val, cfg, ctx.dist.device),
        "val_score", len(data.pos_rows), order2,
    )


def choose_refine_passes(ctx: LoopContext, net1: TranslationNet, net2: RotationNet,
                         data: TrainingData, xy1_val: NDArray[np.float64],
                         stats: dict[str, Any]) -> TrainConfig:
    """The config with the refining passes of stage 2 chosen on validation: the fewest within
    3 % of the best x, y error (each pass costs a stage-2 forward; 0 = stage 1's position),
    written to ``config.json`` and their errors to ``stats``. Unchanged where stage 2 does not
    refine, or keeps its last epoch (a fine-tuning run keeps its parent's)."""
    cfg = ctx.cfg
    # a refinement that does not help on this object must not be forced on it
    if not net2.refines or ctx.keep_last:
        return cfg
    by_passes = {
        k: val_stage2(net1, net2, data.val, xy1_val, replace(cfg, refine_passes=k),
                      ctx.dist.device)
        for k in (0, 1, 2, 3)
    }
    best_e = min(v["val_e_xy_cm"] for v in by_passes.values())
    best_k = min(k for k, v in by_passes.items() if v["val_e_xy_cm"] <= 1.03 * best_e)
    cfg = replace(cfg, refine_passes=best_k)
    stats["refine_passes_val_e_xy_cm"] = {str(k): v["val_e_xy_cm"] for k, v in by_passes.items()}
    if ctx.dist.main:
        save_config(cfg, ctx.run_dir / "config.json")
    return cfg


def finish_run(
    ctx: LoopContext,
    net1: TranslationNet,
    net2: RotationNet,
    data: TrainingData,
    xy1_val: NDArray[np.float64],
    res2: dict[str, Any],
    stats: dict[str, Any],
    sets: Sequence[Any],
    splits: Splits,
    parent: Any,
    fused: tuple[Any, dict[str, Any]] | None = None,
) -> None:
    """The run's last files (rank 0): the final validation in ``stats``, the reference cloud
    fused from the training views (``fused``: as :func:`find_position` fused it), stage 2's
    weights, the confidence threshold and verdict
    (on validation, through the runtime), ``stats.json``, ``log.csv``, ``curves.png``; and
    the summary lines where ``ctx.progress``."""
    cfg, dist, run_dir = ctx.cfg, ctx.dist, ctx.run_dir
    val2 = val_stage2(net1, net2, data.val, xy1_val, cfg, dist.device)
    assert cfg.voxel.crop_box_m is not None
    pos = data.pos_rows
    _, n_crop = crop_batch(
        [data.train.cloud(int(i)) for i in pos],
        data.train.xy_m[pos],
        cfg.voxel.crop_box_m,
        cfg.workspace.min_m[2],
        cfg.voxel.crop_shape_xyz,
        cfg.voxel.count_mode,
    )
    stats["stage2"] = {**res2, **val2}
    stats["median_crop_points"] = float(np.median(n_crop))
    stats["train_seconds"] = round(stats["stage1"]["seconds"] + res2["seconds"], 2)
    stats["device"] = str(dist.device)
    stats["world_size"] = dist.world
    if parent is not None and len(data.val) == 0 and "confidence_threshold" in parent.stats:
        # no validation split to choose a threshold on: the parent's
        stats["confidence_threshold"] = parent.stats["confidence_threshold"]
    if not dist.main:
        return
    # the object fused from the training views, for the runtime's ICP refinement (the scenes
    # with the object, their points above the floor, each view's camera in the levelled base
    # frame)
    views = data.train.subset(pos).above(data.floor_m)
    assert views.camera_b is not None
    stats["reference"] = write_run_reference(run_dir, views, views.camera_b, fused)
    save_weights(run_dir / "stage2.safetensors", net2)
    # the run's confidence threshold and verdict, on validation through the runtime
    stats.update(judge_trained(run_dir, cfg, stats, net1, net2, sets, splits))
    atomic_write_json(run_dir / "stats.json", stats)
    write_log(run_dir, ctx.rows)
    plot_curves(run_dir, ctx.rows)
    if ctx.progress:
        tqdm.write(
            f"trained in {stats['train_seconds']:.0f} s: stage 1 val |e| "
            f"{stats['stage1']['val_e_xy_cm']:.3f} cm, final val |e_xy| "
            f"{val2['val_e_xy_cm']:.3f} cm, yaw {val2['val_yaw_err_deg']:.2f} deg, "
            f"within 1 cm & 5 deg {100 * val2['val_within']:.1f}%"
        )
        tqdm.write(f"verdict: {stats['verdict']['text']}")
        tqdm.write(stats["verdict"]["threshold"])


# ---------------------------------------------------------------------------- its helpers


def _set_aside(run_dir: Path, dist: Dist, progress: bool) -> None:
    """``--restart``: the run's earlier files into ``RUN/restarted-<time>/`` (rank 0)."""
    if dist.main:
        aside = set_aside_run(run_dir)
        if aside is not None and progress:
            tqdm.write(f"{run_dir}: restarting; the earlier files are kept in {aside}")
    dist.barrier()


def _start_run_folder(run_dir: Path, cfg: TrainConfig, resume: bool, dist: Dist) -> None:
    """Check that ``run_dir`` may take this run, then write its ``config.json``."""
    _check_run_dir(run_dir, config_to_dict(cfg), resume)
    dist.barrier()  # every rank has checked the folder before rank 0 writes into it
    # a resumed run keeps its config.json (equal but for refine_passes, chosen at the end):
    # a --resume that fails must not change a finished run
    if dist.main and not (resume and (run_dir / "config.json").exists()):
        save_config(cfg, run_dir / "config.json")


def _initial_nets(cfg: TrainConfig, parent: Any, dist: Dist
                  ) -> tuple[TranslationNet, RotationNet, dict[str, int] | None]:
    """Both networks, seeded (a few-shot run: from its parent's weights, some frozen), on the
    device; the trainable parameters where a parent set them."""
    torch.manual_seed(cfg.seed)  # the initial weights
    net1, net2 = build_nets(cfg)
    n_trainable = None
    if parent is not None and cfg.fewshot is not None:
        n_trainable = fewshot.start_from_parent(net1, net2, parent, cfg.fewshot)
    net1.to(dist.device)
    net2.to(dist.device)
    return net1, net2, n_trainable


def _dataset_stats(sets: Sequence[Any], splits: Splits, data: TrainingData, cfg: TrainConfig,
                   parent: Any, n_trainable: dict[str, int] | None) -> dict[str, Any]:
    """The first part of ``stats.json``: the datasets, the negatives, the re-levelling."""
    per_set = [
        {
            "root": str(Path(ds.root).resolve()),
            "object": ds.info.object,
            "n_train": len(tr),
            "n_val": len(va),
            "T_c2b": np.asarray(ds.info.T_c2b).round(9).tolist(),
        }
        for ds, (tr, va) in zip(sets, splits)
    ]
    objects = sorted({d["object"] for d in per_set})
    stats: dict[str, Any] = {
        # one dataset: its root and object; several: lists of them (and the totals)
        "dataset": {
            "root": per_set[0]["root"] if len(sets) == 1 else [d["root"] for d in per_set],
            "object": objects[0] if len(objects) == 1 else objects,
            "n_train": len(data.train),
            "n_val": len(data.val_all),
            "n_train_negatives": int(len(data.train) - len(data.pos_rows)),
            "n_val_negatives": len(data.val_neg),
        },
        "datasets": per_set,
        "negatives": {
            "null_logit": cfg.negatives.null_logit,
            "synthetic_share": cfg.negatives.synthetic_share,
            "object_radius_m": round(float(data.radius_m), 4),
        },
        "level": _level_stats(data.train),
    }
    if cfg.fewshot is not None:
        stats["fewshot"] = fewshot.stats_record(cfg.fewshot, per_set, parent, n_trainable)
    return stats


def _config_diff(saved: Any, now: Any, path: str = "") -> list[tuple[str, Any, Any]]:
    """The dotted fields (``stage1.lr``) where two config dicts differ, with both values."""
    if isinstance(saved, dict) and isinstance(now, dict):
        out: list[tuple[str, Any, Any]] = []
        for k in sorted(set(saved) | set(now), key=str):
            out += _config_diff(saved.get(k), now.get(k), f"{path}{k}.")
        return out
    return [] if saved == now else [(path.rstrip("."), saved, now)]


def _check_run_dir(run_dir: Path, cfg_dict: dict[str, Any], resume: bool) -> None:
    cfg_path = run_dir / "config.json"
    if resume:
        if not cfg_path.exists():
            return  # nothing to resume: a fresh run
        try:
            saved = json.loads(cfg_path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as err:
            raise RunError(
                f"{cfg_path}: unreadable ({err}); use --restart to start the run again (its "
                "files are kept aside)"
            ) from err
        # refine_passes is chosen on validation after stage 2 and written back
        saved.pop("refine_passes", None)
        cfg_dict = {k: v for k, v in cfg_dict.items() if k != "refine_passes"}
        if saved != cfg_dict:
            diff = _config_diff(saved, cfg_dict)
            shown = "; ".join(f"{k}: the run has {a!r}, these arguments give {b!r}"
                              for k, a, b in diff[:3])
            more = f" and {len(diff) - 3} more" if len(diff) > 3 else ""
            raise RunError(
                f"{cfg_path}: --resume with a different config ({shown}{more}); resume with the "
                "arguments the run was started with, or --restart to start again (its files are "
                "kept aside)"
            )
    elif any((run_dir / f).exists() for f in (*RUN_FILES, "checkpoint")):
        raise RunError(
            f"{run_dir}: holds a run already; use --resume to continue it, --restart to start "
            "again (its files are kept aside in RUN/restarted-*), or another --out"
        )


def _open_datasets(data_dirs: str | Path | Sequence[str | Path]) -> list[Any]:
    """The :class:`posevox.data.Dataset` of every folder; their workspaces must agree."""
    from posevox.data import Dataset

    dirs = [Path(data_dirs)] if isinstance(data_dirs, (str, Path)) else [Path(d) for d in data_dirs]
    if not dirs:
        raise DatasetError("train: no dataset given")
    sets = [Dataset.open(d) for d in dirs]
    ref = next(((d, ds.info.workspace) for d, ds in zip(dirs, sets) if ds.info.workspace), None)
    if ref is not None:
        for d, ds in zip(dirs, sets):
            ws = ds.info.workspace
            if ws is not None and not (
                np.allclose(ws.min_m, ref[1].min_m, atol=1e-6)
                and np.allclose(ws.max_m, ref[1].max_m, atol=1e-6)
            ):
                raise DatasetError(
                    f"{d / 'dataset.json'}: workspace {ws.to_json()} differs from "
                    f"{ref[0] / 'dataset.json'}'s {ref[1].to_json()}: datasets trained together "
                    "must share one workspace"
                )
    return sets


def _level_stats(ps: PointSet) -> dict[str, Any]:
    """What re-levelling did to the training samples (None where it was off)."""
    if ps.level_dz_m is None or ps.level_tilt_deg is None:
        return {"enabled": False}
    ok = np.isfinite(ps.level_dz_m)
    out: dict[str, Any] = {"enabled": True, "applied_share": float(ok.mean()) if len(ok) else 0.0}
    if ok.any():
        out["dz_mm_median_abs"] = round(float(np.median(np.abs(ps.level_dz_m[ok]))) * 1e3, 3)
        out["tilt_deg_median"] = round(float(np.median(ps.level_tilt_deg[ok])), 4)
    return out


