"""Easy lab scenes for the baseline tests: an asymmetric mallet (a long bar with a round head
at its +x end), exact depth, no markers, seen by the lab's Kinect v2."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from posevox.data import DatasetInfo, DatasetWriter
from posevox.lab import Lab, LabConfig, NoiseConfig
from posevox.workspace import DEFAULT_WORKSPACE


def mallet(path: Path) -> Path:
    """A coloured mallet: a bar 18 x 5 x 8 cm along x and a round head (radius 5 cm, 12 cm
    tall) at its +x end (PLY)."""
    bar = trimesh.creation.box((0.18, 0.05, 0.08))
    bar.apply_translation((-0.04, 0.0, 0.04))
    head = trimesh.creation.cylinder(radius=0.05, height=0.12, sections=48)
    head.apply_translation((0.06, 0.0, 0.06))
    joined = trimesh.util.concatenate([bar, head])
    assert isinstance(joined, trimesh.Trimesh)
    rng = np.random.default_rng(0)
    colours = rng.integers(60, 220, (len(joined.faces), 4)).astype(np.uint8)
    trimesh.Trimesh(joined.vertices, joined.faces, face_colors=colours, process=False).export(path)
    return path


def lab(mesh: Path) -> Lab:
    """The lab with exact depth and an unmarked object."""
    return Lab(LabConfig(object=str(mesh), noise=NoiseConfig.off(), markers=False), nthreads=1)


def write_lab_dataset(root: Path, the_lab: Lab, poses: list[tuple[float, float, float]],
                      splits: list[str]) -> Path:
    """One image pair per (x, y, yaw) pose, with the given split of each."""
    info = DatasetInfo(object="mallet", T_c2b=the_lab.T_c2b, intrinsics=the_lab.intrinsics,
                       workspace=DEFAULT_WORKSPACE)
    with DatasetWriter(root, info) as w:
        for k, (pose, split) in enumerate(zip(poses, splits)):
            s = the_lab.sample(np.random.default_rng(k), pose=pose)
            w.add_image_pair(s.rgb, s.depth_m, s.x_m, s.y_m, s.yaw_deg, split=split)
    return root
