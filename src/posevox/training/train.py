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

Several GPUs: under ``torchrun`` (RANK and WORLD_SIZE set) each process trains on its shard of
every epoch (DistributedSampler) inside DistributedDataParallel; all ranks validate on the whole
validation set (cheap, and keeps their decisions identical); only rank 0 writes files.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any, cast

import numpy as np
import torch
from numpy.typing import NDArray
from torch import nn

from posevox._io import FolderLock, atomic_write_json, atomic_write_text
from posevox.config import config_to_dict, save_config
from posevox.errors import ConfigError, DatasetError, RunError
from posevox.frames import angle_diff_deg
from posevox.nets import RotationNet, TranslationNet
from posevox.progress import tqdm
from posevox.runs import RUN_FILES, build_nets, save_weights, set_aside_run
from posevox.runs.config import StageConfig, TrainConfig
from posevox.runtime.pipeline import crop_batch, run_chain, workspace_batch
from posevox.training import fewshot
from posevox.training.checkpoint import load_checkpoint, save_checkpoint
from posevox.training.config import preset_config
from posevox.training.reference import write_run_reference
from posevox.training.samples import (
    PointSet,
    augment_points,
    auto_crop_box,
    concat_point_sets,
    load_point_set,
    move_label,
    object_radius,
    plane_error_T,
    remove_object,
)
from posevox.training.verdict import judge_trained
from posevox.voxels import workspace_grid
from posevox.workspace import Workspace

__all__ = ["RUN_FILES", "build_nets", "train"]

class _Dist:
    """torchrun's process group where RANK and WORLD_SIZE are set; a single process otherwise."""

    def __init__(self) -> None:
        self.world = int(os.environ.get("WORLD_SIZE", "1"))
        self.rank = int(os.environ.get("RANK", "0"))
        self.local_rank = int(os.environ.get("LOCAL_RANK", "0"))
        self.active = "RANK" in os.environ and self.world > 1
        self.own_group = False
        if torch.cuda.is_available():
            self.device = torch.device("cuda", self.local_rank if self.active else 0)
            torch.cuda.set_device(self.device)
        else:
            self.device = torch.device("cpu")
        if self.active and not torch.distributed.is_initialized():
            backend = "nccl" if self.device.type == "cuda" else "gloo"
            torch.distributed.init_process_group(backend=backend)
            self.own_group = True

    @property
    def main(self) -> bool:
        return self.rank == 0

    def wrap(self, model: nn.Module) -> nn.Module:
        if not self.active:
            return model
        ids = [self.device.index] if self.device.type == "cuda" else None
        return nn.parallel.DistributedDataParallel(model, device_ids=ids)

    def barrier(self) -> None:
        if self.active:
            torch.distributed.barrier()

    def close(self) -> None:
        if self.own_group:
            torch.distributed.destroy_process_group()


def _lr(stage: StageConfig, epoch: int) -> float:
    if stage.schedule == "constant":
        return stage.lr
    return stage.lr * 0.5 * (1.0 + math.cos(math.pi * epoch / stage.epochs))


def _shard(n: int, epoch: int, seed: int, dist: _Dist) -> NDArray[np.int64]:
    sampler: torch.utils.data.DistributedSampler[int] = torch.utils.data.DistributedSampler(
        cast(Any, range(n)),
        num_replicas=dist.world,
        rank=dist.rank,
        shuffle=True,
        seed=seed,
        drop_last=False,
    )
    sampler.set_epoch(epoch)
    return np.fromiter(iter(sampler), np.int64)


def _sensor(ps: PointSet, i: int) -> dict[str, Any]:
    """The keyword arguments of :func:`augment_points` that describe sample i's capture."""
    assert ps.band_stride is not None
    return {
        "camera_b": None if ps.camera_b is None else ps.camera_b[i],
        "axis_b": None if ps.axis_b is None else ps.axis_b[i],
        "band_stride": int(ps.band_stride[i]),
    }


def _stage1_batch(
    ps: PointSet,
    idx: NDArray[np.int64],
    cfg: TrainConfig,
    rng: np.random.Generator,
    radius_m: float,
) -> tuple[NDArray[np.float32], NDArray[np.float64], NDArray[np.float64]]:
    """Stage-1 inputs, true x, y (NaN rows for scenes without the object) and presence."""
    assert ps.present is not None
    aug = cfg.augment
    ws = cfg.workspace
    floor = ws.min_m[2]
    clouds = []
    xy = np.full((len(idx), 2), np.nan)
    present = np.zeros(len(idx))
    margin = 0.05
    for j, i in enumerate(idx):
        i = int(i)
        c = ps.xy_m[i]
        P = ps.cloud(i)
        pres = bool(ps.present[i])
        if pres and cfg.negatives.synthetic_share > 0 and rng.random() < (
            cfg.negatives.synthetic_share
        ):
            P, pres = remove_object(P, c, radius_m), False
        if not pres:  # turned about a random point of the bench: an empty scene has no centre
            c = np.asarray(ws.min_m[:2]) + rng.random(2) * np.asarray(ws.size_m[:2])
        rot = float(rng.uniform(-180.0, 180.0)) if aug.rotate_stage1 else 0.0
        shift = None
        if aug.shift_m > 0 and pres:
            lo = np.array(ws.min_m[:2]) + margin - c
            hi = np.array(ws.max_m[:2]) - margin - c
            s = rng.uniform(-aug.shift_m, aug.shift_m, 2)
            shift = np.clip(s, np.minimum(lo, 0.0), np.maximum(hi, 0.0))
        plane = plane_error_T(rng, aug, ws)
        clouds.append(
            augment_points(P, rng, aug, c, rotate_deg=rot, shift_xy_m=shift, plane_T=plane,
                           floor_m=floor, object_radius_m=radius_m if pres else None,
                           **_sensor(ps, i))
        )
        if pres:
            xy[j], _ = move_label(plane, c + (shift if shift is not None else 0.0), 0.0)
            present[j] = 1.0
    spec = workspace_grid(ws, cfg.voxel.workspace_shape_xyz)
    grid, _ = workspace_batch(clouds, spec, cfg.voxel.count_mode)
    return grid, xy, present


def _stage2_batch(
    ps: PointSet,
    idx: NDArray[np.int64],
    cfg: TrainConfig,
    rng: np.random.Generator,
    jitter_sigma_m: NDArray[np.float64],
    radius_m: float | None = None,
) -> tuple[NDArray[np.float32], NDArray[np.float64], NDArray[np.float64]]:
    aug = cfg.augment
    floor = cfg.workspace.min_m[2]
    clouds = []
    yaw = np.zeros(len(idx))
    centres = np.zeros((len(idx), 2))
    truth = np.zeros((len(idx), 2))
    for j, i in enumerate(idx):
        i = int(i)
        c = ps.xy_m[i]
        r = aug.rotate_stage2_deg
        rot = float(rng.uniform(-r, r)) if aug.rotate_stage2 else 0.0
        plane = plane_error_T(rng, aug, cfg.workspace)
        clouds.append(augment_points(ps.cloud(i), rng, aug, c, rotate_deg=rot, plane_T=plane,
                                     floor_m=floor, object_radius_m=radius_m,
                                     **_sensor(ps, i)))
        truth[j], yaw[j] = move_label(plane, c, (ps.yaw_deg[i] + rot) % 360.0)
        centres[j] = truth[j] + np.clip(
            rng.normal(0.0, 1.0, 2) * jitter_sigma_m, -aug.jitter_max_m, aug.jitter_max_m
        )
    assert cfg.voxel.crop_box_m is not None
    crops, _ = crop_batch(
        clouds,
        centres,
        cfg.voxel.crop_box_m,
        floor,
        cfg.voxel.crop_shape_xyz,
        cfg.voxel.count_mode,
    )
    return crops, yaw, truth - centres


def _val_stage1(
    net1: TranslationNet, ps: PointSet, cfg: TrainConfig, device: torch.device
) -> NDArray[np.float64]:
    """(n, 2) stage-1 predictions on the validation set."""
    return _val_stage1_full(net1, ps, cfg, device)[0]


def _val_stage1_full(
    net1: TranslationNet, ps: PointSet, cfg: TrainConfig, device: torch.device
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(n, 2) stage-1 predictions and (n,) their confidence on a set of samples."""
    net1.eval()
    spec = workspace_grid(cfg.workspace, cfg.voxel.workspace_shape_xyz)
    preds, confs = [], []
    with torch.no_grad():
        for s in range(0, len(ps), 32):
            clouds = [ps.cloud(i) for i in range(s, min(s + 32, len(ps)))]
            grid, _ = workspace_batch(clouds, spec, cfg.voxel.count_mode)
            xy, conf = net1.decode(net1(torch.from_numpy(grid).to(device)))
            preds.append(xy.double().cpu().numpy())
            confs.append(conf.double().cpu().numpy())
    if not preds:
        return np.zeros((0, 2)), np.zeros(0)
    return np.concatenate(preds), np.concatenate(confs)


def _rows_of(
    rows: NDArray[np.int64],
    order: Callable[[int], NDArray[np.int64]] | None,
    n_total: int,
) -> tuple[Callable[[NDArray[np.int64]], NDArray[np.int64]], Any]:
    """A stage trained on some rows of the train set (stage 2: the scenes with the object):
    the batch's train-set rows from the indices its epoch order gives, and that order. The
    default shuffle runs over positions in ``rows``; a weighted few-shot order (over every
    train row) keeps only ``rows``."""
    if order is None:
        return (lambda idx: rows[idx]), None
    if len(rows) == n_total:
        return (lambda idx: idx), order
    allowed = np.zeros(n_total, bool)
    allowed[rows] = True

    def kept(epoch: int) -> NDArray[np.int64]:
        o = order(epoch)
        return o[allowed[o]]

    return (lambda idx: idx), kept


def _negatives_set(ps_pos: PointSet, ps_neg: PointSet, radius_m: float) -> PointSet:
    """The validation scenes without the object: the dataset's and, from every scene with it,
    the same scene with its points removed (as the synthetic training negatives)."""
    chunks = [remove_object(ps_pos.cloud(i), ps_pos.xy_m[i], radius_m) for i in range(len(ps_pos))]
    chunks += [ps_neg.cloud(i) for i in range(len(ps_neg))]
    offs = np.concatenate([[0], np.cumsum([len(c) for c in chunks])]).astype(np.int64)
    n = len(chunks)
    pts = np.concatenate(chunks) if chunks else np.zeros((0, 6), np.float32)
    return PointSet(np.arange(n, dtype=np.int64), pts.astype(np.float32), offs,
                    np.full((n, 2), np.nan), np.full(n, np.nan), np.zeros(n, bool))


def _val_stage2(
    net1: TranslationNet,
    net2: RotationNet,
    ps: PointSet,
    xy1: NDArray[np.float64],
    cfg: TrainConfig,
    device: torch.device,
) -> dict[str, float]:
    net2.eval()
    assert cfg.voxel.crop_box_m is not None
    if len(ps) == 0:
        return {}  # no validation split (a fine-tuning run on a few labels)
    xy_all, yaw_all = [], []
    for s in range(0, len(ps), 32):
        rows = range(s, min(s + 32, len(ps)))
        res = run_chain(
            net1,
            net2,
            [ps.cloud(i) for i in rows],
            workspace=cfg.workspace,
            workspace_shape_xyz=cfg.voxel.workspace_shape_xyz,
            crop_box_m=cfg.voxel.crop_box_m,
            crop_shape_xyz=cfg.voxel.crop_shape_xyz,
            count_mode=cfg.voxel.count_mode,
            refine_passes=cfg.refine_passes,
            device=device,
            xy1_m=xy1[list(rows)],
        )
        xy_all.append(res.xy_m)
        yaw_all.append(res.yaw_deg)
    xy = np.concatenate(xy_all)
    yaw = np.concatenate(yaw_all)
    e_xy = np.abs(xy - ps.xy_m) * 100.0
    e_yaw = np.abs(angle_diff_deg(yaw, ps.yaw_deg))
    ok = (np.hypot(e_xy[:, 0], e_xy[:, 1]) <= 1.0) & (e_yaw <= 5.0)
    return {
        "val_e_xy_cm": float(e_xy.mean()),
        "val_yaw_err_deg": float(e_yaw.mean()),
        "val_within": float(ok.mean()),
        # lower is better: each error measured against its target (0.5 cm, 2.5 degrees)
        "val_score": float(e_xy.mean() / 0.5 + e_yaw.mean() / 2.5),
    }


def _write_log(run_dir: Path, rows: list[dict[str, Any]]) -> None:
    keys: list[str] = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=keys)
    w.writeheader()
    w.writerows(rows)
    atomic_write_text(run_dir / "log.csv", buf.getvalue())


def _plot_curves(run_dir: Path, rows: list[dict[str, Any]]) -> None:
    import matplotlib.pyplot as plt

    fig = _curves_figure(rows)
    fig.savefig(run_dir / "curves.png", dpi=90)
    plt.close(fig)


def _curves_figure(rows: list[dict[str, Any]]) -> Any:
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


def _train_stage(
    stage_no: int,
    net: nn.Module,
    stage: StageConfig,
    make_batch: Any,
    loss_fn: Any,
    validate: Any,
    metric_key: str,
    n_train: int,
    cfg: TrainConfig,
    run_dir: Path,
    dist: _Dist,
    rows: list[dict[str, Any]],
    resume: bool,
    progress: bool,
    epoch_order: Callable[[int], NDArray[np.int64]] | None = None,
    keep_last: bool = False,
) -> dict[str, Any]:
    """Train one stage with per-epoch validation, checkpoints and best-weight selection
    (``keep_last``: the last epoch's weights; a validation without ``metric_key`` keeps the
    last too). ``epoch_order(epoch)``: the epoch's sample order (default: a shuffle of all)."""
    torch.manual_seed(cfg.seed * 1000 + stage_no)
    opt = torch.optim.Adam(
        [p for p in net.parameters() if p.requires_grad],
        lr=stage.lr,
        betas=stage.betas,
        eps=stage.eps,
        weight_decay=stage.weight_decay,
    )
    model = dist.wrap(net)
    ckpt = run_dir / "checkpoint" / f"stage{stage_no}.safetensors"
    start, best_metric, best_epoch = 0, math.inf, -1
    best: dict[str, torch.Tensor] = {k: v.detach().clone() for k, v in net.state_dict().items()}
    seconds = 0.0
    if resume and ckpt.exists():
        best, meta = load_checkpoint(ckpt, net, opt)
        start, best_metric, best_epoch = meta["epoch"] + 1, meta["best_metric"], meta["best_epoch"]
        seconds = meta["seconds"]
        rows[:] = meta["rows"]
    for epoch in range(start, stage.epochs):
        t0 = time.perf_counter()
        for g in opt.param_groups:
            g["lr"] = _lr(stage, epoch)
        rng = np.random.default_rng([cfg.seed, stage_no, epoch, dist.rank])
        if epoch_order is None:
            order = _shard(n_train, epoch, cfg.seed, dist)
        else:
            order = epoch_order(epoch)[dist.rank :: dist.world]
        net.train()
        total, count, parts_sum = 0.0, 0, {}  # type: ignore[var-annotated]
        batches = range(0, len(order), stage.batch_size)
        bar = tqdm(
            batches,
            desc=f"stage {stage_no} epoch {epoch + 1}/{stage.epochs}",
            leave=False,
            disable=not (progress and dist.main),
        )
        for s in bar:
            idx = order[s : s + stage.batch_size]
            if len(idx) < 2 and len(order) >= 2:
                continue  # BatchNorm needs two samples; the shuffled order puts it back next epoch
            inputs, *targets = make_batch(idx, rng)
            x = torch.from_numpy(inputs).to(dist.device)
            tt = [
                torch.from_numpy(np.ascontiguousarray(t)).to(dist.device).float() for t in targets
            ]
            out = model(x)
            loss, parts = loss_fn(out, *tt)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            nn.utils.clip_grad_norm_(net.parameters(), 5.0)
            opt.step()
            total += float(loss.detach()) * len(idx)
            count += len(idx)
            for k, v in parts.items():
                parts_sum[k] = parts_sum.get(k, 0.0) + v * len(idx)
            bar.set_postfix(loss=f"{total / max(count, 1):.4f}")
        val = validate()
        seconds += time.perf_counter() - t0
        metric = val.get(metric_key, math.nan)
        if keep_last or math.isnan(metric) or metric < best_metric:
            best_metric, best_epoch = metric, epoch
            best = {k: v.detach().clone() for k, v in net.state_dict().items()}
        row = {
            "stage": stage_no,
            "epoch": epoch + 1,
            "lr": opt.param_groups[0]["lr"],
            "train_loss": total / max(count, 1),
            **{k: v / max(count, 1) for k, v in parts_sum.items()},
            **val,
            "seconds": round(seconds, 2),
        }
        rows.append(row)
        if dist.main:
            if progress:
                shown = ", ".join(f"{k}={v:.4g}" for k, v in row.items() if isinstance(v, float))
                tqdm.write(f"stage {stage_no} epoch {epoch + 1}/{stage.epochs}: {shown}")
            meta = {
                "epoch": epoch,
                "best_metric": best_metric,
                "best_epoch": best_epoch,
                "seconds": seconds,
                "rows": rows,
            }
            save_checkpoint(ckpt, net, best, opt, meta)
            _write_log(run_dir, rows)
    net.load_state_dict(best)
    net.eval()
    return {"best_epoch": best_epoch + 1, "best_metric": best_metric, "seconds": round(seconds, 2)}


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
    parent = fewshot.open_parent(cfg)
    if fs is not None and fs.weights is not None and len(fs.weights) != len(sets):
        raise DatasetError(f"{len(fs.weights)} weights for {len(sets)} datasets")
    torch.set_num_threads(cfg.num_threads)
    torch.use_deterministic_algorithms(True, warn_only=True)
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
    dist = _Dist()
    run_dir.mkdir(parents=True, exist_ok=True)
    lock = None
    try:
        # one writer per run folder (only rank 0 writes)
        lock = FolderLock(run_dir, "run") if dist.main else None
        if restart:
            if dist.main:
                aside = set_aside_run(run_dir)
                if aside is not None and progress:
                    tqdm.write(f"{run_dir}: restarting; the earlier files are kept in {aside}")
            dist.barrier()
        cache = run_dir / "cache"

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
        if len(pos_rows) < 1 or (fs is None and (len(pos_rows) < 2 or len(val_ps) < 1)):
            raise DatasetError(
                f"{sets[0].root}: need >= 2 train and >= 1 val samples with the object, got "
                f"{len(pos_rows)} and {len(val_ps)}"
            )
        floor = cfg.workspace.min_m[2]
        radius = cfg.negatives.object_radius_m or object_radius(train_ps, floor)
        # the paper's stage 1 has no answer for a scene without the object: it never sees one
        rows1 = (
            np.arange(len(train_ps), dtype=np.int64) if cfg.negatives.null_logit else pos_rows
        )
        val_absent = (
            _negatives_set(val_ps, val_neg, radius)
            if cfg.negatives.null_logit and len(val_ps) + len(val_neg)
            else None
        )
        if cfg.voxel.crop_box_m is None:
            box = auto_crop_box(train_ps, cfg.workspace.min_m[2])
            cfg = replace(cfg, voxel=replace(cfg.voxel, crop_box_m=box))
        cfg_dict = config_to_dict(cfg)
        _check_run_dir(run_dir, cfg_dict, resume)
        dist.barrier()  # every rank has checked the folder before rank 0 writes into it
        # a resumed run keeps its config.json (equal but for refine_passes, chosen at the end):
        # a --resume that fails must not change a finished run
        if dist.main and not (resume and (run_dir / "config.json").exists()):
            save_config(cfg, run_dir / "config.json")
        torch.manual_seed(cfg.seed)  # the initial weights
        net1, net2 = build_nets(cfg)
        n_trainable = None
        if parent is not None and fs is not None:
            n_trainable = fewshot.start_from_parent(net1, net2, parent, fs)
        net1.to(dist.device)
        net2.to(dist.device)
        order_of = fewshot.epoch_order_of(cfg, [len(tr) for tr, _ in splits])
        keep_last = fs is not None and fs.keep == "last"
        rows: list[dict[str, Any]] = []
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
                "n_train": len(train_ps),
                "n_val": len(val_all),
                "n_train_negatives": int(len(train_ps) - len(pos_rows)),
                "n_val_negatives": len(val_neg),
            },
            "datasets": per_set,
            "negatives": {
                "null_logit": cfg.negatives.null_logit,
                "synthetic_share": cfg.negatives.synthetic_share,
                "object_radius_m": round(float(radius), 4),
            },
            "level": _level_stats(train_ps),
        }
        if fs is not None:
            stats["fewshot"] = fewshot.stats_record(fs, per_set, parent, n_trainable)

        # ---- stage 1
        s1 = cfg.stage1
        res1: dict[str, Any] = {"trained": False, "seconds": 0.0}
        if fs is None or 1 in fs.stages:
            batch1, order1 = _rows_of(rows1, order_of(1), len(train_ps))
            res1 = _train_stage(
                1,
                net1,
                s1,
                lambda idx, rng: _stage1_batch(train_ps, batch1(idx), cfg, rng, radius),
                net1.loss,
                lambda: _validate1(net1, val_ps, val_absent, cfg, dist.device),
                "val_e_xy_cm",
                len(rows1),
                cfg,
                run_dir,
                dist,
                rows,
                resume,
                progress,
                order1,
                keep_last,
            )
        if dist.main:
            save_weights(run_dir / "stage1.safetensors", net1)
        xy1_val = _val_stage1(net1, val_ps, cfg, dist.device)
        err = xy1_val - val_ps.xy_m
        rms = np.sqrt((err**2).mean(axis=0)) if len(err) else np.full(2, np.nan)
        a = cfg.augment
        jitter = np.clip(a.jitter_scale * rms, a.jitter_min_m, a.jitter_max_m)
        if parent is not None and not (np.isfinite(jitter).all() and res1.get("trained", True)):
            jitter = np.asarray(parent.stats["stage1"]["jitter_sigma_m"], np.float64)
        stats["stage1"] = {
            **res1,
            **_validate1(net1, val_ps, val_absent, cfg, dist.device),
            "val_rms_m": rms.tolist(),
            "jitter_sigma_m": jitter.tolist(),
        }

        # ---- stage 2
        assert cfg.voxel.crop_box_m is not None
        s2 = cfg.stage2
        res2: dict[str, Any] = {"trained": False, "seconds": 0.0}
        if fs is None or 2 in fs.stages:
            batch2, order2 = _rows_of(pos_rows, order_of(2), len(train_ps))
            res2 = _train_stage(
                2,
                net2,
                s2,
                lambda idx, rng: _stage2_batch(train_ps, batch2(idx), cfg, rng, jitter, radius),
                net2.loss,
                lambda: _val_stage2(net1, net2, val_ps, xy1_val, cfg, dist.device),
                "val_score",
                len(pos_rows),
                cfg,
                run_dir,
                dist,
                rows,
                resume,
                progress,
                order2,
                keep_last,
            )
        # How many refining passes to run is chosen on validation (0 = stage 1's position), as a
        # refinement that does not help on this object must not be forced on it; a fine-tuning
        # run that keeps its last epoch keeps its parent's too.
        if net2.refines and not keep_last:
            by_passes = {
                k: _val_stage2(
                    net1, net2, val_ps, xy1_val, replace(cfg, refine_passes=k), dist.device
                )
                for k in (0, 1, 2, 3)
            }
            # the fewest passes within 3 % of the best: each pass costs a stage-2 forward
            best_e = min(v["val_e_xy_cm"] for v in by_passes.values())
            best_k = min(k for k, v in by_passes.items() if v["val_e_xy_cm"] <= 1.03 * best_e)
            cfg = replace(cfg, refine_passes=best_k)
            stats["refine_passes_val_e_xy_cm"] = {
                str(k): v["val_e_xy_cm"] for k, v in by_passes.items()
            }
            if dist.main:
                save_config(cfg, run_dir / "config.json")
        val2 = _val_stage2(net1, net2, val_ps, xy1_val, cfg, dist.device)
        assert cfg.voxel.crop_box_m is not None
        _, n_crop = crop_batch(
            [train_ps.cloud(int(i)) for i in pos_rows],
            train_ps.xy_m[pos_rows],
            cfg.voxel.crop_box_m,
            cfg.workspace.min_m[2],
            cfg.voxel.crop_shape_xyz,
            cfg.voxel.count_mode,
        )
        stats["stage2"] = {**res2, **val2}
        stats["median_crop_points"] = float(np.median(n_crop))
        stats["train_seconds"] = round(res1["seconds"] + res2["seconds"], 2)
        stats["device"] = str(dist.device)
        stats["world_size"] = dist.world
        if parent is not None and len(val_ps) == 0 and "confidence_threshold" in parent.stats:
            # no validation split to choose a threshold on: the parent's
            stats["confidence_threshold"] = parent.stats["confidence_threshold"]
        if dist.main:
            # the object fused from the training views, for the runtime's ICP refinement
            # (the scenes with the object, their points above the floor, each view's camera in
            # the levelled base frame)
            views = train_ps.subset(pos_rows).above(floor)
            assert views.camera_b is not None
            stats["reference"] = write_run_reference(run_dir, views, views.camera_b)
            save_weights(run_dir / "stage2.safetensors", net2)
            # the run's confidence threshold and verdict, on validation through the runtime
            stats.update(judge_trained(run_dir, cfg, stats, net1, net2, sets, splits))
            atomic_write_json(run_dir / "stats.json", stats)
            _write_log(run_dir, rows)
            _plot_curves(run_dir, rows)
            if progress:
                tqdm.write(
                    f"trained in {stats['train_seconds']:.0f} s: stage 1 val |e| "
                    f"{stats['stage1']['val_e_xy_cm']:.3f} cm, final val |e_xy| "
                    f"{val2['val_e_xy_cm']:.3f} cm, yaw {val2['val_yaw_err_deg']:.2f} deg, "
                    f"within 1 cm & 5 deg {100 * val2['val_within']:.1f}%"
                )
                tqdm.write(f"verdict: {stats['verdict']['text']}")
                tqdm.write(stats["verdict"]["threshold"])
    finally:
        if lock is not None:
            lock.release()
        dist.close()
    return run_dir


def _validate1(
    net1: TranslationNet,
    val_ps: PointSet,
    absent: PointSet | None,
    cfg: TrainConfig,
    device: torch.device,
) -> dict[str, float]:
    """Stage 1 on the validation scenes with the object (errors) and, with the null answer, on
    those without it (its confidence there: how often it stays below 0.5, its 99th
    percentile)."""
    out = _metrics1(_val_stage1(net1, val_ps, cfg, device), val_ps)
    if absent is not None and len(absent):
        _, conf = _val_stage1_full(net1, absent, cfg, device)
        out["val_absent_n"] = float(len(conf))
        out["val_absent_conf1_below_0.5"] = float((conf < 0.5).mean())
        out["val_absent_conf1_p99"] = float(np.percentile(conf, 99))
    return out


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


def _metrics1(xy: NDArray[np.float64], ps: PointSet) -> dict[str, float]:
    if len(ps) == 0:
        return {}
    e = np.abs(xy - ps.xy_m) * 100.0
    return {
        "val_e_x_cm": float(e[:, 0].mean()),
        "val_e_y_cm": float(e[:, 1].mean()),
        "val_e_xy_cm": float(e.mean()),
    }
