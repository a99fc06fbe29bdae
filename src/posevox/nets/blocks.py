"""Building blocks: 3D convolutions, the paper's 3D-2D convolution, hand-written 2D backbones."""

from __future__ import annotations

import torch
from torch import nn

from posevox.errors import InputError

__all__ = ["AlexNet2d", "Collapse3d2d", "Conv2dBlock", "Conv3dBlock", "check_grid_batch"]


def check_grid_batch(x: torch.Tensor, channels: int, dhw: tuple[int, int, int], name: str) -> None:
    """Raise :class:`InputError` unless ``x`` is a float (B, channels, D, H, W) batch."""
    if x.ndim != 5 or x.shape[1] != channels or tuple(x.shape[2:]) != tuple(dhw):
        raise InputError(
            f"{name}: expected a (B, {channels}, {dhw[0]}, {dhw[1]}, {dhw[2]}) grid batch, "
            f"got {tuple(x.shape)}"
        )
    if not torch.is_floating_point(x):
        raise InputError(f"{name}: expected a float grid batch, got {x.dtype}")


class Conv3dBlock(nn.Sequential):
    """Conv3d + (optional) BatchNorm3d + ReLU."""

    def __init__(
        self,
        c_in: int,
        c_out: int,
        kernel: int | tuple[int, int, int] = 3,
        stride: int | tuple[int, int, int] = 1,
        padding: int | tuple[int, int, int] = 1,
        norm: bool = True,
    ) -> None:
        layers: list[nn.Module] = [
            nn.Conv3d(c_in, c_out, kernel, stride=stride, padding=padding, bias=not norm)
        ]
        if norm:
            layers.append(nn.BatchNorm3d(c_out))
        layers.append(nn.ReLU(inplace=True))
        super().__init__(*layers)


class Conv2dBlock(nn.Sequential):
    """Conv2d + (optional) BatchNorm2d + ReLU."""

    def __init__(
        self,
        c_in: int,
        c_out: int,
        kernel: int = 3,
        stride: int = 1,
        padding: int | None = None,
        dilation: int = 1,
        norm: bool = True,
    ) -> None:
        pad = dilation * (kernel // 2) if padding is None else padding
        layers: list[nn.Module] = [
            nn.Conv2d(
                c_in, c_out, kernel, stride=stride, padding=pad, dilation=dilation, bias=not norm
            )
        ]
        if norm:
            layers.append(nn.BatchNorm2d(c_out))
        layers.append(nn.ReLU(inplace=True))
        super().__init__(*layers)


class Collapse3d2d(nn.Module):
    """The paper's 3D-2D convolution: a Conv3d whose kernel depth equals the input depth, then a
    squeeze of the depth axis, so that (B, C, D, H, W) becomes (B, C_out, H', W') and any 2D
    backbone can follow. Information along depth (z, the height above the bench) is encoded in
    the output channels.

    Args:
        c_in, c_out: channels.
        depth: the input depth D (the kernel depth).
        kernel_hw: the kernel size in H and W (the paper's is not given; 1 and 3 are typical).
        stride_hw: stride in H and W.
    """

    def __init__(
        self,
        c_in: int,
        c_out: int,
        depth: int,
        kernel_hw: int = 1,
        stride_hw: int = 1,
        norm: bool = True,
    ) -> None:
        super().__init__()
        self.depth = depth
        self.conv = nn.Conv3d(
            c_in,
            c_out,
            (depth, kernel_hw, kernel_hw),
            stride=(1, stride_hw, stride_hw),
            padding=(0, kernel_hw // 2, kernel_hw // 2),
            bias=not norm,
        )
        self.norm = nn.BatchNorm2d(c_out) if norm else nn.Identity()
        self.act = nn.ReLU(inplace=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, C, D, H, W) -> (B, C_out, H', W')."""
        if x.ndim != 5 or x.shape[2] != self.depth:
            raise InputError(
                f"3D-2D conv: expected (B, C, {self.depth}, H, W), got {tuple(x.shape)}"
            )
        y: torch.Tensor = self.conv(x).squeeze(2)
        return self.act(self.norm(y))


class AlexNet2d(nn.Module):
    """An AlexNet-style 2D backbone (Krizhevsky et al. 2012) sized for small bird's-eye maps: five
    convolutions with max pooling after the first, second and fifth, then adaptive pooling to a
    fixed map and two fully connected layers with dropout. ``width`` scales the channels (AlexNet:
    96, 256, 384, 384, 256 at width 1.0); the first layer uses a 5x5 stride-1 kernel instead of
    11x11 stride 4 because the inputs are 50 x 100 or 60 x 60 cells, not 224 x 224 pixels.
    """

    def __init__(
        self, c_in: int, width: float = 1.0, fc: int = 1024, pool_hw: tuple[int, int] = (3, 3)
    ) -> None:
        super().__init__()
        c = [max(8, round(v * width)) for v in (96, 256, 384, 384, 256)]
        self.features = nn.Sequential(
            nn.Conv2d(c_in, c[0], 5, stride=1, padding=2),
            nn.ReLU(inplace=True),
            nn.MaxPool2d(3, stride=2, padding=1),
            nn.Conv2d(c[0], c[1], 5, padding=2),
            nn.ReLU(inplace=True),
            nn.MaxPool2d(3, stride=2, padding=1),
            nn.Conv2d(c[1], c[2], 3, padding=1),
            nn.ReLU(inplace=True),
            nn.Conv2d(c[2], c[3], 3, padding=1),
            nn.ReLU(inplace=True),
            nn.Conv2d(c[3], c[4], 3, padding=1),
            nn.ReLU(inplace=True),
            nn.MaxPool2d(3, stride=2, padding=1),
        )
        self.pool = nn.AdaptiveAvgPool2d(pool_hw)
        self.classifier = nn.Sequential(
            nn.Dropout(0.5),
            nn.Linear(c[4] * pool_hw[0] * pool_hw[1], fc),
            nn.ReLU(inplace=True),
            nn.Dropout(0.5),
            nn.Linear(fc, fc),
            nn.ReLU(inplace=True),
        )
        self.out_features = fc

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, C, H, W) -> (B, fc)."""
        y: torch.Tensor = self.classifier(torch.flatten(self.pool(self.features(x)), 1))
        return y
