"""What the runtime asks of a stage net, whatever engine runs it.

A stage net takes B grids, either dense ((B, 4, D, H, W) tensors, :meth:`StageNet.__call__`) or
as their occupied cells (:meth:`StageNet.forward_cells`, where :attr:`StageNet.takes_cells`),
and returns its outputs as a dict of tensors; its own decoders (NumPy) read them:

* :class:`Stage1Net` (the translation net): candidates and their confidence
  (``decode_peaks_np``), the null answer (``absent_prob_np``), the heatmap for a viewer;
* :class:`Stage2Net` (the rotation net): yaw, its confidence terms and the residual
  (``decode_np``).

Implemented by the torch nets (:class:`~posevox.nets.TranslationNet`,
:class:`~posevox.nets.RotationNet`, their inference forms in :mod:`posevox.nets.inference`)
and by the nets the runtime assembles from another engine: an engine is any
:class:`StageNet` (ONNX Runtime's sessions, the mean of an ensemble's members,
:mod:`posevox.runtime.backends`, :mod:`posevox.runtime.ensemble`), wrapped with the decoders of
the net it stands for by :class:`EngineStage1Net` / :class:`EngineStage2Net`. A new backend is
one :class:`StageNet` class.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import torch
from numpy.typing import NDArray

from posevox.voxels.sparse import SparseGrid

__all__ = ["Arrays", "EngineNet", "EngineStage1Net", "EngineStage2Net", "Heatmap", "Outputs",
           "Stage1Net", "Stage2Net", "StageNet", "arrays"]

Outputs = dict[str, torch.Tensor]
"""A stage net's outputs (stage 1: ``heat``, ``offset`` and ``null`` where it has the null
answer; stage 2: ``logits``, ``offset``, ``dxy_cm``)."""

Arrays = dict[str, NDArray[Any]]
"""A net's outputs as NumPy arrays (ONNX Runtime's, or :func:`arrays` of the torch ones)."""


def arrays(out: Outputs) -> Arrays:
    """The outputs as NumPy arrays on the CPU (no copy for CPU tensors)."""
    return {k: v.detach().cpu().numpy() for k, v in out.items()}


@dataclass(frozen=True)
class Heatmap:
    """Stage 1's heatmap on a batch: ``probs`` (B, H, W) softmax probabilities (each map sums
    to 1); cell (row v, column u) covers x from ``min_xy_m[0] + u * cell_m[0]`` and y from
    ``min_xy_m[1] + v * cell_m[1]`` (metres, the frame of the grid: the base frame)."""

    probs: torch.Tensor
    min_xy_m: tuple[float, float]
    cell_m: tuple[float, float]


class StageNet(Protocol):
    """A stage's net as an engine runs it.

    Attributes:
        dhw: the (D, H, W) cells of the grids it reads (z, y, x).
        takes_cells: :meth:`forward_cells` reads grids as their occupied cells (else the
            caller makes the dense grids).
    """

    dhw: tuple[int, int, int]
    takes_cells: bool

    @property
    def device(self) -> torch.device:
        """Where a dense grid batch must be for :meth:`__call__`."""
        ...

    def __call__(self, x: torch.Tensor) -> Outputs:
        """The outputs on a (B, 4, D, H, W) float32 grid batch on :attr:`device`."""
        ...

    def forward_cells(self, grids: Sequence[SparseGrid]) -> Outputs:
        """The outputs on B grids given as their occupied cells (only where
        :attr:`takes_cells`)."""
        ...


class Stage1Net(StageNet, Protocol):
    """Stage 1: a workspace grid -> candidate positions (metres, the grid's frame).

    Attributes:
        has_null: the net answers "the object is not in this scene" (:meth:`absent_prob_np`).
    """

    has_null: bool

    def decode_peaks_np(self, out: Arrays, k: int
                        ) -> tuple[NDArray[np.floating], NDArray[np.floating]]:
        """Up to ``k`` candidates, best first: (xy_m (B, k', 2), confidence (B, k')); a net
        with one answer gives it alone (k' = 1)."""
        ...

    def absent_prob_np(self, out: Arrays) -> NDArray[np.floating] | None:
        """(B,) the probability of "the object is not here", None without the null answer."""
        ...

    def heatmap(self, out: Outputs) -> Heatmap | None:
        """The bird's-eye heatmap as probabilities where the net has one (None: a net that
        regresses x, y directly, as the paper's)."""
        ...


class Stage2Net(StageNet, Protocol):
    """Stage 2: a crop grid -> yaw (degrees) and, where :attr:`refines`, the object's (x, y)
    residual from the crop's centre (metres).

    Attributes:
        refines: ``decode_np``'s ``dxy_m`` is meaningful (the refining passes use it).
    """

    refines: bool

    def decode_np(self, out: Arrays, dtype: type[np.floating] | None = None) -> Arrays:
        """``yaw_deg``, ``dxy_m``, ``confidence``, the (B, 72) sector ``probs`` and the yaw
        terms ``peak_mass``, ``rival_mass``, ``rival_offset_deg``, computed in ``dtype`` (None:
        the logits')."""
        ...


class EngineNet:
    """What both stages' engine-run nets share: the call and the cells through ``engine``."""

    def __init__(self, engine: StageNet, dhw: tuple[int, int, int]) -> None:
        self.engine = engine
        self.dhw = dhw
        self.takes_cells = engine.takes_cells

    @property
    def device(self) -> torch.device:
        """The engine's."""
        return self.engine.device

    def __call__(self, x: torch.Tensor) -> Outputs:
        return self.engine(x)

    def forward_cells(self, grids: Sequence[SparseGrid]) -> Outputs:
        return self.engine.forward_cells(grids)


class EngineStage1Net(EngineNet, Stage1Net):
    """Stage 1 run by ``engine`` and decoded as ``decoder`` (the net whose weights the engine
    runs, or an ensemble's first member: they share every field decoding reads)."""

    def __init__(self, engine: StageNet, decoder: Stage1Net) -> None:
        super().__init__(engine, decoder.dhw)
        self.decoder = decoder
        self.has_null = decoder.has_null

    def decode_peaks_np(self, out: Arrays, k: int
                        ) -> tuple[NDArray[np.floating], NDArray[np.floating]]:
        return self.decoder.decode_peaks_np(out, k)

    def absent_prob_np(self, out: Arrays) -> NDArray[np.floating] | None:
        return self.decoder.absent_prob_np(out)

    def heatmap(self, out: Outputs) -> Heatmap | None:
        return self.decoder.heatmap(out)


class EngineStage2Net(EngineNet, Stage2Net):
    """Stage 2 run by ``engine`` and decoded as ``decoder`` (see :class:`EngineStage1Net`)."""

    def __init__(self, engine: StageNet, decoder: Stage2Net) -> None:
        super().__init__(engine, decoder.dhw)
        self.decoder = decoder
        self.refines = decoder.refines

    def decode_np(self, out: Arrays, dtype: type[np.floating] | None = None) -> Arrays:
        return self.decoder.decode_np(out, dtype)
