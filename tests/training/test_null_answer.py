"""Negatives: stage 1's null answer learns "nothing here / not my object" and lowers the
confidence; scenes without the object train a tiny run end to end (stage 2 skips them); the
paper's nets stay the paper's and ignore them."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from synthetic_scenes import camera_T_c2b, scene_points_c, write_dataset

from posevox.errors import ConfigError
from posevox.nets import FastTranslationNet, PaperTranslationNet
from posevox.runs.config import NegativesConfig
from posevox.runtime import Estimator
from posevox.training import evaluate, preset_config, train
from posevox.voxels import GridSpec, voxelise

torch.set_num_threads(1)
SPEC = GridSpec((0.0, 0.0, 0.05), (0.48, 0.32, 0.16), (48, 32, 16))


def _grid(rng: np.random.Generator, xy: tuple[float, float] | None,
          other: tuple[float, float] | None) -> np.ndarray:
    """The object (a red box with a blue handle) at ``xy`` and / or a green box at ``other``."""
    parts = []
    if xy is not None:
        at = np.array([xy[0], xy[1], 0.0])
        body = rng.uniform([-0.03, -0.03, 0.05], [0.03, 0.03, 0.15], (400, 3)) + at
        handle = rng.uniform([0.03, -0.01, 0.08], [0.08, 0.01, 0.12], (200, 3)) + at
        parts += [np.c_[body, np.tile([0.8, 0.1, 0.1], (400, 1))],
                  np.c_[handle, np.tile([0.1, 0.1, 0.8], (200, 1))]]
    if other is not None:
        box = rng.uniform([-0.03, -0.03, 0.05], [0.03, 0.03, 0.13], (500, 3))
        box += np.array([other[0], other[1], 0.0])
        parts.append(np.c_[box, np.tile([0.1, 0.7, 0.2], (500, 1))])
    P = np.vstack(parts) if parts else np.zeros((0, 6))
    return voxelise(P.astype(np.float32), SPEC)[0]


def test_null_answer_learns_absent_and_not_my_object() -> None:
    rng = np.random.default_rng(0)
    pos = [(0.1, 0.1), (0.3, 0.2), (0.2, 0.25), (0.38, 0.12)]
    others = [(0.35, 0.25), (0.1, 0.22), (0.4, 0.1), (0.15, 0.08)]
    grids = [_grid(rng, p, o) for p, o in zip(pos, others)]  # the object among clutter
    grids += [_grid(rng, None, o) for o in others]  # clutter alone: not my object
    grids += [_grid(rng, None, None)]  # an empty bench
    x = torch.from_numpy(np.stack(grids))
    xy = torch.tensor([*pos, *[(np.nan, np.nan)] * 5], dtype=torch.float32)
    present = torch.tensor([1.0] * 4 + [0.0] * 5)
    net = FastTranslationNet(SPEC, width=8, null=True)
    assert net.has_null
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    torch.manual_seed(0)
    for _ in range(150):
        loss, _ = net.loss(net(x), xy, present)
        assert torch.isfinite(loss)  # the NaN labels of the scenes without it are ignored
        opt.zero_grad()
        loss.backward()
        opt.step()
    net.eval()
    with torch.no_grad():
        out = net(x)
        xy_hat, conf = net.decode(out)
        absent = net.absent_prob(out)
    assert absent is not None
    assert np.abs(xy_hat[:4].numpy() - np.array(pos)).max() < 0.01  # still found, to 1 cm
    assert conf[:4].min() > 0.7 and absent[:4].max() < 0.2
    assert conf[4:].max() < 0.2 and absent[4:].min() > 0.8  # clutter alone, empty bench
    # without the null answer a scene without the object cannot be trained on
    plain = FastTranslationNet(SPEC, width=8)
    with pytest.raises(ConfigError, match="null"):
        plain.loss(plain(x), xy, present)


def test_paper_translation_net_ignores_scenes_without_the_object() -> None:
    net = PaperTranslationNet(GridSpec((0.0, 0.0, 0.05), (0.96, 0.48, 0.4), (96, 48, 40)),
                              width=0.25, fc=64)
    out = {"xy_m": torch.tensor([[0.5, 0.2], [0.1, 0.1]])}
    full, _ = net.loss(out, torch.tensor([[0.6, 0.2], [np.nan, np.nan]]),
                       torch.tensor([1.0, 0.0]))
    one, _ = net.loss({"xy_m": out["xy_m"][:1]}, torch.tensor([[0.6, 0.2]]))
    assert full.item() == pytest.approx(one.item())
    assert net.absent_prob(out) is None
    with pytest.raises(ConfigError, match="null_logit"):
        replace(preset_config("paper"), negatives=NegativesConfig(null_logit=True))
    with pytest.raises(ConfigError, match="synthetic_share"):
        NegativesConfig(synthetic_share=0.2)


def test_negatives_train_a_tiny_run_end_to_end(tmp_path: Path) -> None:
    data = write_dataset(tmp_path / "d", 16, seed=2, negatives=6, distractors=True)
    with_null = replace(preset_config("fast", epochs=2),
                        negatives=NegativesConfig(null_logit=True, synthetic_share=0.2))
    run = train(data, tmp_path / "run", config=with_null, progress=False)
    stats = json.loads((run / "stats.json").read_text())
    assert stats["dataset"]["n_train_negatives"] == 4 and stats["dataset"]["n_val_negatives"] == 1
    neg = stats["negatives"]
    # the handle reaches 7 cm; the green box stands 25 cm away in every scene: some of it counts
    assert neg["null_logit"] and 0.07 < neg["object_radius_m"] < 0.26
    # validation measured the null answer on the val negatives and on val scenes emptied
    assert stats["stage1"]["val_absent_n"] == 1 + 3
    assert 0.0 <= stats["stage1"]["val_absent_conf1_below_0.5"] <= 1.0
    est = Estimator.load(run)
    assert est.net1.has_null
    T = camera_T_c2b()
    p = est.predict(scene_points_c(np.random.default_rng(1), None, None, None, T,
                                   distractor_xy=(0.4, 0.2)), T)
    assert 0.0 <= p.confidence <= 1.0 and p.reason
    res = evaluate(run, data, "test", progress=False)  # negatives reported apart
    assert res["n"] == 16 - 13 and res["n_negatives"] == 1
    assert 0.0 <= res["negatives"]["below_threshold"] <= 1.0
    # without the null answer the scenes without the object are left out of training
    run2 = train(data, tmp_path / "run2", epochs=1, progress=False)
    assert not Estimator.load(run2).net1.has_null
    assert "val_absent_n" not in json.loads((run2 / "stats.json").read_text())["stage1"]
