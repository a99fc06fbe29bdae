"""The live viewer (the ``view`` extra): ``posevox run --view FILE.rrd`` writes a recording that
Rerun's SDK reads back with the entity paths, time stamps and poses of the run; predict,
evaluate and show log theirs; the web viewer is served from the installed package; without
the extra the message names it."""

from __future__ import annotations

import json
import socket
import sys
import urllib.request
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "training"))
from synthetic_scenes import camera_T_c2b, scene_points_c, write_dataset

from posevox.cli.main import main
from posevox.frames import rot_z
from posevox.sensing.bags import write_bag_clouds
from posevox.sensing.cloud import PointCloud

rr = pytest.importorskip(
    "rerun", reason="the view extra (rerun-sdk) is not installed: pip install 'posevox[view]'"
)
from rerun.chunk import RrdReader  # noqa: E402

T0 = 1_700_000_000_000_000_000
TOPIC = "/kinect2/sd/points"


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    base = tmp_path_factory.mktemp("view")
    data = write_dataset(base / "data", 20, seed=5)
    assert main(["train", str(data), "--out", str(base / "run"), "--epochs", "1"]) == 0
    return base / "run"


def _calib(tmp_path: Path) -> Path:
    p = tmp_path / "calib.yaml"
    p.write_text(yaml.safe_dump({"T_c2b": camera_T_c2b().tolist()}))
    return p


def _bag(path: Path, n: int) -> None:
    T = camera_T_c2b()
    rng = np.random.default_rng(1)
    clouds = [PointCloud(scene_points_c(rng, 0.3 + 0.1 * k, 0.25, 40.0 * k, T),
                         stamp_ns=T0 + k * 100_000_000) for k in range(n)]
    write_bag_clouds(path, TOPIC, clouds, fmt="ros1")


def _read(path: Path) -> dict[str, list[dict[str, Any]]]:
    """Every chunk of a recording as rows of columns, by entity path."""
    out: dict[str, list[dict[str, Any]]] = {}
    for chunk in RrdReader(path).stream().to_chunks():
        rb = chunk.to_record_batch()
        cols = {name: rb.column(name) for name in rb.schema.names}
        for i in range(rb.num_rows):
            row = {}
            for name, col in cols.items():
                if name in ("stamp", "log_time"):
                    v = col.cast("int64")[i].as_py()  # nanoseconds
                else:
                    v = col[i].as_py()
                row[name] = v
            out.setdefault(chunk.entity_path, []).append(row)
    return out


def test_run_view_writes_a_recording_the_sdk_reads_back(run_dir: Path, tmp_path: Path) -> None:
    src = tmp_path / "in.bag"
    _bag(src, 4)
    lines, rec = tmp_path / "poses.jsonl", tmp_path / "rec.rrd"
    assert main(["run", f"mug={run_dir}", "--source", str(src), "--calib", str(_calib(tmp_path)),
                 "--out", str(lines), "--view", str(rec), "--min-confidence", "0",
                 "--quiet"]) == 0
    answers = [json.loads(s) for s in lines.read_text().splitlines()]
    assert len(answers) == 4 and all(a["x_m"] is not None for a in answers)
    got = _read(rec)
    for entity in ("/base", "/base/bench", "/base/workspace/mug", "/base/camera", "/base/cloud",
                   "/base/mug/pose", "/base/mug/pose/ring", "/base/mug/yaw_candidates",
                   "/base/mug/stages", "/base/mug/stages/heatmap", "/base/mug/stages/peaks",
                   "/base/mug/stages/crop", "/confidence/mug/total", "/ms/mug/stage1",
                   "/ms/mug/total", "/ms/mug/read", "/log/mug"):
        assert entity in got, entity
    # each frame at its cloud's stamp and index
    clouds = got["/base/cloud"]
    assert [r["stamp"] for r in clouds] == [T0 + k * 100_000_000 for k in range(4)]
    assert [r["frame"] for r in clouds] == list(range(4))
    assert all(0 < len(r["Points3D:positions"]) <= 30_000 for r in clouds)
    assert all(len(r["Points3D:colors"]) == len(r["Points3D:positions"]) for r in clouds)
    # the pose of every frame is T_o2b of its JSON line, in the base frame
    poses = sorted(got["/base/mug/pose"], key=lambda r: r["frame"])
    assert [r["stamp"] for r in poses] == [a["stamp_ns"] for a in answers]
    for r, a in zip(poses, answers):
        t = np.asarray(r["Transform3D:translation"][0])
        R = np.asarray(r["Transform3D:mat3x3"][0]).reshape(3, 3).T  # stored column-major
        np.testing.assert_allclose(t, [a["x_m"], a["y_m"], 0.0], atol=1e-5)
        np.testing.assert_allclose(R, rot_z(np.radians(a["yaw_deg"])), atol=1e-5)
    conf = sorted(got["/confidence/mug/total"], key=lambda r: r["frame"])
    np.testing.assert_allclose([r["Scalars:scalars"][0] for r in conf],
                               [a["confidence"] for a in answers], atol=1e-4)
    # stage 1's heatmap: tiles on the workspace floor, within its footprint, its peak there
    ws = yaml.safe_load((run_dir / "config.json").read_text())["workspace"]
    lo, hi = np.asarray(ws["min_m"]), np.asarray(ws["max_m"])
    for r in got["/base/mug/stages/heatmap"]:
        v = np.asarray(r["Mesh3D:vertex_positions"])
        assert len(v) >= 4 and len(v) % 4 == 0
        assert np.all(v[:, :2] >= lo[:2] - 1e-6) and np.all(v[:, :2] <= hi[:2] + 0.05)
        assert np.all((v[:, 2] > lo[2]) & (v[:, 2] <= lo[2] + 0.033))
    peaks = got["/base/mug/stages/peaks"][0]["Points3D:positions"]
    assert np.all(np.asarray(peaks)[:, :2] >= lo[:2] - 0.05)
    assert RrdReader(rec).blueprints(), "the default layout travels with the recording"
    assert not list(tmp_path.glob(".rec.rrd.*")), "the recording is moved into place"
    assert main(["run", f"mug={run_dir}", "--source", str(src), "--calib",
                 str(_calib(tmp_path)), "--view", str(tmp_path / "rec.txt"), "--quiet"]) == 2


def test_predict_evaluate_and_show_log_theirs(
    run_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from posevox.data import Dataset

    data = run_dir.parent / "data"
    ds = Dataset.open(data)
    obj = ds.info.object
    rec = tmp_path / "predict.rrd"
    assert main(["predict", str(run_dir), "--dataset", str(data), "--sample", "0-2", "--json",
                 "--view", str(rec)]) in (0, 1)
    answers = json.loads(capsys.readouterr().out)
    got = _read(rec)
    labels = sorted(got[f"/base/{obj}/label"], key=lambda r: r["frame"])
    assert [r["frame"] for r in labels] == [0, 1, 2]
    for r, a in zip(labels, answers):
        lab = a["label"]
        np.testing.assert_allclose(r["Transform3D:translation"][0], [lab["x_m"], lab["y_m"], 0],
                                   atol=1e-6)
    assert len(got[f"/error/{obj}/xy_cm"]) == 3 and len(got["/base/camera"]) == 3
    rec = tmp_path / "eval.rrd"
    assert main(["evaluate", str(run_dir), str(data), "--view", str(rec), "--json"]) == 0
    n_test = len(ds.split_indices("test"))
    got = _read(rec)
    assert len(got[f"/error/{obj}/xy_cm"]) == n_test  # each test sample beside its label
    assert sorted(r["frame"] for r in got["/base/cloud"]) == sorted(ds.split_indices("test"))
    rec = tmp_path / "show.rrd"
    assert main(["show", str(data), "--view", str(rec)]) == 0
    got = _read(rec)
    assert [r["frame"] for r in got["/base/cloud"]] == list(range(len(ds)))
    assert len(got[f"/base/{obj}/label"]) == len(ds)


def test_the_web_viewer_is_served_from_the_package(tmp_path: Path) -> None:
    from posevox.viz.viewer import ViewConfig, open_viewer

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    v = open_viewer(None, ViewConfig(web_port=port, grpc_port=0, open_browser=False))
    try:
        assert v.url is not None and v.url.startswith(f"http://127.0.0.1:{port}/?url=")
        # the socket limits only stop a hang: the server's threads share the loaded cores
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=600) as r:
            assert r.status == 200 and b"re_viewer" in r.read()
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/re_viewer_bg.wasm",
                                    timeout=600) as r:
            assert r.read(4) == b"\0asm"
    finally:
        v.close()


def test_without_the_extra_the_message_names_it(
    run_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    src = tmp_path / "in.bag"
    _bag(src, 1)
    monkeypatch.setitem(sys.modules, "rerun", None)  # import rerun now fails
    assert main(["run", str(run_dir), "--source", str(src), "--calib", str(_calib(tmp_path)),
                 "--view", str(tmp_path / "r.rrd"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == ("posevox run: error: rerun is not installed: "
                       "pip install 'posevox[view]'")


def test_the_planned_grasp_is_drawn_under_the_robot(run_dir: Path, tmp_path: Path) -> None:
    pytest.importorskip("pybullet", reason="the grasp extra (pybullet) is not installed")
    from posevox.frames import invert
    from posevox.lab.robot_cell import RobotCellConfig

    src = tmp_path / "in.bag"
    _bag(src, 4)
    T_b2r = invert(RobotCellConfig().T_r2b)
    calib = tmp_path / "calib.yaml"
    calib.write_text(yaml.safe_dump({"T_c2b": camera_T_c2b().tolist(), "T_b2r": T_b2r.tolist()}))
    lines, rec = tmp_path / "g.jsonl", tmp_path / "g.rrd"
    assert main(["run", f"mug={run_dir}", "--source", str(src), "--calib", str(calib), "--out",
                 str(lines), "--min-confidence", "0", "--grasp", "--view", str(rec),
                 "--quiet"]) == 0
    rows = [json.loads(s) for s in lines.read_text().splitlines()]
    got = _read(rec)
    robot = got["/base/robot"][0]
    R = np.asarray(robot["Transform3D:mat3x3"][0]).reshape(3, 3).T
    np.testing.assert_allclose(R, invert(T_b2r)[:3, :3], atol=1e-6)
    np.testing.assert_allclose(robot["Transform3D:translation"][0], invert(T_b2r)[:3, 3],
                               atol=1e-6)
    gripper = {r["frame"]: r for r in got["/base/robot/mug/gripper"]}
    assert sorted(gripper) == list(range(4))  # a plan or a clear on every frame
    for r in rows:
        g, shown = r["grasp"], gripper[r["frame"]]
        if g.get("T_g2r") is None:
            assert shown.get("Transform3D:translation") is None  # cleared: no stale grasp
        else:
            np.testing.assert_allclose(shown["Transform3D:translation"][0],
                                       np.asarray(g["T_g2r"])[:3, 3], atol=1e-5)


def test_bad_settings_and_clouds_are_refused(tmp_path: Path) -> None:
    from posevox.errors import ConfigError, InputError
    from posevox.viz.viewer import ViewConfig, open_viewer

    for bad in ({"max_points": 0}, {"margin_m": -1.0}, {"web_port": 0}, {"grpc_port": 70000}):
        with pytest.raises(ConfigError, match=next(iter(bad))):
            ViewConfig(**bad)
    with pytest.raises(InputError, match=r"x\.txt: a viewer recording is a \.rrd file"):
        open_viewer(tmp_path / "x.txt")
    v = open_viewer(tmp_path / "c.rrd", ViewConfig(max_points=50))
    v.scene({})
    v.frame(0)
    with pytest.raises(InputError, match=r"\(N, 3\) or \(N, 6\)"):
        v.cloud(np.zeros((10, 4)), np.eye(4))
    # an (N, 3) cloud is grey; NaN rows and points far from the bench are left out
    P = np.vstack([np.random.default_rng(0).uniform(0, 0.5, (500, 3)), [[np.nan] * 3],
                   [[5.0, 5.0, 5.0]]])
    assert v.cloud(P, np.eye(4)) == 50  # an even stride down to max_points
    v.close()
    assert (tmp_path / "c.rrd").is_file()
    w = open_viewer(tmp_path / "d.rrd")
    w.scene({})
    assert w.cloud(P, np.eye(4)) == 500
    w.close()
