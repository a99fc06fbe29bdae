"""Voxelisers: base-frame clouds into the workspace grid (stage 1) and the finer crop (stage 2)."""

from posevox.voxels.grid import (
    COUNT_MODES,
    N_FEATURES,
    GridSpec,
    crop_grid,
    points_to_base,
    points_to_base_in_box,
    select_in_box,
    voxelise,
    voxelise_numpy,
    workspace_grid,
)

__all__ = [
    "COUNT_MODES",
    "N_FEATURES",
    "GridSpec",
    "crop_grid",
    "points_to_base",
    "points_to_base_in_box",
    "select_in_box",
    "voxelise",
    "voxelise_numpy",
    "workspace_grid",
]
