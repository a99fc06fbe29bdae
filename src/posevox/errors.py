"""The errors posevox raises on purpose.

Every error a user can cause (a bad file, a bad argument, a missing extra) is a
:class:`PoseVoxError`; its message names the input (file, line, message index) and the problem in
one line, so the command line can print it without a traceback.
"""

from __future__ import annotations

__all__ = [
    "CalibrationError",
    "CloudError",
    "ConfigError",
    "DatasetError",
    "InputError",
    "LabellingError",
    "LockError",
    "MissingExtraError",
    "PoseVoxError",
    "RunError",
]


class PoseVoxError(Exception):
    """Base class of every error posevox raises for bad input or a failed step."""


class InputError(PoseVoxError, ValueError):
    """An input (file, argument, array) is missing, unreadable or malformed."""


class CloudError(InputError):
    """A point cloud is unreadable, empty, all-NaN or of the wrong shape."""


class DatasetError(InputError):
    """A ``posevox-dataset/1`` folder is malformed; the message names the file and line."""


class ConfigError(InputError):
    """A configuration value is out of range or of the wrong type."""


class RunError(InputError):
    """A training run folder is missing files or does not match its data."""


class LockError(PoseVoxError):
    """A folder is being written by another process (the message names the holder)."""


class CalibrationError(PoseVoxError):
    """A calibration could not be computed (too few detections, a degenerate point set)."""


class LabellingError(PoseVoxError):
    """A MoCap stream and a recording could not be paired into labelled samples."""


class MissingExtraError(PoseVoxError, ImportError):
    """An optional dependency is not installed; the message names the extra to install."""
