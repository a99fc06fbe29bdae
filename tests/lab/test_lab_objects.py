"""Lab objects: built-ins follow the object-frame convention; user meshes load or fail clearly."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from posevox.errors import InputError
from posevox.lab import Lab, LabConfig, NoiseConfig, load_mesh, make_object, object_names
from posevox.lab.objects import corner_colours

YCB = Path(__file__).resolve().parents[2] / ".." / "shared" / "assets" / "ycb"


def test_builtins_are_the_papers_four() -> None:
    assert object_names() == ["detergent", "watering_pot", "mug", "ladle"]


@pytest.mark.parametrize("name", object_names())
def test_builtin_follows_the_object_frame(name: str) -> None:
    mesh = make_object(name)
    V = np.asarray(mesh.vertices)
    assert abs(V[:, 2].min()) < 1e-9  # resting on z = 0
    r = np.hypot(V[:, 0], V[:, 1])
    assert r.max() <= 0.15  # fits the paper's 30 x 30 cm rotation crop around its axis
    # The prominent feature points along +x: the object reaches much further to +x than -x,
    # and is mirror-symmetric about the xz plane (so yaw 0 is unambiguous).
    assert V[:, 0].max() > -V[:, 0].min() + 0.02
    assert abs(V[:, 1].max() + V[:, 1].min()) < 1e-3
    rgb = corner_colours(mesh)
    assert rgb.shape == (len(mesh.faces), 3, 3)
    assert len(np.unique(rgb.reshape(-1, 3), axis=0)) >= 2  # more than one colour


def test_unknown_object_names_itself() -> None:
    with pytest.raises(InputError, match="teapot"):
        make_object("teapot")
    with pytest.raises(InputError, match="teapot"):
        Lab(LabConfig(object="teapot"))


def test_missing_mesh_names_the_file(tmp_path: Path) -> None:
    missing = tmp_path / "nope.ply"
    with pytest.raises(InputError, match=r"nope\.ply"):
        make_object(str(missing))


def test_unreadable_mesh_names_the_file(tmp_path: Path) -> None:
    bad = tmp_path / "garbage.ply"
    bad.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 9\nend_header\n\x00")
    with pytest.raises(InputError, match=r"garbage\.ply"):
        load_mesh(bad)


@pytest.mark.skipif(not YCB.is_dir(), reason="../shared/assets/ycb is not present (no shared/)")
def test_ycb_scan_loads_with_colour_and_renders() -> None:
    path = YCB / "025_mug.ply"
    mesh = load_mesh(path)
    assert len(mesh.faces) > 1000
    rgb = corner_colours(mesh)
    assert rgb.std() > 0.01  # real vertex colour, not the grey fallback
    lab = Lab(LabConfig(object=str(path), noise=NoiseConfig.off(), markers=False))
    s = lab.sample(np.random.default_rng([0, 0]), pose=(0.5, 0.25, 0.0))
    assert s.object_mask.sum() > 200
