"""Training checkpoints in safetensors (loading never runs pickled code).

The finished weights of a run are written with :mod:`posevox.runs.weights` (re-exported here).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import load_file, save_file
from torch import nn

from posevox._io import atomic_path
from posevox.errors import RunError
from posevox.runs.weights import cpu_state, load_weights, save_weights

__all__ = ["load_checkpoint", "load_weights", "save_checkpoint", "save_weights"]


def save_checkpoint(
    path: Path,
    model: nn.Module,
    best: dict[str, torch.Tensor],
    optimizer: torch.optim.Optimizer,
    meta: dict[str, Any],
) -> None:
    """One file with the model, the best weights so far, Adam's state, torch's RNG state and
    ``meta`` (JSON: epoch, best metric, log rows ...), written atomically after every epoch."""
    tensors: dict[str, torch.Tensor] = {}
    for k, v in model.state_dict().items():
        tensors[f"model.{k}"] = v
    for k, v in best.items():
        tensors[f"best.{k}"] = v
    osd = optimizer.state_dict()
    for pid, state in osd["state"].items():
        for name, v in state.items():
            t = v if isinstance(v, torch.Tensor) else torch.tensor(v)
            tensors[f"optim.{pid}.{name}"] = t
    tensors["rng.torch"] = torch.get_rng_state()
    groups = [{k: v for k, v in g.items()} for g in osd["param_groups"]]
    md = {"meta": json.dumps(meta), "param_groups": json.dumps(groups)}
    with atomic_path(path) as tmp:
        save_file(cpu_state(tensors), str(tmp), metadata=md)


def load_checkpoint(
    path: Path, model: nn.Module, optimizer: torch.optim.Optimizer
) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """Restore what :func:`save_checkpoint` wrote; returns (best weights, meta)."""
    try:
        with safe_open(str(path), framework="pt") as f:
            md = f.metadata() or {}
        sd = load_file(str(path))
        meta = json.loads(md["meta"])
        groups = json.loads(md["param_groups"])
    except (SafetensorError, OSError, ValueError, KeyError) as err:
        raise RunError(
            f"{path}: unreadable checkpoint ({err}); use --restart to train the run again "
            "(the damaged files are kept aside)"
        ) from err
    model_sd = {k[6:]: v for k, v in sd.items() if k.startswith("model.")}
    best = {k[5:]: v for k, v in sd.items() if k.startswith("best.")}
    state: dict[int, dict[str, torch.Tensor]] = {}
    for k, v in sd.items():
        if k.startswith("optim."):
            _, pid, name = k.split(".", 2)
            state.setdefault(int(pid), {})[name] = v
    try:
        model.load_state_dict(model_sd, strict=True)
        optimizer.load_state_dict({"state": state, "param_groups": groups})
    except (RuntimeError, ValueError, KeyError) as err:
        raise RunError(
            f"{path}: checkpoint does not match the run's config ({err}); use --restart to "
            "train the run again (its files are kept aside)"
        ) from err
    torch.set_rng_state(sd["rng.torch"])
    return best, meta
