"""Domain randomisation: each knob checked against its stated effect, the label kept right."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import trimesh

from posevox.errors import ConfigError
from posevox.frames import apply_T, invert, tilt_deg_from_T, transform_error
from posevox.lab import CameraConfig, Lab, LabConfig, LabSample, NoiseConfig
from posevox.lab.randomise import (
    RANDOMISATION_PRESETS,
    TABLE_LOOKS,
    RandomisationConfig,
    Stance,
    table_albedo,
)
from posevox.lab.render import STATIC
from posevox.lab.scene import BENCH_RGB
from posevox.sensing.camera import KINECT_V2_DEPTH, points_from_depth

SMALL = CameraConfig(intrinsics=KINECT_V2_DEPTH.scaled(0.5))


def _lab(rc: RandomisationConfig, **kw: object) -> Lab:
    cfg = LabConfig(object="mug", camera=SMALL, noise=NoiseConfig.off(), markers=False,
                    randomise=rc, **kw)  # type: ignore[arg-type]
    return Lab(cfg, nthreads=1)


def _points_b(s: LabSample, mask: np.ndarray, T_c2b: np.ndarray) -> np.ndarray:
    P = points_from_depth(s.depth_exact_m, s.intrinsics)[:, :3]
    keep = mask.reshape(-1) & np.isfinite(P[:, 0])
    return apply_T(T_c2b, P[keep])


def _plane(P: np.ndarray) -> tuple[np.ndarray, float]:
    """Unit normal (z > 0) and offset of the least-squares plane n . p = c."""
    c = P.mean(axis=0)
    n = np.linalg.svd(P - c, full_matrices=False)[2][2]
    n = n if n[2] > 0 else -n
    return n, float(n @ c)


def test_bench_is_rendered_off_the_base_frame_and_the_label_stays_right() -> None:
    lab = _lab(RandomisationConfig(bench_height_m=0.015, bench_tilt_deg=4.0))
    heights, tilts = [], []
    for i in range(6):
        s = lab.sample(np.random.default_rng([3, i]))
        bench = (s.depth_exact_m > 0) & ~s.object_mask
        P = _points_b(s, bench, lab.T_c2b)  # through the nominal T_c2b, as dataset.json has it
        P = P[(P[:, 0] > 0.05) & (P[:, 0] < 0.95) & (P[:, 1] > 0.05) & (P[:, 1] < 0.45)]
        P = P[np.abs(P[:, 2]) < 0.05]  # the bench top, not the floor
        n, c = _plane(P)
        fit_tilt = math.degrees(math.acos(n[2]))
        fit_h = (c - n[0] * 0.5 - n[1] * 0.25) / n[2]  # the plane's height at the pivot
        drawn_tilt = float(tilt_deg_from_T(s.T_bench2b).max())
        drawn_h = float(s.T_bench2b[2, 3] + s.T_bench2b[2, :3] @ [0.5, 0.25, 0.0])
        assert fit_tilt == pytest.approx(drawn_tilt, abs=0.02)
        assert fit_h == pytest.approx(drawn_h, abs=2e-4)
        heights.append(drawn_h)
        tilts.append(drawn_tilt)
        # The label is the object's true position; its points stand on the moved bench.
        obj = _points_b(s, s.object_mask, lab.T_c2b)
        assert (s.x_m, s.y_m) == pytest.approx(tuple(s.T_o2b_true[:2, 3]), abs=1e-3)
        assert np.hypot(*(obj[:, :2].mean(0) - [s.x_m, s.y_m])) < 0.04
        bottom = obj[obj[:, 2] < np.percentile(obj[:, 2], 2)]
        assert abs(float(np.median(n @ bottom.T) - c)) < 0.01  # the object is on the bench
    assert max(np.abs(heights)) > 0.005 and max(np.abs(heights)) <= 0.015
    assert max(tilts) > 1.0 and max(tilts) <= 4.0 + 1e-9


def test_camera_jitter_keeps_the_nominal_pose_in_the_dataset() -> None:
    lab = _lab(RandomisationConfig(camera_shift_m=0.004, camera_turn_deg=0.5))
    for i in range(3):
        s = lab.sample(np.random.default_rng([4, i]))
        shift_m, turn_deg = transform_error(s.T_c2b, lab.T_c2b)
        assert 0 < turn_deg <= 0.5 + 1e-9 and 0 < shift_m <= 0.004 * math.sqrt(3) + 1e-9
        bench = (s.depth_exact_m > 0) & ~s.object_mask
        true = _points_b(s, bench, s.T_c2b)
        nominal = _points_b(s, bench, lab.T_c2b)
        near = np.abs(true[:, 2]) < 0.03  # the bench, not the floor
        top = np.abs(true[:, 2]) < 1e-4  # rendered from the true pose, the bench top is z = 0
        assert top.sum() > 0.8 * near.sum()
        assert np.abs(nominal[top, 2]).max() > 1e-3  # seen through the nominal one: off


def test_box_tips_at_atan_half_width_over_height() -> None:
    box = trimesh.creation.box(extents=(0.1, 0.1, 0.2))
    box.apply_translation((0, 0, 0.1))
    st = Stance(box)
    assert st.tip_angle_deg(0.0) == pytest.approx(math.degrees(math.atan(0.05 / 0.1)), abs=0.1)
    assert st.tip_angle_deg(math.pi / 4) == pytest.approx(
        math.degrees(math.atan(0.05 * math.sqrt(2) / 0.1)), abs=0.1)


def test_objects_lean_within_what_stands_and_touch_the_bench() -> None:
    lab = _lab(RandomisationConfig(object_tilt_deg=8.0))
    stance = Stance(lab.object_mesh)
    leans = []
    for i in range(8):
        s = lab.sample(np.random.default_rng([5, i]))
        lean = float(tilt_deg_from_T(s.T_o2b_true).max())
        leans.append(lean)
        assert lean <= 8.0 + 1e-6
        true_yaw = math.degrees(math.atan2(s.T_o2b_true[1, 0], s.T_o2b_true[0, 0])) % 360
        assert s.yaw_deg == pytest.approx(true_yaw, abs=0.2)  # the MoCap fit of the lean pose
        V = apply_T(s.T_o2b_true, np.asarray(lab.object_mesh.vertices))
        assert V[:, 2].min() == pytest.approx(0.0, abs=1e-9)  # touching the bench
        # Never past half its tipping angle in the direction it leans.
        up = s.T_o2b_true[:3, 2]
        direction = math.atan2(up[1], up[0]) - math.atan2(s.T_o2b_true[1, 0], s.T_o2b_true[0, 0])
        assert lean <= 0.5 * stance.tip_angle_deg(direction) + 1e-6
    assert max(leans) > 2.0


def test_depth_model_and_noise_level_are_drawn_per_sample() -> None:
    rc = RandomisationConfig(depth_models=("time_of_flight", "structured_light",
                                           "active_stereo"), noise_scale=(0.5, 2.0))
    lab = Lab(dataclasses.replace(LabConfig(object="mug", camera=SMALL), randomise=rc), nthreads=1)
    seen = set()
    for i in range(10):
        s = lab.sample(np.random.default_rng([6, i]))
        seen.add(s.depth_model)
        assert 0.5 <= s.noise_scale <= 2.0
    assert seen == {"time_of_flight", "structured_light", "active_stereo"}


def test_table_looks_and_the_table_reaching_beyond_the_workspace() -> None:
    rc = RandomisationConfig(table_looks=("wood",), table_margin_m=(0.2, 0.3))
    lab = _lab(rc)
    s = lab.sample(np.random.default_rng([7, 0]))
    frame_static = (s.depth_exact_m > 0) & ~s.object_mask
    P = _points_b(s, frame_static, lab.T_c2b)
    top = np.abs(P[:, 2]) < 1e-4
    assert P[top, 0].min() < -0.19 and P[top, 0].max() > 1.19  # beyond the 1 x 0.5 m area
    assert P[top, 1].min() < -0.19
    rgb = s.rgb.reshape(-1, 3)[(frame_static.reshape(-1)
                                & np.isfinite(s.depth_exact_m.reshape(-1)))][top]
    assert rgb[:, 0].mean() > rgb[:, 2].mean() + 20  # brown, not the white board
    assert rgb.std(axis=0).mean() > 5  # grain and seams
    plain = Lab(LabConfig(object="mug", camera=SMALL, noise=NoiseConfig.off()), nthreads=1)
    p = plain.sample(np.random.default_rng([7, 0]))
    white = p.rgb[(plain.render([]).body_index == STATIC) & (p.depth_exact_m < 1.5)]
    assert np.abs(white.astype(float).mean(0) - BENCH_RGB).max() < 80  # the paper's board


@pytest.mark.parametrize("look", TABLE_LOOKS)
def test_each_table_look_is_a_coherent_surface(look: str) -> None:
    g = np.stack(np.meshgrid(np.linspace(0, 1, 60), np.linspace(0, 0.5, 30)), -1).reshape(-1, 2)
    a = table_albedo(look, g, np.random.default_rng(0))
    b = table_albedo(look, g, np.random.default_rng(1))
    assert a.shape == (len(g), 3) and a.min() >= 0 and a.max() <= 1
    assert not np.array_equal(a, b)  # drawn per sample
    with pytest.raises(ConfigError, match="table look"):
        table_albedo("marble", g, np.random.default_rng(0))


def test_light_is_drawn_per_sample() -> None:
    lab = _lab(RandomisationConfig(light=True))
    a = lab.sample(np.random.default_rng([8, 0]))
    b = lab.sample(np.random.default_rng([8, 1]))
    mean = [float(s.rgb[s.object_mask].mean()) for s in (a, b)]
    assert abs(mean[0] - mean[1]) > 1.0


def test_off_is_the_fixed_lab_and_presets_are_valid() -> None:
    assert not RandomisationConfig().active and RandomisationConfig.sim2real().active
    assert RANDOMISATION_PRESETS["none"] == RandomisationConfig()
    fixed = Lab(LabConfig(object="mug", camera=SMALL), nthreads=1)
    off = Lab(LabConfig(object="mug", camera=SMALL, randomise=RandomisationConfig()), nthreads=1)
    a, b = (lab.sample(np.random.default_rng([9, 0])) for lab in (fixed, off))
    assert np.array_equal(a.depth_m, b.depth_m, equal_nan=True) and np.array_equal(a.rgb, b.rgb)
    sim = Lab(LabConfig(object="mug", camera=SMALL, randomise=RandomisationConfig.sim2real()),
              nthreads=1)
    s = sim.sample(np.random.default_rng([9, 0]))
    assert s.n_object_px > 0 and np.linalg.norm(invert(s.T_c2b) @ sim.T_c2b - np.eye(4)) > 0


@pytest.mark.parametrize(
    ("kw", "needle"),
    [
        ({"bench_height_m": -0.01}, "bench_height_m"),
        ({"bench_tilt_deg": 20.0}, "bench_tilt_deg"),
        ({"depth_models": ("sonar",)}, "depth_models: unknown ['sonar']"),
        ({"noise_scale": (2.0, 1.0)}, "noise_scale"),
        ({"table_looks": ("marble",)}, "table_looks"),
        ({"table_margin_m": (0.5, 0.1)}, "table_margin_m"),
    ],
)
def test_bad_randomisation_is_refused(kw: dict, needle: str) -> None:
    with pytest.raises(ConfigError, match=needle.replace("[", r"\[").replace("]", r"\]")):
        RandomisationConfig(**kw)
