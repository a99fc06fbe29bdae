"""The simulated collection session, labelled end to end: labels and drops against the truth."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from posevox.calibration import Calibration, save_calibration
from posevox.cli.main import main
from posevox.data import Dataset
from posevox.errors import InputError
from posevox.frames import angle_diff_deg, apply_T, tilt_deg_from_T, yaw_deg_from_T
from posevox.lab import CameraConfig, Lab, LabConfig
from posevox.lab.recording import RecordingConfig, record_session
from posevox.labelling import LabelSummary, MotionLimits, label_recording
from posevox.sensing.bags import read_bag_clouds
from posevox.sensing.camera import KINECT_V2_DEPTH as K

# A quarter of the Kinect's resolution keeps the session to about a second.
SMALL = K.scaled(0.25)


def _config(n_distractors: int = 0, marker_radius_m: float = 0.004, **kw: Any) -> RecordingConfig:
    lab = LabConfig(
        object="mug",
        camera=CameraConfig(intrinsics=SMALL),
        n_distractors=n_distractors,
        marker_radius_m=marker_radius_m,
    )
    return RecordingConfig(lab=lab, **kw)


# Markers of 12 mm: a few pixels each at a quarter of the Kinect's resolution.
CLUTTERED: dict[str, Any] = {"n_distractors": 3, "marker_radius_m": 0.012}


def _expected(truth: dict[str, Any], limits: MotionLimits) -> list[str | set | None]:
    """Per cloud: the reason the rules must give, or a set of allowed ones near an edge."""
    margin = limits.motion_window_s + 0.03
    edges = [t for rest in truth["rests"] for t in rest]
    out: list[str | set | None] = []
    for f in truth["frames"]:
        t = f["t_s"]
        near_edge = min(abs(t - e) for e in edges) < margin
        reason: str | set | None = None
        for ev in truth["events"]:
            lo, hi = ev["from_s"], ev["to_s"]
            if lo <= t <= hi:
                reason = ev["kind"] if ev["kind"] == "tracking_lost" else "mocap_too_far"
            elif lo - margin < t < hi + margin:
                reason = {None, "tracking_lost", "mocap_too_far", "moving", "tilted"}
        if reason is None:
            if (
                f["speed_m_s"] > 2 * limits.max_speed_m_s
                or f["angular_speed_deg_s"] > 2 * limits.max_angular_speed_deg_s
            ):
                reason = "moving"
            elif near_edge:
                reason = {None, "moving", "tilted"}
            elif f["tilt_deg"] > limits.max_tilt_deg:
                reason = "tilted"
        out.append(reason)
    return out


def _check(summary: LabelSummary, truth: dict[str, Any]) -> dict[str, float]:
    limits = MotionLimits()
    L = summary.labels
    exp = _expected(truth, limits)
    definite = 0
    for k, (got, want) in enumerate(zip(L.reason, exp)):
        if isinstance(want, set):
            assert got in want, (k, truth["frames"][k]["t_s"], got, want)
        else:
            definite += 1
            assert got == want, (k, truth["frames"][k]["t_s"], got, want)
    assert definite >= 0.6 * len(exp)
    for reason in ("tracking_lost", "mocap_too_far", "moving", "tilted"):
        assert summary.dropped[reason] > 0
    err_mm, err_deg = [], []
    for k in np.nonzero(L.kept)[0].tolist():
        T = np.array(truth["frames"][k]["T_o2b"])
        err_mm.append(np.linalg.norm(L.T_o2b[k][:2, 3] - T[:2, 3]) * 1000)
        err_deg.append(abs(float(angle_diff_deg(yaw_deg_from_T(L.T_o2b[k]), yaw_deg_from_T(T)))))
    return {
        "max_mm": max(err_mm),
        "max_deg": max(err_deg),
        "offset_ms": abs(summary.clock.offset_ns - truth["clock_offset_ns"]) / 1e6,
    }


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    root = tmp_path_factory.mktemp("session")
    return root, record_session(_config(), root, seed=0)


def test_recording_looks_like_hardware(session: tuple[Path, dict[str, Any]]) -> None:
    root, truth = session
    clouds = read_bag_clouds(root / "clouds.bag", "/kinect2/sd/points")
    assert len(clouds) == len(truth["frames"])
    assert clouds[0].shape == (SMALL.height, SMALL.width)
    assert [c.stamp_ns for c in clouds] == [f["stamp_ns"] for f in truth["frames"]]
    assert (root / "mocap.csv").read_text().startswith("Format Version")
    assert truth["clock_offset_ns"] > 1_600_000_000 * 10**9  # take time vs the camera's epoch


@pytest.fixture(scope="module")
def cluttered(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    root = tmp_path_factory.mktemp("cluttered")
    return root, record_session(_config(**CLUTTERED), root, seed=1)


def test_distractors_stay_put_and_leaning_frames_show_marker_voids(
    cluttered: tuple[Path, dict[str, Any]],
) -> None:
    root, truth = cluttered
    clouds = read_bag_clouds(root / "clouds.bag", "/kinect2/sd/points")
    layout = [np.array(T) for T in truth["distractors_T_d2b"]]
    assert len(layout) >= 2
    lab = Lab(_config(**CLUTTERED).lab)
    assert len(lab.place_distractors(np.random.default_rng(0), n=0)) == 0
    T_c2b = np.array(truth["T_c2b"])
    # Each distractor is seen, in the same place, in the first and the last cloud.
    for c in (clouds[0], clouds[-1]):
        P = c.points[np.isfinite(c.points[:, 0]), :3].astype(np.float64)
        P_b = apply_T(T_c2b, P)
        for T in layout:
            near = np.hypot(P_b[:, 0] - T[0, 3], P_b[:, 1] - T[1, 3]) < 0.02
            assert (near & (P_b[:, 2] > 0.02)).sum() >= 3
    # The object never comes within its radius of a distractor.
    for f in truth["frames"]:
        xy = np.array(f["T_o2b"])[:2, 3]
        for T in layout:
            assert np.hypot(*(xy - T[:2, 3])) > lab.object_radius_m
    # A leaning frame is the lab's capture of the marked object: markers leave voids.
    k = next(i for i, f in enumerate(truth["frames"]) if f["tilt_deg"] > 10)
    s = lab.capture(np.array(truth["frames"][k]["T_o2b"]), np.random.default_rng(0))
    assert s.marker_mask.sum() >= 3 and np.isnan(s.depth_m[s.marker_mask]).all()
    z_bag = clouds[k].points[:, 2].reshape(SMALL.height, SMALL.width)
    assert np.isnan(z_bag[s.marker_mask]).mean() > 0.8  # the recorded frame has the voids too
    assert float(tilt_deg_from_T(s.T_o2b_mocap)) == pytest.approx(truth["frames"][k]["tilt_deg"],
                                                                 abs=0.2)


def test_labelling_among_distractors_with_the_offset_given(
    cluttered: tuple[Path, dict[str, Any]], tmp_path: Path
) -> None:
    # Given, not estimated: the centroid motion profile of the estimator is blurred by static
    # clutter that the object occludes (correlation below its 0.5 floor on this session).
    root, truth = cluttered
    from posevox.labelling import LabelConfig

    summary = label_recording(
        root / "mocap.csv",
        root / "clouds.bag",
        truth["topic"],
        np.array(truth["T_c2b"]),
        "mug",
        tmp_path / "ds",
        cfg=LabelConfig(clock_offset_s=truth["clock_offset_ns"] / 1e9),
    )
    errs = _check(summary, truth)
    assert errs["max_mm"] < 1.0 and errs["max_deg"] < 0.5, errs


def test_labelling_recovers_the_truth(session: tuple[Path, dict[str, Any]], tmp_path: Path) -> None:
    root, truth = session
    summary = label_recording(
        root / "mocap.csv",
        root / "clouds.bag",
        truth["topic"],
        np.array(truth["T_c2b"]),
        "mug",
        tmp_path / "ds",
    )
    errs = _check(summary, truth)
    assert errs["max_mm"] < 1.0 and errs["max_deg"] < 0.5, errs
    assert errs["offset_ms"] < 20.0, errs  # 20 ms at the 2 cm/s speed limit: 0.4 mm
    ds = Dataset.open(tmp_path / "ds")
    assert len(ds) == summary.kept
    kept = np.nonzero(summary.labels.kept)[0]
    assert [s.stamp_ns for s in ds.samples] == [truth["frames"][k]["stamp_ns"] for k in kept]
    assert ds.load_cloud(0).shape == (SMALL.height, SMALL.width)
    np.testing.assert_allclose(ds.info.T_c2b, np.array(truth["T_c2b"]))
    assert ds.info.extra["labelling"]["dropped"] == summary.dropped


def test_given_offset_gives_the_same_labels(
    session: tuple[Path, dict[str, Any]], tmp_path: Path
) -> None:
    root, truth = session
    from posevox.labelling import LabelConfig

    cfg = LabelConfig(clock_offset_s=truth["clock_offset_ns"] / 1e9)
    summary = label_recording(
        root / "mocap.csv",
        root / "clouds.bag",
        truth["topic"],
        np.array(truth["T_c2b"]),
        "mug",
        tmp_path / "ds",
        cfg=cfg,
    )
    assert not summary.clock.estimated
    errs = _check(summary, truth)
    assert errs["max_mm"] < 1.0 and errs["max_deg"] < 0.5


def test_label_a_damaged_or_cut_bag(
    session: tuple[Path, dict[str, Any]], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import shutil
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "sensing"))
    from damaged_recordings import corrupt_ros1_chunk, ros1_chunks

    root, truth = session
    calib = tmp_path / "calib.yaml"
    save_calibration(calib, Calibration(T_c2b=np.array(truth["T_c2b"])))
    bag = tmp_path / "clouds.bag"
    shutil.copy(root / "clouds.bag", bag)
    chunks = ros1_chunks(bag, "none")
    n = sum(len(c.stamps) for c in chunks)
    corrupt_ros1_chunk(bag, chunks[1], "none")  # its second cloud's record: that cloud lost
    argv = ["label", "--mocap", str(root / "mocap.csv"), "--clouds", str(bag), "--topic",
            truth["topic"], "--calib", str(calib), "--object", "mug", "--out",
            str(tmp_path / "ds")]
    assert main(argv) == 2  # a damaged recording: the dataset written, the status says so
    printed = capsys.readouterr().out
    assert f"note: {bag}: chunk 1 at byte {chunks[1].pos}" in printed
    assert "damaged recording: 1 cloud lost" in printed
    info = json.loads((tmp_path / "ds" / "dataset.json").read_text())["labelling"]
    assert info["n_clouds"] == n - 1 and info["lost"] == 1
    assert chunks[1].stamps[1] not in {s.stamp_ns for s in Dataset.open(tmp_path / "ds").samples}
    cut = tmp_path / "cut.bag"  # what a killed rosbag record leaves: every whole cloud labelled
    cut.write_bytes((root / "clouds.bag").read_bytes()[: chunks[-2].record_ends[0] + 10])
    argv[argv.index("--clouds") + 1], argv[-1] = str(cut), str(tmp_path / "ds_cut")
    assert main(argv) == 0
    assert "cut short at" in capsys.readouterr().out
    info = json.loads((tmp_path / "ds_cut" / "dataset.json").read_text())["labelling"]
    assert info["n_clouds"] == sum(len(c.stamps) for c in chunks[:-2]) + 1
    assert info["lost"] == 0


def test_bad_input_leaves_nothing_behind(
    session: tuple[Path, dict[str, Any]], tmp_path: Path
) -> None:
    root, truth = session
    with pytest.raises(InputError, match=r"clouds\.bag: no topic '/nope'"):
        label_recording(
            root / "mocap.csv",
            root / "clouds.bag",
            "/nope",
            np.array(truth["T_c2b"]),
            "mug",
            tmp_path / "ds",
        )
    assert list(tmp_path.iterdir()) == []
    # A cut MoCap file: the named error, and DATASET untouched.
    lines = (root / "mocap.csv").read_text().splitlines()
    n = len(lines) // 2
    cut = [*lines[:n], ",".join(lines[n].split(",")[:3])]  # cut in the middle of a row
    (tmp_path / "cut.csv").write_text("\n".join(cut))
    with pytest.raises(InputError, match=rf"cut\.csv: line {n + 1}: 3 cells, expected at least"):
        label_recording(
            tmp_path / "cut.csv",
            root / "clouds.bag",
            truth["topic"],
            np.array(truth["T_c2b"]),
            "mug",
            tmp_path / "ds",
        )
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cut.csv"]


def test_cli_label_plain_csv_mcap_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    truth = record_session(
        _config(mocap_format="plain", bag_format="mcap", n_placements=8, clock_offset_s=-0.0413),
        tmp_path / "rec",
        seed=3,
    )
    calib = tmp_path / "calib.yaml"
    save_calibration(calib, Calibration(T_c2b=np.array(truth["T_c2b"])))
    out = tmp_path / "ds"
    argv = [
        "label",
        "--mocap",
        truth["mocap"],
        "--clouds",
        truth["recording"],
        "--topic",
        truth["topic"],
        "--calib",
        str(calib),
        "--object",
        "mug",
        "--out",
        str(out),
        "--json",
    ]
    assert main(argv) == 0
    res = json.loads(capsys.readouterr().out)
    assert set(res) >= {"kept", "dropped"}
    assert res["kept"] == len(Dataset.open(out))
    assert res["kept"] + sum(res["dropped"].values()) == len(truth["frames"])
    assert abs(res["clock_offset_ns"] - truth["clock_offset_ns"]) < 20e6
    assert main(argv) == 2  # DATASET exists: refused in one line
    assert "use --overwrite" in capsys.readouterr().err
    assert main([*argv, "--overwrite"]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["calib.yaml", "ds", "rec"]
    # What a killed recorder leaves: the MCAP without its summary and footer, a chunk cut in two.
    # label reads every whole message before the cut, labels those, and says so.
    whole = next(Path(truth["recording"]).rglob("*.mcap")).read_bytes()
    cut = tmp_path / "killed.mcap"
    cut.write_bytes(whole[: len(whole) * 2 // 3])
    argv_cut = [*argv[: argv.index("--clouds") + 1], str(cut),
                *argv[argv.index("--clouds") + 2: argv.index("--out") + 1], str(tmp_path / "cut")]
    assert main([a for a in argv_cut if a != "--json"]) == 0
    printed = capsys.readouterr().out
    assert "note: " in printed and "not a complete MCAP" in printed and "cut at" in printed
    info = json.loads((tmp_path / "cut" / "dataset.json").read_text())["labelling"]
    assert 0 < info["n_clouds"] < len(truth["frames"])
    assert any("cut at" in n for n in info["notes"])
    stamps_whole = {s.stamp_ns for s in Dataset.open(out).samples}
    stamps_cut = [s.stamp_ns for s in Dataset.open(tmp_path / "cut").samples]
    assert stamps_cut and set(stamps_cut) <= stamps_whole
