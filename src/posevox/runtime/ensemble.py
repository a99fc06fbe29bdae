"""One stage net standing for several: the mean of the members' outputs
(:mod:`posevox.runs.ensemble`).

Every output of a stage net is a logit or an offset (stage 1: the heatmap's logits, the
in-cell offsets, the null logit; stage 2: the yaw sectors' logits, the in-sector offsets, the
position's correction), so the ensemble's is the members' mean: its heatmap and its yaw
sectors are the members' geometric mean after the softmax, and the decoding that follows is
the first member's (the members share every field that decoding reads,
:data:`posevox.runs.ensemble.RUNTIME_FIELDS`; :func:`posevox.runtime.backends.load_nets` wraps
the mean with it). Each member may run on its own backend (torch, ONNX Runtime, INT8 graphs
that passed their check): they all take the same grids or cells.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from posevox.errors import ConfigError
from posevox.nets.stage import Outputs, StageNet
from posevox.voxels.sparse import SparseGrid

__all__ = ["MeanNet"]


class MeanNet(StageNet):
    """The members' mean output (an engine, :class:`~posevox.nets.stage.StageNet`).

    ``takes_cells`` where every member reads the grids as their occupied cells; the grids'
    shape and the device are the first member's.
    """

    def __init__(self, members: Sequence[StageNet]) -> None:
        if len(members) < 2:
            raise ConfigError("an ensemble's mean needs at least two members")
        self.members = list(members)
        self.dhw = self.members[0].dhw
        self.takes_cells = all(m.takes_cells for m in self.members)

    @property
    def device(self) -> torch.device:
        """The first member's (every member gets the same dense batch)."""
        return self.members[0].device

    @staticmethod
    def _mean(outs: list[Outputs]) -> Outputs:
        return {k: torch.stack([o[k] for o in outs]).mean(0) for k in outs[0]}

    def __call__(self, x: torch.Tensor) -> Outputs:
        return self._mean([m(x) for m in self.members])

    def forward_cells(self, grids: Sequence[SparseGrid]) -> Outputs:
        if not self.takes_cells:
            raise TypeError("not every member reads cells")
        return self._mean([m.forward_cells(grids) for m in self.members])
