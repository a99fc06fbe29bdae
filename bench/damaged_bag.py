"""Damaged ROS 1 bags (issue 33): how many clouds a cut or corrupted bag still gives through
``posevox``'s reader (:class:`posevox.sensing.sources.BagSource`), and what reading it costs.

A bag of ``--clouds`` Kinect v2 clouds (512 x 424 points in iai_kinect2's layout, 6.9 MB each: a
tilted bench, a box and a ball with holes and colour gradients) is written with posevox's writer
and re-chunked with rosbags' writer in ``--compression`` chunks of ``--chunk-kb`` (``rosbag
record``'s default: 768 kB, so one cloud a chunk). Then:

* **cut**: the bag cut at each of ``--cuts`` (fractions of its length), as a full disk leaves
  it (its index lost), and with ``index_pos`` 0 too, as a killed ``rosbag record`` leaves it:
  the clouds read against those whose record is whole before the cut, ``damaged`` (what sets the
  exit status) and the note;
* **flipped**: ``--flips`` bytes flipped at random in the chunks (``--seeds``): clouds read,
  clouds said lost, clouds read but not as written (damage no checksum can see), ``damaged``;
* **reindex**: where ``rosbag`` (Debian's ``python3-rosbag``) is on the PATH, ``rosbag reindex``
  on each cut copy and the clouds ``rosbag`` then reads, beside posevox's count (``--writer
  rosbag`` has ``rosbag`` itself write the chunks, as ``rosbag record`` does);
* **timing**: reading every cloud of the intact bag (through rosbags' index) and of the bag
  with ``index_pos`` 0 (chunk by chunk, by the walker), interleaved ``--rounds`` times: median ms
  per cloud and their ratio.

    nice -n 10 .venv/bin/python bench/damaged_bag.py --work /work/cache/damaged_bag \\
        --out /work/cache/damaged_bag/report.json

For the figures of another tree (the reader before issue 33), put its ``src`` first on
``PYTHONPATH``: the script uses only ``open_source`` and ``write_bag_clouds``, which both have.
Prints a table and writes JSON (``--out``).
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import subprocess
import time
from pathlib import Path
from typing import Any

import numpy as np

from posevox.errors import PoseVoxError
from posevox.sensing.bags import write_bag_clouds
from posevox.sensing.cloud import PointCloud
from posevox.sensing.sources import open_source

TOPIC = "/kinect2/sd/points"
T0 = 1_700_000_000_000_000_000
W, H = 512, 424


def kinect_cloud(k: int, rng: np.random.Generator) -> PointCloud:
    """A 512 x 424 organised cloud (camera frame, metres; NaN holes) of a bench scene."""
    v, u = np.mgrid[0:H, 0:W].astype(np.float32)
    x_n, y_n = (u - 256.0) / 365.0, (v - 212.0) / 365.0
    depth = 1.2 + 0.4 * y_n  # the bench, tilted away
    box = (np.abs(u - 200 - 3 * k) < 40) & (np.abs(v - 240) < 50)
    depth[box] -= 0.15
    ball = (u - 330) ** 2 + (v - 200) ** 2 < 45**2
    depth[ball] -= 0.1 + 0.02 * np.cos(np.hypot(u[ball] - 330, v[ball] - 200) / 45)
    depth += rng.normal(0, 0.002, depth.shape).astype(np.float32)
    depth[rng.random(depth.shape) < 0.03] = np.nan  # no return
    P = np.empty((H * W, 6), np.float32)
    P[:, 0] = (x_n * depth).ravel()
    P[:, 1] = (y_n * depth).ravel()
    P[:, 2] = depth.ravel()
    P[:, 3] = (u / W).ravel()
    P[:, 4] = (v / H).ravel()
    P[:, 5] = np.where(box | ball, 0.8, 0.3).ravel()
    return PointCloud(P, shape=(H, W), stamp_ns=T0 + k * 33_333_333)


_ROSBAG_COPY = """
import sys, rosbag
src, dst, comp, chunk = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
with rosbag.Bag(src) as b, rosbag.Bag(dst, "w", compression=comp, chunk_threshold=chunk) as out:
    for topic, raw, t in b.read_messages(raw=True):
        out.write(topic, raw, t, raw=True)
"""
_ROSBAG_COUNT = """
import sys, rosbag
with rosbag.Bag(sys.argv[1]) as b:
    print(sum(1 for _ in b.read_messages(topics=[sys.argv[2]])))
"""
# Debian's python3-rosbag (ROS 1 Noetic's rosbag) runs in the system Python, not the venv
SYSTEM_PYTHON = "/usr/bin/python3"


def make_bag(work: Path, n: int, compression: str, chunk_kb: int, writer: str) -> Path:
    """The bag (made once in ``work``): posevox's writer, rechunked by rosbags' writer or by
    ROS 1's own ``rosbag`` (what ``rosbag record`` writes with)."""
    from rosbags.rosbag1 import Reader, Writer

    bag = work / f"kinect_{n}_{compression}_{chunk_kb}k_{writer}.bag"
    if bag.exists():
        return bag
    src = work / "src.bag"
    src.unlink(missing_ok=True)
    rng = np.random.default_rng(0)
    write_bag_clouds(src, TOPIC, (kinect_cloud(k, rng) for k in range(n)))
    tmp = bag.with_suffix(".tmp")
    tmp.unlink(missing_ok=True)
    if writer == "rosbag":
        subprocess.run([SYSTEM_PYTHON, "-c", _ROSBAG_COPY, str(src), str(tmp), compression,
                        str(chunk_kb * 1024)], check=True, timeout=1800)
    else:
        out = Writer(tmp)
        if compression != "none":
            out.set_compression(Writer.CompressionFormat[compression.upper()])
        out.chunk_threshold = chunk_kb * 1024
        with Reader(src) as reader, out:
            conns = {c.id: out.add_connection(c.topic, c.msgtype, msgdef=c.msgdef.data,
                                              md5sum=c.digest) for c in reader.connections}
            for c, t, raw in reader.messages():
                out.write(conns[c.id], t, raw)
    src.unlink()
    tmp.rename(bag)
    return bag


def layout(bag: Path) -> tuple[list[tuple[int, int, list[int]]], int]:
    """Each chunk's (position, data end, message stamps), and the index's position."""
    from rosbags.rosbag1 import Reader

    with Reader(bag) as r:
        stamps: dict[int, list[int]] = {}
        for idx in r.indexes.values():
            for e in idx:
                stamps.setdefault(e.chunk_pos, []).append(e.time)
        out = [(c.pos, r.chunks[c.pos].datapos + r.chunks[c.pos].datasize,
                sorted(stamps.get(c.pos, []))) for c in sorted(r.chunk_infos, key=lambda c: c.pos)]
    blob = bag.read_bytes()[:4096]
    at = blob.index(b"index_pos=") + len(b"index_pos=")
    return out, int.from_bytes(blob[at : at + 8], "little")


def read(path: Path) -> dict[str, Any]:
    """What the reader gives: clouds read (stamp -> points digest), errors, notes, damaged."""
    try:
        src = open_source(path, topic=TOPIC)
    except PoseVoxError as err:
        return {"refused": str(err), "clouds": {}, "errors": [], "notes": [], "damaged": True}
    clouds: dict[int, int] = {}
    errors = []
    for f in src:
        if f.cloud is not None and f.cloud.stamp_ns is not None:
            clouds[f.cloud.stamp_ns] = hash(f.cloud.points.tobytes())
        else:
            errors.append(f.error)
    src.close()
    return {"refused": None, "clouds": clouds, "errors": errors, "notes": list(src.notes),
            "damaged": bool(getattr(src, "damaged", bool(errors))),
            "lost": int(getattr(src, "lost", 0))}


def reindexed_count(cut: Path, work: Path) -> int | None:
    """Clouds ROS 1's ``rosbag`` reads after ``rosbag reindex`` on a copy of ``cut`` (None: no
    rosbag here; -1: the reindexed bag was refused)."""
    if shutil.which("rosbag") is None:
        return None
    copy = work / "reindex.bag"
    shutil.copy(cut, copy)
    try:
        subprocess.run(["rosbag", "reindex", "--quiet", str(copy)], check=True,
                       capture_output=True, timeout=1800)
        done = subprocess.run([SYSTEM_PYTHON, "-c", _ROSBAG_COUNT, str(copy), TOPIC],
                              capture_output=True, text=True, timeout=1800)
        return int(done.stdout) if done.returncode == 0 else -1
    except (subprocess.SubprocessError, ValueError):  # reindex itself gave up on it
        return -1
    finally:
        copy.unlink(missing_ok=True)
        copy.with_name("reindex.orig.bag").unlink(missing_ok=True)


def unindexed(blob: bytes) -> bytes:
    """The bag with index_pos 0, as ``rosbag record`` leaves it until it closes."""
    b = bytearray(blob)
    at = b.index(b"index_pos=", 13) + len(b"index_pos=")
    b[at : at + 8] = bytes(8)
    return bytes(b)


def cuts(bag: Path, work: Path, fractions: list[float], whole: dict[int, int]) -> list[dict]:
    chunks, _ = layout(bag)
    blob = bag.read_bytes()
    rows = []
    for frac in fractions:
        n = int(len(blob) * frac)
        whole_before = sum(1 for _, end, st in chunks for _ in st if end <= n)
        for killed in (False, True):
            path = work / "cut.bag"
            path.write_bytes(unindexed(blob)[:n] if killed else blob[:n])
            got = read(path)
            exact = all(whole.get(s) == h for s, h in got["clouds"].items())
            rows.append({
                "fraction": frac, "bytes": n, "killed": killed, "clouds_whole_before_cut":
                whole_before, "clouds_read": len(got["clouds"]), "exact": exact,
                "refused": got["refused"], "damaged": got["damaged"],
                "notes": got["notes"],
                "rosbag_reindex_then_rosbags": reindexed_count(path, work) if not killed else None,
            })
            path.unlink()
    return rows


def flips(bag: Path, work: Path, n_flips: int, seeds: int, whole: dict[int, int]) -> list[dict]:
    chunks, _ = layout(bag)
    blob = bag.read_bytes()
    rows = []
    for seed in range(seeds):
        rng = np.random.default_rng(seed)
        b = bytearray(blob)
        where = []
        for _ in range(n_flips):
            pos, end, _ = chunks[int(rng.integers(len(chunks)))]
            at = int(rng.integers(pos, end))
            b[at] ^= int(rng.integers(1, 256))
            where.append(at)
        path = work / "flipped.bag"
        path.write_bytes(bytes(b))
        got = read(path)
        changed = sum(1 for s, h in got["clouds"].items() if whole.get(s) != h)
        rows.append({"seed": seed, "bytes_flipped": sorted(where), "clouds": len(whole),
                     "clouds_read": len(got["clouds"]), "clouds_read_changed": changed,
                     "clouds_said_lost": got.get("lost", 0), "frame_errors": len(got["errors"]),
                     "damaged": got["damaged"], "notes": got["notes"]})
        path.unlink()
    return rows


def timing(bag: Path, work: Path, rounds: int) -> dict[str, Any]:
    killed = work / "killed.bag"
    killed.write_bytes(unindexed(bag.read_bytes()))
    ms: dict[str, list[float]] = {"indexed (rosbags)": [], "no index (walker)": []}
    for _ in range(rounds):
        for name, path in (("indexed (rosbags)", bag), ("no index (walker)", killed)):
            t = time.perf_counter()
            got = read(path)
            n = max(1, len(got["clouds"]))
            ms[name].append((time.perf_counter() - t) * 1e3 / n)
    killed.unlink()
    med = {k: statistics.median(v) for k, v in ms.items()}
    return {"ms_per_cloud_median": med, "rounds": rounds,
            "ratio_walker_to_rosbags": med["no index (walker)"] / med["indexed (rosbags)"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--work", type=Path, required=True, help="where the bag is made and cut")
    ap.add_argument("--clouds", type=int, default=56)
    ap.add_argument("--compression", choices=("none", "lz4", "bz2"), default="lz4")
    ap.add_argument("--chunk-kb", type=int, default=768)
    ap.add_argument("--writer", choices=("rosbags", "rosbag"), default="rosbags",
                    help="who chunks the bag: rosbags' writer, or ROS 1's rosbag (Debian's "
                    "python3-rosbag in /usr/bin/python3)")
    ap.add_argument("--cuts", type=float, nargs="+", default=[0.1, 0.3, 0.5, 0.7, 0.95])
    ap.add_argument("--flips", type=int, default=3)
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    args.work.mkdir(parents=True, exist_ok=True)
    bag = make_bag(args.work, args.clouds, args.compression, args.chunk_kb, args.writer)
    intact = read(bag)
    whole = intact["clouds"]
    report: dict[str, Any] = {
        "bag": str(bag), "bytes": bag.stat().st_size, "clouds": len(whole),
        "cut": cuts(bag, args.work, args.cuts, whole),
        "flipped": flips(bag, args.work, args.flips, args.seeds, whole),
        "timing": timing(bag, args.work, args.rounds),
    }
    print(f"{bag.name}: {len(whole)} clouds, {report['bytes'] / 1e6:.0f} MB")
    print("cut at   killed  whole before  read  exact  damaged  rosbag reindex")
    for r in report["cut"]:
        re = r["rosbag_reindex_then_rosbags"]
        print(f"{r['fraction']:6.2f}  {r['killed']!s:6}  {r['clouds_whole_before_cut']:12d}  "
              f"{r['clouds_read']:4d}  {r['exact']!s:5}  {r['damaged']!s:7}  "
              f"{'-' if re is None else re}" + (f"  refused: {r['refused'][:80]}"
                                                 if r["refused"] else ""))
    print("flips  read  changed  said lost  damaged")
    for r in report["flipped"]:
        print(f"{r['seed']:5d}  {r['clouds_read']:4d}  {r['clouds_read_changed']:7d}  "
              f"{r['clouds_said_lost']:9d}  {r['damaged']!s}")
    t = report["timing"]
    print("ms per cloud: " + ", ".join(f"{k} {v:.1f}" for k, v in
                                       t["ms_per_cloud_median"].items())
          + f" (ratio {t['ratio_walker_to_rosbags']:.2f})")
    if args.out is not None:
        args.out.write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
