"""Latency of the live chain on full Kinect v2 clouds (512 x 424 = 217,088 points).

Measures, each in a cold process (a fresh interpreter that loads the runs and replays a bag):

* per stage and end to end (median and 95th percentile, ms) for one run and for three runs at
  once, on each backend: ``eager`` (the trained nets as they are), ``torch`` (their inference
  form, :mod:`posevox.nets.inference`) and ``onnx`` (ONNX Runtime; exported here if missing);
* the first frame of the cold process apart (JIT and allocation), not in the medians;
* replay: clouds per second reading the bag alone, and through ``posevox run``'s loop (reading
  in a thread, the chain in the main one);
* peak resident memory (VmHWM) of ``posevox run`` over a 1000-frame bag at frames 100 and 1000;
* with ``--accuracy DATA``: the Table I metrics of each backend on a dataset's test split (the
  inference forms must not move a pose).

The bag is written once into ``--work`` from the lab's camera watching the first run's object
(rests and moves, :class:`posevox.lab.stream.LabSource`), 20 distinct clouds repeated with fresh
stamps up to the length needed.

    nice -n 10 .venv/bin/python bench/latency.py --runs /work/cache/zoo/detergent_run \\
        /work/cache/zoo/watering_pot_run /work/cache/zoo/mug_run --work /work/cache/latency \\
        --accuracy /work/cache/zoo/detergent_data --out out/bench/latency.json

Prints a table and writes JSON (``--out``). Threads: one torch / ONNX Runtime thread unless
``--threads``; the machine's other load is reported (``os.getloadavg``) since these 2 cores are
shared.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
TOPIC = "/kinect2/sd/points"


def _q(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q)) if values else float("nan")


def make_bag(work: Path, obj: str, n_frames: int, n_distinct: int = 20) -> Path:
    """A ROS 1 bag of ``n_frames`` full lab clouds (``n_distinct`` distinct ones repeated)."""
    from posevox.lab.stream import LabSource
    from posevox.sensing.bags import write_bag_clouds
    from posevox.sensing.cloud import PointCloud

    name = f"lab_{Path(obj).stem}_{n_frames}.bag"
    path = work / name
    if path.exists():
        return path
    work.mkdir(parents=True, exist_ok=True)
    src = LabSource(obj, n_frames=n_distinct, rest_s=0.5, move_s=0.5, seed=0)
    frames = list(src)
    assert src.T_c2b is not None
    (work / f"{name}.json").write_text(json.dumps({"T_c2b": src.T_c2b.tolist(), "object": obj,
                                                   "truth": [f.truth for f in frames]}))

    def clouds():  # type: ignore[no-untyped-def]
        for k in range(n_frames):
            c = frames[k % n_distinct].cloud
            assert c is not None
            yield PointCloud(c.points, shape=c.shape, stamp_ns=1_700_000_000_000_000_000
                             + k * 100_000_000)

    tmp = work / f".{name}.partial"
    tmp.unlink(missing_ok=True)
    write_bag_clouds(tmp, TOPIC, clouds())
    tmp.rename(path)
    return path


def child(args: argparse.Namespace) -> dict[str, Any]:
    """One cold process: load the runs on a backend, replay the bag, time every stage."""
    t_start = time.perf_counter()
    import torch

    from posevox.runs import RunFolder
    from posevox.runtime import Estimator
    from posevox.runtime.chain import Chain
    from posevox.sensing.sources import BagSource

    torch.set_num_threads(args.threads)
    meta = json.loads(Path(str(args.bag) + ".json").read_text())
    T = np.asarray(meta["T_c2b"])
    ests = []
    for r in args.runs:
        if args.backend == "eager":
            run = RunFolder.open(r)
            n1, n2 = run.load_nets(torch.device("cpu"))
            e = Estimator(run, n1, n2)
            e.backend = "eager"
        else:
            e = Estimator.load(r, device="cpu", num_threads=args.threads, backend=args.backend)
        ests.append(e)
    names = [f"{Path(r).name}#{i}" for i, r in enumerate(args.runs)]
    chain = Chain(list(zip(names, ests)), T)
    t_loaded = time.perf_counter()
    src = BagSource(args.bag, TOPIC)
    per_frame: list[dict[str, float]] = []
    first: dict[str, float] = {}
    frames = 0
    t0 = time.perf_counter()
    it = iter(src)
    for f in it:
        t_read = (time.perf_counter() - t0) * 1e3
        answers = chain.process(f, read_ms=t_read)
        ms: dict[str, float] = {"read": t_read}
        for a in answers:
            for k, v in a.ms.items():
                if k in ("read", "to_base", "total"):
                    ms[k] = v
                elif k in ("level", "workspace_voxels"):
                    ms[k] = max(ms.get(k, 0.0), v)  # shared: once per group (one here)
                else:
                    ms[k] = ms.get(k, 0.0) + v
        ms["chain"] = ms["total"] - t_read
        if frames == 0:
            first = ms
        else:
            per_frame.append(ms)
        frames += 1
        if frames >= args.frames:
            break
        t0 = time.perf_counter()
    src.close()
    keys = list(per_frame[0]) if per_frame else []
    return {
        "backend": ests[0].backend,
        "runs": len(ests),
        "threads": args.threads,
        "stage2_passes": [max(1, e.config.refine_passes) if e.net2.refines else 1 for e in ests],
        "frames": frames,
        "load_s": round(t_loaded - t_start, 3),
        "first_frame_ms": {k: round(v, 2) for k, v in first.items()},
        "median_ms": {k: round(statistics.median(m[k] for m in per_frame), 3) for k in keys},
        "p95_ms": {k: round(_q([m[k] for m in per_frame], 95), 3) for k in keys},
        "loadavg": os.getloadavg(),
    }


def run_child(bag: Path, runs: list[str], backend: str, frames: int, threads: int) -> Any:
    cmd = [sys.executable, __file__, "--child", "--bag", str(bag), "--backend", backend,
           "--frames", str(frames), "--threads", str(threads), "--runs", *runs]
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    out = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
    if out.returncode != 0:
        raise RuntimeError(f"child failed: {out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def replay_rate(bag: Path, runs: list[str], frames: int, backend: str) -> dict[str, Any]:
    """Clouds per second reading the bag alone, and through posevox run's loop."""
    from posevox.sensing.sources import BagSource

    src = BagSource(bag, TOPIC)
    t = time.perf_counter()
    n = 0
    for f in src:
        assert f.cloud is not None
        n += 1
        if n >= frames:
            break
    read_s = time.perf_counter() - t
    src.close()
    meta = json.loads(Path(str(bag) + ".json").read_text())
    calib = bag.parent / "calib.yaml"
    calib.write_text(json.dumps({"T_c2b": meta["T_c2b"]}))
    named = [f"r{i}={r}" for i, r in enumerate(runs)]
    cmd = [sys.executable, "-m", "posevox", "run", *named, "--source", str(bag), "--calib",
           str(calib), "--frames", str(frames), "--out", os.devnull, "--backend", backend]
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    out = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
    if out.returncode != 0:
        raise RuntimeError(out.stderr[-2000:])
    line = next(s for s in out.stderr.splitlines() if s.startswith("done:"))
    rate = float(line.split("(")[1].split(" frames/s")[0])
    return {"frames": frames, "read_only_clouds_per_s": round(n / read_s, 1),
            "posevox_run_clouds_per_s": rate, "runs": len(runs)}


def peak_rss(bag: Path, runs: list[str], backend: str) -> dict[str, Any]:
    """VmHWM / VmRSS of ``posevox run`` at frames 100 and 1000 of a 1000-frame bag (MiB)."""
    meta = json.loads(Path(str(bag) + ".json").read_text())
    calib = bag.parent / "calib.yaml"
    calib.write_text(json.dumps({"T_c2b": meta["T_c2b"]}))
    named = [f"r{i}={r}" for i, r in enumerate(runs)]
    cmd = [sys.executable, "-m", "posevox", "run", *named, "--source", str(bag), "--calib",
           str(calib), "--backend", backend, "--quiet"]
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, env=env)
    assert proc.stdout is not None
    marks: dict[str, Any] = {}
    n = 0
    for _line in proc.stdout:
        n += 1
        frame = n // len(runs)
        if n % len(runs) == 0 and frame in (100, 1000):
            status = Path(f"/proc/{proc.pid}/status").read_text()
            vals = {k: int(line.split()[1]) / 1024 for line in status.splitlines()
                    for k in ("VmHWM", "VmRSS") if line.startswith(k + ":")}
            marks[f"frame_{frame}"] = {k: round(v, 1) for k, v in vals.items()}
    proc.wait()
    return {"frames": n // len(runs), "runs": len(runs), "backend": backend, "MiB": marks}


def accuracy(data: Path, run: str) -> dict[str, Any]:
    """Table I metrics of one run on a dataset's test split, per backend."""
    from posevox.data import Dataset
    from posevox.frames import angle_diff_deg, sector_distance, yaw_to_sector
    from posevox.runs import RunFolder
    from posevox.runtime import Estimator

    ds = Dataset.open(data)
    test = [int(i) for i in ds.split_indices("test")]
    labels = ds.labels()
    run_f = RunFolder.open(run)
    import torch

    n1, n2 = run_f.load_nets(torch.device("cpu"))
    ests = {"eager": Estimator(run_f, n1, n2), "torch": Estimator.load(run, backend="torch"),
            "onnx": Estimator.load(run, backend="onnx")}
    preds: dict[str, list[Any]] = {k: [] for k in ests}
    truth = []
    for i in test:
        cloud = ds.load_cloud(i)
        truth.append(tuple(labels[i]))
        for k, e in ests.items():
            preds[k].append(e.predict(cloud.points, ds.info.T_c2b))
    tr = np.asarray(truth)
    out: dict[str, Any] = {"data": str(data), "run": run, "n": len(test)}
    for k, ps in preds.items():
        p = np.asarray([(q.x_m, q.y_m, q.yaw_deg) for q in ps])
        ex = np.abs(p[:, 0] - tr[:, 0])
        ey = np.abs(p[:, 1] - tr[:, 1])
        epsi = 5.0 * sector_distance(yaw_to_sector(p[:, 2]), yaw_to_sector(tr[:, 2]))
        dyaw = np.abs(angle_diff_deg(p[:, 2], tr[:, 2]))
        within = np.mean((np.hypot(p[:, 0] - tr[:, 0], p[:, 1] - tr[:, 1]) <= 0.01) & (dyaw <= 5))
        out[k] = {
            "e_x_cm": round(float(ex.mean()) * 100, 4),
            "e_y_cm": round(float(ey.mean()) * 100, 4),
            "e_psi_deg": round(float(epsi.mean()), 3),
            "within_1cm_5deg": round(float(within), 4),
        }
        if k != "eager":
            ref = np.asarray([(q.x_m, q.y_m, q.yaw_deg) for q in preds["eager"]])
            out[k]["max_dxy_m_vs_eager"] = float(np.abs(p[:, :2] - ref[:, :2]).max())
            dyaw_ref = np.abs(angle_diff_deg(p[:, 2], ref[:, 2]))
            out[k]["max_dyaw_deg_vs_eager"] = float(dyaw_ref.max())
    return out


def table(results: list[dict[str, Any]]) -> str:
    stages = ["read", "to_base", "workspace_voxels", "stage1", "crop_voxels", "stage2", "chain"]
    head = f"| backend | runs | passes | {' | '.join(stages)} | first frame chain ms |"
    lines = [head, "|" + "---|" * (len(stages) + 4)]
    for r in results:
        nan = float("nan")
        med, p95 = r["median_ms"], r["p95_ms"]
        cells = [f"{med.get(s, nan):.2f} / {p95.get(s, nan):.2f}" for s in stages]
        first = r["first_frame_ms"].get("chain", nan)
        lines.append(
            f"| {r['backend']} | {r['runs']} | {r['stage2_passes']} | {' | '.join(cells)} | "
            f"{first:.1f} |"
        )
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--runs", nargs="+", required=True, help="run folders (the first for one run)")
    ap.add_argument("--work", type=Path, default=Path("out/bench/latency_work"))
    ap.add_argument("--frames", type=int, default=60, help="frames per latency measurement")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--backends", nargs="+", default=["eager", "torch", "onnx"])
    ap.add_argument("--accuracy", type=Path, help="a dataset whose test split checks the poses")
    ap.add_argument("--rss-frames", type=int, default=1000, help="0 skips the memory run")
    ap.add_argument("--out", type=Path)
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--bag", type=Path, help=argparse.SUPPRESS)
    ap.add_argument("--backend", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print(json.dumps(child(args)))
        return
    from posevox.runs import RunFolder
    from posevox.runtime.backends import export_onnx, onnx_current

    runs = [str(r) for r in args.runs]
    three = (runs * 3)[:3] if len(runs) < 3 else runs[:3]
    if "onnx" in args.backends:
        for r in set(three):
            if not onnx_current(RunFolder.open(r)):
                export_onnx(r)
    obj = RunFolder.open(runs[0]).object
    obj_name = obj if isinstance(obj, str) else "mug"
    bag = make_bag(args.work, obj_name, max(args.frames, 150))
    results = []
    for backend in args.backends:
        for rs in ([runs[0]], three):
            r = run_child(bag, rs, backend, args.frames, args.threads)
            results.append(r)
            print(f"{backend} x{len(rs)}: chain median {r['median_ms']['chain']:.2f} ms",
                  file=sys.stderr)
    best = min((r for r in results if r["runs"] == 1), key=lambda r: r["median_ms"]["chain"])
    report: dict[str, Any] = {
        "what": "full Kinect v2 clouds (217,088 points) from a ROS 1 bag of the lab, each "
                "measurement a cold process; medians and p95 skip the first frame",
        "points_per_cloud": 217088,
        "latency": results,
        "best_backend_one_run": best["backend"],
        "replay": [replay_rate(bag, rs, 150, best["backend"]) for rs in ([runs[0]], three)],
    }
    if args.rss_frames:
        big = make_bag(args.work, obj_name, args.rss_frames)
        report["peak_rss"] = peak_rss(big, [runs[0]], best["backend"])
    if args.accuracy is not None:
        report["accuracy"] = accuracy(args.accuracy, runs[0])
    print(table(results))
    print(json.dumps(report, indent=1))
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(report, indent=1) + "\n")


if __name__ == "__main__":
    main()
