"""Placement the camera sees: no sample is written without visible object pixels; redraws are
counted; scenes without the object; distractors from real meshes."""

from __future__ import annotations

import dataclasses
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
import trimesh

from posevox.data import Dataset
from posevox.errors import ConfigError, InputError
from posevox.frames import apply_T, invert
from posevox.lab import CameraConfig, GenerateConfig, Lab, LabConfig, generate_dataset
from posevox.lab.lab import DistractorLayout, mesh_files
from posevox.lab.render import Body
from posevox.sensing.camera import Intrinsics

# A narrow camera at the paper's placement: it sees only the middle of the 1 x 0.5 m bench.
NARROW = CameraConfig(intrinsics=Intrinsics(160, 120, 260.0, 260.0, 79.5, 59.5))
SHARED = Path(os.environ.get("POSEVOX_SHARED") or Path(__file__).resolve().parents[2].parent
               / "shared")
YCB = SHARED / "assets" / "ycb"


def _in_image(lab: Lab, T_o2b: np.ndarray) -> bool:
    V = apply_T(invert(lab.T_c2b) @ T_o2b, np.asarray(lab.object_mesh.vertices))
    intr = lab.intrinsics
    u = intr.fx * V[:, 0] / V[:, 2] + intr.cx
    v = intr.fy * V[:, 1] / V[:, 2] + intr.cy
    return bool(np.all((u > -0.5) & (u < intr.width - 0.5) & (v > -0.5) & (v < intr.height - 0.5)))


def test_a_narrow_camera_places_the_object_where_it_sees_it(tmp_path: Path) -> None:
    cfg = GenerateConfig(lab=LabConfig(object="mug", camera=NARROW), n=8, seed=1)
    lab = Lab(cfg.lab, seed=1, nthreads=1)
    redrawn = 0
    for i in range(cfg.n):
        s = lab.sample(np.random.default_rng([cfg.seed, i]))
        assert _in_image(lab, s.T_o2b_true) and s.n_object_px > 50
        redrawn += s.redraws["out_of_view"]
    assert redrawn > 5  # most of the bench is outside this camera's view
    out = generate_dataset(cfg, tmp_path / "ds", progress=False, nthreads=1)
    ds = Dataset.open(out)
    placement = ds.info.extra["placement"]
    assert placement["redraws"] == {"out_of_view": redrawn, "no_visible_pixel": 0}
    assert placement["samples"] == 8 and placement["negatives"] == 0
    assert placement["samples_redrawn"] >= 1
    header = (out / "labels.csv").read_text().splitlines()[0].split(",")
    assert header[-2:] == ["redraws_out_of_view", "redraws_no_visible_pixel"]


def _wall(x0: float, x1: float) -> DistractorLayout:
    """A grey wall between the camera and the bench, over x in [x0, x1], 0.6 m high."""
    wall = trimesh.creation.box(extents=(x1 - x0, 0.02, 0.6))
    wall.apply_translation(((x0 + x1) / 2, -0.2, 0.3))
    return DistractorLayout(bodies=(Body(wall, name="wall"),), T_d2b=(np.eye(4),),
                            radii_m=(0.0,))


def test_hidden_placements_are_drawn_again_and_never_returned() -> None:
    lab = Lab(LabConfig(object="mug", camera=NARROW, markers=False), nthreads=1)
    half = _wall(-1.0, 0.5)
    hidden = 0
    for i in range(6):
        s = lab.sample(np.random.default_rng([2, i]), distractors=half)
        assert s.n_object_px > 0 and s.x_m > 0.5 - 2 * lab.object_radius_m  # beside the wall
        hidden += s.redraws["no_visible_pixel"]
    assert hidden > 0
    cfg = dataclasses.replace(lab.cfg, max_redraws=6)
    with pytest.raises(ConfigError, match=r"saw no placement in 6 draws \(\d partly out of "
                                          r"view or range, [1-6] without a visible pixel\)"):
        Lab(cfg, nthreads=1).sample(np.random.default_rng(0), distractors=_wall(-1.0, 2.0))


def test_a_camera_that_sees_no_placement_is_an_error() -> None:
    away = CameraConfig(intrinsics=NARROW.intrinsics, azimuth_deg=-90.0, target_b=(0.5, -2, 0))
    with pytest.raises(ConfigError, match=r"saw no placement in 7 draws .*7 partly out of view"):
        Lab(LabConfig(object="mug", camera=away, max_redraws=7), nthreads=1).sample(
            np.random.default_rng(0))


def test_negatives_round_trip_through_generate(tmp_path: Path) -> None:
    small = CameraConfig(intrinsics=NARROW.intrinsics.scaled(1.0))
    cfg = GenerateConfig(lab=LabConfig(object="mug", camera=small, n_distractors=2), n=6,
                         seed=2, negatives=0.5, split="paper")
    out = generate_dataset(cfg, tmp_path / "ds", progress=False, nthreads=1)
    ds = Dataset.open(out)
    present = ds.present()
    assert (~present).sum() == 3 and ds.info.extra["placement"]["negatives"] == 3
    lab = Lab(cfg.lab, seed=2, nthreads=1)
    for i in np.flatnonzero(~present):
        assert np.isnan(ds.labels()[i]).all()
        s = lab.sample(np.random.default_rng([2, int(i)]), present=False)
        assert not s.present and not s.object_mask.any() and np.isnan(s.x_m)
        _, depth = ds.load_image_pair(int(i))
        assert np.array_equal(np.isnan(depth), np.isnan(s.depth_m))
    assert {s.split for s in ds.samples} <= {"train", "val", "test"}
    with pytest.raises(ConfigError, match="negatives must be a share"):
        GenerateConfig(negatives=1.0)


def _coloured_box(path: Path, rgb: tuple[int, int, int], size: float) -> None:
    box = trimesh.creation.box(extents=(size, size, size))
    box.apply_translation((0, 0, size / 2))
    box.visual = trimesh.visual.ColorVisuals(box, face_colors=[*rgb, 255])
    box.export(path)


def test_distractors_come_from_the_folder_in_their_own_colours(tmp_path: Path) -> None:
    folder = tmp_path / "scans"
    folder.mkdir()
    _coloured_box(folder / "red.ply", (250, 10, 10), 0.06)
    _coloured_box(folder / "green.obj", (10, 250, 10), 0.05)
    (folder / "notes.txt").write_text("not a mesh")
    assert [p.name for p in mesh_files(folder)] == ["green.obj", "red.ply"]
    lab = Lab(LabConfig(object="mug", markers=False, n_distractors=2,
                        distractors_from=str(folder)), nthreads=1)
    s = lab.sample(np.random.default_rng(4))
    assert len(s.distractors_T) == 2
    red = (s.rgb[..., 0] > 150) & (s.rgb[..., 1] < 80)
    green = (s.rgb[..., 1] > 150) & (s.rgb[..., 0] < 80)
    assert red.sum() > 30 and green.sum() > 30  # both, once each (no repeats while enough)
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "a.txt").write_text("")
    with pytest.raises(InputError, match=r"empty: holds no PLY or OBJ mesh to draw"):
        Lab(LabConfig(object="mug", n_distractors=1, distractors_from=str(empty)))
    with pytest.raises(InputError, match="no such folder"):
        mesh_files(tmp_path / "missing")


@pytest.mark.skipif(not YCB.is_dir(), reason="../shared/assets/ycb is absent")
def test_ycb_scans_as_clutter_leave_the_object_out(tmp_path: Path) -> None:
    mug = YCB / "025_mug.ply"
    lab = Lab(LabConfig(object=str(mug), n_distractors=4, distractors_from=str(YCB)), nthreads=1)
    names = {b.name for b in lab._distractors}
    assert "025_mug" not in names and "019_pitcher_base" in names and len(names) == 7
    s = lab.sample(np.random.default_rng(5))
    assert len(s.distractors_T) >= 2 and s.n_object_px > 100
    alone = tmp_path / "alone"
    alone.mkdir()
    shutil.copy(mug, alone / mug.name)
    with pytest.raises(InputError, match="no PLY or OBJ mesh other than the object's own"):
        mesh_files(alone, exclude=alone / mug.name)
