"""bench/zoo.py's cache key: a mesh given as a file is in it by its bytes, so that a scan
re-sampled in place (new colours, same path) builds new sets and runs."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import trimesh

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
import zoo
from posevox.lab.generate import GenerateConfig
from posevox.lab.lab import LabConfig


def _box(path: Path, rgb: tuple[int, int, int]) -> None:
    m = trimesh.creation.box(extents=(0.06, 0.04, 0.12))
    m.apply_translation((0.0, 0.0, 0.06))  # standing on z = 0
    m.visual.vertex_colors = np.tile([*rgb, 255], (len(m.vertices), 1)).astype(np.uint8)
    m.export(path)


def test_a_mesh_file_is_keyed_by_its_bytes(tmp_path: Path) -> None:
    mesh = tmp_path / "box.ply"
    _box(mesh, (200, 30, 30))

    def key() -> str:
        gen = GenerateConfig(lab=LabConfig(object=str(mesh)), n=10, seed=0)
        return zoo._key({"generate": zoo._generate_key_dict(gen)})

    first = key()
    assert key() == first  # the same file, the same key
    _box(mesh, (30, 30, 200))  # re-coloured in place
    assert key() != first
    built_in = zoo._generate_key_dict(GenerateConfig(lab=LabConfig(object="mug")))
    assert "object_sha256" not in built_in
