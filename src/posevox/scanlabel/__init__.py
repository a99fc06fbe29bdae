"""Labels without MoCap: the object's scan registered onto each cloud of a recording of the
user's own cell, offline, kept only where the fit is unambiguous (``posevox label --register
MESH``). The result is a real training set for ``posevox train SIM REAL --finetune SIM_RUN``.

It sits above the lab and the geometry it uses (the scan's colours, the bench's clusters);
the MoCap labelling (:mod:`posevox.labelling`) sits below the lab, which writes MoCap streams.
"""

from __future__ import annotations

from posevox.scanlabel.register import (
    DROP_REASONS,
    RegisterConfig,
    RegisterSummary,
    Registration,
    ScanModel,
    register_cloud,
    register_recording,
)

__all__ = [
    "DROP_REASONS",
    "RegisterConfig",
    "RegisterSummary",
    "Registration",
    "ScanModel",
    "register_cloud",
    "register_recording",
]
