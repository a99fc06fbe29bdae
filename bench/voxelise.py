"""Voxeliser timings on a full Kinect v2 cloud (512 x 424 = 217,088 points) from the lab.

    .venv/bin/python bench/voxelise.py --out out/bench/voxelise.json

Times (median of --repeat runs, one core: numba's loop is single-threaded and NumPy's bincount
too): the workspace grid 100 x 50 x 40 from the whole base-frame cloud (NaNs and points outside
included, as the issue's target states), the same with NumPy bincount (the baseline, as a ratio),
the fused camera-to-base transform + workspace cut, and the 60 x 60 x 80 crop.
Target (issue 3): under 5 ms for the workspace grid.
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from posevox._io import atomic_write_json
from posevox.lab.lab import Lab, LabConfig
from posevox.sensing.camera import points_from_depth
from posevox.voxels import (
    crop_grid,
    points_to_base,
    points_to_base_in_box,
    voxelise,
    voxelise_numpy,
    workspace_grid,
)
from posevox.workspace import DEFAULT_WORKSPACE


def median_ms(fn: Callable[[], object], repeat: int) -> float:
    fn()
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        ts.append((time.perf_counter() - t0) * 1e3)
    return float(np.median(ts))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("out/bench/voxelise.json"))
    ap.add_argument("--repeat", type=int, default=50)
    args = ap.parse_args()
    lab = Lab(LabConfig(object="detergent"), seed=0, nthreads=1)
    s = lab.sample(np.random.default_rng(0))
    P_c = points_from_depth(s.depth_m, lab.intrinsics, s.rgb)
    T = lab.T_c2b
    P_b = points_to_base(P_c, T)
    ws = DEFAULT_WORKSPACE
    spec = workspace_grid(ws)
    crop = crop_grid((s.x_m, s.y_m), (0.3, 0.3, 0.4), ws.min_m[2], (60, 60, 80))
    rng = np.random.default_rng(1)
    P_dense = np.hstack(
        [rng.uniform(ws.min_m, ws.max_m, (len(P_c), 3)), rng.uniform(0, 1, (len(P_c), 3))]
    ).astype(np.float32)
    inside = points_to_base_in_box(P_c, T, ws.min_m, ws.max_m)
    g_nb, n_nb = voxelise(P_b, spec)
    g_np, n_np = voxelise_numpy(P_b, spec)
    assert n_nb == n_np and np.allclose(g_nb, g_np, atol=1e-5)
    t_nb = median_ms(lambda: voxelise(P_b, spec), args.repeat)
    t_np = median_ms(lambda: voxelise_numpy(P_b, spec), args.repeat)
    res: dict[str, object] = {
        "n_points": len(P_c),
        "n_finite": int(np.isfinite(P_c[:, :3]).all(axis=1).sum()),
        "n_in_workspace": int(n_nb),
        "numba_workspace_grid_ms": t_nb,
        "numpy_bincount_workspace_grid_ms": t_np,
        "numpy_over_numba": t_np / t_nb,
        "target_met": t_nb < 5.0,
        "fused_to_base_and_cut_ms": median_ms(
            lambda: points_to_base_in_box(P_c, T, ws.min_m, ws.max_m), args.repeat
        ),
        "numba_workspace_grid_after_cut_ms": median_ms(lambda: voxelise(inside, spec), args.repeat),
        "numba_crop_60x60x80_ms": median_ms(lambda: voxelise(P_b, crop), args.repeat),
        # the worst case: all 217,088 points inside the workspace (random cells, cache-unfriendly)
        "numba_all_points_inside_ms": median_ms(lambda: voxelise(P_dense, spec), args.repeat),
        "numpy_all_points_inside_ms": median_ms(lambda: voxelise_numpy(P_dense, spec), args.repeat),
        "target_ms": 5.0,
        "cpus": os.cpu_count(),
    }
    atomic_write_json(args.out, res)
    print(res)


if __name__ == "__main__":
    main()
