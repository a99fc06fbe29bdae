"""Latency of ``posevox run`` on real frames (issue 30): its own backend, chain and sinks, every
stage named, the read and the sinks included, for one run and for the README's real-cell recipe
(an ensemble of two runs with ``--refine``), beside each stage's limit.

* **Sources** (``--sources``), each written once into ``--work``:

  - ``ycbv``: a folder of copies (symbolic links) of one real Asus Xtion frame of a cluttered
    table (``--ycbv-frame``, default ``../shared/real/ycbv_dev/0001_000001``: its
    ``scene.ply``, 297,644 points, and ``calib.yaml``), as ``posevox run --source DIR`` reads it;
  - ``realsense``: a folder of copies of one RealSense D435 capture (``--realsense``, default
    ``../shared/real/realsense_tabletop``; ``--realsense-capture``, default ``mustard``, or
    ``all`` of them in turn: taken from other camera poses, each is then re-levelled afresh),
    ``rgb``, ``depth_m``, ``K``, with ``T_c2b`` from a table-plane fit of the first
    (``posevox calibrate plane``'s fit);
  - ``bag``: a ROS 1 bag another tool wrote: written here with rosbags' own writer, not
    posevox's, in the iai_kinect2 layout (``x``, ``y``, ``z`` float32, ``rgb`` a packed
    float32, 32-byte points with padding, LZ4 chunks): ``--bag-clouds`` distinct Kinect v2
    clouds (512 x 424) of the lab's mug moving, repeated with fresh stamps.

* **Configurations**: ``one`` (``--one RUN``; for the bag ``--bag-one RUN``) and ``cell``
  (``--cell ENSEMBLE``, a ``posevox ensemble`` folder, with ``--refine``; ``--bag-cell``),
  each loaded as ``posevox run`` loads them (``Chain.load``: backend ``auto``, the bench fit
  reused every 30 frames, the rule-out; ``--all-stages`` turns the rule-out off), the answers
  written by its ``JsonlSink`` into ``--work``.
* **Per frame** (each measurement a cold process, ``run_source`` with the frames read in turn
  so that the read is a stage of its own): the JSON line's ``ms`` (read, to_base, level,
  workspace_voxels, stage1, crop_voxels, stage2, refine, verify: the shape's evidence where
  the run has a shape trust), ``unnamed``: the line's ``total``
  less the stages it names, ``sinks``: the sinks' writes, ``chain``: ``total`` less the read,
  and ``in_all``: the loop's time from one frame to the next (read, chain, sinks and
  ``run_source``'s own), in wall time and (``--clock cpu``) in the thread's CPU time, and
  ``all_cpu``: the process's CPU time over the loop (every thread); the median and the 95th
  percentile over the frames after the first, then the median over rounds. ``--prefetch 2``
  reads one frame ahead in a thread as ``posevox run`` does (the read then overlaps the chain:
  ``read`` is the wait for the next frame, and ``in_all`` and ``all_cpu`` tell the rest).
* **Before and after** (``--before-src DIR``): the same measurement with another tree's
  ``src`` (e.g. a worktree of the commit before), interleaved round by round with this tree's.
* **Limits** (``--limits``): what each stage cannot go below on this core
  (:mod:`posevox.runtime.cost`; ``bench/latency.py``'s ``stage_limits``), from the frames' own
  sizes; ``read``: the frame's bytes over the copy bandwidth.

    OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 NUMBA_NUM_THREADS=1 .venv/bin/python \\
        bench/latency_real.py --one RUN --cell ENSEMBLE --bag-one LAB_MUG_RUN \\
        --work /work/cache/speed/real_latency --frames 60 --rounds 3 --clock wall cpu \\
        --limits --out /work/cache/speed/real_latency/latency_real.json

Prints a table and writes JSON (``--out``). One torch / ONNX Runtime / numba thread.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import latency as lat
import real_frames as rf

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT / ".." / "shared"
YCBV_FRAME = SHARED / "real" / "ycbv_dev" / "0001_000001"
REALSENSE = SHARED / "real" / "realsense_tabletop"
BAG_TOPIC = "/kinect2/sd/points"
SOURCES = ("ycbv", "realsense", "bag")
STAGES = ("read", "to_base", "level", "workspace_voxels", "stage1", "crop_voxels", "stage2",
          "refine", "verify", "unnamed", "sinks", "chain", "in_all", "all_cpu")
NAMED = ("read", "to_base", "level", "workspace_voxels", "stage1", "crop_voxels", "stage2",
         "refine", "verify", "turn_check")


# ------------------------------------------------------------------------------------------
# the sources
# ------------------------------------------------------------------------------------------


def ycbv_source(work: Path, frame: Path, n: int) -> tuple[Path, Path]:
    """A folder of ``n`` links to ``frame``'s ``scene.ply`` and its calibration file."""
    if not (frame / "scene.ply").is_file() or not (frame / "calib.yaml").is_file():
        raise FileNotFoundError(f"{frame}: no scene.ply and calib.yaml (see ../shared)")
    folder = rf.frame_links(work / f"ycbv_{frame.name}_{n}", [frame / "scene.ply"], n)
    calib = work / f"ycbv_{frame.name}.yaml"
    if not calib.exists():
        shutil.copyfile(frame / "calib.yaml", calib)
    return folder, calib


def realsense_source(work: Path, captures: Path, n: int, which: str = "mustard"
                     ) -> tuple[Path, Path]:
    """A folder of ``n`` links to the ``.npz`` capture ``which`` (``all``: every capture in
    turn), and a calibration file with ``T_c2b`` from a table-plane fit of the first."""
    from posevox.calibration.io import Calibration, save_calibration
    from posevox.calibration.plane import calibrate_plane

    files = sorted(captures.glob("*.npz") if which == "all" else captures.glob(f"{which}.npz"))
    if not files:
        raise FileNotFoundError(f"{captures}: no capture {which}.npz (see ../shared)")
    folder = rf.frame_links(work / f"realsense_{which}_{n}", files, n)
    calib = work / f"realsense_{files[0].stem}.yaml"
    if not calib.exists():
        z = np.load(files[0])
        depth, K = z["depth_m"], z["K"]
        v, u = np.nonzero(np.isfinite(depth) & (depth > 0))
        d = depth[v, u]
        P = np.c_[(u - K[0, 2]) / K[0, 0] * d, (v - K[1, 2]) / K[1, 1] * d, d]
        save_calibration(calib, Calibration(T_c2b=calibrate_plane(P).T_c2b))
    return folder, calib


def iai_kinect2_message(typestore: Any, points_c: np.ndarray, shape: tuple[int, int],
                        stamp_ns: int, seq: int) -> Any:
    """A ``sensor_msgs/PointCloud2`` as iai_kinect2's bridge publishes it (PCL's
    ``PointXYZRGB``: x, y, z float32 at 0, 4, 8, ``rgb`` a float32 holding 0x00RRGGBB at 16,
    32-byte points), built here from the message definition, not by posevox's writer."""
    h, w = shape
    rec = np.zeros(h * w, np.dtype({"names": ["x", "y", "z", "rgb"],
                                    "formats": ["<f4"] * 4, "offsets": [0, 4, 8, 16],
                                    "itemsize": 32}))
    rec["x"], rec["y"], rec["z"] = points_c[:, 0], points_c[:, 1], points_c[:, 2]
    c = np.clip(np.nan_to_num(points_c[:, 3:6], nan=0.5) * 255.0 + 0.5, 0, 255).astype(np.uint32)
    rec["rgb"] = ((c[:, 0] << 16) | (c[:, 1] << 8) | c[:, 2]).view(np.float32)
    t = typestore.types
    field = t["sensor_msgs/msg/PointField"]
    header = t["std_msgs/msg/Header"](
        seq=seq, stamp=t["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9,
                                                        nanosec=stamp_ns % 10**9),
        frame_id="kinect2_rgb_optical_frame")
    fields = [field(name=n, offset=o, datatype=7, count=1)
              for n, o in (("x", 0), ("y", 4), ("z", 8), ("rgb", 16))]
    return t["sensor_msgs/msg/PointCloud2"](
        header=header, height=h, width=w, fields=fields, is_bigendian=False, point_step=32,
        row_step=32 * w, data=rec.view(np.uint8), is_dense=False)


def write_foreign_bag(path: Path, clouds: list[Any], n: int) -> Path:
    """Write ``n`` messages of the organised ``clouds`` (``PointCloud`` with ``shape``, in
    turn, fresh stamps 0.1 s apart) to a ROS 1 bag at ``path`` with rosbags' own ``Writer``,
    LZ4 chunks, in the iai_kinect2 layout (:func:`iai_kinect2_message`); atomically."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    tmp = path.with_name(f".{path.name}.partial")
    tmp.unlink(missing_ok=True)
    writer = Writer(tmp)
    writer.set_compression(Writer.CompressionFormat.LZ4)
    with writer:
        conn = writer.add_connection(BAG_TOPIC, "sensor_msgs/msg/PointCloud2", typestore=store)
        for k in range(n):
            c = clouds[k % len(clouds)]
            stamp = 1_700_000_000_000_000_000 + k * 100_000_000
            msg = iai_kinect2_message(store, c.points, c.shape, stamp, k)
            writer.write(conn, stamp, store.serialize_ros1(msg, "sensor_msgs/msg/PointCloud2"))
    tmp.rename(path)
    return path


def foreign_bag(work: Path, n_distinct: int, n: int, obj: str = "mug") -> tuple[Path, Path]:
    """A ROS 1 bag of ``n`` Kinect v2 clouds (``n_distinct`` distinct ones of the lab's ``obj``
    moving, repeated) in another tool's layout (:func:`write_foreign_bag`), and the lab
    camera's calibration file."""
    from posevox.calibration.io import Calibration, save_calibration
    from posevox.lab.stream import LabSource

    path = work / f"foreign_{obj}_{n_distinct}x{n}.bag"
    calib = work / f"foreign_{obj}.yaml"
    if path.exists() and calib.exists():
        return path, calib
    work.mkdir(parents=True, exist_ok=True)
    src = LabSource(obj, n_frames=n_distinct, rest_s=0.4, move_s=0.6, seed=3)
    write_foreign_bag(path, [f.cloud for f in src], n)
    assert src.T_c2b is not None
    save_calibration(calib, Calibration(T_c2b=src.T_c2b))
    return path, calib


# ------------------------------------------------------------------------------------------
# one cold process
# ------------------------------------------------------------------------------------------


class _TimedSink:
    """A sink that times another's writes (ms into ``last_ms``)."""

    def __init__(self, sink: Any) -> None:
        self.sink = sink
        self.last_ms = 0.0

    def write(self, frame: Any, answers: Any) -> None:
        t0 = time.perf_counter()
        self.sink.write(frame, answers)
        self.last_ms = (time.perf_counter() - t0) * 1e3

    def close(self) -> None:
        self.sink.close()


def frame_row(ms: dict[str, float], sinks_ms: float, loop_ms: float,
              all_cpu_ms: float = float("nan")) -> dict[str, float]:
    """One frame's figures from its line's ``ms`` (one run or ensemble in the chain): the named
    stages, ``unnamed`` (the line's ``total`` less them), ``sinks``, ``chain`` (``total`` less
    the read) and ``in_all`` (the loop's time, frame to frame)."""
    row = {k: float(ms.get(k, 0.0)) for k in NAMED}
    total = float(ms["total"])
    row["unnamed"] = total - sum(row.values())
    row["sinks"] = sinks_ms
    row["chain"] = total - row["read"]
    row["in_all"] = loop_ms
    row["all_cpu"] = all_cpu_ms
    return row


def child(args: argparse.Namespace) -> dict[str, Any]:
    """One cold process: ``posevox run``'s chain on one source, every frame timed."""
    if args.clock == "cpu":
        time.perf_counter = time.thread_time  # every stage timer in this thread's CPU time
    t_start = time.perf_counter()
    from posevox.calibration import load_calibration
    from posevox.runtime.chain import Chain
    from posevox.runtime.inputs import open_input
    from posevox.runtime.level_reuse import LevelReuse
    from posevox.runtime.live import run_source
    from posevox.runtime.sinks import JsonlSink

    calib = load_calibration(args.calib)
    source = open_input(args.source, topic=args.topic, intrinsics=calib.intrinsics)
    reuse = LevelReuse(every=30)
    try:
        from posevox.runtime import InferenceConfig
    except ImportError:  # a tree from before issue 31 (--before-src): the options as kwargs
        old_load: Any = Chain.load  # that tree's signature, not this one's
        chain = old_load([args.run], calib.T_c2b, backend=args.backend, refine=args.refine,
                         level_reuse=reuse, rule_out=not args.all_stages, num_threads=1)
    else:
        chain = Chain.load([args.run], calib.T_c2b, InferenceConfig(
            backend=args.backend, refine=args.refine, level_reuse=reuse,
            rule_out=not args.all_stages), num_threads=1)
    t_loaded = time.perf_counter()
    sink: Any = _TimedSink(JsonlSink(args.lines))  # a Sink by its methods
    rows: list[dict[str, float]] = []
    answers: list[dict[str, Any]] = []
    last = [time.perf_counter(), time.process_time()]

    def on_frame(frame: Any, ans: Any) -> None:
        now, cpu = time.perf_counter(), time.process_time()
        rows.append(frame_row(ans[0].ms, sink.last_ms, (now - last[0]) * 1e3,
                              (cpu - last[1]) * 1e3))
        p = ans[0].prediction
        answers.append({"ok": ans[0].skipped is None, "skipped": ans[0].skipped,
                        "x_m": None if p is None else p.x_m, "y_m": None if p is None else p.y_m,
                        "yaw_deg": None if p is None else p.yaw_deg,
                        "confidence": None if p is None else p.confidence,
                        "n_points": None if p is None else p.n_points})
        last[0], last[1] = time.perf_counter(), time.process_time()

    summary = run_source(chain, source, [sink], max_frames=args.frames,
                         prefetch_depth=args.prefetch, on_frame=on_frame)
    est = chain.runs[0][1]
    steady = rows[1:]
    keys = list(rows[0]) if rows else []
    return {
        "source": args.source_name, "config": args.config, "variant": args.variant,
        "clock": args.clock if not args.prefetch else f"{args.clock}+prefetch",
        "backend": est.backend, "frames": summary.frames,
        "load_s": round(t_loaded - t_start, 3), "first_frame_ms": rows[0] if rows else {},
        "median_ms": {k: round(statistics.median(r[k] for r in steady), 4) for k in keys},
        "p95_ms": {k: round(lat._q([r[k] for r in steady], 95), 4) for k in keys},
        "answers": answers[:3], "skipped": summary.skipped, "loadavg": os.getloadavg(),
    }


def run_child(spec: dict[str, Any], variant: str, clock: str, frames: int, work: Path,
              src: Path | None, all_stages: bool, backend: str = "auto", prefetch: int = 0
              ) -> Any:
    """:func:`child` in a fresh interpreter (``src``: another tree's sources)."""
    tag = variant.replace(" ", "_")
    lines = work / "lines" / f"{spec['source']}_{spec['config']}_{tag}_{clock}{prefetch}.jsonl"
    lines.parent.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, __file__, "--child", "--source-path", str(spec["path"]),
           "--source-name", spec["source"], "--calib", str(spec["calib"]), "--run-path",
           str(spec["run"]), "--config", spec["config"], "--variant", variant, "--clock", clock,
           "--frames", str(frames), "--lines", str(lines), "--backend", backend,
           "--prefetch", str(prefetch)]
    if spec.get("topic"):
        cmd += ["--topic", spec["topic"]]
    if spec["refine"]:
        cmd.append("--refine")
    if all_stages:
        cmd.append("--all-stages")
    env = {**os.environ, "PYTHONPATH": str(src if src is not None else ROOT / "src"),
           "OMP_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
    out = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
    if out.returncode != 0:
        raise RuntimeError(f"child {spec['source']} {spec['config']} {variant} failed: "
                           f"{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


# ------------------------------------------------------------------------------------------
# limits
# ------------------------------------------------------------------------------------------


def source_limits(spec: dict[str, Any], rates: dict[str, Any], n: int = 5) -> dict[str, Any]:
    """The frames' sizes (``bench/latency.py``'s :func:`~latency.cloud_sizes` on the first
    ``n``) and each stage's limit for the spec's run (``stage_limits``, an ensemble's nets
    counted once per member), the read's as the frame's bytes over the copy bandwidth."""
    from posevox.calibration import load_calibration
    from posevox.runtime.inputs import open_input

    calib = load_calibration(spec["calib"])
    src = open_input(str(spec["path"]), topic=spec.get("topic"), intrinsics=calib.intrinsics)
    clouds, nbytes = [], []
    for k, f in enumerate(src):
        if k >= n:
            break
        assert f.cloud is not None
        clouds.append((f.cloud.points, f.cloud.shape))
        nbytes.append(_frame_bytes(f, spec))
    src.close()
    sizes = lat.cloud_sizes(clouds, np.asarray(calib.T_c2b), str(spec["run"]))
    lim = lat.stage_limits(str(spec["run"]), sizes, rates, cells=True,
                           int8=_int8_served(spec["run"]))
    bw = rates["copy"]["best_gb_s"] * 1e9
    lim["read"] = {"bytes": float(np.median(nbytes)),
                   "limit_ms": float(np.median(nbytes)) / bw * 1e3}
    lim["chain"] = {"limit_ms": sum(v["limit_ms"] for k, v in lim.items()
                                    if k not in ("chain", "read"))}
    lim["in_all"] = {"limit_ms": lim["chain"]["limit_ms"] + lim["read"]["limit_ms"]}
    return {"sizes": sizes, "limits": lim}


def _frame_bytes(frame: Any, spec: dict[str, Any]) -> float:
    """The bytes a frame's read must at least move: the decompressed message of the bag
    (32-byte points, :func:`iai_kinect2_message`), else the frame's file."""
    if spec["source"] == "bag":
        return 32.0 * len(frame.cloud.points)
    p = Path(spec["path"])
    if p.is_dir():
        files = sorted(q for q in p.iterdir() if q.suffix in (".ply", ".npz", ".pcd"))
        return float(files[frame.index % len(files)].stat().st_size)
    return float(p.stat().st_size)


def _int8_served(run: str | Path) -> bool:
    from posevox.runs import RunFolder
    from posevox.runs.ensemble import member_folders
    from posevox.runtime.backends import int8_served

    rf = RunFolder.open(run)
    members = member_folders(rf) if rf.is_ensemble else [rf]
    return all(int8_served(m) for m in members)


# ------------------------------------------------------------------------------------------
# report
# ------------------------------------------------------------------------------------------


def summarise(results: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per (source, config, variant, clock): the median over rounds of each figure's median and
    p95, and the rounds' range of ``in_all``."""
    groups: dict[tuple[str, str, str, str], list[dict[str, Any]]] = {}
    for r in results:
        groups.setdefault((r["source"], r["config"], r["variant"], r["clock"]), []).append(r)
    rows = []
    for (source, config, variant, clock), rs in groups.items():
        med = {s: round(float(np.median([r["median_ms"].get(s, 0.0) for r in rs])), 3)
               for s in STAGES}
        p95 = {s: round(float(np.median([r["p95_ms"].get(s, 0.0) for r in rs])), 3)
               for s in STAGES}
        ins = [r["median_ms"].get("in_all", 0.0) for r in rs]
        rows.append({"source": source, "config": config, "variant": variant, "clock": clock,
                     "rounds": len(rs), "backend": rs[0]["backend"], "median_ms": med,
                     "p95_ms": p95, "in_all_range_ms": [round(min(ins), 3), round(max(ins), 3)],
                     "answers": rs[0]["answers"], "loadavg": [r["loadavg"] for r in rs]})
    return rows


def table(rows: list[dict[str, Any]], limits: dict[str, Any] | None = None) -> str:
    """A markdown table: median / p95 per figure (ms), the limit row after each source and
    configuration where measured."""
    head = "| source | config | variant | clock | " + " | ".join(STAGES) + " |"
    lines = [head, "|" + "---|" * (len(STAGES) + 4)]
    done = set()
    for r in rows:
        cells = [f"{r['median_ms'][s]:.2f} / {r['p95_ms'][s]:.2f}" for s in STAGES]
        lines.append(f"| {r['source']} | {r['config']} | {r['variant']} | {r['clock']} | "
                     + " | ".join(cells) + " |")
        key = f"{r['source']}|{r['config']}"
        lim = (limits or {}).get(key)
        if lim and key not in done:
            done.add(key)
            cells = [f"{lim['limits'][s]['limit_ms']:.3f}" if s in lim["limits"] else ""
                     for s in STAGES]
            lines.append(f"| {r['source']} | {r['config']} | limit | | " + " | ".join(cells)
                         + " |")
    return "\n".join(lines)


def specs(args: argparse.Namespace) -> list[dict[str, Any]]:
    """What to measure: each source with each configuration it has a run for."""
    out = []
    n = args.frames
    for source in args.sources:
        if source == "ycbv":
            path, calib = ycbv_source(args.work, args.ycbv_frame, n)
            runs, topic = {"one": args.one, "cell": args.cell}, None
        elif source == "realsense":
            path, calib = realsense_source(args.work, args.realsense, n, args.realsense_capture)
            runs, topic = {"one": args.one, "cell": args.cell}, None
        else:
            path, calib = foreign_bag(args.work, args.bag_clouds, max(n, args.bag_clouds))
            runs, topic = {"one": args.bag_one, "cell": args.bag_cell}, BAG_TOPIC
        for config, run in runs.items():
            if run is not None and config in args.configs:
                out.append({"source": source, "config": config, "path": path, "calib": calib,
                            "run": run, "topic": topic, "refine": config == "cell"})
    return out


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--one", type=Path, help="one run, for the real frames")
    ap.add_argument("--cell", type=Path, help="the real-cell recipe: an ensemble (with --refine)")
    ap.add_argument("--bag-one", type=Path, help="one run for the bag (the lab's mug)")
    ap.add_argument("--bag-cell", type=Path, help="an ensemble for the bag (with --refine)")
    ap.add_argument("--sources", nargs="+", default=list(SOURCES), choices=SOURCES)
    ap.add_argument("--configs", nargs="+", default=["one", "cell"], choices=["one", "cell"])
    ap.add_argument("--ycbv-frame", type=Path, default=YCBV_FRAME)
    ap.add_argument("--realsense", type=Path, default=REALSENSE)
    ap.add_argument("--realsense-capture", default="mustard",
                    help="the capture repeated (its stem), or 'all' in turn (default mustard)")
    ap.add_argument("--bag-clouds", type=int, default=56, help="distinct clouds in the bag")
    ap.add_argument("--work", type=Path, default=Path("out/bench/latency_real"))
    ap.add_argument("--frames", type=int, default=60, help="frames per measurement")
    ap.add_argument("--rounds", type=int, default=2, help="interleaved rounds")
    ap.add_argument("--clock", nargs="+", default=["wall"], choices=["wall", "cpu"])
    ap.add_argument("--before-src", type=Path, metavar="DIR",
                    help="also measure with this src tree (the code before), side by side")
    ap.add_argument("--backend", nargs="+", default=["auto"],
                    choices=["auto", "onnx", "onnx-int8"],
                    help="the nets' backends, each a variant (default auto, as posevox run; "
                    "e.g. auto onnx: the INT8 graphs that passed their check beside the float "
                    "ones, this tree)")
    ap.add_argument("--prefetch", type=int, nargs="+", default=[0], metavar="N",
                    help="frames read ahead in a thread: 0 in turn (the read its own stage), 2 "
                    "as posevox run (the read overlaps the chain; in_all and all_cpu tell)")
    ap.add_argument("--all-stages", action="store_true",
                    help="stage 2 on every frame (posevox run --all-stages)")
    ap.add_argument("--limits", action="store_true", help="each stage beside its limit")
    ap.add_argument("--out", type=Path)
    for hidden in ("--source-path", "--source-name", "--calib", "--run-path", "--config",
                   "--variant", "--lines", "--topic"):
        ap.add_argument(hidden, help=argparse.SUPPRESS)
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--refine", action="store_true", help=argparse.SUPPRESS)
    return ap


def main() -> None:
    args = _parser().parse_args()
    if args.child:
        args.clock, args.prefetch = args.clock[0], args.prefetch[0]
        args.backend = args.backend[0]
        args.source, args.run = args.source_path, args.run_path
        print(json.dumps(child(args)))
        return
    todo = specs(args)
    if not todo:
        raise SystemExit("nothing to measure: give --one / --cell (real frames) or --bag-one")
    variants = [("after", None, b) for b in args.backend] + (
        [("before", args.before_src, args.backend[0])] if args.before_src else [])
    results = []
    for rnd in range(args.rounds):
        for clock, pre in [(c, p) for c in args.clock for p in args.prefetch]:
            for spec in todo:
                # before and after alternate, their order swapped every round
                for name, src, backend in (variants if rnd % 2 == 0 else variants[::-1]):
                    variant = name if len(args.backend) == 1 or src is not None \
                        else f"{name} {backend}"
                    r = run_child(spec, variant, clock, args.frames, args.work, src,
                                  args.all_stages, backend, pre)
                    r["round"] = rnd
                    results.append(r)
                    print(f"round {rnd} {r['clock']} {spec['source']} {spec['config']} {variant}: "
                          f"chain {r['median_ms']['chain']:.2f} ms, in all "
                          f"{r['median_ms']['in_all']:.2f} ms (load {r['loadavg'][0]:.1f})",
                          file=sys.stderr)
    rows = summarise(results)
    report: dict[str, Any] = {
        "what": "posevox run's chain (backend auto, the bench fit reused, the rule-out) on "
                "real frames and a foreign bag, each measurement a cold process; medians and "
                "p95 over the frames after the first, then the median over rounds",
        "specs": [{k: str(v) for k, v in s.items()} for s in todo], "summary": rows,
        "measurements": results,
    }
    limits = None
    if args.limits:
        rates = lat.machine_rates()
        limits = {f"{s['source']}|{s['config']}": source_limits(s, rates) for s in todo}
        report["limits"] = {"rates": rates, "per_source": limits}
    print(table(rows, limits))
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(report, indent=1, default=str) + "\n")


if __name__ == "__main__":
    main()
