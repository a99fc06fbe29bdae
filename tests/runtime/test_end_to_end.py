"""End to end on the simulated lab: generate a few samples, train two epochs, evaluate, predict."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from posevox.lab.generate import GenerateConfig, generate_dataset
from posevox.lab.lab import Lab, LabConfig
from posevox.runtime import Estimator
from posevox.sensing.camera import points_from_depth
from posevox.training import evaluate, train


def test_generate_train_evaluate_predict(tmp_path: Path) -> None:
    cfg = GenerateConfig(lab=LabConfig(object="mug"), n=16, seed=7, split="paper")
    data = generate_dataset(cfg, tmp_path / "data", progress=False, nthreads=1)
    run = train(data, tmp_path / "run", epochs=2, progress=False)
    res = evaluate(run, data, "test", progress=False)
    assert res["n"] == 3 and res["object"] == "mug"
    assert all(math.isfinite(res[k]) for k in ("e_x_cm", "e_y_cm", "e_psi_deg", "ms_per_sample"))
    # a fresh scene, never seen in training
    lab = Lab(cfg.lab, seed=7, nthreads=1)
    s = lab.sample(np.random.default_rng(12345))
    cloud_c = points_from_depth(s.depth_m, lab.intrinsics, s.rgb)
    assert cloud_c.shape == (512 * 424, 6)
    p = Estimator.load(run).predict(cloud_c, lab.T_c2b)
    assert math.isfinite(p.x_m) and math.isfinite(p.yaw_deg) and 0.0 <= p.confidence <= 1.0
    assert p.n_points > 100  # the object's points reached the nets
    # two epochs on 10 samples cannot be accurate; the position must still land on the bench
    assert 0.0 <= p.x_m <= 1.0 and 0.0 <= p.y_m <= 0.5
