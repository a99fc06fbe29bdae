"""Strategy files (grasp-strategies/1) and teaching: round trips, bad files, the paper's formula."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from posevox.errors import InputError
from posevox.frames import T_from_Rt, T_from_xyz_yaw, compose, invert, plan_grasp
from posevox.grasp.planning import upright_pose
from posevox.grasp.strategies import (
    ANY,
    GraspStrategy,
    StrategySet,
    YawDependence,
    builtin_strategies_path,
    find_strategies,
    load_strategies,
    save_strategies,
)
from posevox.grasp.teach import add_strategy, teach_strategy
from posevox.lab.objects import object_names


def _random_T(rng: np.random.Generator) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return T_from_Rt(Rotation.random(random_state=int(rng.integers(1 << 30))).as_matrix(),
                     rng.uniform(-0.5, 0.5, 3))


def test_every_built_in_object_ships_strategies() -> None:
    for name in object_names():
        path = builtin_strategies_path(name)
        assert path is not None, name
        s = find_strategies(name)
        assert s.object == name and len(s.strategies) >= 1
        for st in s.strategies:
            # a gripper pose near the object, its intermediate pose 5-20 cm away from it
            assert np.linalg.norm(st.T_g2o[:2, 3]) < 0.15
            assert 0.05 <= np.linalg.norm(st.T_pre2o[:3, 3] - st.T_g2o[:3, 3]) <= 0.2


def test_save_load_round_trip_and_hand_written_rpy(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    s = StrategySet("025_mug", (GraspStrategy("a", _random_T(rng), _random_T(rng), "n"),
                                GraspStrategy("b", _random_T(rng), _random_T(rng))))
    save_strategies(tmp_path / "s.yaml", s)
    back = load_strategies(tmp_path / "s.yaml")
    assert back.names() == ["a", "b"] and back.object == "025_mug"
    for x, y in zip(s.strategies, back.strategies):
        np.testing.assert_allclose(x.T_g2o, y.T_g2o, atol=1e-8)
        np.testing.assert_allclose(x.T_pre2o, y.T_pre2o, atol=1e-8)
    (tmp_path / "h.yaml").write_text(
        "format: grasp-strategies/1\nobject: ladle\nstrategies:\n- name: top\n"
        "  T_g2o: {xyz_m: [0.1, 0, 0.08], rpy_deg: [180, 0, 0]}\n"
        "  T_pre2o: {xyz_m: [0.1, 0, 0.18], rpy_deg: [180, 0, 0]}\n")
    h = load_strategies(tmp_path / "h.yaml").strategies[0]
    # top-down: the gripper's approach axis (z) points down, its y opposite the object's
    np.testing.assert_allclose(h.T_g2o[:3, 2], [0, 0, -1], atol=1e-12)
    np.testing.assert_allclose(h.T_g2o[:3, 1], [0, -1, 0], atol=1e-12)
    # the mesh path of a user object matches a file taught for its stem
    assert find_strategies("/some/where/025_mug.ply", tmp_path / "s.yaml").object == "025_mug"


@pytest.mark.parametrize(
    ("body", "needle"),
    [
        ("format: grasp-strategies/1\nobject: x\nstrategies: [\n", "not valid YAML"),
        ("format: other/1\nobject: x\nstrategies: []\n", "format"),
        ("format: grasp-strategies/1\nobject: x\nstrategies: []\n", "non-empty"),
        ("format: grasp-strategies/1\nobject: x\nstrategies:\n- name: a\n"
         "  T_g2o: [[2,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]\n"
         "  T_pre2o: [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]\n", "not a rotation"),
        ("format: grasp-strategies/1\nobject: x\nstrategies:\n- name: a\n"
         "  T_g2o: [[1,0,0],[0,1,0],[0,0,1]]\n  T_pre2o: {xyz_m: [0,0,0]}\n", "4x4"),
        ("format: grasp-strategies/1\nobject: x\nstrategies:\n"
         "- {name: a, T_g2o: {xyz_m: [0,0,0]}, T_pre2o: {xyz_m: [0,0,0]}}\n"
         "- {name: a, T_g2o: {xyz_m: [0,0,0]}, T_pre2o: {xyz_m: [0,0,0]}}\n", "used twice"),
        ("format: grasp-strategies/1\nobject: x\nstrategies:\n"
         "- {name: a, T_g2o: {xyz_m: [0,0,0]}}\n", "missing T_pre2o"),
    ],
)
def test_bad_strategy_files_are_refused_in_one_line(tmp_path: Path, body: str, needle: str) -> None:
    p = tmp_path / "bad.yaml"
    p.write_text(body)
    with pytest.raises(InputError) as e:
        load_strategies(p)
    msg = str(e.value)
    assert str(p) in msg and needle in msg and "\n" not in msg


def test_yaw_dependence_round_trips_and_old_files_read_as_before(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    deps = [YawDependence(ANY, (-0.0207, 0.0173)), YawDependence(2, (0.0, 0.01), 12.5),
            YawDependence(1, (0.0, 0.0), 20.0), YawDependence()]
    s = StrategySet("025_mug", tuple(GraspStrategy(f"s{i}", _random_T(rng), _random_T(rng),
                                                   yaw=d) for i, d in enumerate(deps)))
    save_strategies(tmp_path / "s.yaml", s)
    text = (tmp_path / "s.yaml").read_text()
    assert "symmetry: any" in text and text.count("yaw:") == 3  # the default is not written
    back = load_strategies(tmp_path / "s.yaml")
    assert [x.yaw for x in back.strategies] == deps
    assert back.strategies[0].yaw.free and back.strategies[0].yaw.describe() == "any yaw"
    assert back.strategies[1].yaw.describe() == "order 2 (+-12.5 deg)"
    # a file without the field (as written before it existed): needs the yaw, no tolerance
    (tmp_path / "old.yaml").write_text(
        "format: grasp-strategies/1\nobject: ladle\nstrategies:\n- name: top\n"
        "  T_g2o: {xyz_m: [0.1, 0, 0.08], rpy_deg: [180, 0, 0]}\n"
        "  T_pre2o: {xyz_m: [0.1, 0, 0.18], rpy_deg: [180, 0, 0]}\n")
    old = load_strategies(tmp_path / "old.yaml").strategies[0].yaw
    assert old == YawDependence() and not old.declared and old.turns_deg(30.0) == [0.0]
    # hand-written, flow style, 'any' in capitals
    (tmp_path / "h.yaml").write_text(
        "format: grasp-strategies/1\nobject: mug\nstrategies:\n- name: rim\n"
        "  T_g2o: {xyz_m: [-0.039, 0, 0.088], rpy_deg: [180, 0, 90]}\n"
        "  T_pre2o: {xyz_m: [-0.039, 0, 0.188], rpy_deg: [180, 0, 90]}\n"
        "  yaw: {symmetry: ANY}\n")
    assert load_strategies(tmp_path / "h.yaml").strategies[0].yaw == YawDependence(ANY)


_HEAD = ("format: grasp-strategies/1\nobject: x\nstrategies:\n- name: rim\n"
         "  T_g2o: {xyz_m: [0, 0, 0.1]}\n  T_pre2o: {xyz_m: [0, 0, 0.2]}\n")


@pytest.mark.parametrize(
    ("yaw", "needle"),
    [
        ("  yaw: {symmetry: two}\n", "symmetry 'two': expected a whole number >= 1 or any"),
        ("  yaw: {symmetry: 0}\n", "symmetry 0"),
        ("  yaw: {symmetry: 2.5}\n", "symmetry 2.5"),
        ("  yaw: {symmetry: true}\n", "symmetry True"),
        ("  yaw: {symmetry: any, axis_xy_m: [0.1]}\n", "axis_xy_m must be two finite"),
        ("  yaw: {axis_xy_m: here}\n", "axis_xy_m 'here'"),
        ("  yaw: {tolerance_deg: 200}\n", "tolerance_deg must be in [0, 180)"),
        ("  yaw: {tolerance_deg: wide}\n", "tolerance_deg 'wide'"),
        ("  yaw: {order: 2}\n", "unknown field order"),
        ("  yaw: any\n", "expected a mapping"),
    ],
)
def test_a_yaw_field_that_does_not_parse_is_refused_in_one_line(
        tmp_path: Path, yaw: str, needle: str) -> None:
    p = tmp_path / "bad.yaml"
    p.write_text(_HEAD + yaw)
    with pytest.raises(InputError) as e:
        load_strategies(p)
    msg = str(e.value)
    assert msg.startswith(f"{p}: strategy 'rim': yaw") and needle in msg and "\n" not in msg


def test_a_file_for_another_object_is_refused(tmp_path: Path) -> None:
    p = builtin_strategies_path("ladle")
    with pytest.raises(InputError, match="taught for 'ladle', not for 'mug'"):
        find_strategies("mug", p)
    with pytest.raises(InputError, match="no grasp strategies"):
        find_strategies(str(tmp_path / "thing.ply"))


def test_teaching_then_planning_gives_the_taught_pose_and_moves_rigidly(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    T_b2r = _random_T(rng)
    T_o2b = upright_pose(0.4, 0.3, 37.0)
    T_g2r = _random_T(rng)
    T_pre = _random_T(rng)
    s = teach_strategy("h", T_o2b, T_b2r, T_g2r, T_pre)
    # the paper's formula in posevox's convention
    np.testing.assert_allclose(s.T_g2o, compose(invert(T_o2b), invert(T_b2r), T_g2r), atol=1e-12)
    # planning at the teaching pose gives back the taught gripper poses
    np.testing.assert_allclose(plan_grasp(T_b2r, T_o2b, s.T_g2o), T_g2r, atol=1e-12)
    np.testing.assert_allclose(plan_grasp(T_b2r, T_o2b, s.T_pre2o), T_pre, atol=1e-12)
    # the object moved by D (base frame): the gripper moves rigidly with it
    D = T_from_xyz_yaw(0.1, -0.05, 0.0, np.radians(80.0))
    moved = plan_grasp(T_b2r, D @ T_o2b, s.T_g2o)
    np.testing.assert_allclose(moved, T_b2r @ D @ invert(T_b2r) @ T_g2r, atol=1e-12)
    # and the gripper stays where it was relative to the object
    np.testing.assert_allclose(invert(D @ T_o2b) @ invert(T_b2r) @ moved, s.T_g2o, atol=1e-12)
    # add_strategy keeps the file's other strategies and refuses a duplicate
    add_strategy(tmp_path / "m.yaml", "mug", s)
    add_strategy(tmp_path / "m.yaml", "mug", teach_strategy("r", T_o2b, T_b2r, T_pre, T_g2r))
    assert load_strategies(tmp_path / "m.yaml").names() == ["h", "r"]
    with pytest.raises(InputError, match="already has a strategy 'h'"):
        add_strategy(tmp_path / "m.yaml", "mug", s)
    with pytest.raises(InputError, match="not 'ladle'"):
        add_strategy(tmp_path / "m.yaml", "ladle", s)


def test_a_missing_grasp_extra_names_it(monkeypatch: pytest.MonkeyPatch) -> None:
    import sys

    from posevox.errors import MissingExtraError
    from posevox.lab.physics import CellConfig, RobotCell

    for mod in ("pybullet", "pybullet_utils", "pybullet_utils.bullet_client", "coacd"):
        monkeypatch.setitem(sys.modules, mod, None)  # import of it raises ImportError
    with pytest.raises(MissingExtraError, match=r"pip install 'posevox\[grasp\]'"):
        RobotCell(CellConfig(object="mug"))
