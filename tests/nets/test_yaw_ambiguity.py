"""Yaw where the shape is ambiguous: a rotation net trained on a 180-degree-symmetric synthetic
box holds both modes in its candidates (and says it cannot tell); the same box painted in two
halves is settled by colour, as a label or a print settles a real near-symmetric object."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest
import torch

from posevox.frames import angle_diff_deg
from posevox.nets import FastRotationNet, yaw_confidence, yaw_modes
from posevox.runtime.pipeline import crop_batch

SHAPE = (24, 24, 16)
BOX_M = (0.2, 0.2, 0.12)
CENTRE = (0.5, 0.25)


def _box(rng: np.random.Generator, yaw_deg: float, two_colours: bool) -> np.ndarray:
    """(600, 6) base-frame points of a 12 x 3 x 8 cm box at ``yaw_deg``: yellow, or with its
    +x half blue (then a half-turn is visible)."""
    P = rng.uniform([-0.06, -0.015, 0.0], [0.06, 0.015, 0.08], (600, 3))
    rgb = np.tile([0.8, 0.7, 0.1], (600, 1))
    if two_colours:
        rgb[P[:, 0] > 0] = [0.1, 0.2, 0.8]
    a = np.radians(yaw_deg)
    R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    P[:, :2] = P[:, :2] @ R.T + CENTRE
    return np.hstack([P, rgb]).astype(np.float32)


def _crops(rng: np.random.Generator, yaws: np.ndarray, two_colours: bool) -> torch.Tensor:
    clouds = [_box(rng, float(y), two_colours) for y in yaws]
    x, _ = crop_batch(clouds, np.tile(CENTRE, (len(yaws), 1)), BOX_M, 0.0, SHAPE, "log_count")
    return torch.from_numpy(x)


@pytest.fixture(autouse=True)
def one_thread() -> Iterator[None]:
    # two threads spin against each other on a busy 2-core machine (FACTS.md): 30x the CPU time
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def _trained(two_colours: bool, steps: int = 150) -> FastRotationNet:
    torch.manual_seed(0)
    net = FastRotationNet(SHAPE, width=8)
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    rng = np.random.default_rng(0)
    for _ in range(steps):
        yaws = rng.uniform(0.0, 360.0, 16)
        out = net(_crops(rng, yaws, two_colours))
        loss, _ = net.loss(out, torch.from_numpy(yaws).float(), torch.zeros(16, 2))
        opt.zero_grad()
        loss.backward()
        opt.step()
    return net.eval()


def _posterior(net: FastRotationNet, yaws: np.ndarray, two_colours: bool) -> torch.Tensor:
    with torch.no_grad():
        out = net(_crops(np.random.default_rng(1), yaws, two_colours))
    return torch.softmax(out["logits"].double(), dim=1)


@pytest.fixture(scope="module")
def test_yaws() -> np.ndarray:
    return np.arange(3.0, 360.0, 36.0)


def test_symmetric_shape_holds_both_modes_and_is_unsure(test_yaws: np.ndarray) -> None:
    p = _posterior(_trained(two_colours=False), test_yaws, two_colours=False)
    both = []
    for yaw, pi in zip(test_yaws, p.numpy()):
        cands = [y for y, _ in yaw_modes(pi)]
        near = min(abs(float(angle_diff_deg(c, yaw))) for c in cands)
        near_flip = min(abs(float(angle_diff_deg(c, yaw + 180.0))) for c in cands)
        both.append(near <= 15.0 and near_flip <= 15.0)
    assert np.mean(both) >= 0.9, both
    conf = yaw_confidence(p)["confidence"].numpy()
    assert conf.mean() < 0.3 and (conf < 0.5).mean() >= 0.9, conf


def test_colour_settles_what_the_shape_cannot(test_yaws: np.ndarray) -> None:
    p = _posterior(_trained(two_colours=True), test_yaws, two_colours=True)
    first = np.array([yaw_modes(pi)[0][0] for pi in p.numpy()])
    assert (np.abs(angle_diff_deg(first, test_yaws)) <= 10.0).mean() >= 0.9
    conf = yaw_confidence(p)["confidence"].numpy()
    assert conf.mean() > 0.6, conf
