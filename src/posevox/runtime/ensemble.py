"""One stage net standing for several: the mean of the members' outputs
(:mod:`posevox.runs.ensemble`).

Every output of a stage net is a logit or an offset (stage 1: the heatmap's logits, the
in-cell offsets, the null logit; stage 2: the yaw sectors' logits, the in-sector offsets, the
position's correction), so the ensemble's is the members' mean: its heatmap and its yaw
sectors are the members' geometric mean after the softmax, and the decoding that follows is
the first member's (the members share every field that decoding reads,
:data:`posevox.runs.ensemble.RUNTIME_FIELDS`). Each member may run on its own backend (torch,
ONNX Runtime, INT8 graphs that passed their check): they all take the same grids or cells.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch

from posevox.nets.estimators import Outputs

__all__ = ["MeanNet"]


class MeanNet:
    """The members' mean output; anything else (decoding, shapes) is the first member's.

    ``takes_cells`` where every member reads the grids as their occupied cells.
    """

    def __init__(self, members: Sequence[Any]) -> None:
        if len(members) < 2:
            raise ValueError("MeanNet needs at least two members")
        self.members = list(members)
        self.takes_cells = all(bool(getattr(m, "takes_cells", False)) for m in self.members)

    @staticmethod
    def _mean(outs: list[Outputs]) -> Outputs:
        return {k: torch.stack([o[k] for o in outs]).mean(0) for k in outs[0]}

    def __call__(self, x: torch.Tensor) -> Outputs:
        return self._mean([m(x) for m in self.members])

    def forward_cells(self, grids: Any) -> Outputs:
        if not self.takes_cells:
            raise TypeError("not every member reads cells")
        return self._mean([m.forward_cells(grids) for m in self.members])

    def __getattr__(self, name: str) -> Any:
        # decode, decode_np, decode_peaks_np, heatmap, absent_prob_np, refines, has_null, dhw,
        # parameters (the device): the first member's
        if name.startswith("__") or name == "members":
            raise AttributeError(name)
        return getattr(self.members[0], name)
