"""The live chain: several runs answer exactly as each does alone, sharing what they can; bad
frames are answered as skipped with the reason; ``posevox run`` writes JSON lines, CSV and a
bag of the input's kind that rosbags reads back; Ctrl-C leaves every line intact."""

from __future__ import annotations

import dataclasses
import fcntl
import json
import os
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "training"))
from synthetic_scenes import camera_T_c2b, organised_scene_c, scene_points_c, write_dataset

from posevox.cli.main import main
from posevox.runs import RunFolder, build_nets, load_weights
from posevox.runtime import Estimator, InferenceConfig
from posevox.runtime.chain import Chain
from posevox.runtime.inputs import NO_CAMERA_POSE
from posevox.sensing.bags import BAG_FORMATS, write_bag_clouds
from posevox.sensing.cloud import PointCloud
from posevox.sensing.sources import SourceFrame
from posevox.workspace import Workspace

T0 = 1_700_000_000_000_000_000
TOPIC = "/kinect2/sd/points"


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    base = tmp_path_factory.mktemp("chain")
    data = write_dataset(base / "data", 20, seed=5)
    assert main(["train", str(data), "--out", str(base / "run"), "--epochs", "1", "--no-int8"]) == 0
    return base / "run"


def _shifted(run_dir: Path, dx: float) -> Estimator:
    """The same weights over a workspace shifted by dx along x (another grid group)."""
    run = RunFolder.open(run_dir)
    ws = run.config.workspace
    moved = Workspace(
        min_m=(ws.min_m[0] + dx, *ws.min_m[1:]), max_m=(ws.max_m[0] + dx, *ws.max_m[1:])
    )
    cfg = dataclasses.replace(run.config, workspace=moved)
    net1, net2 = build_nets(cfg)
    load_weights(run_dir / "stage1.safetensors", net1)
    load_weights(run_dir / "stage2.safetensors", net2)
    return Estimator(dataclasses.replace(run, config=cfg), net1.eval(), net2.eval())


def _same(a: object, b: object) -> None:
    for k in ("x_m", "y_m", "yaw_deg", "confidence", "reason", "n_points", "yaw_candidates_deg"):
        assert getattr(a, k) == getattr(b, k), k


def test_several_runs_answer_as_each_alone(run_dir: Path) -> None:
    T = camera_T_c2b()
    a = Estimator.load(run_dir)
    b = Estimator.load(run_dir)
    c = _shifted(run_dir, 0.05)
    chain = Chain([("a", a), ("b", b), ("c", c)], T)
    assert len(chain.groups) == 2  # a and b share one workspace grid, c has its own
    P = scene_points_c(np.random.default_rng(3), 0.45, 0.2, 40.0, T)
    answers = chain.process(SourceFrame(0, "f0", T0, cloud=PointCloud(P, stamp_ns=T0)))
    assert [x.object for x in answers] == ["a", "b", "c"]
    for ans, est in zip(answers, (a, b, c)):
        assert ans.prediction is not None
        _same(ans.prediction, est.predict(P, T))
        assert set(ans.ms) >= {"to_base", "workspace_voxels", "stage1", "crop_voxels", "stage2"}
        assert ans.ms["total"] >= ans.ms["stage2"] and ans.stamp_ns == T0
    # the shared stages are timed once and reported to every run of the frame
    assert answers[0].ms["to_base"] == answers[2].ms["to_base"]
    assert answers[0].ms["workspace_voxels"] == answers[1].ms["workspace_voxels"]


def test_bad_frames_are_skipped_with_the_reason(run_dir: Path) -> None:
    T = camera_T_c2b()
    chain = Chain.load([f"m={run_dir}"], T)
    good = scene_points_c(np.random.default_rng(0), 0.5, 0.25, 30.0, T)
    far = good.copy()
    far[:, 2] += 50.0
    frames = [
        SourceFrame(0, "unreadable", None, error="x.bag: /t message 0: the cloud has no z field"),
        SourceFrame(1, "nan", None, cloud=PointCloud(np.full((50, 6), np.nan, np.float32))),
        SourceFrame(2, "fields", None, cloud=PointCloud(np.zeros((50, 5), np.float32))),
        SourceFrame(3, "far", None, cloud=PointCloud(far)),
        SourceFrame(4, "good", None, cloud=PointCloud(good)),
    ]
    got = [chain.process(f)[0] for f in frames]
    assert "no z field" in (got[0].skipped or "")
    assert "NaN" in (got[1].skipped or "")
    assert "expected an (N, 3) or (N, 6)" in (got[2].skipped or "")
    assert "no point in the workspace" in (got[3].skipped or "")
    g = got[4]
    assert g.prediction is not None and g.prediction.found
    # the 1-epoch run is unsure: below its threshold the answer is skipped, with the reason
    assert (g.skipped is None) == g.prediction.ok
    if g.skipped is not None:
        assert g.skipped.startswith("low confidence")
    # the run's summary counts like reasons together, in words a person reads
    from posevox.runtime.live import _reason_key

    assert _reason_key("low confidence 0.07 < 0.50") == _reason_key("low confidence 0.31 < 0.50")
    assert _reason_key("low confidence 0.07 < 0.50") == "low confidence (below 0.50)"
    assert _reason_key(got[3].skipped or "") == _reason_key(
        (got[3].skipped or "").replace("1", "7"))
    for a in got:
        json.dumps(a.to_json(), allow_nan=False)  # every answer is a valid JSON line
    assert Chain.load([f"m={run_dir}"], None).process(frames[4])[0].skipped == (
        f"good: {NO_CAMERA_POSE}"
    )


def _bag(path: Path, fmt: str, n: int, seed: int = 0) -> list[tuple[float, float, float]]:
    T = camera_T_c2b()
    rng = np.random.default_rng(seed)
    poses = [(float(rng.uniform(0.3, 0.7)), float(rng.uniform(0.15, 0.35)),
              float(rng.uniform(0, 360))) for _ in range(n)]
    clouds = [
        PointCloud(scene_points_c(rng, x, y, yaw, T), stamp_ns=T0 + k * 100_000_000)
        for k, (x, y, yaw) in enumerate(poses)
    ]
    write_bag_clouds(path, TOPIC, clouds, fmt=fmt)
    return poses


def _calib(tmp_path: Path) -> Path:
    p = tmp_path / "calib.yaml"
    p.write_text(yaml.safe_dump({"T_c2b": camera_T_c2b().tolist()}))
    return p


@pytest.mark.parametrize("fmt", BAG_FORMATS)
def test_run_writes_lines_and_a_bag_rosbags_reads_back(
    run_dir: Path, tmp_path: Path, fmt: str
) -> None:
    from rosbags.highlevel import AnyReader

    src = tmp_path / ("in.bag" if fmt == "ros1" else "in")
    _bag(src, fmt, 4)
    out_bag = tmp_path / ("out.bag" if fmt == "ros1" else "out")
    lines = tmp_path / "poses.jsonl"
    argv = ["run", f"mug={run_dir}", "--run", f"jug={run_dir}", "--source", str(src),
            "--calib", str(_calib(tmp_path)), "--out", str(lines), "--out-bag", str(out_bag),
            "--min-confidence", "0", "--quiet"]
    assert main(argv) == 0
    rows = [json.loads(s) for s in lines.read_text().splitlines()]
    assert [(r["frame"], r["object"]) for r in rows] == [
        (k, o) for k in range(4) for o in ("mug", "jug")
    ]
    for r in rows:
        assert set(r) >= {"stamp_ns", "object", "x_m", "y_m", "yaw_deg", "confidence", "skipped",
                          "ms", "ok", "threshold"}
        assert r["skipped"] is None and r["stamp_ns"] == T0 + r["frame"] * 100_000_000
    with AnyReader([out_bag]) as reader:
        topics = {c.topic: c.msgtype for c in reader.connections}
        assert topics[TOPIC] == "sensor_msgs/msg/PointCloud2"
        assert topics["/posevox/mug/pose"] == "geometry_msgs/msg/PoseStamped"
        assert topics["/tf"] == "tf2_msgs/msg/TFMessage"
        poses: dict[str, list[tuple[float, float, float]]] = {"mug": [], "jug": []}
        children: list[str] = []
        static = None
        n_clouds = 0
        for conn, _, raw in reader.messages():
            msg: Any = reader.deserialize(raw, conn.msgtype)
            if conn.topic == TOPIC:
                n_clouds += 1
            elif conn.topic.endswith("/pose"):
                o = msg.pose.orientation
                yaw = np.degrees(2 * np.arctan2(o.z, o.w)) % 360
                poses[conn.topic.split("/")[2]].append((msg.pose.position.x, msg.pose.position.y,
                                                         yaw))
                assert msg.header.frame_id == "base"
            elif conn.topic == "/tf":
                children += [t.child_frame_id for t in msg.transforms]
            elif conn.topic == "/tf_static":
                static = msg.transforms[0]
    assert n_clouds == 4 and children == ["posevox/mug", "posevox/jug"] * 4
    for obj in ("mug", "jug"):
        want = [(r["x_m"], r["y_m"], r["yaw_deg"]) for r in rows if r["object"] == obj]
        np.testing.assert_allclose(poses[obj], want, atol=1e-5)
    assert static is not None and static.child_frame_id == "kinect2_ir_optical_frame"
    np.testing.assert_allclose(
        [static.transform.translation.x, static.transform.translation.y,
         static.transform.translation.z], camera_T_c2b()[:3, 3], atol=1e-9)
    assert main(argv) == 2  # the bag exists: never overwritten


def test_csv_and_one_line_errors(
    run_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    src = tmp_path / "in.bag"
    _bag(src, "ros1", 2)
    calib = _calib(tmp_path)
    out = tmp_path / "p.csv"
    assert main(["run", str(run_dir), "--source", str(src), "--calib", str(calib), "--out",
                 str(out), "--format", "csv", "--quiet"]) == 0
    header, *rows = out.read_text().splitlines()
    assert header.startswith("stamp_ns,object,x_m,y_m,yaw_deg,confidence,skipped,")
    assert "ms_stage2" in header and len(rows) == 2
    capsys.readouterr()
    assert main(["run", str(run_dir), "--source", str(src), "--topic", "/nope", "--calib",
                 str(calib)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and f"no topic '/nope' (topics: {TOPIC} (sensor_msgs" in err
    no_T = tmp_path / "no_T.yaml"
    no_T.write_text("intrinsics: {width: 4, height: 4, fx: 1, fy: 1, cx: 2, cy: 2}\n")
    assert main(["run", str(run_dir), "--source", str(src), "--calib", str(no_T)]) == 2
    assert "no_T.yaml: no T_c2b" in capsys.readouterr().err
    assert main(["run", str(run_dir), "--source", str(tmp_path / "nothing.bag"), "--calib",
                 str(calib)]) == 2
    assert "nothing.bag: no such file" in capsys.readouterr().err


def test_run_on_a_damaged_bag_counts_the_lost_clouds_and_exits_2(
    run_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "sensing"))
    from damaged_recordings import corrupt_ros1_chunk, rechunk_ros1, ros1_chunks

    _bag(tmp_path / "src.bag", "ros1", 8)
    bag = tmp_path / "rec.bag"
    rechunk_ros1(tmp_path / "src.bag", bag, "bz2", chunk_bytes=150_000)  # 2 clouds a chunk
    chunks = ros1_chunks(bag, "bz2")
    corrupt_ros1_chunk(bag, chunks[2], "bz2")
    lines = tmp_path / "p.jsonl"
    argv = ["run", str(run_dir), "--source", str(bag), "--calib", str(_calib(tmp_path)),
            "--out", str(lines), "--min-confidence", "0"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert [json.loads(s)["frame"] for s in lines.read_text().splitlines()] == [0, 1, 2, 3, 6, 7]
    assert "done: 6 frames" in err and f"note: {bag}: chunk 2 at byte {chunks[2].pos}" in err
    assert "damaged recording: 2 clouds lost in the parts that could not be read" in err
    cut = tmp_path / "cut.bag"  # cut short: what is there answered, exit 0
    cut.write_bytes(bag.read_bytes()[: chunks[2].pos + 3])
    argv[argv.index("--source") + 1] = str(cut)
    argv[argv.index("--out") + 1] = str(tmp_path / "c.jsonl")
    assert main(argv) == 0
    assert "cut short at" in capsys.readouterr().err


def test_ctrl_c_leaves_every_line_intact(run_dir: Path, tmp_path: Path) -> None:
    src = tmp_path / "long.bag"
    _bag(src, "ros1", 120)
    out_bag = tmp_path / "out.bag"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    # a one-page pipe: the run writes a line a frame and waits for this reader once a page is
    # full, so the 120 frames cannot all be answered before Ctrl-C, however slow this side is
    r, w = os.pipe()
    fcntl.fcntl(w, fcntl.F_SETPIPE_SZ, 4096)
    proc = subprocess.Popen(
        [sys.executable, "-m", "posevox", "run", str(run_dir), "--source", str(src), "--calib",
         str(_calib(tmp_path)), "--out-bag", str(out_bag), "--min-confidence", "0"],
        stdout=w, stderr=subprocess.PIPE, text=True, env=env,
    )
    os.close(w)
    with os.fdopen(r, encoding="utf-8") as stdout:
        first = [stdout.readline() for _ in range(3)]
        proc.send_signal(signal.SIGINT)
        rest = stdout.read()
    assert proc.stderr is not None
    err = proc.stderr.read()
    proc.wait(timeout=120)
    assert proc.returncode == 130, err
    lines = [s for s in (first + rest.splitlines(keepends=True)) if s]
    assert 3 <= len(lines) < 120 and all(s.endswith("\n") for s in lines)
    frames = [json.loads(s)["frame"] for s in lines]
    assert frames == list(range(len(frames)))
    assert "interrupted after" in err
    from posevox.sensing.bags import bag_topics

    assert bag_topics(out_bag)["/posevox/synthetic/pose"].count == len(frames)


def test_answer_stages_and_the_grasp_planner(run_dir: Path, tmp_path: Path) -> None:
    T = camera_T_c2b()
    P = scene_points_c(np.random.default_rng(0), 0.5, 0.25, 30.0, T)
    seen: list[str] = []

    def stage(a: Any) -> dict[str, Any] | None:
        seen.append(a.object)
        if a.object == "b":
            raise ValueError("broken")
        return {"x_cm": round(a.prediction.x_m * 100, 1)}

    chain = Chain.load([f"a={run_dir}", f"b={run_dir}"], T, InferenceConfig(min_confidence=0.0),
                       answer_stages=[("probe", stage)])
    a, b = chain.process(SourceFrame(0, "f", T0, cloud=PointCloud(P)))
    assert seen == ["a", "b"] and list(a.ms)[-2:] == ["probe", "total"]
    assert a.to_json()["probe"] == {"x_cm": round(a.prediction.x_m * 100, 1)}  # type: ignore[union-attr]
    assert b.to_json()["probe"] == {"error": "ValueError: broken"} and b.skipped is None
    # the paper's last stage: a grasp planned for the pose with the taught strategies
    pytest.importorskip("pybullet")
    from posevox.frames import invert
    from posevox.lab.robot_cell import RobotCellConfig

    src = tmp_path / "in.bag"
    _bag(src, "ros1", 2)
    calib = tmp_path / "calib.yaml"
    T_b2r = invert(RobotCellConfig().T_r2b)
    calib.write_text(yaml.safe_dump({"T_c2b": camera_T_c2b().tolist(), "T_b2r": T_b2r.tolist()}))
    out = tmp_path / "g.jsonl"
    assert main(["run", f"mug={run_dir}", "--source", str(src), "--calib", str(calib), "--out",
                 str(out), "--min-confidence", "0", "--grasp", "--quiet"]) == 0
    rows = [json.loads(s) for s in out.read_text().splitlines()]
    for r in rows:
        g = r["grasp"]
        assert "ms" in r and "grasp" in r["ms"]
        if g.get("plan", True) is None:
            assert g["reason"].startswith("no IK solution")
        else:
            Tg = np.asarray(g["T_g2r"])
            np.testing.assert_allclose(Tg[:3, :3] @ Tg[:3, :3].T, np.eye(3), atol=1e-4)
            assert len(g["q_pre"]) == 7 and g["strategy"]
    no_b2r = tmp_path / "c2.yaml"
    no_b2r.write_text(yaml.safe_dump({"T_c2b": camera_T_c2b().tolist()}))
    assert main(["run", f"mug={run_dir}", "--source", str(src), "--calib", str(no_b2r),
                 "--grasp", "--quiet"]) == 2


def test_run_refine_adds_the_refinement_stage(run_dir: Path, tmp_path: Path) -> None:
    src = tmp_path / "in.bag"
    _bag(src, "ros1", 2)
    out = tmp_path / "r.jsonl"
    argv = ["run", str(run_dir), "--source", str(src), "--calib", str(_calib(tmp_path)),
            "--out", str(out), "--min-confidence", "0", "--refine", "--quiet"]
    if not (run_dir / "reference.ply").exists():
        assert main(argv) == 2
        return
    assert main(argv) == 0
    rows = [json.loads(s) for s in out.read_text().splitlines()]
    assert len(rows) == 2
    for r in rows:
        assert "refine" in r["ms"] and isinstance(r["refined"], bool) and "refine_note" in r


def test_the_chain_reuses_the_bench_fit_and_says_so(run_dir: Path) -> None:
    from posevox.runtime.level_reuse import LevelReuse

    T = camera_T_c2b()
    alone = Estimator.load(run_dir)
    reuse = InferenceConfig(level_reuse=LevelReuse(every=3))
    chain = Chain([("a", Estimator.load(run_dir, reuse))], T)
    P = scene_points_c(np.random.default_rng(4), 0.45, 0.2, 40.0, T)
    lines = []
    for k in range(4):
        ans = chain.process(SourceFrame(k, f"f{k}", T0 + k, cloud=PointCloud(P)))[0]
        assert ans.prediction is not None
        # the same cloud: the kept fit is its own, so every answer is the one it gets alone
        _same(ans.prediction, alone.predict(P, T))
        lines.append(ans.to_json()["level"]["reuse"])
    assert [s.split(":")[0] for s in lines] == ["fitted", "reused", "reused", "fitted"]
    assert lines[3] == "fitted: every 3 frames"


def test_no_stage_2_where_stage_1_rules_out_a_trusted_answer(run_dir: Path) -> None:
    T = camera_T_c2b()
    rng = np.random.default_rng(6)
    clouds = [scene_points_c(rng, float(rng.uniform(0.3, 0.7)), float(rng.uniform(0.15, 0.35)),
                             float(rng.uniform(0, 360)), T) for _ in range(3)]
    for thr in (0.0, 0.3, 1.0):
        full = Estimator.load(run_dir, InferenceConfig(min_confidence=thr))
        chain = Chain.load([f"m={run_dir}"], T, InferenceConfig(min_confidence=thr, rule_out=True))
        for k, P in enumerate(clouds):
            want = full.predict(P, T)
            got = chain.process(SourceFrame(k, f"f{k}", None, cloud=PointCloud(P)))[0]
            p = got.prediction
            assert p is not None
            if p.reason.startswith("stage 1 rules the object out"):
                # only where no answer could be trusted: the full answer is not either
                assert thr > 0 and not want.ok and not p.found and p.confidence == 0.0
                assert got.skipped is not None and "stage 1 rules" in got.skipped
                assert "crop_voxels" not in p.ms and "stage2" not in p.ms
            else:
                _same(p, want)
        if thr == 0.0:  # a bound of 0 rules nothing out
            assert all(not chain.predict(P, T)[0].reason.startswith("stage 1") for P in clouds)
    # at a threshold of 1, an untrained run's peaks never hold it all: every frame ruled out
    assert chain.predict(clouds[0], T)[0].reason.startswith("stage 1 rules the object out")


def test_the_ray_cut_reads_fewer_pixels_and_answers_the_same(run_dir: Path) -> None:
    from posevox.sensing.camera import Intrinsics

    T = camera_T_c2b()
    K = Intrinsics(width=200, height=150, fx=150.0, fy=150.0, cx=99.5, cy=74.5)
    whole = Chain([("a", Estimator.load(run_dir))], T)
    cut = Chain([("a", Estimator.load(run_dir, InferenceConfig(ray_cut=True)))], T)
    for k in range(3):
        P = organised_scene_c(T, K, seed=k)
        f = SourceFrame(k, f"f{k}", T0 + k, cloud=PointCloud(P, shape=(K.height, K.width)))
        a, b = whole.process(f)[0], cut.process(f)[0]
        assert a.prediction is not None and b.prediction is not None
        _same(b.prediction, a.prediction)
        assert b.prediction.n_points == a.prediction.n_points > 0
    assert cut.rays is not None and 0.0 < cut.rays.share < 1.0
    assert cut.rays_note.startswith("on:") and whole.rays is None
    # an unorganised cloud, or a frame with its own T_c2b, reads every pixel
    P = organised_scene_c(T, K, seed=9)
    cut.process(SourceFrame(3, "f3", None, cloud=PointCloud(P)))
    assert cut.rays is not None
    moved = T.copy()
    moved[2, 3] += 0.001
    cut.process(SourceFrame(4, "f4", None, cloud=PointCloud(P, shape=(K.height, K.width))),
                T_c2b=moved)
    assert cut.rays_note == "off: this frame has its own T_c2b"
    # a frame whose points leave their rays: read whole, and the cut stays off for the camera
    bent = P.copy()
    bent[:, 0] *= 1.05
    f = SourceFrame(5, "f5", None, cloud=PointCloud(bent, shape=(K.height, K.width)))
    _same(cut.process(f)[0].prediction, whole.process(f)[0].prediction)
    assert cut.rays is None and cut.rays_note.startswith("off: a frame's points left")
