"""Fixtures of the grasp tests: a ring lying on the bench (a user mesh with a hole a finger goes
through), its taught strategy, and a decomposition cache of the test session."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh

from posevox.frames import T_from_Rt, rot_z
from posevox.grasp.strategies import GraspStrategy, StrategySet, save_strategies

RING_R = 0.04  # major radius; the tube is 24 mm thick, the hole 56 mm across


@pytest.fixture(scope="session")
def ring_mesh(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A flat ring (torus) as a coloured PLY: z up, resting on z = 0, 0.024 m high."""
    m = trimesh.creation.torus(major_radius=RING_R, minor_radius=0.012, major_sections=24,
                               minor_sections=8)
    m.apply_translation([0.0, 0.0, 0.012])
    m.visual = trimesh.visual.ColorVisuals(m, vertex_colors=[200, 60, 40, 255])
    path = tmp_path_factory.mktemp("ring") / "ring.ply"
    m.export(path)
    return path


@pytest.fixture(scope="session")
def ring_strategies(ring_mesh: Path) -> Path:
    """A top-down grasp of the ring's tube at +x, fingers closing radially (one in the hole)."""
    R = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]) @ rot_z(0.0)
    s = GraspStrategy("tube", T_from_Rt(R, [RING_R, 0.0, 0.016]),
                      T_from_Rt(R, [RING_R, 0.0, 0.116]), "through the hole")
    path = ring_mesh.parent / "ring_strategies.yaml"
    save_strategies(path, StrategySet("ring", (s,)))
    return path


@pytest.fixture(scope="session")
def cache_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A decomposition cache for the session (never the user's ~/.cache)."""
    return tmp_path_factory.mktemp("posevox_cache")
