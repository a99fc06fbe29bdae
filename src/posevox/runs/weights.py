"""Network weights in safetensors: written atomically, loaded without executing any code."""

from __future__ import annotations

import hashlib
from pathlib import Path

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file
from torch import nn

from posevox._io import atomic_path
from posevox.errors import RunError

__all__ = ["cpu_state", "load_weights", "save_weights", "weights_sha256"]


def weights_sha256(run_dir: Path) -> dict[str, str]:
    """The SHA-256 of a run's two weights files (``stage1``, ``stage2``): what graphs exported
    from them and ensembles made of the run record, to refuse them once it is trained again."""
    out = {}
    for k in (1, 2):
        h = hashlib.sha256()
        with open(Path(run_dir) / f"stage{k}.safetensors", "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
        out[f"stage{k}"] = h.hexdigest()
    return out


def cpu_state(sd: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Contiguous CPU copies of a state dict's tensors (what safetensors writes)."""
    return {k: v.detach().cpu().contiguous().clone() for k, v in sd.items()}


def save_weights(path: Path, model: nn.Module, metadata: dict[str, str] | None = None) -> None:
    """Write a model's state dict to ``path`` (safetensors, atomically)."""
    with atomic_path(path) as tmp:
        save_file(cpu_state(model.state_dict()), str(tmp), metadata=metadata or {})


def load_weights(path: Path, model: nn.Module) -> None:
    """Load safetensors weights into ``model``; a missing, unreadable or mismatched file is a
    :class:`RunError` naming the file."""
    if not path.exists():
        raise RunError(f"{path}: missing weights file")
    try:
        sd = load_file(str(path))
    except (SafetensorError, OSError, ValueError) as err:
        raise RunError(f"{path}: not a readable safetensors file ({err})") from err
    try:
        model.load_state_dict(sd, strict=True)
    except RuntimeError as err:
        first = str(err).strip().splitlines()
        raise RunError(
            f"{path}: weights do not match the run's config ({' '.join(first[:2])[:200]})"
        ) from err
