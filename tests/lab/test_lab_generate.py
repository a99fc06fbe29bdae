"""generate_dataset: a readable posevox-dataset/1 folder, exact resume, refusals."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from posevox.config import config_from_dict
from posevox.data import Dataset
from posevox.errors import ConfigError, DatasetError
from posevox.frames import apply_T
from posevox.lab import GenerateConfig, Lab, LabConfig, generate_dataset

CFG = GenerateConfig(lab=LabConfig(object="mug"), n=5, seed=4)


def test_generated_dataset_reads_back_with_its_labels_and_config(tmp_path: Path) -> None:
    out = generate_dataset(CFG, tmp_path / "ds", progress=False)
    ds = Dataset.open(out)
    assert len(ds) == 5 and ds.info.object == "mug"
    assert config_from_dict(GenerateConfig, ds.info.extra["generator"]) == CFG
    assert ds.info.sensor["camera"]["intrinsics"]["width"] == 512
    lab = Lab(CFG.lab, seed=CFG.seed)
    np.testing.assert_allclose(ds.info.T_c2b, lab.T_c2b, atol=1e-12)
    for i in (0, 4):
        s = lab.sample(np.random.default_rng([CFG.seed, i]))
        rec = ds.samples[i]
        assert (rec.x_m, rec.y_m) == pytest.approx((s.x_m, s.y_m), abs=1e-12)
        assert rec.yaw_deg == pytest.approx(s.yaw_deg, abs=1e-9)
        # Through the files: points above the bench near the label are the object.
        cloud = ds.load_cloud(i)
        P = apply_T(ds.info.T_c2b, cloud.xyz_m[np.isfinite(cloud.xyz_m[:, 0])])
        near = (np.hypot(P[:, 0] - rec.x_m, P[:, 1] - rec.y_m) < 0.1) & (P[:, 2] > 0.01)
        assert near.sum() > 200
        assert P[near, 2].max() < 0.1  # the mug is 9.5 cm high


def test_resume_writes_the_same_samples_as_an_uninterrupted_run(tmp_path: Path) -> None:
    whole = generate_dataset(CFG, tmp_path / "whole", progress=False)
    part = generate_dataset(CFG, tmp_path / "part", progress=False)
    # Cut the second dataset back to 2 samples, as if the job had been killed.
    labels = part / "labels.csv"
    lines = labels.read_text().splitlines(keepends=True)
    labels.write_text("".join(lines[:3]))
    for i in range(2, 5):
        (part / "rgb" / f"{i:06d}.png").unlink()
        (part / "depth" / f"{i:06d}.png").unlink()
    with pytest.raises(DatasetError, match="not empty"):
        generate_dataset(CFG, part, progress=False)
    other = dataclasses.replace(CFG, seed=5)
    with pytest.raises(DatasetError, match="does not match"):
        generate_dataset(other, part, mode="resume", progress=False)
    generate_dataset(CFG, part, mode="resume", progress=False)
    assert labels.read_text() == (whole / "labels.csv").read_text()
    for sub in ("rgb", "depth"):
        for i in range(5):
            name = f"{sub}/{i:06d}.png"
            assert (part / name).read_bytes() == (whole / name).read_bytes(), name


def test_split_policies(tmp_path: Path) -> None:
    paper = generate_dataset(dataclasses.replace(CFG, split="paper"), tmp_path / "a",
                             progress=False)
    splits = [str(r.split) for r in Dataset.open(paper).samples]
    assert sorted(splits) == ["test", "train", "train", "train", "val"]
    unmarked = dataclasses.replace(
        CFG, n=2, split="test", lab=dataclasses.replace(CFG.lab, markers=False)
    )
    ds = Dataset.open(generate_dataset(unmarked, tmp_path / "b", progress=False))
    assert [r.split for r in ds.samples] == ["test", "test"]
    assert ds.info.sensor["mocap"]["markers_visible"] is False


def test_bad_generate_config_is_refused() -> None:
    with pytest.raises(ConfigError, match="n must be"):
        GenerateConfig(n=0)
    with pytest.raises(ConfigError, match="split"):
        GenerateConfig(split="holdout")
