"""Benchmark: simulated dataset generation speed (issue 2 target: 1000 samples in < 2 min).

Prints one JSON object: samples per second of ``generate_dataset`` for ``--n`` samples (default
200; the 1000-sample time is *extrapolated* from it, and says so), the time of each stage per
sample (render + sensor + MoCap, PNG writing), and the two ways to move the object in the
ray-casting scene: transforming the rays into the object frame (what the lab does) versus
rebuilding the object's scene at its pose for every sample, plus a full-frame cast for scale.

    .venv/bin/python bench/generate.py [--object detergent] [--n 200] [--threads 0]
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
from posevox.lab.lab import scenery_bodies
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


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--object", default="detergent")
    ap.add_argument("--n", type=int, default=200)
    ap.add_argument("--threads", type=int, default=0, help="Open3D ray-cast threads, 0 = all")
    ap.add_argument("--distractors", type=int, default=0)
    args = ap.parse_args(argv)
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
