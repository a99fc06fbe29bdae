"""Generate a ``posevox-dataset/1`` folder of simulated, MoCap-labelled RGB-D samples.

Sample ``i`` is drawn from ``numpy.random.default_rng([seed, i])`` alone, so a stopped job resumed
with the same config writes exactly the samples it would have written without stopping, and any
one sample can be regenerated from the config in dataset.json (``"generator"``).

Every placement the camera would not see is drawn again (:meth:`posevox.lab.Lab.sample`): each
row's ``redraws_out_of_view`` and ``redraws_no_visible_pixel`` columns count them, and
dataset.json's ``"placement"`` holds the totals once the run is complete. Scenes without the
object (``negatives``) are rows with ``present`` 0 and no label.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from posevox._io import atomic_write_text
from posevox.config import config_to_dict
from posevox.data import (
    INFO_FILE,
    LABELS_FILE,
    DatasetInfo,
    DatasetWriter,
    random_split,
    read_info,
)
from posevox.data.format import read_labels
from posevox.errors import ConfigError, DatasetError
from posevox.lab.lab import REDRAW_REASONS, Lab, LabConfig
from posevox.lab.objects import object_names
from posevox.progress import tqdm

__all__ = [
    "SPLIT_POLICIES",
    "GenerateConfig",
    "dataset_info",
    "generate_dataset",
    "generated_lab_config",
    "negative_indices",
    "placement_report",
    "split_of",
]

REDRAW_COLUMNS = tuple(f"redraws_{r}" for r in REDRAW_REASONS)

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
        negatives: the share of samples that are scenes without the object (labels.csv
            ``present`` 0, no label), exactly ``round(negatives * n)`` of them at seeded random
            indices (:func:`negative_indices`); 0 = none.
    """

    lab: LabConfig = field(default_factory=LabConfig)
    n: int = 1000
    seed: int = 0
    split: str = "none"
    negatives: float = 0.0

    def __post_init__(self) -> None:
        if isinstance(self.n, bool) or not isinstance(self.n, int) or self.n <= 0:
            raise ConfigError(f"generate: n must be a positive integer, got {self.n!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(f"generate: seed must be a non-negative integer, got {self.seed!r}")
        if self.split not in SPLIT_POLICIES:
            raise ConfigError(f"generate: split must be one of {SPLIT_POLICIES}: {self.split!r}")
        if isinstance(self.negatives, bool) or not (
            isinstance(self.negatives, (int, float)) and 0.0 <= self.negatives < 1.0
        ):
            raise ConfigError(f"generate: negatives must be a share in [0, 1), got "
                              f"{self.negatives!r}")


def negative_indices(cfg: GenerateConfig) -> set[int]:
    """The sample indices that are scenes without the object: ``round(negatives * n)`` of them,
    the first of a permutation seeded by ``cfg.seed`` alone (its own stream, apart from every
    sample's)."""
    k = math.floor(cfg.negatives * cfg.n + 0.5)
    if k == 0:
        return set()
    rng = np.random.default_rng(np.random.SeedSequence(cfg.seed, spawn_key=(0x6E6567,)))
    return {int(i) for i in rng.permutation(cfg.n)[:k]}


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
        workspace=cfg.lab.workspace,
        sensor=cfg.lab.describe(),
        extra={"generator": config_to_dict(cfg)},
    )


def generated_lab_config(root: str | Path) -> LabConfig | None:
    """The :class:`LabConfig` that generated the dataset at ``root`` (dataset.json's
    ``"generator"``), or None for a dataset the lab did not write (a recording, a real capture).

    Raises:
        DatasetError: dataset.json is unreadable, or its ``"generator"`` is not a config this
            version reads (named with the file).
    """
    from posevox.config import config_from_dict

    info = read_info(root)
    gen = info.extra.get("generator")
    if gen is None:
        return None
    try:
        where = f"{Path(root) / INFO_FILE} generator"
        return config_from_dict(GenerateConfig, gen, where=where).lab
    except ConfigError as err:
        raise DatasetError(str(err)) from None


def placement_report(root: str | Path) -> dict[str, Any]:
    """The placement totals of a generated dataset, from its labels.csv: redraws by reason,
    samples redrawn at least once, scenes without the object."""
    header, rows = read_labels(root, check_files=False)
    text = (Path(root) / LABELS_FILE).read_text(encoding="utf-8-sig")
    table = list(csv.DictReader(io.StringIO(text, newline="")))
    cols = [c for c in REDRAW_COLUMNS if c in header]
    per_row = [[int(r[c] or 0) for c in cols] for r in table if any(v for v in r.values())]
    return {
        "samples": len(rows),
        "negatives": sum(not r.present for r in rows),
        "redraws": {c.removeprefix("redraws_"): sum(v[k] for v in per_row)
                    for k, c in enumerate(cols)},
        "samples_redrawn": sum(1 for v in per_row if any(v)),
    }


def generate_dataset(
    cfg: GenerateConfig,
    out: str | Path,
    *,
    mode: str = "new",
    progress: bool = True,
    nthreads: int = 0,
    done: dict[str, int] | None = None,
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
        done: where given, filled with ``start`` (the samples the folder held already: 0 unless
            resumed) and ``written`` (the samples this call wrote).

    Returns:
        The dataset folder; its dataset.json holds the placement totals
        (:func:`placement_report`) under ``"placement"``.

    Raises:
        DatasetError: a non-empty folder in "new" mode, or a resumed dataset made otherwise.
        InputError: an unknown object or bad mesh (named).
        ConfigError: the camera sees no placement of the object.
    """
    root = Path(out)
    lab = Lab(cfg.lab, seed=cfg.seed, nthreads=nthreads)
    splits = split_of(cfg)
    negatives = negative_indices(cfg)
    info = dataset_info(cfg, lab)
    if mode == "resume" and (root / INFO_FILE).is_file():
        # A finished run's totals are part of its dataset.json; they are rewritten at the end.
        old = read_info(root).extra.get("placement")
        if old is not None:
            info.extra["placement"] = old
    with DatasetWriter(root, info, mode=mode) as writer:
        start = writer.n_done
        if start > cfg.n:
            raise DatasetError(f"{root}: holds {start} samples, more than n = {cfg.n}")
        if done is not None:
            done.update(start=start, written=0)
        bar = tqdm(total=cfg.n, initial=start, disable=not progress, unit="sample",
                   desc=f"generate {Path(cfg.lab.object).stem}")
        try:
            for i in range(start, cfg.n):
                present = i not in negatives
                s = lab.sample(np.random.default_rng([cfg.seed, i]), present=present)
                notes = {f"redraws_{k}": v for k, v in s.redraws.items()}
                if present:
                    writer.add_image_pair(s.rgb, s.depth_m, s.x_m, s.y_m, s.yaw_deg,
                                          split=splits[i], notes=notes)
                else:
                    writer.add_image_pair(s.rgb, s.depth_m, present=False, split=splits[i],
                                          notes=notes)
                bar.update(1)
                if done is not None:
                    done["written"] += 1
        finally:
            bar.close()
    info.extra["placement"] = placement_report(root)
    atomic_write_text(root / INFO_FILE, info.to_text())
    return root
