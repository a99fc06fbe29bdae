"""The NumPy reads of the nets' outputs (posevox.nets.decode) against plain references."""

from __future__ import annotations

import numpy as np
import torch
from torch.nn import functional as F  # noqa: N812

from posevox.nets.decode import heat_peaks, sector_yaw, softmax, yaw_terms


def _peaks_reference(heat: np.ndarray, offset: np.ndarray, k: int, null: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray]:
    # the torch formulation the runtime used before (max_pool for the local maxima, avg_pool
    # with zero padding for the 3 x 3 mass), in float64
    h_t = torch.from_numpy(heat.astype(np.float64))
    b, h, w = h_t.shape
    p = torch.softmax(h_t.reshape(b, -1), dim=1).reshape(b, 1, h, w)
    local = p == F.max_pool2d(p, 3, stride=1, padding=1)
    score = torch.where(local, p, torch.full_like(p, -1.0)).reshape(b, -1)
    score[torch.arange(b), p.reshape(b, -1).argmax(dim=1)] = 2.0
    top, idx = torch.topk(score, k, dim=1)
    iv, iu = idx // w, idx % w
    off = torch.from_numpy(offset.astype(np.float64)).permute(0, 2, 3, 1)[
        torch.arange(b)[:, None], iv, iu]
    uv = torch.stack([iu + 0.5 + off[..., 0], iv + 0.5 + off[..., 1]], dim=-1)
    mass = F.avg_pool2d(p, 3, stride=1, padding=1, count_include_pad=True) * 9.0
    conf = mass.reshape(b, -1).gather(1, idx).clamp(0.0, 1.0)
    conf = torch.where(top >= 0.0, conf, torch.zeros_like(conf))
    conf = conf * (1.0 - torch.sigmoid(torch.from_numpy(null.astype(np.float64))))[:, None]
    xy = torch.tensor([0.1, -0.2], dtype=torch.float64) + uv * torch.tensor([0.04, 0.05],
                                                                           dtype=torch.float64)
    return xy.numpy(), conf.numpy()


def test_heat_peaks_are_the_local_maxima_best_first_with_their_mass() -> None:
    rng = np.random.default_rng(3)
    for shape in ((2, 13, 25), (1, 4, 3), (3, 9, 9)):
        heat = (rng.normal(size=shape) * 3).astype(np.float32)
        heat[0, 0, 0] = heat.max() + 2.0  # a peak on the corner: the border does not count
        offset = rng.uniform(-0.5, 0.5, size=(shape[0], 2, *shape[1:])).astype(np.float32)
        null = rng.normal(size=shape[0]).astype(np.float32)
        xy, conf = heat_peaks(heat, offset, 4, (0.1, -0.2), (0.04, 0.05), null)
        ref_xy, ref_conf = _peaks_reference(heat, offset, 4, null)
        assert xy.dtype == np.float32 and xy.shape == (shape[0], 4, 2)
        real = ref_conf > 0  # the others are no maxima (any cell; confidence 0)
        np.testing.assert_allclose(xy[real], ref_xy[real], atol=1e-6)
        np.testing.assert_allclose(conf, ref_conf, atol=1e-6)
        assert np.allclose(xy[0, 0], [0.1 + 0.04 * (0.5 + offset[0, 0, 0, 0]),
                                      -0.2 + 0.05 * (0.5 + offset[0, 1, 0, 0])], atol=1e-6)


def test_a_map_with_fewer_maxima_than_asked_gives_zero_confidence_to_the_rest() -> None:
    heat = np.full((1, 5, 5), -10.0, np.float32)
    heat[0, 2, 2] = 5.0  # one maximum: every other cell has a higher neighbour or ties it
    heat[0, 2, 1] = heat[0, 2, 3] = heat[0, 1, 2] = heat[0, 3, 2] = 0.0
    xy, conf = heat_peaks(heat, np.zeros((1, 2, 5, 5), np.float32), 3, (0.0, 0.0), (1.0, 1.0))
    assert np.allclose(xy[0, 0], [2.5, 2.5])
    assert conf[0, 0] > 0.99 and conf[0, 0] <= 1.0
    # the corners (-10 beside -10 only) are maxima of their own neighbourhood: they come next
    assert np.all(conf[0, 1:] < 1e-5)


def _terms_reference(p: np.ndarray, min_sectors: int = 6) -> dict[str, np.ndarray]:
    out: dict[str, list[float]] = {"confidence": [], "peak_mass": [], "rival_mass": [],
                                   "rival_offset_deg": []}
    for row in p:
        n = len(row)
        w = [row[(j - 1) % n] + row[j] + row[(j + 1) % n] for j in range(n)]
        k = int(np.argmax(row))
        far = [j for j in range(n) if min((j - k) % n, (k - j) % n) >= min_sectors]
        jr = max(far, key=lambda j: (w[j] + 1e-6 * row[j], -j))
        off = (jr - k) % n
        off = off - n if off > n // 2 else off
        out["confidence"].append(max(0.0, w[k] - w[jr]))
        out["peak_mass"].append(min(w[k], 1.0))
        out["rival_mass"].append(min(w[jr], 1.0))
        out["rival_offset_deg"].append(5.0 * off)
    return {k: np.asarray(v) for k, v in out.items()}


def test_yaw_terms_are_the_peak_window_against_the_best_far_window() -> None:
    rng = np.random.default_rng(5)
    logits = rng.normal(size=(6, 72)) * 2.0
    logits[1] = rng.normal(size=72) * 0.1
    logits[1, 10] += 8.0
    logits[1, 46] += 8.0  # two modes 180 deg apart: confidence near 0, offset 180
    p = softmax(logits, axis=1)
    got, ref = yaw_terms(p), _terms_reference(p)
    for key in ref:
        np.testing.assert_allclose(got[key], ref[key], atol=1e-12, err_msg=key)
    assert got["confidence"][1] < 0.1 and 175.0 <= abs(got["rival_offset_deg"][1]) <= 180.0
    assert yaw_terms(p.astype(np.float32))["confidence"].dtype == np.float32


def test_sector_yaw_adds_the_clamped_offset_and_wraps() -> None:
    p = np.zeros((2, 72))
    p[0, 71] = 1.0
    p[1, 3] = 1.0
    off = np.zeros((2, 72))
    off[0, 71] = 1.4  # clamped to one sector: 360 -> 0
    off[1, 3] = -0.5
    assert np.allclose(sector_yaw(p, off), [0.0, 12.5])
    assert np.allclose(sector_yaw(p), [355.0, 15.0])
