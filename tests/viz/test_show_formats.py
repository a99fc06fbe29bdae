"""show writes the format its --out names (or refuses it), and says what to do with a file."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from posevox.cli.main import main
from posevox.data import DatasetInfo, DatasetWriter
from posevox.viz.common import no_data_background, over_no_data


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("show") / "ds"
    T = np.array([[1.0, 0, 0, 0.5], [0, -1, 0, 0.25], [0, 0, -1, 1.0], [0, 0, 0, 1]])
    rng = np.random.default_rng(0)
    with DatasetWriter(root, DatasetInfo(object="box", T_c2b=T)) as w:
        for _ in range(2):
            P = np.hstack([rng.uniform([-0.3, -0.2, 0.9], [0.3, 0.2, 1.0], (500, 3)),
                           rng.random((500, 3))]).astype(np.float32)
            w.add_cloud(P, 0.5, 0.25, 10.0)
    return root


@pytest.mark.parametrize(("name", "magic"), [("s.png", b"\x89PNG"), ("s.jpg", b"\xff\xd8"),
                                             ("s.pdf", b"%PDF"), ("s.svg", b"<?xml")])
def test_show_writes_the_format_of_the_suffix(
    data: Path, tmp_path: Path, name: str, magic: bytes, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["show", str(data), "--samples", "1", "--out", str(tmp_path / name)]) == 0
    assert (tmp_path / name).read_bytes()[: len(magic)] == magic
    capsys.readouterr()


def test_show_refuses_unknown_suffix_and_a_file(
    data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["show", str(data), "--out", str(tmp_path / "s.gif")]) == 2
    err = capsys.readouterr().err
    assert "unknown picture type '.gif'" in err and not (tmp_path / "s.gif").exists()
    cloud = data / "clouds" / "000000.ply"
    assert main(["show", str(cloud), "--out", str(tmp_path / "s.png")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "a file, not a dataset folder" in err and "posevox predict RUN" in err


def test_no_data_is_neither_black_nor_white() -> None:
    bg = no_data_background((16, 16))
    assert bg.min() > 0.7 and bg.max() < 0.97  # a dark mug and a white box both stand out
    rgba = np.zeros((16, 16, 4), np.float32)
    rgba[:8, :, :3] = 0.05
    rgba[:8, :, 3] = 1.0
    img = over_no_data(rgba)
    assert np.allclose(img[:8], 0.05) and np.allclose(img[8:], bg[8:])
