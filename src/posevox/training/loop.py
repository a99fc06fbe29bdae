"""One stage's training loop: epochs of batches, per-epoch validation, checkpoints, the best
epoch's weights kept (:func:`train_stage`), on one process or under ``torchrun`` (:class:`Dist`).

Determinism: every random draw of epoch e of stage s comes from ``default_rng([seed, s, e,
rank])`` and torch's seeded generator, and a checkpoint is written after every epoch, so a
resumed run draws what an uninterrupted run would have drawn.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import numpy as np
import torch
from numpy.typing import NDArray
from torch import nn

from posevox.progress import tqdm
from posevox.runs.config import StageConfig, TrainConfig
from posevox.training.checkpoint import load_checkpoint, save_checkpoint
from posevox.training.curves import write_log

__all__ = ["Dist", "LoopContext", "lr_at", "shard", "train_stage"]


class Dist:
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


def lr_at(stage: StageConfig, epoch: int) -> float:
    """The learning rate of ``epoch`` (0-based): constant, or cosine from ``stage.lr`` to 0."""
    if stage.schedule == "constant":
        return stage.lr
    return stage.lr * 0.5 * (1.0 + math.cos(math.pi * epoch / stage.epochs))


def shard(n: int, epoch: int, seed: int, dist: Dist) -> NDArray[np.int64]:
    """This rank's share of a seeded shuffle of ``range(n)`` for ``epoch`` (all of it alone)."""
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


@dataclass
class LoopContext:
    """What the loops of both stages share.

    Attributes:
        cfg: the run's config (its seed seeds every draw).
        run_dir: the run folder (checkpoints in ``checkpoint/``, ``log.csv``).
        dist: the process group (only rank 0 writes).
        rows: the log, one row per epoch of either stage, appended to.
        resume: continue from a stage's checkpoint where there is one.
        progress: show progress bars and per-epoch lines.
        keep_last: keep the last epoch's weights instead of the best validation's.
    """

    cfg: TrainConfig
    run_dir: Path
    dist: Dist
    rows: list[dict[str, Any]]
    resume: bool
    progress: bool
    keep_last: bool = False


Batch = Callable[[NDArray[np.int64], np.random.Generator], tuple[Any, ...]]


def train_stage(
    ctx: LoopContext,
    stage_no: int,
    net: nn.Module,
    stage: StageConfig,
    make_batch: Batch,
    loss_fn: Any,
    validate: Callable[[], dict[str, float]],
    metric_key: str,
    n_train: int,
    epoch_order: Callable[[int], NDArray[np.int64]] | None = None,
) -> dict[str, Any]:
    """Train one stage with per-epoch validation, checkpoints and best-weight selection.

    Args:
        ctx: the loop's shared settings (``ctx.keep_last``: the last epoch's weights; a
            validation without ``metric_key`` keeps the last too).
        stage_no: 1 or 2 (seeds, file names, log rows).
        net: the stage's network; left with the kept weights, in eval mode.
        stage: its schedule (epochs, batch size, Adam's settings, learning rate).
        make_batch: ``(train rows, rng) -> (inputs, *targets)`` as float arrays.
        loss_fn: ``(outputs, *targets) -> (loss, {part: value})``.
        validate: the epoch's validation figures; lower ``metric_key`` is better.
        n_train: rows of the default shuffle.
        epoch_order: ``epoch -> rows`` (default: a seeded shuffle of every row).

    Returns:
        ``best_epoch`` (1-based), ``best_metric`` and ``seconds`` spent.
    """
    cfg, dist = ctx.cfg, ctx.dist
    torch.manual_seed(cfg.seed * 1000 + stage_no)
    opt = torch.optim.Adam(
        [p for p in net.parameters() if p.requires_grad],
        lr=stage.lr,
        betas=stage.betas,
        eps=stage.eps,
        weight_decay=stage.weight_decay,
    )
    model = dist.wrap(net)
    ckpt = ctx.run_dir / "checkpoint" / f"stage{stage_no}.safetensors"
    start, best_metric, best_epoch = 0, math.inf, -1
    best: dict[str, torch.Tensor] = {k: v.detach().clone() for k, v in net.state_dict().items()}
    seconds = 0.0
    if ctx.resume and ckpt.exists():
        best, meta = load_checkpoint(ckpt, net, opt)
        start, best_metric, best_epoch = meta["epoch"] + 1, meta["best_metric"], meta["best_epoch"]
        seconds = meta["seconds"]
        ctx.rows[:] = meta["rows"]
    for epoch in range(start, stage.epochs):
        t0 = time.perf_counter()
        for g in opt.param_groups:
            g["lr"] = lr_at(stage, epoch)
        rng = np.random.default_rng([cfg.seed, stage_no, epoch, dist.rank])
        if epoch_order is None:
            order = shard(n_train, epoch, cfg.seed, dist)
        else:
            order = epoch_order(epoch)[dist.rank :: dist.world]
        desc = f"stage {stage_no} epoch {epoch + 1}/{stage.epochs}"
        losses = _epoch(ctx, net, model, opt, order, stage.batch_size, make_batch, loss_fn, rng,
                        desc)
        val = validate()
        seconds += time.perf_counter() - t0
        metric = val.get(metric_key, math.nan)
        if ctx.keep_last or math.isnan(metric) or metric < best_metric:
            best_metric, best_epoch = metric, epoch
            best = {k: v.detach().clone() for k, v in net.state_dict().items()}
        row = {"stage": stage_no, "epoch": epoch + 1, "lr": opt.param_groups[0]["lr"], **losses,
               **val, "seconds": round(seconds, 2)}
        ctx.rows.append(row)
        if dist.main:
            if ctx.progress:
                shown = ", ".join(f"{k}={v:.4g}" for k, v in row.items() if isinstance(v, float))
                tqdm.write(f"{desc}: {shown}")
            meta = {"epoch": epoch, "best_metric": best_metric, "best_epoch": best_epoch,
                    "seconds": seconds, "rows": ctx.rows}
            save_checkpoint(ckpt, net, best, opt, meta)
            write_log(ctx.run_dir, ctx.rows)
    net.load_state_dict(best)
    net.eval()
    return {"best_epoch": best_epoch + 1, "best_metric": best_metric, "seconds": round(seconds, 2)}


def _epoch(
    ctx: LoopContext,
    net: nn.Module,
    model: nn.Module,
    opt: torch.optim.Optimizer,
    order: NDArray[np.int64],
    batch_size: int,
    make_batch: Batch,
    loss_fn: Any,
    rng: np.random.Generator,
    desc: str,
) -> dict[str, float]:
    """One pass over ``order`` in batches; the mean train loss and its parts per sample."""
    dist = ctx.dist
    net.train()
    total, count, parts_sum = 0.0, 0, {}  # type: ignore[var-annotated]
    bar = tqdm(range(0, len(order), batch_size), desc=desc, leave=False,
               disable=not (ctx.progress and dist.main))
    for s in bar:
        idx = order[s : s + batch_size]
        if len(idx) < 2 and len(order) >= 2:
            continue  # BatchNorm needs two samples; the shuffled order puts it back next epoch
        inputs, *targets = make_batch(idx, rng)
        x = torch.from_numpy(inputs).to(dist.device)
        tt = [torch.from_numpy(np.ascontiguousarray(t)).to(dist.device).float() for t in targets]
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
    return {"train_loss": total / max(count, 1),
            **{k: v / max(count, 1) for k, v in parts_sum.items()}}
