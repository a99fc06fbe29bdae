"""posevox generate / show: wiring to the library, one-line errors, nothing lost on refusal."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from posevox.cli.main import main
from posevox.data import Dataset, DatasetInfo, DatasetWriter


def _run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str]:
    rc = main(list(argv))
    return rc, capsys.readouterr().err


def _one_line_error(err: str, command: str, *needles: str) -> None:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith(f"posevox {command}: error: "), err
    for n in needles:
        assert n in lines[0], err


def test_generate_resume_and_show(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "ds"
    args = ["generate", "--object", "mug", "--n", "3", "--out", str(out), "--no-markers"]
    args += ["--quiet", "--seed", "3"]
    rc, _ = _run(capsys, *args)
    assert rc == 0
    ds = Dataset.open(out)
    assert len(ds) == 3 and ds.info.object == "mug"
    assert ds.info.extra["generator"]["lab"]["markers"] is False
    full = (out / "labels.csv").read_text()
    last_rgb = (out / "rgb" / "000002.png").read_bytes()
    rc, err = _run(capsys, *args)
    assert rc == 2
    _one_line_error(err, "generate", "not empty; use --resume or --overwrite")
    # What a run stopped after two samples leaves: two rows (and maybe the third's files).
    (out / "labels.csv").write_text("".join(full.splitlines(keepends=True)[:3]))
    (out / "rgb" / "000002.png").unlink()
    rc, err = _run(capsys, *args[:-1], "4", "--resume")
    assert rc == 2
    _one_line_error(err, "generate", "does not match")
    rc, err = _run(capsys, *args, "--resume")
    assert rc == 0
    assert (out / "labels.csv").read_text() == full  # the same samples as an unbroken run
    assert err.startswith(f"wrote 1 sample after the 2 already there (3 in all) of 'mug' to {out}")
    rc, err = _run(capsys, *args, "--resume")
    assert rc == 0 and err.startswith("wrote nothing: all 3 samples were there")
    assert (out / "rgb" / "000002.png").read_bytes() == last_rgb
    rc = main(["show", str(out), "--samples", "2", "--out", str(tmp_path / "p.png")])
    assert rc == 0 and (tmp_path / "p.png").stat().st_size > 10_000
    assert capsys.readouterr().out.strip() == str(tmp_path / "p.png")


@pytest.mark.parametrize(
    ("argv", "needles"),
    [
        (["--object", "mug", "--n", "0"], ["--n must be a positive number", "got 0"]),
        (["--object", "mug", "--n", "-5"], ["got -5"]),
        (["--object", "teapot", "--n", "2"], ["unknown object 'teapot'"]),
        (["--object", "missing_mesh.ply", "--n", "2"], ["missing_mesh.ply"]),
        (["--object", "mug", "--n", "2", "--distractors", "99"], ["n_distractors"]),
    ],
)
def test_generate_bad_input(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str], needles: list[str]
) -> None:
    out = tmp_path / "ds"
    rc, err = _run(capsys, "generate", *argv, "--out", str(out), "--quiet")
    assert rc == 2
    _one_line_error(err, "generate", *needles)
    assert not out.exists()


def test_generate_refuses_to_overwrite_foreign_files(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "photos"
    out.mkdir()
    (out / "holiday.jpg").write_bytes(b"precious")
    for extra in ([], ["--overwrite"], ["--resume"]):
        rc, err = _run(
            capsys, "generate", "--object", "mug", "--n", "2", "--out", str(out), "--quiet", *extra
        )
        assert rc == 2, extra
        _one_line_error(err, "generate", str(out))
    assert (out / "holiday.jpg").read_bytes() == b"precious"
    assert sorted(p.name for p in out.iterdir()) == ["holiday.jpg"]
    with pytest.raises(SystemExit):
        main(
            [
                "generate",
                "--object",
                "mug",
                "--n",
                "2",
                "--out",
                str(out),
                "--resume",
                "--overwrite",
            ]
        )


def test_show_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc, err = _run(capsys, "show", str(tmp_path / "nope"), "--out", str(tmp_path / "a.png"))
    assert rc == 2
    _one_line_error(err, "show", "no such dataset folder")
    root = tmp_path / "ds"
    with DatasetWriter(root, DatasetInfo(object="x", T_c2b=np.eye(4))) as w:
        w.add_cloud(np.ones((5, 6), np.float32), 0.5, 0.25, 0.0)
    (root / "labels.csv").write_text("cloud,x_m,y_m,yaw_deg\nclouds/000000.ply,0.5,oops,0\n")
    rc, err = _run(capsys, "show", str(root), "--out", str(tmp_path / "a.png"))
    assert rc == 2
    _one_line_error(err, "show", "labels.csv:2:", "y_m = 'oops' is not a number")
    (root / "labels.csv").write_text("cloud,x_m,y_m,yaw_deg\nclouds/000000.ply,0.5,0.2,0\n")
    (root / "clouds" / "000000.ply").write_bytes(b"ply\nformat ascii 1.0\nelement vertex 3\n")
    rc, err = _run(capsys, "show", str(root), "--out", str(tmp_path / "a.png"))
    assert rc == 2
    _one_line_error(err, "show", "000000.ply: not a readable PLY file")
    rc, err = _run(capsys, "show", str(root), "--samples", "0", "--out", str(tmp_path / "a.png"))
    assert rc == 2
    assert not (tmp_path / "a.png").exists()
