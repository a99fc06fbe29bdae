"""The two estimators of the paper and of the ``fast`` preset.

Every estimator takes a (B, 4, D, H, W) grid batch (see :mod:`posevox.voxels`) and returns a dict
of tensors; ``loss`` turns that dict and the labels into a scalar, ``decode`` into predictions.

* :class:`PaperTranslationNet` / :class:`PaperRotationNet`: the paper's networks (3D conv(s), the
  3D-2D convolution, an AlexNet-style 2D backbone; x, y regression with the mean squared L2 loss;
  72-way yaw classification with softmax cross-entropy).
* :class:`FastTranslationNet`: depth collapsed early, a small 2D CNN, and a CenterNet-style
  bird's-eye heatmap with a sub-cell offset per cell (Zhou et al. 2019, "Objects as Points").
* :class:`FastRotationNet`: two cheap 3D convs, the 3D-2D collapse, a small 2D CNN, 72 sectors
  with a per-sector offset (continuous yaw) and a regression of the translation residual inside
  the crop (the refining pass on the finer crop).

Confidence: the softmax mass in the 3x3 cells around the heatmap peak, times the yaw term of
:func:`yaw_confidence`: the mass of the three sectors around the yaw peak minus that of the best
rival window at least 30 degrees away. A flat heatmap (nothing there), a spread yaw distribution
(a hidden view) or a two-peaked one (a symmetric view: front and back alike) gives a low value.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch
from numpy.typing import NDArray
from torch import nn
from torch.nn import functional as F  # noqa: N812

from posevox.errors import ConfigError
from posevox.frames import N_SECTORS, SECTOR_DEG
from posevox.nets.blocks import AlexNet2d, Collapse3d2d, Conv2dBlock, Conv3dBlock, check_grid_batch
from posevox.nets.decode import (
    RIVAL_MIN_SECTORS,
    heat_peaks,
    sector_yaw,
    sigmoid,
    softmax,
    yaw_terms,
)
from posevox.nets.stage import Arrays, Heatmap, Outputs, Stage1Net, Stage2Net, arrays
from posevox.voxels import N_FEATURES, GridSpec
from posevox.voxels.sparse import SparseGrid

__all__ = [
    "FastRotationNet",
    "FastTranslationNet",
    "Heatmap",
    "PaperRotationNet",
    "PaperTranslationNet",
    "RotationNet",
    "TranslationNet",
    "build_rotation_net",
    "build_translation_net",
    "yaw_confidence",
    "yaw_modes",
]

def _tensors(like: torch.Tensor, *xs: NDArray[np.floating]) -> tuple[torch.Tensor, ...]:
    """``xs`` as tensors of ``like``'s dtype and device."""
    return tuple(torch.from_numpy(np.ascontiguousarray(x)).to(like.device, like.dtype)
                 for x in xs)


def _dhw(spec_shape_xyz: tuple[int, int, int]) -> tuple[int, int, int]:
    nx, ny, nz = spec_shape_xyz
    return (nz, ny, nx)


def _device(net: nn.Module) -> torch.device:
    """Where a net's weights are (its first parameter's or buffer's device)."""
    for t in (*net.parameters(), *net.buffers()):
        return t.device
    return torch.device("cpu")


class TranslationNet(nn.Module, Stage1Net):
    """Stage 1: a workspace grid batch -> the object's (x, y) in metres, base frame
    (a :class:`~posevox.nets.stage.Stage1Net` run by torch)."""

    def __init__(self, spec: GridSpec) -> None:
        super().__init__()
        self.spec = spec
        self.dhw = _dhw(spec.shape_xyz)

    has_null = False
    """Whether the net can answer "the object is not here" (:meth:`absent_prob`)."""

    takes_cells = False
    """:meth:`forward_cells` reads grids as their occupied cells (the inference forms)."""

    @property
    def device(self) -> torch.device:
        """Where the net's weights are."""
        return _device(self)

    def forward_cells(self, grids: Sequence[SparseGrid]) -> Outputs:
        """Only the inference forms read cells (:attr:`takes_cells`)."""
        raise TypeError(f"{type(self).__name__} reads dense grids only")

    def loss(
        self, out: Outputs, xy_m: torch.Tensor, present: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, dict[str, float]]:
        """The training loss for true positions ``xy_m`` (B, 2), metres, base frame;
        ``present`` (B,) 1 where the object is in the scene, 0 for a scene without it (its
        ``xy_m`` row is ignored); None: all present."""
        raise NotImplementedError

    def decode(self, out: Outputs) -> tuple[torch.Tensor, torch.Tensor]:
        """(xy_m (B, 2) metres base frame, confidence (B,) in [0, 1])."""
        xy, conf = self.decode_peaks(out, 1)
        return xy[:, 0], conf[:, 0]

    def absent_prob(self, out: Outputs) -> torch.Tensor | None:
        """(B,) the probability the net gives to "the object is not in this scene", or None for
        a net without that answer."""
        a = self.absent_prob_np(arrays(out))
        return None if a is None else _tensors(next(iter(out.values())), a)[0]

    def absent_prob_np(self, out: Arrays) -> NDArray[np.floating] | None:
        """:meth:`absent_prob` on the outputs as arrays."""
        return None

    def decode_peaks(self, out: Outputs, k: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Up to ``k`` candidate positions, best first: (xy_m (B, k', 2), confidence (B, k')).
        A net with one answer gives it alone (k' = 1)."""
        xy, conf = self.decode_peaks_np(arrays(out), k)
        return _tensors(next(iter(out.values())), xy, conf)  # type: ignore[return-value]

    def decode_peaks_np(self, out: Arrays, k: int
                        ) -> tuple[NDArray[np.floating], NDArray[np.floating]]:
        """:meth:`decode_peaks` on the outputs as arrays (what the runtime calls)."""
        raise NotImplementedError

    def heatmap(self, out: Outputs) -> Heatmap | None:
        """Stage 1's bird's-eye heatmap as probabilities, where the net has one (None: a net
        that regresses x, y directly, as the paper's)."""
        return None


class RotationNet(nn.Module, Stage2Net):
    """Stage 2: a crop grid batch -> yaw (degrees) and, where the net refines, the residual
    (x, y) of the object from the crop centre (metres) (a :class:`~posevox.nets.stage.Stage2Net`
    run by torch)."""

    refines = False
    takes_cells = False
    """:meth:`forward_cells` reads crops as their occupied cells (the inference forms)."""

    def __init__(self, shape_xyz: tuple[int, int, int]) -> None:
        super().__init__()
        self.dhw = _dhw(shape_xyz)

    @property
    def device(self) -> torch.device:
        """Where the net's weights are."""
        return _device(self)

    def forward_cells(self, grids: Sequence[SparseGrid]) -> Outputs:
        """Only the inference forms read cells (:attr:`takes_cells`)."""
        raise TypeError(f"{type(self).__name__} reads dense grids only")

    def loss(
        self, out: Outputs, yaw_deg: torch.Tensor, dxy_m: torch.Tensor
    ) -> tuple[torch.Tensor, dict[str, float]]:
        """The training loss for true yaws (B,) degrees and residuals (B, 2) metres."""
        raise NotImplementedError

    def decode(self, out: Outputs) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(yaw_deg (B,) in [0, 360), dxy_m (B, 2) metres (zeros if the net does not refine),
        confidence (B,) in [0, 1])."""
        r = self.decode_np(arrays(out))
        return _tensors(out["logits"], r["yaw_deg"], r["dxy_m"], r["confidence"])  # type: ignore[return-value]

    def decode_np(self, out: Arrays, dtype: type[np.floating] | None = None) -> Arrays:
        """:meth:`decode` on the outputs as arrays, computed in ``dtype`` (None: the logits'):
        ``yaw_deg``, ``dxy_m``, ``confidence``, the (B, 72) sector ``probs`` and the yaw terms
        of :func:`~posevox.nets.decode.yaw_terms` (``peak_mass``, ``rival_mass``,
        ``rival_offset_deg``)."""
        raise NotImplementedError


# ---------------------------------------------------------------- the paper's networks


class PaperTranslationNet(TranslationNet):
    """3D conv, 3D-2D conv, AlexNet-like 2D backbone, a linear regression of x, y in metres."""

    def __init__(self, spec: GridSpec, width: float = 1.0, fc: int = 4096) -> None:
        super().__init__(spec)
        d = self.dhw[0]
        self.conv3d = Conv3dBlock(N_FEATURES, 32, 3, padding=1, norm=False)
        self.collapse = Collapse3d2d(32, 64, depth=d, kernel_hw=3, norm=False)
        self.backbone = AlexNet2d(64, width=width, fc=fc)
        self.head = nn.Linear(fc, 2)

    def forward(self, x: torch.Tensor) -> Outputs:
        """(B, 4, D, H, W) -> {"xy_m": (B, 2)}."""
        check_grid_batch(x, N_FEATURES, self.dhw, "translation net")
        return {"xy_m": self.head(self.backbone(self.collapse(self.conv3d(x))))}

    def loss(
        self, out: Outputs, xy_m: torch.Tensor, present: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, dict[str, float]]:
        """The paper's L_trans = 1/(2N) sum (x - x^)^2 + (y - y^)^2 (metres squared), over the
        scenes with the object (the paper's regression has no answer for the others)."""
        err = ((out["xy_m"] - torch.nan_to_num(xy_m)) ** 2).sum(dim=1)
        if present is not None:
            w = (present > 0.5).to(err.dtype)
            loss = (err * w).sum() / w.sum().clamp_min(1.0) / 2.0
        else:
            loss = err.mean() / 2.0
        return loss, {"l2": float(loss.detach())}

    def decode_peaks_np(self, out: Arrays, k: int
                        ) -> tuple[NDArray[np.floating], NDArray[np.floating]]:
        """The regressed x, y alone; confidence is 1 (the paper's net has no confidence)."""
        xy = out["xy_m"]
        return xy[:, None], np.ones((xy.shape[0], 1), xy.dtype)


class PaperRotationNet(RotationNet):
    """Two 3D convs, 3D-2D conv, AlexNet-like 2D backbone, 72-way softmax over 5-degree sectors."""

    def __init__(self, shape_xyz: tuple[int, int, int], width: float = 1.0, fc: int = 4096) -> None:
        super().__init__(shape_xyz)
        d = self.dhw[0]
        self.conv3d = nn.Sequential(
            Conv3dBlock(N_FEATURES, 32, 3, padding=1, norm=False),
            Conv3dBlock(32, 32, 3, padding=1, norm=False),
        )
        self.collapse = Collapse3d2d(32, 64, depth=d, kernel_hw=3, norm=False)
        self.backbone = AlexNet2d(64, width=width, fc=fc)
        self.head = nn.Linear(fc, N_SECTORS)

    def forward(self, x: torch.Tensor) -> Outputs:
        """(B, 4, D, H, W) -> {"logits": (B, 72)}."""
        check_grid_batch(x, N_FEATURES, self.dhw, "rotation net")
        return {"logits": self.head(self.backbone(self.collapse(self.conv3d(x))))}

    def loss(
        self, out: Outputs, yaw_deg: torch.Tensor, dxy_m: torch.Tensor
    ) -> tuple[torch.Tensor, dict[str, float]]:
        """The paper's L_rotat: cross-entropy of the softmax over the true sector."""
        sector = _yaw_to_sector_t(yaw_deg)
        loss = F.cross_entropy(out["logits"], sector)
        return loss, {"ce": float(loss.detach())}

    def decode_np(self, out: Arrays, dtype: type[np.floating] | None = None) -> Arrays:
        """The most probable sector's centre; confidence is its softmax probability."""
        logits = out["logits"]
        p = softmax(logits.astype(dtype or logits.dtype, copy=False), axis=1)
        return {**yaw_terms(p), "yaw_deg": sector_yaw(p),
                "dxy_m": np.zeros((len(p), 2), p.dtype), "confidence": p.max(axis=1), "probs": p}


def _yaw_to_sector_t(yaw_deg: torch.Tensor) -> torch.Tensor:
    """frames.yaw_to_sector for tensors (centred sectors: round(yaw / 5) mod 72)."""
    k = torch.floor(torch.remainder(yaw_deg.double(), 360.0) / SECTOR_DEG + 0.5).long()
    return torch.remainder(k, N_SECTORS)


def yaw_confidence(
    p: torch.Tensor, min_sectors: int = RIVAL_MIN_SECTORS
) -> dict[str, torch.Tensor]:
    """:func:`posevox.nets.decode.yaw_terms` on a (B, 72) tensor of sector probabilities: a
    dict of (B,) tensors (confidence, peak_mass, rival_mass, rival_offset_deg)."""
    terms = yaw_terms(p.detach().cpu().numpy(), min_sectors)
    return dict(zip(terms, _tensors(p, *terms.values())))


def yaw_modes(
    p: NDArray[np.floating],
    offsets: NDArray[np.floating] | None = None,
    *,
    min_sectors: int = RIVAL_MIN_SECTORS,
    min_mass: float = 0.05,
    max_modes: int = 4,
) -> list[tuple[float, float]]:
    """The modes of one yaw posterior: candidate yaws (degrees) with their mass, best first.

    Args:
        p: (72,) sector probabilities (summing to 1).
        offsets: (72,) the net's per-sector offsets in sectors (continuous yaw), or None for the
            sector centres.
        min_sectors: modes are at least this many sectors apart (as :func:`yaw_confidence`'s
            rival windows: nearer ones are the peak's own spread).
        min_mass: a mode's three-sector window holds at least this mass.
        max_modes: at most this many.

    The first mode is the most probable sector (the answer the net decodes); each next one is
    the heaviest three-sector window at least ``min_sectors`` from every mode already taken.
    A clear view gives one mode; a near-symmetric object seen from a symmetric side gives two,
    about 180 degrees apart, so that a planner can try each or decline.
    """
    q = np.asarray(p, np.float64).reshape(-1)
    n = len(q)
    off = np.zeros(n) if offsets is None else np.clip(np.asarray(offsets, np.float64), -1, 1)
    w = q + np.roll(q, 1) + np.roll(q, -1)
    free = np.ones(n, bool)
    js = np.arange(n)
    out: list[tuple[float, float]] = []
    k = int(q.argmax())
    while len(out) < max_modes:
        if not out or (free[k] and w[k] >= min_mass):
            out.append((float(((k + off[k]) * SECTOR_DEG) % 360.0), float(min(w[k], 1.0))))
        else:
            break
        d = np.abs(js - k)
        free &= np.minimum(d, n - d) >= min_sectors
        if not free.any():
            break
        k = int(np.where(free, w, -1.0).argmax())
    return out


# ---------------------------------------------------------------- the fast preset's networks


def translation_outputs(f: torch.Tensor, head: nn.Module, null_head: nn.Module | None
                        ) -> Outputs:
    """The translation heads on the backbone's features ``f`` (B, C, H/4, W/4): "heat",
    "offset" and, with a null head, "null" (its logit from the map's max and mean)."""
    y = head(f)
    out = {"heat": y[:, 0], "offset": y[:, 1:]}
    if null_head is not None:
        g = torch.cat([f.amax(dim=(2, 3)), f.mean(dim=(2, 3))], dim=1)
        out["null"] = null_head(g)[:, 0]
    return out


class FastTranslationNet(TranslationNet):
    """Depth collapsed at once, a small 2D CNN at output stride 4 and a bird's-eye heatmap.

    Layers: a depth-patchifying Conv3d (kernel (4, 1, 1), stride 4: cheap, keeps full x, y
    resolution), the 3D-2D collapse of the remaining depth, then 2D convolutions down to
    stride 4 (4 cm cells for a 1 cm grid) with one dilated layer for a receptive field wider than
    the largest object. Heads: one heatmap logit and a (dx, dy) offset (in output cells) per cell.
    """

    stride = 4

    def __init__(
        self, spec: GridSpec, width: int = 16, heat_sigma_cells: float = 0.5, null: bool = False
    ) -> None:
        super().__init__(spec)
        d, h, w = self.dhw
        if d % 4 != 0:
            raise ConfigError(f"fast translation net: grid depth must be a multiple of 4, got {d}")
        c = width
        self.patch3d = Conv3dBlock(N_FEATURES, c // 2, (4, 1, 1), stride=(4, 1, 1), padding=0)
        self.collapse = Collapse3d2d(c // 2, c, depth=d // 4, kernel_hw=1)
        self.body = nn.Sequential(
            Conv2dBlock(c, 2 * c, 3, stride=2),
            Conv2dBlock(2 * c, 2 * c, 3),
            Conv2dBlock(2 * c, 4 * c, 3, stride=2),
            Conv2dBlock(4 * c, 4 * c, 3, dilation=2),
            Conv2dBlock(4 * c, 4 * c, 3, dilation=3),
        )
        self.head = nn.Conv2d(4 * c, 3, 1)
        # The null answer ("the object is not in this scene"): a logit from the whole map (its
        # max and mean features). It is a factor of the confidence, (1 - p_absent) x the peak's
        # mass, rather than one more cell of the heatmap's softmax: in one softmax the cells'
        # training signal shrinks by (1 - p_null) (measured: a tiny run's first steps went from
        # 1.5 to 46 cm), while as a factor the positions learn exactly as without negatives.
        self.has_null = null
        self.null_head = nn.Linear(8 * c, 1) if null else None
        self.heat_sigma_cells = heat_sigma_cells
        self.out_hw = (math.ceil(math.ceil(h / 2) / 2), math.ceil(math.ceil(w / 2) / 2))
        cx, cy, _ = spec.cell_m
        self.out_cell_m = (cx * self.stride, cy * self.stride)

    def forward(self, x: torch.Tensor) -> Outputs:
        """(B, 4, D, H, W) -> {"heat": (B, H/4, W/4) logits, "offset": (B, 2, H/4, W/4)} and,
        with the null answer, "null": (B,) the logit of "the object is not here"."""
        check_grid_batch(x, N_FEATURES, self.dhw, "translation net")
        return translation_outputs(self.body(self.collapse(self.patch3d(x))), self.head,
                                   self.null_head)


    def _cells(self, xy_m: torch.Tensor) -> torch.Tensor:
        """Continuous output-cell coordinates (B, 2) = (u along x / W, v along y / H)."""
        lo = torch.tensor(self.spec.min_m[:2], dtype=xy_m.dtype, device=xy_m.device)
        cell = torch.tensor(self.out_cell_m, dtype=xy_m.dtype, device=xy_m.device)
        return (xy_m - lo) / cell

    def loss(
        self, out: Outputs, xy_m: torch.Tensor, present: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, dict[str, float]]:
        """Soft-target cross-entropy over all cells (a Gaussian of ``heat_sigma_cells`` around
        the true position) plus an L1 loss on the offsets of the 3x3 cells around the true cell,
        each relative to its own centre, so that a peak one cell off still decodes right; both
        over the scenes with the object. With the null answer, plus the binary cross-entropy of
        its logit against "absent" (every scene)."""
        heat, offset = out["heat"], out["offset"]
        b, h, w = heat.shape
        pres = (
            torch.ones(b, dtype=heat.dtype, device=heat.device)
            if present is None
            else (present > 0.5).to(heat.dtype)
        )
        if "null" not in out and bool((pres < 0.5).any()):
            raise ConfigError("translation net: a scene without the object needs the null answer")
        xy_m = torch.nan_to_num(xy_m)
        uv = self._cells(xy_m.to(heat.dtype))
        us = torch.arange(w, device=heat.device, dtype=heat.dtype) + 0.5
        vs = torch.arange(h, device=heat.device, dtype=heat.dtype) + 0.5
        du = us[None, None, :] - uv[:, 0, None, None]
        dv = vs[None, :, None] - uv[:, 1, None, None]
        target = torch.exp(-(du**2 + dv**2) / (2 * self.heat_sigma_cells**2))
        target = target / target.sum(dim=(1, 2), keepdim=True).clamp_min(1e-12)
        logp = torch.log_softmax(heat.reshape(b, -1), dim=1)
        n_pres = pres.sum().clamp_min(1.0)
        ce = -((target.reshape(b, -1) * logp).sum(dim=1) * pres).sum() / n_pres
        iu = uv[:, 0].floor().long().clamp(0, w - 1)
        iv = uv[:, 1].floor().long().clamp(0, h - 1)
        l1_terms = []
        for dj in (-1, 0, 1):
            for di in (-1, 0, 1):
                ju = (iu + di).clamp(0, w - 1)
                jv = (iv + dj).clamp(0, h - 1)
                pred = offset[torch.arange(b), :, jv, ju]
                tgt = torch.stack([uv[:, 0] - ju - 0.5, uv[:, 1] - jv - 0.5], dim=1)
                weight = 1.0 if (di == 0 and dj == 0) else 0.25
                l1_terms.append(weight * (pred - tgt).abs().sum(dim=1))
        l1 = (torch.stack(l1_terms, 0).sum(0) * pres).sum() / n_pres / 3.0
        parts = {"heat_ce": float(ce.detach()), "offset_l1": float(l1.detach())}
        total = ce + l1
        if "null" in out:
            bce = F.binary_cross_entropy_with_logits(out["null"], 1.0 - pres)
            parts["absent_bce"] = float(bce.detach())
            total = total + bce
        return total, parts

    def decode(self, out: Outputs) -> tuple[torch.Tensor, torch.Tensor]:
        """The peak cell's centre plus its offset; confidence = softmax mass in its 3x3 cells
        (times 1 - the null answer's probability, where the net has one: an empty scene)."""
        return super().decode(out)

    def absent_prob_np(self, out: Arrays) -> NDArray[np.floating] | None:
        """(B,) the null answer's probability that the object is not here (None without it)."""
        return None if "null" not in out else sigmoid(out["null"])

    def heatmap(self, out: Outputs) -> Heatmap:
        """The heatmap's softmax over the workspace's cells (what :meth:`decode_peaks` reads)."""
        heat = out["heat"]
        b = heat.shape[0]
        probs = torch.softmax(heat.reshape(b, -1), dim=1).reshape(heat.shape)
        lo = self.spec.min_m
        return Heatmap(probs, (float(lo[0]), float(lo[1])), self.out_cell_m)

    def decode_peaks_np(self, out: Arrays, k: int
                        ) -> tuple[NDArray[np.floating], NDArray[np.floating]]:
        """The ``k`` highest local maxima of the heatmap (3 x 3 cells), best first, each read as
        its cell centre plus its offset, with the softmax mass in its 3 x 3 cells as confidence
        (times 1 - the null answer's probability): (xy_m (B, k, 2), confidence (B, k)). The
        first is the heatmap's maximum, :meth:`decode`'s answer; where the map has fewer maxima
        the rest have confidence 0 (:func:`posevox.nets.decode.heat_peaks`)."""
        lo = self.spec.min_m
        return heat_peaks(out["heat"], out["offset"], k, (float(lo[0]), float(lo[1])),
                          self.out_cell_m, out.get("null"))


class FastRotationNet(RotationNet):
    """A patchifying Conv3d (stride 4 in depth, 2 in x, y) and a second Conv3d, the 3D-2D
    collapse, a small 2D CNN and three heads: 72 sector logits, 72 sector offsets (in sectors),
    and the object's (dx, dy) from the crop centre in centimetres (the refinement)."""

    refines = True

    def __init__(
        self,
        shape_xyz: tuple[int, int, int],
        width: int = 16,
        fc: int = 256,
        sector_sigma: float = 0.75,
        refine_weight: float = 1.0,
    ) -> None:
        super().__init__(shape_xyz)
        d, h, w = self.dhw
        if d % 8 != 0 or h % 2 != 0 or w % 2 != 0:
            raise ConfigError(
                "fast rotation net: crop depth must be a multiple of 8 and x, y cells even, "
                f"got {shape_xyz}"
            )
        c = width
        self.conv3d = nn.Sequential(
            Conv3dBlock(N_FEATURES, c // 2, (4, 2, 2), stride=(4, 2, 2), padding=0),
            Conv3dBlock(c // 2, c, 3, stride=(2, 1, 1), padding=1),
        )
        self.collapse = Collapse3d2d(c, 2 * c, depth=d // 8, kernel_hw=1)
        # +1 channel: the bird's-eye occupancy (any point in the column), a parameter-free depth
        # collapse beside the learnt one: the mug's only yaw cue is a thin handle of a few dozen
        # points beside a bright rim, and a linear model on this map alone learnt its yaw in one
        # epoch (the 2D body gets it unmixed with the rest of the column).
        self.body = nn.Sequential(
            Conv2dBlock(2 * c + 1, 2 * c, 3),
            Conv2dBlock(2 * c, 4 * c, 3, stride=2),
            Conv2dBlock(4 * c, 4 * c, 3),
            Conv2dBlock(4 * c, 8 * c, 3, stride=2),
        )
        hh, ww = math.ceil(math.ceil(h / 2 / 2) / 2), math.ceil(math.ceil(w / 2 / 2) / 2)
        # BatchNorm before the ReLU: without it every unit of this layer died within one epoch
        # on the mug (measured: 45 % alive at init, 0 % after 30 steps at lr 2e-3)
        self.fc = nn.Sequential(
            nn.Flatten(),
            nn.Linear(8 * c * hh * ww, fc, bias=False),
            nn.BatchNorm1d(fc),
            nn.ReLU(inplace=True),
        )
        self.head = nn.Linear(fc, 2 * N_SECTORS + 2)
        self.sector_sigma = sector_sigma
        self.refine_weight = refine_weight

    def forward(self, x: torch.Tensor) -> Outputs:
        """(B, 4, D, H, W) -> {"logits": (B, 72), "offset": (B, 72), "dxy_cm": (B, 2)}."""
        check_grid_batch(x, N_FEATURES, self.dhw, "rotation net")
        top = F.max_pool2d((x[:, 0] > 0).to(x.dtype).amax(dim=1, keepdim=True), 2)
        f = torch.cat([self.collapse(self.conv3d(x)), top], dim=1)
        y = self.head(self.fc(self.body(f)))
        return {
            "logits": y[:, :N_SECTORS],
            "offset": y[:, N_SECTORS : 2 * N_SECTORS],
            "dxy_cm": y[:, 2 * N_SECTORS :],
        }

    def loss(
        self, out: Outputs, yaw_deg: torch.Tensor, dxy_m: torch.Tensor
    ) -> tuple[torch.Tensor, dict[str, float]]:
        """Soft-target CE (a circular Gaussian of ``sector_sigma`` sectors around the true yaw,
        which tells the net that neighbouring sectors are nearly right), L1 on the offsets of the
        true sector and its two neighbours, and a smooth L1 on the residual in centimetres."""
        logits = out["logits"]
        b = logits.shape[0]
        s = torch.remainder(yaw_deg.to(logits.dtype), 360.0) / SECTOR_DEG  # continuous sector
        ks = torch.arange(N_SECTORS, device=logits.device, dtype=logits.dtype)
        d = torch.remainder(ks[None, :] - s[:, None] + N_SECTORS / 2, N_SECTORS) - N_SECTORS / 2
        target = torch.exp(-(d**2) / (2 * self.sector_sigma**2))
        target = target / target.sum(dim=1, keepdim=True)
        ce = -(target * torch.log_softmax(logits, dim=1)).sum(dim=1).mean()
        k0 = _yaw_to_sector_t(yaw_deg)
        l1_terms = []
        for dk in (-1, 0, 1):
            k = torch.remainder(k0 + dk, N_SECTORS)
            tgt = torch.remainder(s - k.to(s.dtype) + N_SECTORS / 2, N_SECTORS) - N_SECTORS / 2
            pred = out["offset"].gather(1, k[:, None])[:, 0]
            weight = 1.0 if dk == 0 else 0.25
            l1_terms.append(weight * (pred - tgt).abs())
        l1 = torch.stack(l1_terms, 0).sum(0).mean() / 1.5
        ref = F.smooth_l1_loss(out["dxy_cm"], dxy_m.to(logits.dtype) * 100.0, beta=0.5)
        total = ce + l1 + self.refine_weight * ref
        parts = {
            "yaw_ce": float(ce.detach()),
            "yaw_off_l1": float(l1.detach()),
            "ref_l1": float(ref.detach()),
        }
        del b
        return total, parts

    def decode_np(self, out: Arrays, dtype: type[np.floating] | None = None) -> Arrays:
        """Peak sector plus its offset (clamped to the sector's neighbours); confidence: see
        :func:`yaw_confidence` (peak window mass minus the best rival window's)."""
        logits = out["logits"]
        p = softmax(logits.astype(dtype or logits.dtype, copy=False), axis=1)
        terms = yaw_terms(p)
        return {"yaw_deg": sector_yaw(p, out["offset"]),
                "dxy_m": out["dxy_cm"].astype(p.dtype, copy=False) / p.dtype.type(100.0),
                "confidence": terms["confidence"], "probs": p, **terms}


# ---------------------------------------------------------------- construction


def build_translation_net(
    kind: str, spec: GridSpec, width: float, *, null: bool = False
) -> TranslationNet:
    """The stage-1 net of a preset ``kind`` ("paper" or "fast") for the grid ``spec``; ``null``
    gives the fast net the "not here" answer (the paper's has none)."""
    if kind == "paper":
        if null:
            raise ConfigError("the paper's translation net has no null answer")
        return PaperTranslationNet(spec, width=width)
    if kind == "fast":
        return FastTranslationNet(spec, width=int(width), null=null)
    raise ConfigError(f"net kind must be 'paper' or 'fast', got {kind!r}")


def build_rotation_net(kind: str, shape_xyz: tuple[int, int, int], width: float) -> RotationNet:
    """The stage-2 net of a preset ``kind`` for crops of ``shape_xyz`` cells."""
    if kind == "paper":
        return PaperRotationNet(shape_xyz, width=width)
    if kind == "fast":
        return FastRotationNet(shape_xyz, width=int(width))
    raise ConfigError(f"net kind must be 'paper' or 'fast', got {kind!r}")
