"""What the networks learn to find: the origin, or the axis of a body of revolution
(``TrainConfig.position``): the symmetry test, the labels moved to the axis, the choice made at
training and the origin given back at run time."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import trimesh

from posevox.errors import ConfigError, InputError
from posevox.geometry.reference import Reference
from posevox.geometry.symmetry import revolution_axis
from posevox.runs import TrainConfig
from posevox.training.position import axis_labels, resolve_position

AXIS = (0.03, -0.05)  # the can's axis in its frame: its origin stands 5.8 cm off it


def _can(offset: tuple[float, float] = AXIS) -> trimesh.Trimesh:
    m = trimesh.creation.cylinder(radius=0.033, height=0.10, sections=48)
    m.apply_translation([offset[0], offset[1], 0.05])
    m.visual.vertex_colors = [200, 40, 40, 255]
    return m


def _reference(mesh: trimesh.Trimesh, noise_m: float = 0.0) -> Reference:
    P, _ = trimesh.sample.sample_surface(mesh, 6000, seed=1)
    P = P + np.random.default_rng(2).normal(0.0, noise_m, P.shape) if noise_m else P
    n = np.tile([0.0, 0.0, 1.0], (len(P), 1))
    return Reference(P.astype(np.float32), n.astype(np.float32), np.ones_like(n, np.float32))


def test_a_can_is_a_body_of_revolution_a_box_is_not() -> None:
    fit = revolution_axis(_can().sample(8000))
    assert fit.symmetric and fit.coverage > 0.9
    assert np.hypot(fit.axis_xy_o[0] - AXIS[0], fit.axis_xy_o[1] - AXIS[1]) < 1e-3
    # fused views are noisy: a millimetre of noise is still a can
    noisy = revolution_axis(_reference(_can(), noise_m=0.001).points_o)
    assert noisy.symmetric, noisy.describe()
    box = trimesh.creation.box([0.06, 0.04, 0.1])
    box.apply_translation([0, 0, 0.05])
    assert not revolution_axis(box.sample(8000)).symmetric
    # a can with a handle: the handle shows the yaw
    handle = trimesh.creation.box([0.03, 0.012, 0.05])
    handle.apply_translation([AXIS[0] + 0.045, AXIS[1], 0.05])
    mug = trimesh.util.concatenate([_can(), handle])
    assert isinstance(mug, trimesh.Trimesh)
    assert not revolution_axis(mug.sample(8000)).symmetric
    with pytest.raises(InputError, match="too few"):
        revolution_axis(np.zeros((10, 3)))


def test_labels_move_to_the_axis_with_the_yaw() -> None:
    xy = np.array([[0.5, 0.2], [0.4, 0.3], [np.nan, np.nan]])
    yaw = np.array([0.0, 90.0, np.nan])
    out = axis_labels(xy, yaw, AXIS)
    assert out[0] == pytest.approx([0.53, 0.15])
    assert out[1] == pytest.approx([0.45, 0.33])  # turned 90 deg: (x, y) -> (-y, x)
    assert np.isnan(out[2]).all()


def test_the_choice_at_training() -> None:
    cfg, info = resolve_position(TrainConfig(), _reference(_can()))
    assert cfg.position == "axis" and info["from"] == "fitted" and cfg.axis_o_m is not None
    assert np.hypot(cfg.axis_o_m[0] - AXIS[0], cfg.axis_o_m[1] - AXIS[1]) < 1e-3
    box = trimesh.creation.box([0.06, 0.04, 0.1])
    box.apply_translation([0, 0, 0.05])
    cfg, info = resolve_position(TrainConfig(), _reference(box))
    assert cfg.position == "origin" and cfg.axis_o_m is None and not info["fit"]["symmetric"]
    # asked for: the origin stays; the axis is fitted whatever the shape
    assert resolve_position(TrainConfig(position="origin"), _reference(_can()))[0].position \
        == "origin"
    assert resolve_position(TrainConfig(position="axis"), _reference(box))[0].position == "axis"
    # nothing fused: the origin, or a clear error where the axis was asked for
    assert resolve_position(TrainConfig(), None)[0].position == "origin"
    with pytest.raises(InputError, match="axis_o_m"):
        resolve_position(TrainConfig(position="axis"), None)
    with pytest.raises(ConfigError, match="position"):
        TrainConfig(position="centre")


def test_a_run_trained_on_a_can_finds_its_axis(tmp_path: Path) -> None:
    """A one-epoch run on an off-axis can: its config says axis, its answers give the origin
    from the axis and the yaw, and evaluate scores the axis."""
    from posevox.lab.generate import GenerateConfig, generate_dataset
    from posevox.lab.lab import LabConfig
    from posevox.runtime import Estimator, InferenceConfig
    from posevox.training import train
    from posevox.training.evaluate import evaluate

    mesh = tmp_path / "can.ply"
    _can().export(mesh)
    data = generate_dataset(GenerateConfig(lab=LabConfig(object=str(mesh)), n=12, seed=3,
                                           split="paper"), tmp_path / "data", progress=False,
                            nthreads=1)
    run = Path(train(data, tmp_path / "run", epochs=1, progress=False))
    saved = json.loads((run / "config.json").read_text())
    assert saved["position"] == "axis"
    assert math.hypot(saved["axis_o_m"][0] - AXIS[0], saved["axis_o_m"][1] - AXIS[1]) < 0.005
    assert json.loads((run / "stats.json").read_text())["position"]["position"] == "axis"
    est = Estimator.load(run)
    from posevox.data import Dataset

    ds = Dataset.open(data)
    p = est.predict(ds.load_cloud(0).points, ds.info.T_c2b)
    assert p.found and p.centre_xy_m is not None
    a = math.radians(p.yaw_deg)
    ax, ay = saved["axis_o_m"]
    # the origin is the axis less its offset turned by the answered yaw
    assert p.centre_xy_m[0] == pytest.approx(p.x_m + math.cos(a) * ax - math.sin(a) * ay)
    assert p.centre_xy_m[1] == pytest.approx(p.y_m + math.sin(a) * ax + math.cos(a) * ay)
    # the shape check of the yaw runs on the run's reference and says what it compared
    checked = Estimator.load(run, InferenceConfig(check_turn=True)).predict(ds.load_cloud(0).points,
                                                           ds.info.T_c2b)
    assert checked.turn_note and checked.x_m == pytest.approx(p.x_m)
    res = evaluate(run, data, "test", progress=False)
    assert res["centre_offset_o_m"] == pytest.approx(saved["axis_o_m"])
    assert 0.0 <= res["centre_within_1cm"] <= 1.0 and res["e_centre_median_cm"] >= 0.0
