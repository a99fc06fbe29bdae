"""An ensemble folder: several finished runs of one object, answered as one.

Runs trained on the same data with other seeds walk to other weights, and on real frames their
answers move by whole views (docs/sim-to-real.md: over two seeds each found 4 of the real
mustard's 6 views, not the same four). ``posevox ensemble OUT RUN RUN ...``
(:func:`posevox.training.ensemble.make_ensemble`) writes a folder that the runtime loads like a
run: each stage's outputs are the mean of its members' (logits and offsets,
:class:`posevox.runtime.ensemble.MeanNet`), so stage 1's heatmap is the members' geometric mean
and stage 2's yaw sectors likewise. The folder holds:

- ``ensemble.json`` (:data:`~posevox.runs.folder.ENSEMBLE_FILE`): the members (their paths,
  relative to the folder where they lie beside it) and the SHA-256 of each one's weights, so
  that a member trained again is refused rather than served with a stale threshold;
- ``config.json``: the first member's (the members must agree on everything the runtime reads,
  :data:`RUNTIME_FIELDS`), with the fewest stage-2 passes of any member;
- ``stats.json``: the first member's record of the data, with the ensemble's own confidence
  threshold and verdict, chosen on the members' common validation split;
- ``reference.ply``: the first member's fused reference (for ``--refine``), where it has one.
"""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path
from typing import Any

from posevox.errors import RunError
from posevox.runs.config import TrainConfig
from posevox.runs.folder import ENSEMBLE_FILE, RunFolder
from posevox.runs.weights import weights_sha256

__all__ = ["ENSEMBLE_FORMAT", "RUNTIME_FIELDS", "check_members", "member_folders"]

ENSEMBLE_FORMAT = 1

RUNTIME_FIELDS = ("workspace", "voxel", "stage1.net", "stage1.width", "stage2.net",
                  "stage2.width", "level", "negatives.null_logit", "min_points", "position",
                  "axis_o_m")
"""The config fields every member of an ensemble must share: what the runtime reads to voxelise
a cloud, build the nets and decode their outputs. ``refine_passes`` (stage 2's passes, which
training chooses on validation per run) may differ: the ensemble takes the fewest."""


def _field(cfg: TrainConfig, name: str) -> Any:
    value: Any = cfg
    for part in name.split("."):
        value = getattr(value, part)
    return asdict(value) if hasattr(value, "__dataclass_fields__") else value


def check_members(runs: list[RunFolder]) -> None:
    """Refuse members that cannot be answered as one: fewer than two, an ensemble among them,
    or runs that differ in a :data:`RUNTIME_FIELDS` field or in their object.

    Raises:
        RunError: naming the runs and the field.
    """
    if len(runs) < 2:
        raise RunError("an ensemble needs at least two runs")
    for r in runs:
        if r.is_ensemble:
            raise RunError(f"{r.root}: is an ensemble itself; give its member runs")
    first = runs[0]
    for r in runs[1:]:
        for name in RUNTIME_FIELDS:
            if _field(r.config, name) != _field(first.config, name):
                raise RunError(
                    f"{r.root}: its config's {name} differs from {first.root}'s "
                    f"({_field(r.config, name)!r} against {_field(first.config, name)!r}); "
                    "the members of an ensemble must be trained alike (e.g. the same data and "
                    "preset, other seeds)")
        if r.object != first.object:
            raise RunError(f"{r.root}: trained on {r.object!r}, {first.root} on "
                           f"{first.object!r}: an ensemble is of one object")


def member_folders(run: RunFolder) -> list[RunFolder]:
    """The member runs of an ensemble folder, opened and checked against ``ensemble.json``.

    Raises:
        RunError: ``ensemble.json`` is unreadable, a member is missing, or a member's weights
            changed since the ensemble was made (its threshold was chosen on the old ones).
    """
    path = run.root / ENSEMBLE_FILE
    try:
        meta = json.loads(path.read_text(encoding="utf-8"))
        entries = meta["members"]
        if not isinstance(entries, list) or not entries:
            raise TypeError("no members")
        members = [(Path(m["path"]), m["weights_sha256"]) for m in entries]
    except (OSError, json.JSONDecodeError, KeyError, TypeError) as err:
        raise RunError(f"{path}: not a readable ensemble file ({err})") from err
    out = []
    for rel, digest in members:
        root = rel if rel.is_absolute() else (run.root / rel)
        try:
            member = RunFolder.open(root.resolve())
        except RunError as err:
            raise RunError(f"{path}: member {rel}: {err}") from err
        if weights_sha256(member.root) != digest:
            raise RunError(
                f"{path}: member {member.root} was trained again since the ensemble was made; "
                f"make it again (posevox ensemble {run.root} ...)")
        out.append(member)
    check_members(out)
    return out
