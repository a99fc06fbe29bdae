"""The 3D-2D collapse, the estimators' shapes, decoding, and a tiny net overfitting tiny data."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from posevox.errors import InputError
from posevox.nets import (
    AlexNet2d,
    Collapse3d2d,
    FastRotationNet,
    FastTranslationNet,
    PaperRotationNet,
    PaperTranslationNet,
)
from posevox.voxels import GridSpec, voxelise, workspace_grid
from posevox.workspace import DEFAULT_WORKSPACE

torch.set_num_threads(1)


def test_collapse_3d2d_removes_depth() -> None:
    layer = Collapse3d2d(4, 16, depth=40, kernel_hw=3)
    y = layer(torch.rand(2, 4, 40, 50, 100))
    assert y.shape == (2, 16, 50, 100)
    with pytest.raises(InputError, match="3D-2D"):
        layer(torch.rand(2, 4, 39, 50, 100))
    assert AlexNet2d(16, width=0.25, fc=64)(y).shape == (2, 64)


def test_nets_refuse_wrong_grid_shape() -> None:
    net = FastTranslationNet(workspace_grid(DEFAULT_WORKSPACE))
    with pytest.raises(InputError, match="translation net"):
        net(torch.zeros(1, 4, 40, 50, 99))


def test_fast_translation_decode_inverts_the_target() -> None:
    spec = workspace_grid(DEFAULT_WORKSPACE)
    net = FastTranslationNet(spec)
    xy = torch.tensor([[0.4137, 0.2211], [0.05, 0.45]], dtype=torch.float64)
    h, w = net.out_hw
    uv = net._cells(xy)
    heat = torch.full((2, h, w), -20.0, dtype=torch.float64)
    offset = torch.zeros(2, 2, h, w, dtype=torch.float64)
    for b in range(2):
        iu, iv = int(uv[b, 0]), int(uv[b, 1])
        heat[b, iv, iu] = 20.0
        offset[b, :, iv, iu] = torch.stack([uv[b, 0] - iu - 0.5, uv[b, 1] - iv - 0.5])
    xy_hat, conf = net.decode({"heat": heat, "offset": offset})
    torch.testing.assert_close(xy_hat, xy)
    assert torch.all(conf > 0.99)
    _, conf_flat = net.decode({"heat": torch.zeros(1, h, w), "offset": torch.zeros(1, 2, h, w)})
    assert conf_flat.item() < 0.05  # nothing there: a flat heatmap has no confidence


def test_fast_translation_decode_peaks_are_the_local_maxima_best_first() -> None:
    spec = workspace_grid(DEFAULT_WORKSPACE)
    net = FastTranslationNet(spec)
    h, w = net.out_hw
    heat = torch.full((1, h, w), -20.0, dtype=torch.float64)
    offset = torch.zeros(1, 2, h, w, dtype=torch.float64)
    heat[0, 3, 5], heat[0, 4, 5] = 10.0, 9.0  # one blob: a single maximum
    heat[0, 10, 20] = 9.5  # a second object
    out = {"heat": heat, "offset": offset}
    xy, conf = net.decode_peaks(out, 3)
    assert xy.shape == (1, 3, 2) and conf.shape == (1, 3)
    xy1, conf1 = net.decode(out)
    torch.testing.assert_close(xy[:, 0], xy1)  # the first is decode's answer
    torch.testing.assert_close(conf[:, 0], conf1)
    cell = torch.tensor(net.out_cell_m, dtype=torch.float64)
    lo = torch.tensor(spec.min_m[:2], dtype=torch.float64)
    second = lo + torch.tensor([20.5, 10.5], dtype=torch.float64) * cell
    torch.testing.assert_close(xy[0, 1], second)
    assert conf[0, 0] > conf[0, 1] > 0.3 and conf[0, 2] < 1e-6  # nothing else there
    one_xy, one_conf = net.decode_peaks(out, 1)
    torch.testing.assert_close(one_xy[:, 0], xy1)
    torch.testing.assert_close(one_conf[:, 0], conf1)
    # the paper's regression net has one answer whatever k
    paper = PaperTranslationNet(spec, width=0.25, fc=32)
    p_xy, p_conf = paper.decode_peaks({"xy_m": torch.zeros(2, 2)}, 3)
    assert p_xy.shape == (2, 1, 2) and p_conf.shape == (2, 1)


def test_fast_rotation_decode_continuous_yaw() -> None:
    net = FastRotationNet((60, 60, 40))
    logits = torch.full((1, 72), -10.0)
    logits[0, 71] = 10.0
    offset = torch.zeros(1, 72)
    offset[0, 71] = 0.4  # 355 + 0.4 * 5 = 357 degrees
    yaw, _, conf = net.decode({"logits": logits, "offset": offset, "dxy_cm": torch.zeros(1, 2)})
    assert yaw.item() == pytest.approx(357.0)
    assert conf.item() > 0.99
    two = torch.full((1, 72), -10.0)
    two[0, 10] = two[0, 46] = 10.0  # two opposite peaks: a symmetric view
    _, _, conf2 = net.decode({"logits": two, "offset": offset, "dxy_cm": torch.zeros(1, 2)})
    assert conf2.item() < 0.6


def test_yaw_confidence_flags_second_modes_and_flat_distributions() -> None:
    from posevox.nets import yaw_confidence

    logits = torch.full((5, 72), -10.0)
    logits[0, 10] = 10.0  # one clear peak
    logits[1, 10] = logits[1, 46] = 10.0  # two equal peaks 180 degrees apart (a symmetric view)
    logits[2] = 0.0  # flat: a hidden view
    logits[3, 10], logits[3, 46] = 10.0, 9.0  # a strong flip rival (e^-1 of the peak)
    logits[4, 10] = logits[4, 11] = 10.0  # a peak between two sectors: one mode, not two
    r = yaw_confidence(torch.softmax(logits, dim=1))
    conf = r["confidence"]
    assert conf[0].item() > 0.99
    assert conf[1].item() < 0.01 and r["rival_offset_deg"][1].item() == pytest.approx(180.0)
    assert conf[2].item() < 0.01
    assert 0.3 < conf[3].item() < 0.5  # 0.73 - 0.27: lowered by the rival's mass
    assert r["rival_offset_deg"][3].item() == pytest.approx(180.0)
    assert conf[4].item() > 0.99
    # the decoding uses it: the fast net's confidence is this term
    net = FastRotationNet((60, 60, 40))
    out = {"logits": logits, "offset": torch.zeros(5, 72), "dxy_cm": torch.zeros(5, 2)}
    assert torch.allclose(net.decode(out)[2], conf)


def _blob_grids(spec: GridSpec, xy: np.ndarray, yaw: np.ndarray) -> torch.Tensor:
    rng = np.random.default_rng(0)
    grids = []
    for (x, y), a in zip(xy, np.radians(yaw)):
        body = rng.uniform([-0.03, -0.03, 0.05], [0.03, 0.03, 0.15], (400, 3))
        handle = rng.uniform([0.03, -0.01, 0.08], [0.08, 0.01, 0.12], (200, 3))
        P = np.vstack([body, handle])
        R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
        P[:, :2] = P[:, :2] @ R.T + [x, y]
        g, _ = voxelise(np.hstack([P, np.full((len(P), 3), 0.5)]).astype(np.float32), spec)
        grids.append(g)
    return torch.from_numpy(np.stack(grids))


def test_tiny_fast_translation_net_overfits() -> None:
    spec = GridSpec((0.0, 0.0, 0.05), (0.48, 0.32, 0.16), (48, 32, 16))
    net = FastTranslationNet(spec, width=8)
    xy = np.array([[0.1, 0.1], [0.3, 0.2], [0.2, 0.25], [0.38, 0.12]])
    x = _blob_grids(spec, xy, np.zeros(4))
    t = torch.from_numpy(xy).float()
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    torch.manual_seed(0)
    for _ in range(150):
        loss, _ = net.loss(net(x), t)
        opt.zero_grad()
        loss.backward()
        opt.step()
    net.eval()
    with torch.no_grad():
        xy_hat, _ = net.decode(net(x))
    assert np.abs(xy_hat.numpy() - xy).max() < 0.01  # under 1 cm on its own training set


def test_tiny_fast_rotation_net_overfits() -> None:
    spec = GridSpec((-0.1, -0.1, 0.05), (0.2, 0.2, 0.16), (32, 32, 16))
    net = FastRotationNet((32, 32, 16), width=8, fc=64)
    yaw = np.array([12.0, 100.0, 200.0, 290.0])
    x = _blob_grids(spec, np.zeros((4, 2)), yaw)
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    torch.manual_seed(0)
    for _ in range(120):
        loss, _ = net.loss(net(x), torch.from_numpy(yaw).float(), torch.zeros(4, 2))
        opt.zero_grad()
        loss.backward()
        opt.step()
    net.eval()
    with torch.no_grad():
        yaw_hat, _, _ = net.decode(net(x))
    d = np.abs((yaw_hat.numpy() - yaw + 180) % 360 - 180)
    assert d.max() < 3.0


def test_paper_nets_build_and_step_on_cpu() -> None:
    # the preset's own networks, full size (AlexNet widths, 4096-unit FC layers), one step each
    from posevox.training import preset_config
    from posevox.training.train import build_nets

    t_net, r_net = build_nets(preset_config("paper"))
    assert isinstance(t_net, PaperTranslationNet) and isinstance(r_net, PaperRotationNet)
    opt = torch.optim.Adam(t_net.parameters(), lr=1e-5, betas=(0.9, 0.999), eps=1e-8)
    out = t_net((torch.rand(1, 4, 40, 50, 100) < 0.01).float())
    assert out["xy_m"].shape == (1, 2)
    loss, _ = t_net.loss(out, torch.tensor([[0.5, 0.2]]))
    opt.zero_grad()
    loss.backward()
    opt.step()
    assert torch.isfinite(loss)
    opt = torch.optim.Adam(r_net.parameters(), lr=1e-5, betas=(0.9, 0.999), eps=1e-8)
    out = r_net((torch.rand(1, 4, 80, 60, 60) < 0.01).float())
    assert out["logits"].shape == (1, 72)
    loss, _ = r_net.loss(out, torch.tensor([358.0]), torch.zeros(1, 2))
    yaw, _, conf = r_net.decode(out)
    assert torch.all((yaw >= 0) & (yaw < 360)) and torch.all((conf > 0) & (conf <= 1))
    opt.zero_grad()
    loss.backward()
    opt.step()
    assert torch.isfinite(loss)


def test_yaw_modes_of_a_symmetric_and_a_clear_posterior() -> None:
    from posevox.nets import yaw_modes

    k = np.arange(72)

    def bump(centre: float, sigma: float = 0.8) -> np.ndarray:
        d = np.abs(k - centre)
        d = np.minimum(d, 72 - d)
        return np.exp(-(d**2) / (2 * sigma**2))

    two = 0.55 * bump(10) / bump(10).sum() + 0.45 * bump(46) / bump(46).sum()
    modes = yaw_modes(two)
    assert [round(y) for y, _ in modes] == [50, 230]  # sectors 10 and 46: 180 degrees apart
    assert modes[0][1] > modes[1][1] > 0.4
    one = bump(20) / bump(20).sum()
    offsets = np.full(72, 0.4)
    clear = yaw_modes(one, offsets)
    assert len(clear) == 1 and clear[0][0] == pytest.approx(102.0)  # (20 + 0.4) * 5
    flat = yaw_modes(np.full(72, 1 / 72))
    assert 1 <= len(flat) <= 4 and all(m == pytest.approx(3 / 72) for _, m in flat)
