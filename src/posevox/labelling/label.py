"""Automatic labelling: a MoCap stream plus a cloud recording -> a ``posevox-dataset/1`` folder.

As in the paper, each cloud the camera took gets the pose of the object's rigid body at that
moment: the MoCap pose interpolated at the cloud's stamp (after the clock offset,
:mod:`posevox.labelling.clock`), kept only where it is trustworthy
(:mod:`posevox.labelling.interpolate` gives the rules and the drop reasons). Clouds are stored in
the camera frame with the calibration's ``T_c2b`` in dataset.json, ready for ``posevox train``.

The dataset is written into a temporary folder beside ``out`` and renamed at the end, so a failed
or interrupted run leaves nothing half-written at ``out``.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from posevox.config import config_to_dict
from posevox.errors import ConfigError, InputError, LabellingError
from posevox.frames import check_T, yaw_deg_from_T
from posevox.labelling.clock import ClockOffset, cloud_centroid_b, estimate_clock_offset
from posevox.labelling.interpolate import DROP_REASONS, MotionLimits, PoseLabels, label_poses
from posevox.labelling.mocap import MocapTrack, read_mocap
from posevox.sensing.camera import Intrinsics
from posevox.sensing.cloud import PointCloud
from posevox.workspace import DEFAULT_WORKSPACE, Workspace

__all__ = ["LabelConfig", "LabelSummary", "atomic_dataset", "label_recording"]


@dataclass(frozen=True)
class LabelConfig:
    """How a recording is labelled (saved in dataset.json under ``labelling``).

    Attributes:
        limits: when a MoCap pose is kept (speed, gap, window, tilt).
        clock_offset_s: cloud clock minus MoCap clock in seconds; None = estimate it.
        min_offset_score: the smallest motion correlation accepted by the estimator.
        mocap_format: ``"auto"``, ``"motive"`` or ``"plain"``.
        rigid_body: the Motive rigid body's name (None: the only one in the file).
        up_axis: Motive's up axis, ``"y"`` (default export) or ``"z"``.
        cloud_format: ``"ply"`` or ``"pcd"`` for the stored clouds.
        workspace: the base-frame box whose points give the clouds' motion profile.
    """

    limits: MotionLimits = field(default_factory=MotionLimits)
    clock_offset_s: float | None = None
    min_offset_score: float = 0.5
    mocap_format: str = "auto"
    rigid_body: str | None = None
    up_axis: str = "y"
    cloud_format: str = "ply"
    workspace: Workspace = DEFAULT_WORKSPACE

    def __post_init__(self) -> None:
        if self.mocap_format not in ("auto", "motive", "plain"):
            raise ConfigError(
                f"labelling.mocap_format: expected auto, motive or plain, got {self.mocap_format!r}"
            )
        if self.up_axis not in ("y", "z"):
            raise ConfigError(f"labelling.up_axis: expected 'y' or 'z', got {self.up_axis!r}")
        if self.cloud_format not in ("ply", "pcd"):
            raise ConfigError(
                f"labelling.cloud_format: expected ply or pcd, got {self.cloud_format!r}"
            )
        if self.clock_offset_s is not None and not np.isfinite(self.clock_offset_s):
            raise ConfigError("labelling.clock_offset_s must be finite")


@dataclass
class LabelSummary:
    """What a labelling run did.

    Attributes:
        out: the dataset folder written.
        n_clouds: clouds in the recording.
        kept: samples written.
        dropped: clouds dropped per reason (every reason listed).
        clock: the clock offset used.
        stamps_ns: (n_clouds,) the clouds' stamps (camera clock).
        labels: the per-cloud decisions and poses (MoCap-clock interpolation).
        max_tilt_deg: the largest tilt among the clouds that had a pose (NaN if none).
        notes: what the reader said about the recording (a half-written MCAP: where it was
            cut, and that every whole message before the cut was read; a damaged chunk skipped).
        lost: clouds lost in damaged parts of the recording (0: none; None: some, how many the
            recording no longer tells).
    """

    out: Path
    n_clouds: int
    kept: int
    dropped: dict[str, int]
    clock: ClockOffset
    stamps_ns: NDArray[np.int64]
    labels: PoseLabels
    max_tilt_deg: float
    notes: list[str] = field(default_factory=list)
    lost: int | None = 0

    def to_json(self) -> dict[str, Any]:
        """The ``--json`` object: ``kept``, ``dropped`` and what else a script may want."""
        return {
            "kept": self.kept,
            "dropped": dict(self.dropped),
            "n_clouds": self.n_clouds,
            "out": str(self.out),
            "clock_offset_ns": self.clock.offset_ns,
            "clock_offset_estimated": self.clock.estimated,
            "clock_offset_score": None if np.isnan(self.clock.score) else self.clock.score,
            "max_tilt_deg": None if np.isnan(self.max_tilt_deg) else self.max_tilt_deg,
            "notes": list(self.notes),
            "lost": self.lost,
        }


def _clouds(path: Path, topic: str, notes: list[str], lost: list[int | None]) -> Callable[[], Any]:
    """The clouds of ``topic``, read afresh at each call, through the readers ``posevox run``
    and ``predict`` use: a half-written recording (a killed recorder) is read up to its cut, a
    damaged chunk skipped. What the reader notes on the way (where the file was cut) is added
    to ``notes``, once; the clouds lost in damaged parts are set as ``lost[0]``."""
    from posevox.sensing.sources import BagSource

    def clouds() -> Iterator[PointCloud]:
        source = BagSource(path, topic)
        try:
            for frame in source:
                if frame.error is not None or frame.cloud is None:
                    raise InputError(frame.error or f"{path}: {topic} message {frame.index}: "
                                     "unreadable")
                yield frame.cloud
        finally:
            notes.extend(n for n in source.notes if n not in notes)
            if source.damaged:
                lost[0] = source.lost or None
            source.close()

    return clouds


def label_recording(
    mocap: str | os.PathLike[str] | MocapTrack,
    recording: str | os.PathLike[str],
    topic: str,
    T_c2b: NDArray[np.float64],
    object_name: str,
    out: str | os.PathLike[str],
    *,
    cfg: LabelConfig | None = None,
    intrinsics: Intrinsics | None = None,
    overwrite: bool = False,
    progress: Callable[[int], None] | None = None,
) -> LabelSummary:
    """Label every cloud of ``topic`` in ``recording`` with the MoCap pose; write a dataset.

    Args:
        mocap: a Motive or plain MoCap CSV (see :mod:`posevox.labelling.mocap`), or a track.
        recording: a ROS 1 bag, ROS 2 bag folder or MCAP file with ``sensor_msgs/PointCloud2``.
        topic: the cloud topic.
        T_c2b: (4, 4) the camera pose in the base frame (metres), from the calibration.
        object_name: the dataset's object name.
        out: the dataset folder to create (refused if it exists and is not empty, unless
            ``overwrite``; then it is replaced only once the new one is complete).
        cfg: labelling options.
        intrinsics: written to dataset.json where known (from the calibration).
        progress: called with the number of clouds handled so far.

    Returns:
        A :class:`LabelSummary`; the dataset's dataset.json also holds it under ``labelling``.

    Raises:
        InputError: bad MoCap CSV or recording (named file, line or message index).
        LabellingError: the clock offset cannot be estimated, or no cloud could be labelled.
    """
    from posevox.data import DatasetInfo

    cfg = cfg if cfg is not None else LabelConfig()
    T_c2b = check_T(T_c2b, "T_c2b")
    rec = Path(recording)
    dest = Path(out)
    if dest.exists() and (not dest.is_dir() or any(dest.iterdir())) and not overwrite:
        raise InputError(f"{dest}: exists and is not empty; use --overwrite to replace it")
    track = (
        mocap
        if isinstance(mocap, MocapTrack)
        else read_mocap(mocap, fmt=cfg.mocap_format, rigid_body=cfg.rigid_body, up_axis=cfg.up_axis)
    )
    notes: list[str] = []
    lost: list[int | None] = [0]
    clouds = _clouds(rec, topic, notes, lost)
    # pass 1: stamps and motion profile (the clouds are read again to write them)
    t, centroids, shape0 = _stamps_and_centroids(clouds, rec, topic, T_c2b, cfg)
    clock, labels = _label_stamps(track, t, centroids, rec, cfg)
    kept = labels.kept
    summary_json = {
        "mocap": getattr(track, "source", "mocap"),
        "recording": str(rec),
        "topic": topic,
        "clock_offset_ns": clock.offset_ns,
        "clock_offset_estimated": clock.estimated,
        "clock_offset_score": None if np.isnan(clock.score) else round(clock.score, 4),
        "n_clouds": len(t),
        "kept": int(kept.sum()),
        "dropped": labels.counts(),
        "notes": notes,
        "lost": lost[0],
        "config": config_to_dict(cfg),
    }
    if intrinsics is not None and shape0 != (intrinsics.height, intrinsics.width):
        intrinsics = None  # the calibration's images were of another size than these clouds
    info = DatasetInfo(
        object=object_name,
        T_c2b=T_c2b,
        intrinsics=intrinsics,
        workspace=cfg.workspace,
        sensor={"source": "ros recording", "topic": topic},
        extra={"labelling": summary_json},
    )
    # pass 2: the labelled clouds, into a dataset that replaces ``dest`` once complete
    _write_dataset(dest, info, clouds, t, labels, f"{rec}: {topic}", cfg, progress)
    tilts = labels.tilt_deg[np.isfinite(labels.tilt_deg)]
    return LabelSummary(
        out=dest,
        n_clouds=len(t),
        kept=int(kept.sum()),
        dropped={r: labels.counts()[r] for r in DROP_REASONS},
        clock=clock,
        stamps_ns=t,
        labels=labels,
        max_tilt_deg=float(tilts.max()) if tilts.size else float("nan"),
        notes=notes,
        lost=lost[0],
    )


def _stamps_and_centroids(
    clouds: Callable[[], Any], rec: Path, topic: str, T_c2b: NDArray[np.float64],
    cfg: LabelConfig,
) -> tuple[NDArray[np.int64], list[NDArray[np.float64]], tuple[int, int] | None]:
    """Every cloud's stamp (ns), its centroid in the workspace (base frame, metres; only to
    estimate the clock offset) and the first cloud's organised shape.

    Raises:
        InputError: a cloud without a stamp. LabellingError: no cloud.
    """
    stamps: list[int] = []
    centroids: list[NDArray[np.float64]] = []
    shape0: tuple[int, int] | None = None
    for k, cloud in enumerate(clouds()):
        if k == 0:
            shape0 = cloud.shape
        if cloud.stamp_ns is None:
            raise InputError(f"{rec}: {topic} message {k}: no stamp")
        stamps.append(int(cloud.stamp_ns))
        if cfg.clock_offset_s is None:
            centroids.append(cloud_centroid_b(cloud, T_c2b, cfg.workspace))
    if not stamps:
        raise LabellingError(f"{rec}: topic {topic!r} has no clouds")
    return np.asarray(stamps, dtype=np.int64), centroids, shape0


def _label_stamps(track: MocapTrack, t: NDArray[np.int64],
                  centroids: list[NDArray[np.float64]], rec: Path, cfg: LabelConfig
                  ) -> tuple[ClockOffset, PoseLabels]:
    """The clock offset (estimated from the clouds' motion, or ``cfg``'s) and the MoCap pose
    of every cloud stamp, or why it is dropped.

    Raises:
        LabellingError: the offset cannot be estimated, or no cloud can be labelled.
    """
    if cfg.clock_offset_s is None:
        clock = estimate_clock_offset(
            track, t, np.asarray(centroids), where=str(rec), min_score=cfg.min_offset_score
        )
    else:
        clock = ClockOffset(offset_ns=round(cfg.clock_offset_s * 1e9), estimated=False)
    labels = label_poses(track, t - clock.offset_ns, cfg.limits)
    if not labels.kept.any():
        counts = ", ".join(f"{r} {n}" for r, n in labels.counts().items() if n)
        raise LabellingError(
            f"{rec}: none of the {len(t)} clouds could be labelled ({counts}); "
            "check the clock offset and the limits"
        )
    return clock, labels


def _write_dataset(
    dest: Path,
    info: Any,
    clouds: Callable[[], Any],
    t: NDArray[np.int64],
    labels: PoseLabels,
    where: str,
    cfg: LabelConfig,
    progress: Callable[[int], None] | None,
) -> None:
    """Write the kept clouds with their labels into a new dataset beside ``dest`` and put it in
    ``dest``'s place once complete (an old ``dest`` is removed only then; a failure leaves
    nothing behind).

    Raises:
        InputError: the recording changed between its two reads (``where`` names it).
    """
    from posevox.data import DatasetWriter

    with atomic_dataset(dest) as tmp, DatasetWriter(tmp, info, mode="new") as writer:
        for k, cloud in enumerate(clouds()):
            if k >= len(t) or cloud.stamp_ns != t[k]:
                raise InputError(f"{where} message {k} changed between two reads")
            if labels.kept[k]:
                T = labels.T_o2b[k]
                writer.add_cloud(
                    cloud.points,
                    float(T[0, 3]),
                    float(T[1, 3]),
                    yaw_deg_from_T(T),
                    stamp_ns=int(t[k]),
                    fmt=cfg.cloud_format,
                    shape=cloud.shape,
                )
            if progress is not None:
                progress(k + 1)


@contextlib.contextmanager
def atomic_dataset(dest: Path) -> Iterator[Path]:
    """A new folder beside ``dest`` to write a dataset into, put in ``dest``'s place when the
    block ends without an error (an old ``dest`` is removed only then); on an error (or an
    interrupt) it is removed and ``dest`` is left as it was."""
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{dest.name}.", suffix=".partial", dir=dest.parent))
    try:
        yield tmp
        if dest.exists():
            trash = dest.with_name(f".{dest.name}.old-{os.getpid()}")
            os.replace(dest, trash)
            os.replace(tmp, dest)
            shutil.rmtree(trash, ignore_errors=True)
        else:
            os.replace(tmp, dest)
    except BaseException:
        with contextlib.suppress(OSError):
            shutil.rmtree(tmp)
        raise
