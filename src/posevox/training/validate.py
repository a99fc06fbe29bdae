"""Validation during training: stage 1 on the validation scenes (with the object: its errors;
without it: its confidence there), stage 2 through the runtime's chain at stage 1's answers."""

from __future__ import annotations

import numpy as np
import torch
from numpy.typing import NDArray

from posevox.frames import angle_diff_deg
from posevox.nets import RotationNet, TranslationNet
from posevox.runs.config import TrainConfig
from posevox.runtime.pipeline import run_chain, workspace_batch
from posevox.training.samples import PointSet, remove_object
from posevox.voxels import workspace_grid

__all__ = ["negatives_set", "val_stage1", "val_stage1_full", "val_stage2", "validate1"]


def val_stage1(
    net1: TranslationNet, ps: PointSet, cfg: TrainConfig, device: torch.device
) -> NDArray[np.float64]:
    """(n, 2) stage-1 predictions on the validation set."""
    return val_stage1_full(net1, ps, cfg, device)[0]


def val_stage1_full(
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


def negatives_set(ps_pos: PointSet, ps_neg: PointSet, radius_m: float) -> PointSet:
    """The validation scenes without the object: the dataset's and, from every scene with it,
    the same scene with its points removed (as the synthetic training negatives)."""
    chunks = [remove_object(ps_pos.cloud(i), ps_pos.xy_m[i], radius_m) for i in range(len(ps_pos))]
    chunks += [ps_neg.cloud(i) for i in range(len(ps_neg))]
    offs = np.concatenate([[0], np.cumsum([len(c) for c in chunks])]).astype(np.int64)
    n = len(chunks)
    pts = np.concatenate(chunks) if chunks else np.zeros((0, 6), np.float32)
    return PointSet(np.arange(n, dtype=np.int64), pts.astype(np.float32), offs,
                    np.full((n, 2), np.nan), np.full(n, np.nan), np.zeros(n, bool))


def val_stage2(
    net1: TranslationNet,
    net2: RotationNet,
    ps: PointSet,
    xy1: NDArray[np.float64],
    cfg: TrainConfig,
    device: torch.device,
) -> dict[str, float]:
    """The two stages through the runtime's chain on the validation scenes, stage 2 cropping
    at stage 1's answers ``xy1`` (n, 2): mean errors, the share within 1 cm and 5 degrees and
    the score stage 2 is chosen on (lower is better)."""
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


def validate1(
    net1: TranslationNet,
    val_ps: PointSet,
    absent: PointSet | None,
    cfg: TrainConfig,
    device: torch.device,
) -> dict[str, float]:
    """Stage 1 on the validation scenes with the object (errors) and, with the null answer, on
    those without it (its confidence there: how often it stays below 0.5, its 99th
    percentile)."""
    out = _metrics1(val_stage1(net1, val_ps, cfg, device), val_ps)
    if absent is not None and len(absent):
        _, conf = val_stage1_full(net1, absent, cfg, device)
        out["val_absent_n"] = float(len(conf))
        out["val_absent_conf1_below_0.5"] = float((conf < 0.5).mean())
        out["val_absent_conf1_p99"] = float(np.percentile(conf, 99))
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
