"""Optional dependencies, imported in one place with a message that names the extra."""

from __future__ import annotations

import importlib
from types import ModuleType

from posevox.errors import MissingExtraError

__all__ = ["require"]

_EXTRA_OF = {
    "rosbags": "ros",
    "pybullet": "grasp",
    "pybullet_data": "grasp",
    "pybullet_utils": "grasp",
    "coacd": "grasp",
    "mcap": "ros",
    "lz4": "ros",
    "onnx": "onnx",
    "onnxruntime": "onnx",
    "rerun": "view",
}


def require(module: str) -> ModuleType:
    """Import ``module`` or raise :class:`MissingExtraError` naming the extra to install.

    Args:
        module: a dotted module name, e.g. ``"rosbags.highlevel"``.
    """
    try:
        return importlib.import_module(module)
    except ImportError as err:
        top = module.split(".")[0]
        extra = _EXTRA_OF.get(top)
        hint = f"pip install 'posevox[{extra}]'" if extra else f"pip install {top}"
        raise MissingExtraError(f"{module} is not installed: {hint}") from err
