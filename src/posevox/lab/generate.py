"""Generate a ``posevox-dataset/1`` folder of simulated, MoCap-labelled RGB-D samples.

Sample ``i`` is drawn from ``numpy.random.default_rng([seed, i])`` alone, so a stopped job resumed
with the same config writes exactly the samples it would have written without stopping, and any
one sample can be regenerated from the config in dataset.json (``"generator"``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from posevox.config import config_to_dict
from posevox.data import DatasetInfo, DatasetWriter, random_split
from posevox.errors import ConfigError, DatasetError
from posevox.lab.lab import Lab, LabConfig
from posevox.lab.objects import object_names
from posevox.workspace import DEFAULT_WORKSPACE

__all__ = ["SPLIT_POLICIES", "GenerateConfig", "dataset_info", "generate_dataset", "split_of"]

SPLIT_POLICIES = ("none", "paper", "train", "val", "test")


@dataclass(frozen=True)
class GenerateConfig:
    """What to generate.

    Attributes:
        lab: the simulated lab (object, camera, noise, markers, distractors).
        n: number of samples (> 0).
        seed: sample ``i`` uses ``default_rng([seed, i])``; the lab's distractor shapes use it too.
        split: how the ``split`` column is filled: ``"none"`` leaves it out (readers then make
            the paper's seeded 60/20/20 split); ``"paper"`` writes that split
            (``posevox.data.random_split(n, seed)``) into the column; ``"train"``, ``"val"`` or
            ``"test"`` puts every sample in that split (e.g. an unmarked test set).
    """

    lab: LabConfig = field(default_factory=LabConfig)
    n: int = 1000
    seed: int = 0
    split: str = "none"

    def __post_init__(self) -> None:
        if isinstance(self.n, bool) or not isinstance(self.n, int) or self.n <= 0:
            raise ConfigError(f"generate: n must be a positive integer, got {self.n!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(f"generate: seed must be a non-negative integer, got {self.seed!r}")
        if self.split not in SPLIT_POLICIES:
            raise ConfigError(f"generate: split must be one of {SPLIT_POLICIES}: {self.split!r}")


def split_of(cfg: GenerateConfig) -> list[str | None]:
    """The split of each sample index under ``cfg.split`` (None = no split column)."""
    if cfg.split == "none":
        return [None] * cfg.n
    if cfg.split == "paper":
        out: list[str | None] = [None] * cfg.n
        for name, idx in random_split(cfg.n, cfg.seed).items():
            for i in idx:
                out[int(i)] = name
        return out
    return [cfg.split] * cfg.n


def dataset_info(cfg: GenerateConfig, lab: Lab) -> DatasetInfo:
    """dataset.json for a generated dataset: the lab's camera, its sensor description, the config.

    ``object`` is the built-in name, or the mesh file's stem for a user mesh.
    """
    name = cfg.lab.object if cfg.lab.object in object_names() else Path(cfg.lab.object).stem
    return DatasetInfo(
        object=name,
        T_c2b=lab.T_c2b,
        intrinsics=lab.intrinsics,
        depth_scale_m=0.001,
        workspace=DEFAULT_WORKSPACE,
        sensor=cfg.lab.describe(),
        extra={"generator": config_to_dict(cfg)},
    )


def generate_dataset(
    cfg: GenerateConfig,
    out: str | Path,
    *,
    mode: str = "new",
    progress: bool = True,
    nthreads: int = 0,
) -> Path:
    """Write ``cfg.n`` simulated samples as image pairs (rgb/, depth/ PNGs) into ``out``.

    Args:
        cfg: what to generate.
        out: the dataset folder.
        mode: ``"new"`` (refuses a non-empty folder), ``"resume"`` (continues after the last
            complete sample of a dataset made with the same config; the samples are the ones an
            uninterrupted run writes) or ``"overwrite"``.
        progress: show a tqdm progress bar on stderr.
        nthreads: Open3D ray-casting threads (0 = all cores).

    Returns:
        The dataset folder.

    Raises:
        DatasetError: a non-empty folder in "new" mode, or a resumed dataset made otherwise.
        InputError: an unknown object or bad mesh (named).
    """
    root = Path(out)
    lab = Lab(cfg.lab, seed=cfg.seed, nthreads=nthreads)
    splits = split_of(cfg)
    with DatasetWriter(root, dataset_info(cfg, lab), mode=mode) as writer:
        start = writer.n_done
        if start > cfg.n:
            raise DatasetError(f"{root}: holds {start} samples, more than n = {cfg.n}")
        bar = tqdm(total=cfg.n, initial=start, disable=not progress, unit="sample",
                   desc=f"generate {cfg.lab.object}")
        try:
            for i in range(start, cfg.n):
                s = lab.sample(np.random.default_rng([cfg.seed, i]))
                writer.add_image_pair(s.rgb, s.depth_m, s.x_m, s.y_m, s.yaw_deg, split=splits[i])
                bar.update(1)
        finally:
            bar.close()
    return root
