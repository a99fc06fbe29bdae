"""generate --backgrounds: the object rendered into captures of the cell, hidden by the real depth
in front of it, standing on free bench; scenes without it are the captures themselves."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import trimesh

from posevox.cli.main import main
from posevox.data import Dataset
from posevox.errors import ConfigError, InputError
from posevox.frames import T_from_xyz_yaw, apply_T
from posevox.lab import Lab, LabConfig, NoiseConfig
from posevox.lab.backgrounds import load_backgrounds, project_cloud
from posevox.lab.randomise import RandomisationConfig
from posevox.sensing.camera import points_from_depth
from posevox.sensing.files import write_ply

EXACT = NoiseConfig.off()


def _capture(tmp: Path, wall: bool = False) -> tuple[Path, LabConfig]:
    """A "real" capture of the cell: the lab (another one: a primitive-cluttered bench) seen by
    the camera, written as a PLY cloud in the camera frame; ``wall`` adds a board standing
    across the bench's near half, in front of everything behind it."""
    cfg = LabConfig(object="mug", noise=EXACT, markers=False)
    lab = Lab(cfg)
    meshes = [(trimesh.creation.box((0.12, 0.12, 0.10)), T_from_xyz_yaw(0.5, 0.25, 0.05, 0.0))]
    if wall:
        meshes.append((trimesh.creation.box((1.2, 0.01, 0.5)),
                       T_from_xyz_yaw(0.5, 0.08, 0.25, 0.0)))
    f = lab.render(meshes)
    folder = tmp / ("wall" if wall else "cell")
    folder.mkdir()
    write_ply(folder / "cell_000.ply", points_from_depth(f.depth_m, f.intrinsics, f.rgb))
    return folder, cfg


def test_projection_keeps_the_nearest_return() -> None:
    lab = Lab(LabConfig(object="mug", noise=EXACT, markers=False))
    intr = lab.intrinsics
    z_far, z_near = 1.5, 1.0
    P = np.array([[0, 0, z_far, 1, 0, 0], [0, 0, z_near, 0, 1, 0], [0, 0, 2.0, 0, 0, 1]],
                 np.float32)
    depth, rgb = project_cloud(P, intr)
    v, u = round(intr.cy), round(intr.cx)
    assert depth[v, u] == pytest.approx(z_near) and tuple(rgb[v, u]) == (0, 255, 0)
    assert np.isfinite(depth).sum() == 1


def test_object_stands_on_free_bench_inside_the_capture(tmp_path: Path) -> None:
    folder, cfg = _capture(tmp_path)
    lab = Lab(dataclasses.replace(cfg, backgrounds_from=str(folder)))
    bg = load_backgrounds(folder, lab.T_c2b, lab.intrinsics)[0]
    plain = Lab(cfg)
    foot = np.array([[-0.04, -0.04], [0.04, -0.04], [0.04, 0.04], [-0.04, 0.04]])
    assert not bg.clear_of(foot, 0.5, 0.25, 30.0, 0.06)  # on the box
    assert not bg.clear_of(foot, 0.5 + 0.09, 0.25, 0.0, 0.06)  # overlapping its side
    assert bg.clear_of(foot, 0.5 + 0.11, 0.25, 0.0, 0.06)  # beside it
    assert bg.clear_of(foot, 0.2, 0.3, 0.0, 0.06)  # on the bare bench
    for i in range(4):
        s = lab.sample(np.random.default_rng([3, i]))
        # the box of the capture stands at (0.5, 0.25), 12 cm wide: the mug never inside it
        assert max(abs(s.x_m - 0.5), abs(s.y_m - 0.25)) > 0.06
        assert s.n_object_px > 100
        real = np.isfinite(bg.depth_m) & ~s.object_mask & ~s.marker_mask
        # everywhere but on the object, the frame is the capture's, depth and colour
        np.testing.assert_allclose(s.depth_m[real], bg.depth_m[real], atol=1e-6)
        assert (s.rgb[real] == bg.rgb[real]).all()
        # the object's points are where its label says (the capture does not move it)
        P = apply_T(s.T_c2b, points_from_depth(s.depth_m, s.intrinsics)[:, :3][
            s.object_mask.reshape(-1)])
        P = P[np.isfinite(P[:, 0])]
        assert np.hypot(*(P[:, :2].mean(axis=0) - (s.x_m, s.y_m))) < 0.05
        # and the label is the plain lab's at the same draw: the capture changes no label
        # unless it refused a placement on the box
        p = plain.sample(np.random.default_rng([3, i]))
        if max(abs(p.x_m - 0.5), abs(p.y_m - 0.25)) > 0.15:
            assert (s.x_m, s.y_m) == pytest.approx((p.x_m, p.y_m))
    empty = lab.sample(np.random.default_rng([3, 9]), present=False)
    assert not empty.object_mask.any()
    np.testing.assert_allclose(empty.depth_m[np.isfinite(bg.depth_m)],
                               bg.depth_m[np.isfinite(bg.depth_m)], atol=1e-6)


def test_real_depth_in_front_hides_the_object(tmp_path: Path) -> None:
    folder, cfg = _capture(tmp_path, wall=True)
    lab = Lab(dataclasses.replace(cfg, backgrounds_from=str(folder)))
    plain = Lab(cfg)
    # behind the board (y > 0.08 seen from the camera at y < 0): the mug is hidden where the
    # board stands higher in the image than the mug
    seen = lab.sample(np.random.default_rng(1), pose=(0.5, 0.35, 0.0))
    bare = plain.sample(np.random.default_rng(1), pose=(0.5, 0.35, 0.0))
    assert bare.n_object_px > 100
    assert seen.n_object_px < bare.n_object_px / 2


def test_bad_backgrounds_are_named(tmp_path: Path) -> None:
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "a.ply").write_text("not a ply\n")
    cfg = LabConfig(object="mug", noise=EXACT, markers=False)
    with pytest.raises(InputError, match=r"backgrounds .*a\.ply"):
        Lab(dataclasses.replace(cfg, backgrounds_from=str(bad)))
    with pytest.raises(InputError, match="nothing"):
        Lab(dataclasses.replace(cfg, backgrounds_from=str(tmp_path / "nothing")))
    with pytest.raises(ConfigError, match="fix the camera"):
        dataclasses.replace(cfg, backgrounds_from=str(bad),
                            randomise=RandomisationConfig(camera_shift_m=0.01))


def test_generate_cli_writes_samples_into_the_captures(tmp_path: Path) -> None:
    folder, _ = _capture(tmp_path)
    out = tmp_path / "data"
    assert main(["generate", "--object", "mug", "--n", "3", "--out", str(out), "--quiet",
                 "--no-markers", "--backgrounds", str(folder), "--negatives", "0.34"]) == 0
    ds = Dataset.open(out)
    assert len(ds.samples) == 3 and sum(not s.present for s in ds.samples) == 1
    gen = ds.info.extra["generator"]["lab"]
    assert gen["backgrounds_from"] == str(folder)
