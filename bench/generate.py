"""Benchmark: simulated dataset generation speed (issue 2 target: 1000 samples in < 2 min).

Prints one JSON object: samples per second of ``generate_dataset`` for ``--n`` samples (default
200; the 1000-sample time is *extrapolated* from it, and says so), the time of each stage per
sample (render + sensor + MoCap, PNG writing), and the two ways to move the object in the
ray-casting scene: transforming the rays into the object frame (what the lab does) versus
rebuilding the object's scene at its pose for every sample, plus a full-frame cast for scale.

``--cameras kinect_v2 xtion d435`` (issue 7) times ``generate_dataset`` for each camera preset
side by side in the same process, ``--n`` samples each, as ratios against the first (the Kinect
v2 default), each also with ``--randomise sim2real``; the sensor model's own cost per frame is
timed apart from the render.

    .venv/bin/python bench/generate.py [--object detergent] [--n 200] [--threads 0]
    .venv/bin/python bench/generate.py --cameras kinect_v2 xtion d435 --n 60 --threads 1
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from posevox.frames import T_from_xyz_yaw, invert
from posevox.lab import GenerateConfig, Lab, LabConfig, camera_pose, generate_dataset, make_object
from posevox.lab.camera import pixel_directions_c
from posevox.lab.cell import cell_depth, scenery_bodies
from posevox.lab.randomise import RandomisationConfig
from posevox.lab.render import Body, Renderer, o3d_tensor
from posevox.sensing.images import write_depth_png, write_rgb_png

SHARED = Path(__file__).resolve().parents[1] / ".." / "shared"
YCB_SCAN = SHARED / "assets" / "ycb" / "021_bleach_cleanser.ply"


def _median_ms(times: list[float]) -> float:
    return round(1000.0 * statistics.median(times), 2)


def _move_object_compare(lab_cfg: LabConfig, threads: int, reps: int) -> dict[str, float]:
    """Median ms per render: object moved by transforming rays vs by rebuilding its scene."""
    renderer = Renderer(lab_cfg.camera, lab_cfg.light, scenery_bodies(lab_cfg), nthreads=threads)
    mesh = make_object(lab_cfg.object)
    body = Body(mesh)
    T_c2b = camera_pose(lab_cfg.camera)
    d_b = pixel_directions_c(lab_cfg.camera.intrinsics).reshape(-1, 3) @ T_c2b[:3, :3].T
    rng = np.random.default_rng(0)
    poses = [T_from_xyz_yaw(rng.uniform(0.2, 0.8), rng.uniform(0.15, 0.35), 0.0,
                            rng.uniform(0, 2 * np.pi)) for _ in range(reps)]
    t_rays, t_rebuild, t_full = [], [], []
    for T in poses:
        t0 = time.perf_counter()
        renderer.render([(body, T)])
        t1 = time.perf_counter()
        moved = mesh.copy()
        moved.apply_transform(T)
        renderer.render([(Body(moved), np.eye(4))])
        t2 = time.perf_counter()
        # For scale: one cast of all 512 x 424 rays at the object, without box culling.
        rays = np.empty((len(d_b), 6), np.float32)
        rays[:, :3] = invert(T)[:3, :3] @ T_c2b[:3, 3] + invert(T)[:3, 3]
        rays[:, 3:] = d_b @ T[:3, :3]
        t3 = time.perf_counter()
        body.scene.cast_rays(o3d_tensor(rays), nthreads=threads)
        t4 = time.perf_counter()
        t_rays.append(t1 - t0)
        t_rebuild.append(t2 - t1)
        t_full.append(t4 - t3)
    return {
        "object_faces": len(mesh.faces),
        "transform_rays_render_ms": _median_ms(t_rays),
        "rebuild_object_scene_render_ms": _median_ms(t_rebuild),
        "full_frame_cast_without_culling_ms": _median_ms(t_full),
    }


def _cameras_compare(obj: str, cameras: list[str], n: int, threads: int, rounds: int = 3
                     ) -> dict[str, object]:
    """samples/s of generate_dataset per camera preset (and with sim2real), ratios to the first;
    the configs take turns over ``rounds`` rounds of ``n // rounds`` samples each, so that a
    load change on the shared machine falls on all of them; and the median ms of the depth model
    alone on one rendered frame."""
    configs = {}
    for name in cameras:
        for tag, rc in (("", RandomisationConfig()), ("+sim2real", RandomisationConfig.sim2real())):
            configs[name + tag] = LabConfig.for_camera(name, object=obj, randomise=rc)
    per_round = max(1, n // rounds)
    spent = dict.fromkeys(configs, 0.0)
    for r in range(rounds):
        for key, lab_cfg in configs.items():
            cfg = GenerateConfig(lab=lab_cfg, n=per_round, seed=r)
            with tempfile.TemporaryDirectory() as tmp:
                t0 = time.perf_counter()
                generate_dataset(cfg, Path(tmp) / "ds", progress=False, nthreads=threads)
                spent[key] += time.perf_counter() - t0
    rows: dict[str, dict[str, float]] = {}
    for key, lab_cfg in configs.items():
        lab = Lab(lab_cfg, nthreads=threads)
        s = lab.sample(np.random.default_rng(0))
        result = lab._nominal.renderer.render([(lab._object, s.T_o2b_true)])
        times = []
        for k in range(10):
            a = time.perf_counter()
            cell_depth(lab.cfg, result, lab._nominal, np.random.default_rng(k))
            times.append(time.perf_counter() - a)
        total = per_round * rounds
        rows[key] = {"samples_per_s": round(total / spent[key], 2),
                     "ms_per_sample": round(1000 * spent[key] / total, 1),
                     "depth_model_ms": _median_ms(times),
                     "pixels": lab.intrinsics.width * lab.intrinsics.height}
    base = rows[cameras[0]]["ms_per_sample"]
    for row in rows.values():
        row["time_ratio_to_" + cameras[0]] = round(row["ms_per_sample"] / base, 2)
    return {"object": obj, "n_each": per_round * rounds, "rounds": rounds,
            "open3d_threads": threads or "all", "cameras": rows}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--object", default="detergent")
    ap.add_argument("--n", type=int, default=200)
    ap.add_argument("--threads", type=int, default=0, help="Open3D ray-cast threads, 0 = all")
    ap.add_argument("--distractors", type=int, default=0)
    ap.add_argument("--cameras", nargs="+", default=None, metavar="NAME",
                    help="compare these camera presets (the first is the baseline)")
    args = ap.parse_args(argv)
    if args.cameras:
        cmp = _cameras_compare(args.object, args.cameras, args.n, args.threads)
        cmp.update(benchmark="generate_cameras", cpu_count=os.cpu_count(),
                   python=platform.python_version())
        json.dump(cmp, sys.stdout, indent=2)
        print()
        for name, r in cmp["cameras"].items():  # type: ignore[attr-defined]
            print(f"{name:>22}: {r['ms_per_sample']:7.1f} ms/sample "
                  f"({r['time_ratio_to_' + args.cameras[0]]:.2f} x), depth model "
                  f"{r['depth_model_ms']:.1f} ms", file=sys.stderr)
        return 0
    compare = {args.object: args.object}
    if YCB_SCAN.is_file():  # a 16k-face real scan, where rebuilding costs more
        compare[YCB_SCAN.stem] = str(YCB_SCAN)

    lab_cfg = LabConfig(object=args.object, n_distractors=args.distractors)
    t0 = time.perf_counter()
    lab = Lab(lab_cfg, nthreads=args.threads)
    init_s = time.perf_counter() - t0

    t_sample, t_write = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(30):
            a = time.perf_counter()
            s = lab.sample(np.random.default_rng([0, i]))
            b = time.perf_counter()
            write_rgb_png(Path(tmp) / f"{i}_rgb.png", s.rgb)
            write_depth_png(Path(tmp) / f"{i}_depth.png", s.depth_m, 0.001)
            c = time.perf_counter()
            t_sample.append(b - a)
            t_write.append(c - b)

        cfg = GenerateConfig(lab=lab_cfg, n=args.n, seed=0)
        out = Path(tmp) / "ds"
        t0 = time.perf_counter()
        generate_dataset(cfg, out, progress=False, nthreads=args.threads)
        gen_s = time.perf_counter() - t0
        size_mb = sum(f.stat().st_size for f in out.rglob("*") if f.is_file()) / 1e6

    per_sample = gen_s / args.n
    result = {
        "benchmark": "generate",
        "object": args.object,
        "n_distractors": args.distractors,
        "n_measured": args.n,
        "seconds_measured": round(gen_s, 2),
        "samples_per_s": round(args.n / gen_s, 1),
        "ms_per_sample": round(1000 * per_sample, 1),
        "seconds_for_1000_extrapolated": round(1000 * per_sample, 1),
        "extrapolation": f"1000 x the mean time per sample over {args.n} generated samples",
        "target_1000_in_s": 120,
        "lab_init_s": round(init_s, 3),
        "stage_median_ms": {
            "sample_render_sensor_mocap": _median_ms(t_sample),
            "write_rgb_and_depth_png": _median_ms(t_write),
        },
        "move_object": {
            name: _move_object_compare(LabConfig(object=path), args.threads, 20)
            for name, path in compare.items()
        },
        "dataset_mb_per_sample": round(size_mb / args.n, 3),
        "open3d_threads": args.threads or "all",
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
    }
    json.dump(result, sys.stdout, indent=2)
    print()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
