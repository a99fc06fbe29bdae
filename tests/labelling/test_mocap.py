"""MoCap CSV readers: Motive exports (y up) and plain CSVs, round trips, bad input, fuzzing."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from posevox.errors import InputError, PoseVoxError
from posevox.frames import yaw_deg_from_T
from posevox.labelling.mocap import (
    MocapTrack,
    read_mocap,
    read_motive_csv,
    read_plain_csv,
    write_motive_csv,
    write_plain_csv,
)


def _track(n: int = 40, seed: int = 0) -> MocapTrack:
    rng = np.random.default_rng(seed)
    s = (np.arange(n) * 1e9 / 120).astype(np.int64)
    P = rng.uniform(0, 1, (n, 3))
    Q = Rotation.random(n, random_state=seed).as_quat()
    P[5], Q[5] = np.nan, np.nan  # tracking lost in one frame
    return MocapTrack(s, P, Q, np.arange(n))


def _same(a: MocapTrack, b: MocapTrack) -> None:
    assert np.abs(a.stamp_ns - b.stamp_ns).max() <= 1000  # Motive writes microseconds
    np.testing.assert_array_equal(a.tracked, b.tracked)
    np.testing.assert_allclose(a.position_m[a.tracked], b.position_m[b.tracked], atol=1e-6)
    ra, rb = Rotation.from_quat(a.quat_xyzw[a.tracked]), Rotation.from_quat(b.quat_xyzw[b.tracked])
    assert (ra.inv() * rb).magnitude().max() < 1e-6


@pytest.mark.parametrize("fmt", ["motive", "plain"])
def test_round_trip(tmp_path: Path, fmt: str) -> None:
    tr = _track()
    path = tmp_path / "m.csv"
    if fmt == "motive":
        write_motive_csv(path, tr, rigid_body="mug", frame_rate_hz=120)
    else:
        write_plain_csv(path, tr)
    back = read_mocap(path)  # format detected from the first line
    _same(tr, back)
    assert back.source == str(path)


def test_motive_y_up_turns_to_z_up(tmp_path: Path) -> None:
    # A Motive export (y up): the body turned 30 deg about the up axis Y, 0.1 m above the floor,
    # at X = 0.4, Z = -0.2. In the base frame (z up): yaw 30, z 0.1, (x, y) = (0.4, 0.2).
    q = Rotation.from_euler("y", 30, degrees=True).as_quat()
    text = (
        "Format Version,1.23,Take Name,t,Rotation Type,Quaternion,Length Units,Millimeters\n\n"
        ",Type,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body,"
        "Rigid Body,Marker\n"
        ",Name,other,mug,mug,mug,mug,mug,mug,mug,mug:Marker1\n"
        ",ID,2,1,1,1,1,1,1,1\n"
        ",,Position,Rotation,Rotation,Rotation,Rotation,Position,Position,Position\n"
        "Frame,Time (Seconds),X,X,Y,Z,W,X,Y,Z,X\n"
    )
    for k in range(3):
        text += f"{k},{k / 100:.6f},9,{q[0]},{q[1]},{q[2]},{q[3]},400,100,-200,1\n"
    text += "3,0.030000,9,,,,,,,,1\n"  # body lost, the other columns still there
    (tmp_path / "m.csv").write_text(text)
    tr = read_motive_csv(tmp_path / "m.csv", rigid_body="mug")
    np.testing.assert_allclose(tr.position_m[0], [0.4, 0.2, 0.1], atol=1e-9)
    assert yaw_deg_from_T(tr.T_o2b(0)) == pytest.approx(30.0)
    assert tr.T_o2b(0)[2, 2] == pytest.approx(1.0)  # upright
    assert tr.tracked.tolist() == [True, True, True, False]
    z_up = read_motive_csv(tmp_path / "m.csv", rigid_body="mug", up_axis="z")
    np.testing.assert_allclose(z_up.position_m[0], [0.4, 0.1, -0.2], atol=1e-9)
    with pytest.raises(InputError, match=r"several rigid bodies \(mug, other\); choose one"):
        read_motive_csv(tmp_path / "m.csv")
    with pytest.raises(InputError, match="no rigid body 'cup'"):
        read_motive_csv(tmp_path / "m.csv", rigid_body="cup")
    with pytest.raises(InputError, match="rigid body 'other' lacks column"):
        read_motive_csv(tmp_path / "m.csv", rigid_body="other")


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("stamp_ns,x,y,z,qx,qy,qz\n1,0,0,0,0,0,0\n", r"line 1: missing column\(s\) qw"),
        (
            "stamp_ns,x,y,z,qx,qy,qz,qw\n2,0,0,0,0,0,0,1\n1,0,0,0,0,0,0,1\n",
            "line 3: time .* is not after .*strictly increasing",
        ),
        (
            "stamp_ns,x,y,z,qx,qy,qz,qw\n1,0,0,0,0,0,0,1\n2,a,0,0,0,0,0,1\n",
            "line 3: x 'a' is not a number",
        ),
        (
            "stamp_ns,x,y,z,qx,qy,qz,qw\n1,0,0,0,0,0,0,1\n2.5,0,0,0,0,0,0,1\n",
            "line 3: stamp_ns '2.5' is not an integer",
        ),
        ("stamp_ns,x,y,z,qx,qy,qz,qw\n1,0,0,0,0,0,0,1\n2,0,0\n", "line 3: 3 cells"),
        (
            "stamp_ns,x,y,z,qx,qy,qz,qw\n1,0,0,0,0,0,0,0\n2,0,0,0,0,0,0,1\n",
            "line 2: quaternion norm",
        ),
        ("", "empty file"),
    ],
)
def test_plain_csv_errors_name_the_line(tmp_path: Path, text: str, match: str) -> None:
    (tmp_path / "p.csv").write_text(text)
    with pytest.raises(InputError, match=rf"p\.csv: .*{match}"):
        read_plain_csv(tmp_path / "p.csv")


def test_motive_errors(tmp_path: Path) -> None:
    tr = _track()
    write_motive_csv(tmp_path / "m.csv", tr, rigid_body="mug", frame_rate_hz=120)
    lines = (tmp_path / "m.csv").read_text().splitlines()
    (tmp_path / "e.csv").write_text(lines[0].replace("Quaternion", "XYZ") + "\n")
    with pytest.raises(InputError, match="rotation type 'XYZ'; expected a Quaternion export"):
        read_motive_csv(tmp_path / "e.csv")
    swapped = [*lines[:9], lines[10], lines[9], *lines[11:]]
    (tmp_path / "s.csv").write_text("\n".join(swapped) + "\n")
    with pytest.raises(InputError, match=r"line 11: time 0\.016667000 s is not after"):
        read_motive_csv(tmp_path / "s.csv")
    (tmp_path / "h.csv").write_text("\n".join([*lines[:1], *lines[7:]]) + "\n")
    with pytest.raises(InputError, match="Frame,Time"):
        read_motive_csv(tmp_path / "h.csv")


@pytest.mark.parametrize("fmt", ["motive", "plain"])
@settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(data=st.data())
def test_truncated_and_mutated_csv_raise_named_errors(
    tmp_path_factory: pytest.TempPathFactory, fmt: str, data: st.DataObject
) -> None:
    root = tmp_path_factory.mktemp("csv")
    path = root / "m.csv"
    tr = _track(12)
    if fmt == "motive":
        write_motive_csv(path, tr, rigid_body="mug", frame_rate_hz=120)
    else:
        write_plain_csv(path, tr)
    blob = bytearray(path.read_bytes())
    if data.draw(st.booleans(), label="truncate"):
        blob = blob[: data.draw(st.integers(0, len(blob) - 1), label="cut")]
    else:
        for _ in range(data.draw(st.integers(1, 6), label="n")):
            i = data.draw(st.integers(0, len(blob) - 1), label="at")
            blob[i] = data.draw(st.sampled_from(list(b",\n-.0123456789eXnan\xff ")), label="b")
    path.write_bytes(bytes(blob))
    try:
        back = read_mocap(path)
    except PoseVoxError as err:
        assert str(path) in str(err) and "\n" not in str(err)
    else:
        assert (np.diff(back.stamp_ns) > 0).all()
        q = back.quat_xyzw[back.tracked]
        np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-9)
