"""A run folder: what training writes and what the runtime loads.

``RUN/config.json`` (the resolved :class:`~posevox.runs.config.TrainConfig`),
``RUN/stage1.safetensors``, ``RUN/stage2.safetensors`` and ``RUN/stats.json`` make a finished
run (:data:`RUN_FILES`); ``RUN/reference.ply`` (:data:`REFERENCE_FILE`), the object's cloud
fused from the training views for the runtime's refinement, is written by runs trained since
the refinement exists (older runs get one with ``posevox reference RUN``). Both the training
package (which writes them) and the runtime (which reads them) use this module, so that the
runtime never imports training code.
"""

from __future__ import annotations

import datetime
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from posevox._io import LOCK_FILE
from posevox.config import load_config
from posevox.errors import ConfigError, RunError
from posevox.nets import RotationNet, TranslationNet, build_rotation_net, build_translation_net
from posevox.runs.config import TrainConfig
from posevox.runs.weights import load_weights
from posevox.voxels import workspace_grid

__all__ = [
    "DEFAULT_THRESHOLD",
    "ENSEMBLE_FILE",
    "REFERENCE_FILE",
    "RUN_FILES",
    "RunFolder",
    "build_nets",
    "set_aside_run",
]

RUN_FILES = ("config.json", "stage1.safetensors", "stage2.safetensors", "stats.json")

ENSEMBLE_FILE = "ensemble.json"
"""Beside ``config.json`` and ``stats.json``, what makes a folder an *ensemble* of finished runs
(``posevox ensemble``, :mod:`posevox.runs.ensemble`): the member runs' paths and weights'
SHA-256; the ensemble has no weights of its own."""

REFERENCE_FILE = "reference.ply"
"""The fused reference cloud of a run (:mod:`posevox.geometry.reference`); optional."""

DEFAULT_THRESHOLD = 0.5
"""Below this confidence an answer is not trusted (``Prediction.ok`` False), unless the run
chose its own threshold on validation (``stats.json`` ``confidence_threshold``)."""


_KEPT_ON_RESTART = ("cache", LOCK_FILE)


def set_aside_run(run_dir: str | Path) -> Path | None:
    """Move what a run folder holds into ``RUN/restarted-YYYYmmdd-HHMMSS/`` (a fresh run can
    then start in it); nothing is deleted. The point cache (``cache/``, rebuilt at will and
    checked by its key), the folder's lock and earlier ``restarted-*`` folders stay.

    Returns:
        The folder the files went to, or None when there was nothing to move.
    """
    root = Path(run_dir)
    if not root.is_dir():
        return None
    moving = sorted(
        p for p in root.iterdir()
        if p.name not in _KEPT_ON_RESTART and not p.name.startswith("restarted-")
    )
    if not moving:
        return None
    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    aside = root / f"restarted-{stamp}"
    k = 1
    while aside.exists():
        k += 1
        aside = root / f"restarted-{stamp}-{k}"
    aside.mkdir()
    for p in moving:
        os.replace(p, aside / p.name)
    return aside


def build_nets(cfg: TrainConfig) -> tuple[TranslationNet, RotationNet]:
    """The two (untrained) networks of a resolved config (crop_box_m set)."""
    spec = workspace_grid(cfg.workspace, cfg.voxel.workspace_shape_xyz)
    net1 = build_translation_net(
        cfg.stage1.net, spec, cfg.stage1.width, null=cfg.negatives.null_logit
    )
    net2 = build_rotation_net(cfg.stage2.net, cfg.voxel.crop_shape_xyz, cfg.stage2.width)
    return net1, net2


@dataclass(frozen=True)
class RunFolder:
    """A finished run, read and checked (:meth:`open`).

    Attributes:
        root: the folder.
        config: the resolved training config (crop box set).
        stats: ``stats.json`` (validation figures, the dataset(s) it was trained on, ...).
    """

    root: Path
    config: TrainConfig
    stats: dict[str, Any]

    @classmethod
    def open(cls, run_dir: str | Path) -> RunFolder:
        """Read ``config.json`` and ``stats.json`` of a finished run.

        Raises:
            RunError: the folder or a file is missing or unreadable, or the config is not
                resolved (the message names the file).
        """
        run = Path(run_dir)
        if not run.is_dir():
            raise RunError(f"{run}: no such run folder")
        needed = ("config.json", "stats.json", ENSEMBLE_FILE) \
            if (run / ENSEMBLE_FILE).exists() else RUN_FILES
        missing = [f for f in needed if not (run / f).exists()]
        if missing:
            raise RunError(f"{run}: not a finished run, missing {', '.join(missing)}")
        try:
            cfg = load_config(TrainConfig, run / "config.json")
        except ConfigError as err:  # its message names the file and the field
            raise RunError(str(err)) from err
        if cfg.voxel.crop_box_m is None:
            raise RunError(f"{run / 'config.json'}: voxel.crop_box_m is not resolved")
        try:
            stats = json.loads((run / "stats.json").read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as err:
            raise RunError(f"{run / 'stats.json'}: unreadable ({err})") from err
        if not isinstance(stats, dict):
            raise RunError(f"{run / 'stats.json'}: not a JSON object")
        return cls(run, cfg, stats)

    @property
    def object(self) -> str | list[str] | None:
        """The object the run was trained for (a list where its datasets named several)."""
        obj = self.stats.get("dataset", {}).get("object")
        return obj if isinstance(obj, (str, list)) else None

    def check_object(self, obj: str, where: str) -> None:
        """Refuse data of another object than the run was trained on.

        Args:
            obj: the object a dataset names (its dataset.json ``object``).
            where: the dataset, for the message.

        A name that is a mesh path compares by file stem (``025_mug.ply`` wherever it lies).
        A run without the record (an old stats.json) accepts anything.

        Raises:
            RunError: the objects differ; the message says how to go on anyway (``--force``).
        """
        mine = self.object
        if mine is None:
            return
        names = [mine] if isinstance(mine, str) else list(mine)

        def key(name: str) -> str:
            p = Path(name)
            return p.stem if p.suffix or "/" in name or "\\" in name else name

        if key(obj) not in {key(n) for n in names}:
            trained = repr(mine) if isinstance(mine, str) else ", ".join(map(repr, names))
            raise RunError(
                f"{where}: holds object {obj!r}, but the run {self.root} was trained on "
                f"{trained}: its answers would be meaningless; use --force to go on anyway"
            )

    @property
    def threshold(self) -> float:
        """The run's confidence threshold (``stats.json``, else :data:`DEFAULT_THRESHOLD`)."""
        t = self.stats.get("confidence_threshold")
        return float(t) if isinstance(t, (int, float)) else DEFAULT_THRESHOLD

    @property
    def reference_path(self) -> Path:
        """``RUN/reference.ply``: the object's cloud fused from the training views (object
        frame), which the refinement registers against; absent in runs trained before it."""
        return self.root / REFERENCE_FILE

    @property
    def is_ensemble(self) -> bool:
        """Whether the folder is an ensemble of runs (``ensemble.json``), not a run."""
        return (self.root / ENSEMBLE_FILE).exists()

    def load_nets(self, device: torch.device) -> tuple[TranslationNet, RotationNet]:
        """Both networks with the run's weights, on ``device``, in eval mode.

        Raises:
            RunError: a weights file is unreadable or does not fit the config (named); the
                folder is an ensemble (its members' nets are loaded by
                :func:`posevox.runtime.backends.load_nets`).
        """
        if self.is_ensemble:
            raise RunError(f"{self.root}: an ensemble of runs has no weights of its own; load "
                           "it with posevox.runtime.Estimator (or use one of its member runs)")
        net1, net2 = build_nets(self.config)
        load_weights(self.root / "stage1.safetensors", net1)
        load_weights(self.root / "stage2.safetensors", net2)
        net1.to(device).eval()
        net2.to(device).eval()
        return net1, net2
