"""The ``fast`` nets rewritten for inference on a CPU: the same function, fewer and faster ops.

:func:`for_inference` turns a trained :class:`~posevox.nets.FastTranslationNet` or
:class:`~posevox.nets.FastRotationNet` (eval mode) into a module that computes the same outputs
from the same weights (float rounding aside), built from what a CPU runs fast:

* every BatchNorm folded into the layer before it (eval mode: a per-channel scale and shift);
* a Conv3d whose stride equals its kernel (the patchifying first layers) as one matrix product
  over the patches;
* the 3D-2D collapse (a Conv3d as deep as its input, 1 x 1 in x, y) as a 1 x 1 Conv2d on the
  depth folded into channels;
* the rotation net's 3 x 3 x 3 Conv3d as a Conv2d over depth windows folded into channels
  (torch's CPU Conv3d falls back to a slow reference kernel, its Conv2d runs oneDNN).

Measured in ``bench/latency.py``; the equality is tested in ``tests/runtime/test_backends.py``.
Other nets (the ``paper`` preset) are returned unchanged.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, overload

import numpy as np
import torch
from numpy.typing import NDArray
from torch import nn
from torch.nn import functional as F  # noqa: N812

from posevox.frames import N_SECTORS
from posevox.nets.blocks import check_grid_batch
from posevox.nets.estimators import (
    Arrays,
    FastRotationNet,
    FastTranslationNet,
    Heatmap,
    Outputs,
    RotationNet,
    TranslationNet,
    translation_outputs,
)
from posevox.nets.fronts import rotation_front, translation_front
from posevox.voxels import N_FEATURES
from posevox.voxels.sparse import SparseGrid

__all__ = ["FusedRotationNet", "FusedTranslationNet", "for_inference"]


def _fold(conv_w: Any, conv_b: Any, bn: Any) -> tuple[torch.Tensor, torch.Tensor]:
    """A conv (or linear) weight and bias with the following eval-mode BatchNorm folded in."""
    w = conv_w.detach().clone().float()
    b = (
        torch.zeros(w.shape[0]) if conv_b is None else conv_b.detach().clone().float()
    )
    if bn is None or isinstance(bn, nn.Identity):
        return w, b
    assert isinstance(bn, (nn.BatchNorm1d, nn.BatchNorm2d, nn.BatchNorm3d))
    assert bn.running_mean is not None and bn.running_var is not None
    scale = bn.weight.detach().float() / torch.sqrt(bn.running_var.float() + bn.eps)
    shift = bn.bias.detach().float() - bn.running_mean.float() * scale
    w = w * scale.reshape(-1, *([1] * (w.ndim - 1)))
    return w, b * scale + shift


def _block(block: Any) -> tuple[Any, torch.Tensor, torch.Tensor]:
    conv = block[0]
    bn = block[1] if len(block) > 2 else None
    w, b = _fold(conv.weight, conv.bias, bn)
    return conv, w, b


def _collapse(c: Any) -> tuple[torch.Tensor, torch.Tensor]:
    w, b = _fold(c.conv.weight, c.conv.bias, c.norm)
    if w.shape[3:] != (1, 1):
        raise ValueError("only a 1 x 1 collapse folds into a Conv2d")
    # (C_out, C_in, D, 1, 1) -> a 1 x 1 Conv2d on channels ordered (C_in, D)
    return w.reshape(w.shape[0], -1, 1, 1), b


class FusedTranslationNet(TranslationNet):
    """:class:`FastTranslationNet` for inference (see the module docstring); ``decode`` is the
    original's."""

    w_patch: torch.Tensor
    b_patch: torch.Tensor
    w_col: torch.Tensor
    b_col: torch.Tensor
    original: Any
    takes_cells = True
    """:meth:`forward_cells` takes the grids as their occupied cells."""

    def __init__(self, net: FastTranslationNet) -> None:
        super().__init__(net.spec)
        # kept for decode, not registered: its weights are folded into this module's
        self.__dict__["original"] = net
        conv, w, b = _block(net.patch3d)
        kd = conv.kernel_size[0]
        if tuple(conv.kernel_size[1:]) != (1, 1) or tuple(conv.stride) != (kd, 1, 1):
            raise ValueError("the patch layer must be a (k, 1, 1) stride-(k, 1, 1) Conv3d")
        self.kd = kd
        nd = self.dhw[0] // kd
        self.nd = nd
        # the same (C1, C_in * kd) matrix on every depth block
        self.register_buffer("w_patch", w.reshape(w.shape[0], -1).contiguous())
        self.register_buffer("b_patch", b.reshape(1, 1, -1, 1))
        wc, bc = _collapse(net.collapse)
        # the groups' outputs come ordered (depth, C): reorder the collapse's (C, depth) inputs
        c1 = w.shape[0]
        wc = wc.reshape(wc.shape[0], c1, nd).transpose(1, 2).reshape(wc.shape[0], -1)
        self.register_buffer("w_col", wc.contiguous())
        self.register_buffer("b_col", bc.reshape(1, -1, 1))
        self.body = _fused_2d(net.body)
        self.head = net.head
        self.has_null = net.has_null
        self.null_head = net.null_head

    def forward(self, x: torch.Tensor) -> Outputs:
        """(B, 4, D, H, W) -> {"heat", "offset"} (and "null" where the net has the null answer)
        as :meth:`FastTranslationNet.forward`."""
        check_grid_batch(x, N_FEATURES, self.dhw, "translation net")
        b, c, _, h, w = x.shape
        k, nd = self.kd, self.nd
        # (B, C, D, H, W) -> (B, depth block, C * kd, H * W): a copy of whole H x W planes
        y = x.reshape(b, c, nd, k, h * w).transpose(1, 2).reshape(b, nd, c * k, h * w)
        y = torch.relu(torch.matmul(self.w_patch, y) + self.b_patch)  # (B, nd, C1, H * W)
        y = torch.relu(torch.matmul(self.w_col, y.reshape(b, -1, h * w)) + self.b_col)
        return self.forward_map(y.reshape(b, -1, h, w))

    def forward_map(self, y: torch.Tensor) -> Outputs:
        """The 2D body and the heads on the collapsed (B, C2, H, W) map (:meth:`forward` after
        its patch layer and collapse, or :meth:`front_cells`)."""
        return translation_outputs(self.body(y), self.head, self.null_head)

    def front_cells(self, grids: Sequence[SparseGrid]) -> NDArray[np.float32]:
        """The patch layer and the collapse on B grids' occupied cells
        (:func:`posevox.nets.fronts.translation_front`): the (B, C2, H, W) map of
        :meth:`forward_map`, as :meth:`forward` computes it from the dense grids."""
        w1 = self.w_patch.detach().cpu().numpy()
        b1 = self.b_patch.detach().cpu().numpy().reshape(-1)
        wc = self.w_col.detach().cpu().numpy()
        bc = self.b_col.detach().cpu().numpy().reshape(-1)
        return np.stack([translation_front(g, self.kd, w1, b1, wc, bc) for g in grids])

    def forward_cells(self, grids: Sequence[SparseGrid]) -> Outputs:
        """:meth:`forward` on B grids given as their occupied cells."""
        y = torch.from_numpy(self.front_cells(grids)).to(self.w_patch.device)
        return self.forward_map(y)

    def absent_prob_np(self, out: Arrays) -> NDArray[np.floating] | None:
        """As :meth:`FastTranslationNet.absent_prob_np`."""
        return self.original.absent_prob_np(out)

    def decode_peaks_np(self, out: Arrays, k: int
                        ) -> tuple[NDArray[np.floating], NDArray[np.floating]]:
        """As :meth:`FastTranslationNet.decode_peaks_np`."""
        return self.original.decode_peaks_np(out, k)

    def heatmap(self, out: Outputs) -> Heatmap | None:
        """As :meth:`FastTranslationNet.heatmap`."""
        return self.original.heatmap(out)


class FusedRotationNet(RotationNet):
    """:class:`FastRotationNet` for inference (see the module docstring); ``decode`` is the
    original's."""

    refines = True
    takes_cells = True
    """:meth:`forward_cells` takes the crops as their occupied cells."""
    w_patch: torch.Tensor
    b_patch: torch.Tensor
    w_c3: torch.Tensor
    b_c3: torch.Tensor
    w_col: torch.Tensor
    b_col: torch.Tensor
    original: Any

    def __init__(self, net: FastRotationNet) -> None:
        super().__init__((net.dhw[2], net.dhw[1], net.dhw[0]))
        self.__dict__["original"] = net
        conv, w, b = _block(net.conv3d[0])
        if tuple(conv.kernel_size) != tuple(conv.stride) or any(conv.padding):
            raise ValueError("the patch layer must be a Conv3d with stride = kernel, no padding")
        self.k1 = tuple(conv.kernel_size)
        kd, kh, kw = self.k1
        nd = self.dhw[0] // kd
        self.nd = nd
        # one group per output depth: (C1, C_in, kd, kh, kw) -> a kh x kw Conv2d, stride kh x kw,
        # on channels ordered (depth block, C_in, kd)
        self.register_buffer("w_patch", w.reshape(w.shape[0], -1, kh, kw).repeat(nd, 1, 1, 1))
        self.register_buffer("b_patch", b.repeat(nd))
        conv2, w2, b2 = _block(net.conv3d[1])
        if tuple(conv2.kernel_size) != (3, 3, 3) or tuple(conv2.padding) != (1, 1, 1) or tuple(
            conv2.stride[1:]
        ) != (1, 1):
            raise ValueError("the second layer must be a 3x3x3 Conv3d, padding 1, stride (s, 1, 1)")
        self.sd = int(conv2.stride[0])
        self.c1 = int(conv.out_channels)
        self.hw1 = (self.dhw[1] // kh, self.dhw[2] // kw)
        # (C_out, C_in, kd, kh, kw) -> a Conv2d on channels ordered (kd, C_in)
        self.register_buffer("w_c3", w2.permute(0, 2, 1, 3, 4).reshape(w2.shape[0], -1, 3, 3))
        self.register_buffer("b_c3", b2)
        wc, bc = _collapse(net.collapse)
        # the windows' outputs come ordered (depth, C): reorder the collapse's (C, depth) inputs
        c2 = w2.shape[0]
        nd2 = wc.shape[1] // c2
        wc = wc.reshape(wc.shape[0], c2, nd2, 1, 1).transpose(1, 2).reshape(wc.shape[0], -1, 1, 1)
        self.register_buffer("w_col", wc.contiguous())
        self.register_buffer("b_col", bc)
        self.body = _fused_2d(net.body)
        lin, bn = net.fc[1], net.fc[2]
        wf, bf = _fold(lin.weight, lin.bias, bn)
        self.fc = nn.Linear(wf.shape[1], wf.shape[0])
        self.fc.weight = nn.Parameter(wf, requires_grad=False)
        self.fc.bias = nn.Parameter(bf, requires_grad=False)
        self.head = net.head

    def forward(self, x: torch.Tensor) -> Outputs:
        """(B, 4, D, H, W) -> {"logits", "offset", "dxy_cm"} as :meth:`FastRotationNet.forward`."""
        check_grid_batch(x, N_FEATURES, self.dhw, "rotation net")
        b, c, _, h, w = x.shape
        kd, kh, kw = self.k1
        nd = self.nd
        # channels ordered (depth block, C, kd): a copy of whole H x W planes
        y = x.reshape(b, c, nd, kd, h, w).transpose(1, 2).reshape(b, nd * c * kd, h, w)
        y = torch.relu(F.conv2d(y, self.w_patch, self.b_patch, stride=(kh, kw), groups=nd))
        top = F.max_pool2d((x[:, 0].amax(dim=1, keepdim=True) > 0).to(x.dtype), 2)
        return self.forward_patches(y, top)

    def forward_patches(self, y: torch.Tensor, top: torch.Tensor) -> Outputs:
        """The rest of :meth:`forward` after its patch layer: ``y`` (B, nd * C1, H1, W1), the
        patch layer's output, channels ordered (depth block, C1); ``top`` (B, 1, H1, W1), the
        bird's-eye occupancy."""
        # every size but the batch is the net's own (Python ints): the exported graph does no
        # shape arithmetic at run time (190 -> 60 nodes; each costs microseconds a call)
        nd, sd, c1, c2 = self.nd, self.sd, self.c1, self.w_c3.shape[0]
        h1, w1 = self.hw1
        # the 3x3x3 conv, stride s in depth, padding 1: output depth j sees input depths
        # s*j - 1 .. s*j + 1; zero planes pad the ends as the Conv3d's zero padding does
        d2 = (nd - 1) // sd + 1
        yp = F.pad(y, (0, 0, 0, 0, c1, c1 * (1 + sd * (d2 - 1) + 2 - (nd + 1))))
        # the windows side by side in channels, (B, D2 * 3 C1, H1, W1) -> (B * D2, 3 C1, ...)
        win = torch.cat([yp[:, c1 * sd * j : c1 * (sd * j + 3)] for j in range(d2)], dim=1)
        y = torch.relu(
            F.conv2d(win.reshape(-1, 3 * c1, h1, w1), self.w_c3, self.b_c3, padding=1)
        )
        # (B * D2, C2, H1, W1) -> (B, D2 * C2, H1, W1): channels ordered (depth, C)
        y = y.reshape(-1, d2 * c2, h1, w1)
        y = torch.relu(F.conv2d(y, self.w_col, self.b_col))
        f = torch.cat([y, top], dim=1)
        z = self.head(torch.relu(self.fc(torch.flatten(self.body(f), 1))))
        n = N_SECTORS
        return {"logits": z[:, :n], "offset": z[:, n : 2 * n], "dxy_cm": z[:, 2 * n :]}

    def front_cells(
        self, grids: Sequence[SparseGrid]
    ) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        """The patch layer and the bird's-eye occupancy on B crops' occupied cells
        (:func:`posevox.nets.fronts.rotation_front`): (y, top) of :meth:`forward_patches`."""
        c1 = self.w_patch.shape[0] // self.nd
        w = self.w_patch[:c1].detach().cpu().numpy()
        b = self.b_patch[:c1].detach().cpu().numpy()
        fr = [rotation_front(g, self.k1, w, b) for g in grids]
        return np.stack([f[0] for f in fr]), np.stack([f[1] for f in fr])

    def forward_cells(self, grids: Sequence[SparseGrid]) -> Outputs:
        """:meth:`forward` on B crops given as their occupied cells."""
        y, top = self.front_cells(grids)
        dev = self.w_patch.device
        return self.forward_patches(torch.from_numpy(y).to(dev), torch.from_numpy(top).to(dev))

    def decode_np(self, out: Arrays, dtype: type[np.floating] | None = None) -> Arrays:
        """As :meth:`FastRotationNet.decode_np`."""
        return self.original.decode_np(out, dtype)


class _Conv2dReLU(nn.Module):
    def __init__(self, conv: Any, w: torch.Tensor, b: torch.Tensor) -> None:
        super().__init__()
        self.conv = nn.Conv2d(
            conv.in_channels, conv.out_channels, conv.kernel_size, stride=conv.stride,
            padding=conv.padding, dilation=conv.dilation, bias=True,
        )
        self.conv.weight = nn.Parameter(w, requires_grad=False)
        self.conv.bias = nn.Parameter(b, requires_grad=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.relu(self.conv(x))


def _fused_2d(body: nn.Sequential) -> nn.Sequential:
    layers: list[nn.Module] = []
    for block in body:
        conv, w, b = _block(block)
        layers.append(_Conv2dReLU(conv, w, b))
    return nn.Sequential(*layers)


@overload
def for_inference(net: FastTranslationNet) -> FusedTranslationNet: ...


@overload
def for_inference(net: FastRotationNet) -> FusedRotationNet: ...


@overload
def for_inference(net: TranslationNet) -> TranslationNet: ...


@overload
def for_inference(net: RotationNet) -> RotationNet: ...


def for_inference(net: TranslationNet | RotationNet) -> TranslationNet | RotationNet:
    """The inference form of a stage net (see the module docstring), in eval mode on the net's
    device; nets other than the ``fast`` ones come back as they are."""
    if isinstance(net, FastTranslationNet):
        return FusedTranslationNet(net.eval()).to(net.device).eval()
    if isinstance(net, FastRotationNet):
        return FusedRotationNet(net.eval()).to(net.device).eval()
    return net
