"""Automatic labelling: a MoCap stream of the object's rigid body plus a cloud recording.

``read_mocap`` (Motive CSV export or plain CSV) -> ``estimate_clock_offset`` (or a given one) ->
``label_poses`` (SLERP at each cloud stamp, drop reasons) -> ``label_recording`` writes a
``posevox-dataset/1`` folder.
"""

from posevox.labelling.clock import ClockOffset, cloud_centroid_b, estimate_clock_offset
from posevox.labelling.interpolate import (
    DROP_REASONS,
    MotionLimits,
    PoseLabels,
    label_poses,
    poses_at,
)
from posevox.labelling.label import LabelConfig, LabelSummary, label_recording
from posevox.labelling.mocap import (
    PLAIN_COLUMNS,
    MocapTrack,
    read_mocap,
    read_motive_csv,
    read_plain_csv,
    write_motive_csv,
    write_plain_csv,
)

__all__ = [
    "DROP_REASONS",
    "PLAIN_COLUMNS",
    "ClockOffset",
    "LabelConfig",
    "LabelSummary",
    "MocapTrack",
    "MotionLimits",
    "PoseLabels",
    "cloud_centroid_b",
    "estimate_clock_offset",
    "label_poses",
    "label_recording",
    "poses_at",
    "read_mocap",
    "read_motive_csv",
    "read_plain_csv",
    "write_motive_csv",
    "write_plain_csv",
]
