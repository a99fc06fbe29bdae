"""What every posevox picture shares: the file format chosen from the suffix, atomic writes, and
the background that marks "no data" apart from any object colour."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from posevox._io import atomic_path
from posevox.errors import InputError

__all__ = [
    "FIGURE_FORMATS",
    "check_figure_path",
    "no_data_background",
    "over_no_data",
    "save_figure",
]

FIGURE_FORMATS = {".png": "png", ".jpg": "jpeg", ".jpeg": "jpeg", ".pdf": "pdf", ".svg": "svg"}
"""The picture files posevox writes, by suffix."""


def check_figure_path(path: str | os.PathLike[str]) -> str:
    """The matplotlib format of a picture path, from its suffix.

    Raises:
        InputError: an unknown suffix (``s.jpx``), naming the ones known.
    """
    p = Path(path)
    fmt = FIGURE_FORMATS.get(p.suffix.lower())
    if fmt is None:
        known = ", ".join(FIGURE_FORMATS)
        raise InputError(f"{p}: unknown picture type {p.suffix or '(no suffix)'!r}; use {known}")
    return fmt


def save_figure(fig: Any, path: str | os.PathLike[str], dpi: int = 100) -> Path:
    """Write a matplotlib figure atomically, in the format its suffix names (PNG, JPEG, PDF,
    SVG); parent folders are created."""
    fmt = check_figure_path(path)
    target = Path(path)
    kwargs: dict[str, Any] = {"format": fmt, "dpi": dpi}
    if fmt == "jpeg":
        kwargs["pil_kwargs"] = {"quality": 92}
    with atomic_path(target) as tmp:
        fig.savefig(tmp, **kwargs)
    return target


def no_data_background(shape_hw: tuple[int, int], cell_px: int = 8) -> NDArray[np.float32]:
    """An (H, W, 3) light checkerboard for pixels without data (no return, outside the view),
    as image editors show transparency: unlike black or grey it cannot be mistaken for a dark
    object (the mug) or a shadow, and unlike white not for a white one."""
    h, w = shape_hw
    yy, xx = np.mgrid[0:h, 0:w]
    check = ((yy // cell_px + xx // cell_px) % 2).astype(np.float32)[..., None]
    light = np.array([0.88, 0.91, 0.96], np.float32)  # a pale blue few objects have
    dark = np.array([0.78, 0.82, 0.89], np.float32)
    return (light * check + dark * (1.0 - check)).astype(np.float32)


def over_no_data(rgba: NDArray[np.floating], cell_px: int = 8) -> NDArray[np.float32]:
    """An (H, W, 4) image with alpha (0 = no data) composed over :func:`no_data_background`."""
    a = np.clip(np.asarray(rgba, np.float32)[..., 3:4], 0.0, 1.0)
    bg = no_data_background(rgba.shape[:2], cell_px)
    return (np.asarray(rgba, np.float32)[..., :3] * a + bg * (1.0 - a)).astype(np.float32)
