"""The run's reference cloud: the object fused from its labelled training views.

``posevox train`` writes it (``RUN/reference.ply``, :attr:`posevox.runs.RunFolder.reference_path`)
from the same base-frame workspace points the networks were trained on; :func:`fuse_reference`
adds one to a run trained before the refinement existed (``posevox reference RUN``), so that
``Estimator.load(RUN, InferenceConfig(refine=True))`` can refine its poses.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from posevox.errors import DatasetError, InputError, RunError
from posevox.geometry.reference import Reference, fuse_views, write_reference
from posevox.runs import REFERENCE_FILE, RunFolder
from posevox.training.samples import PointSet, concat_point_sets, load_point_set

__all__ = ["fuse_reference", "reference_from_point_set", "try_reference", "write_run_reference"]


def reference_from_point_set(ps: PointSet, camera_b: NDArray[np.float64]) -> Reference:
    """The reference fused from a :class:`PointSet` of labelled views (base-frame workspace
    points): see :func:`posevox.geometry.fuse_views`.

    Args:
        ps: the views and their labels.
        camera_b: (n, 3) or (3,) the camera position of each view, base frame (metres).
    """
    return fuse_views(
        [ps.cloud(i) for i in range(len(ps))], ps.xy_m, ps.yaw_deg, camera_b=camera_b
    )


def try_reference(ps: PointSet, camera_b: NDArray[np.float64]
                  ) -> tuple[Reference | None, dict[str, Any]]:
    """The reference fused from the training views, or None and why not (an object that leaves
    too few points above the workspace floor to fuse), with what goes into ``stats.json``
    (``reference``)."""
    try:
        ref = reference_from_point_set(ps, camera_b)
    except InputError as err:
        return None, {"written": False, "why_not": str(err)}
    return ref, {"written": True, "points": len(ref), "n_views": len(ps)}


def write_run_reference(
    run_dir: Path, ps: PointSet, camera_b: NDArray[np.float64],
    fused: tuple[Reference | None, dict[str, Any]] | None = None,
) -> dict[str, Any]:
    """Fuse and write ``RUN/reference.ply`` from the training views, as ``train`` does
    (``fused``: what :func:`try_reference` already gave for them).

    Returns what goes into ``stats.json`` (``reference``): the points and views, or why none
    was written - a run without a reference predicts as before, it only cannot refine.
    """
    ref, info = fused if fused is not None else try_reference(ps, camera_b)
    if ref is not None:
        write_reference(Path(run_dir) / REFERENCE_FILE, ref)
    return info


def fuse_reference(
    run_dir: str | Path,
    data_dirs: str | Path | Sequence[str | Path] | None = None,
) -> Path:
    """Fuse the reference cloud of a run from its training views and write it into the run
    (``RUN/reference.ply``); returns its path.

    For a run trained before the refinement existed: ``posevox train`` writes the same file
    itself. The views are the train split (seed 0, as training takes it) of each dataset, cut to
    the run's workspace (read through the run's point cache where it holds them).

    Args:
        run_dir: a finished run.
        data_dirs: its dataset folder(s); None: the ones ``stats.json`` names.

    Raises:
        RunError: the run is incomplete, or names no dataset and none is given.
        DatasetError: a dataset is unreadable, has no train split, or its workspace differs.
    """
    from posevox.data import Dataset

    run = RunFolder.open(run_dir)
    if data_dirs is None:
        roots = [d.get("root") for d in run.stats.get("datasets", [])]
        if not roots or not all(isinstance(r, str) for r in roots):
            raise RunError(f"{run.root / 'stats.json'}: names no dataset; give the dataset folder")
        dirs = [Path(str(r)) for r in roots]
    elif isinstance(data_dirs, (str, Path)):
        dirs = [Path(data_dirs)]
    else:
        dirs = [Path(d) for d in data_dirs]
    ws = run.config.workspace
    sets, cams = [], []
    for d in dirs:
        ds = Dataset.open(d)
        w = ds.info.workspace
        if w is not None and not (
            np.allclose(w.min_m, ws.min_m, atol=1e-6) and np.allclose(w.max_m, ws.max_m, atol=1e-6)
        ):
            raise DatasetError(
                f"{d / 'dataset.json'}: workspace {w.to_json()} differs from the run's "
                f"{ws.to_json()} ({run.root})"
            )
        idx = np.asarray(ds.split_indices("train", seed=0), np.int64)
        idx = idx[ds.present()[idx]]  # scenes without the object show nothing to fuse
        if len(idx) == 0:
            raise DatasetError(f"{d}: no train samples to fuse a reference from")
        # re-levelled as the run's training was (its labels and cameras moved with the bench)
        ps = load_point_set(ds, idx, ws, run.root / "cache", desc="reading train samples",
                            level=run.config.level)
        sets.append(ps)
        assert ps.camera_b is not None
        cams.append(ps.camera_b)
    ref = reference_from_point_set(concat_point_sets(sets), np.concatenate(cams))
    write_reference(run.reference_path, ref)
    return run.reference_path
