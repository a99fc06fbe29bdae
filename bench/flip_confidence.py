"""Benchmark: does the confidence flag front/back yaw flips? The same run and predictions scored
with the previous yaw term (the mass of the peak sector +- 1) and the current one
(:func:`posevox.nets.yaw_confidence`: peak window minus the best rival window >= 30 deg away).

    .venv/bin/python bench/flip_confidence.py RUN DATA [DATA ...] [--split test] [--out FILE]

Prints one JSON object: per dataset, the Table I metrics (identical for both: only the confidence
differs), flip_share and the mean confidence on flipped / not flipped samples, old and new.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path
from typing import Any

import torch

from posevox._io import atomic_write_json
from posevox.nets.estimators import N_SECTORS, FastRotationNet
from posevox.training.evaluate import evaluate

KEYS = ("n", "e_x_cm", "e_y_cm", "e_psi_deg", "yaw_err_deg", "within_1cm_5deg", "flip_share",
        "mean_confidence", "mean_confidence_flipped", "mean_confidence_not_flipped",
        "mean_confidence_within", "mean_confidence_outside")


def _old_decode(self: FastRotationNet, out: dict[str, torch.Tensor]) -> Any:
    yaw, dxy, _ = _NEW_DECODE(self, out)
    p = torch.softmax(out["logits"], dim=1)
    k = p.argmax(dim=1)
    idx = torch.remainder(k[:, None] + torch.tensor([-1, 0, 1], device=k.device), N_SECTORS)
    return yaw, dxy, p.gather(1, idx).sum(dim=1).clamp(0.0, 1.0)


_NEW_DECODE = FastRotationNet.decode


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("data", type=Path, nargs="+")
    ap.add_argument("--split", default="test")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    res: dict[str, Any] = {"benchmark": "flip_confidence", "run": str(args.run), "data": {}}
    with tempfile.TemporaryDirectory() as tmp:
        for data in args.data:
            row = {}
            for name, dec in (("old", _old_decode), ("new", _NEW_DECODE)):
                setattr(FastRotationNet, "decode", dec)  # noqa: B010 (mypy: no method assignment)
                r = evaluate(args.run, data, args.split, out_dir=Path(tmp) / name, progress=False)
                row[name] = {k: r[k] for k in KEYS}
            setattr(FastRotationNet, "decode", _NEW_DECODE)  # noqa: B010
            res["data"][str(data)] = row
    print(json.dumps(res, indent=1))
    if args.out is not None:
        atomic_write_json(args.out, res)


if __name__ == "__main__":
    main()
