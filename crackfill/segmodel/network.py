"""DeepLabV3+ with a light MobileNetV2-style backbone, written with torch.nn only.

The shape follows Chen et al., *Encoder-Decoder with Atrous Separable Convolution* (the
DeepLabV3+ of the paper): an encoder at output stride 16 ending in atrous spatial pyramid
pooling (ASPP), and a decoder that upsamples it, joins the stride-4 backbone features and
upsamples to the image. Two changes suit cracks on a CPU:

- the backbone is a narrow MobileNetV2 (inverted residuals, expansion 4, depthwise
  separable everywhere) and the ASPP branches are depthwise separable, so a 1920x1080 frame
  runs in well under a second on two cores;
- the decoder has one more, narrow step at stride 2 that joins the stem's features: cracks
  are one to five pixels wide in the photographs, and a stride-4 map upsampled bilinearly
  smears them beyond the 2-pixel matching tolerance.

The network maps ``(N, 3, H, W)`` float images (RGB in [0, 1] normalised by :data:`MEAN` and
:data:`STD`), H and W multiples of 32, to ``(N, 1, H, W)`` crack logits.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

__all__ = ["MEAN", "STD", "CrackDeepLab", "count_parameters"]

MEAN = (0.485, 0.456, 0.406)
"""RGB mean of the [0, 1] image, subtracted before the network (the ImageNet convention)."""
STD = (0.229, 0.224, 0.225)
"""RGB standard deviation the centred image is divided by."""

# (expansion, out channels, repeats, stride) of the inverted-residual stages after the stem.
BACKBONE = (
    (1, 16, 1, 1),   # stride 2: the stem's features, joined by the last decoder step
    (4, 24, 2, 2),   # stride 4: the low-level features of DeepLabV3+
    (4, 32, 3, 2),   # stride 8
    (4, 64, 3, 2),   # stride 16
    (4, 96, 2, 1),   # stride 16, dilated context
)
ASPP_RATES = (3, 6, 9)
"""Atrous rates at stride 16; smaller than DeepLab's (6, 12, 18) for 256-px training crops."""


def _conv_bn(cin: int, cout: int, k: int = 1, stride: int = 1, groups: int = 1,
             dilation: int = 1, act: bool = True) -> nn.Sequential:
    pad = dilation * (k - 1) // 2
    layers = [nn.Conv2d(cin, cout, k, stride, pad, dilation=dilation, groups=groups, bias=False),
              nn.BatchNorm2d(cout)]
    if act:
        layers.append(nn.ReLU6(inplace=True))
    return nn.Sequential(*layers)


def _separable(cin: int, cout: int, dilation: int = 1) -> nn.Sequential:
    """3x3 depthwise (optionally atrous) then 1x1 pointwise, each with BN and ReLU6."""
    return nn.Sequential(_conv_bn(cin, cin, 3, groups=cin, dilation=dilation),
                         _conv_bn(cin, cout, 1))


class _InvertedResidual(nn.Module):
    def __init__(self, cin: int, cout: int, stride: int, expansion: int, dilation: int = 1):
        super().__init__()
        mid = cin * expansion
        layers = [] if expansion == 1 else [_conv_bn(cin, mid, 1)]
        layers += [_conv_bn(mid, mid, 3, stride, groups=mid, dilation=dilation),
                   _conv_bn(mid, cout, 1, act=False)]
        self.body = nn.Sequential(*layers)
        self.residual = stride == 1 and cin == cout

    def forward(self, x):
        y = self.body(x)
        return x + y if self.residual else y


class _ASPP(nn.Module):
    def __init__(self, cin: int, cout: int, rates=ASPP_RATES):
        super().__init__()
        self.branches = nn.ModuleList(
            [_conv_bn(cin, cout, 1)] + [_separable(cin, cout, r) for r in rates])
        self.pool = _conv_bn(cin, cout, 1)
        self.project = _conv_bn(cout * (len(rates) + 2), cout, 1)

    def forward(self, x):
        parts = [b(x) for b in self.branches]
        pooled = self.pool(F.adaptive_avg_pool2d(x, 1))
        parts.append(pooled.expand(-1, -1, x.shape[2], x.shape[3]))
        return self.project(torch.cat(parts, dim=1))


class CrackDeepLab(nn.Module):
    """DeepLabV3+ for crack segmentation: ``(N, 3, H, W)`` image -> ``(N, 1, H, W)`` logits.

    Parameters
    ----------
    aspp_channels, decoder_channels, fine_channels : int
        Widths of the ASPP output, of the stride-4 decoder and of the stride-2 step.

    Examples
    --------
    >>> import torch
    >>> net = CrackDeepLab().eval()
    >>> net(torch.zeros(1, 3, 64, 96)).shape
    torch.Size([1, 1, 64, 96])
    """

    def __init__(self, aspp_channels: int = 64, decoder_channels: int = 48,
                 fine_channels: int = 24):
        super().__init__()
        self.stem = _conv_bn(3, 16, 3, stride=2)
        stages, cin, stride = [], 16, 2
        for expansion, cout, repeats, s in BACKBONE:
            blocks = []
            dilation = 2 if stride == 16 and s == 1 else 1  # keep stride 16, widen the view
            for i in range(repeats):
                blocks.append(_InvertedResidual(cin, cout, s if i == 0 else 1, expansion,
                                                dilation))
                cin = cout
            stride *= s
            stages.append(nn.Sequential(*blocks))
        self.stages = nn.ModuleList(stages)
        self.aspp = _ASPP(cin, aspp_channels)
        low4, low2 = BACKBONE[1][1], BACKBONE[0][1]
        self.low4 = _conv_bn(low4, 24, 1)
        self.decode4 = nn.Sequential(_separable(aspp_channels + 24, decoder_channels),
                                     _separable(decoder_channels, decoder_channels))
        self.low2 = _conv_bn(low2, 8, 1)
        self.decode2 = _separable(decoder_channels + 8, fine_channels)
        self.head = nn.Conv2d(fine_channels, 1, 1)

    def forward(self, x):
        f2 = self.stages[0](self.stem(x))
        f4 = self.stages[1](f2)
        f = f4
        for stage in self.stages[2:]:
            f = stage(f)
        f = F.interpolate(self.aspp(f), scale_factor=4.0, mode="bilinear", align_corners=False)
        f = self.decode4(torch.cat([f, self.low4(f4)], dim=1))
        f = F.interpolate(f, scale_factor=2.0, mode="bilinear", align_corners=False)
        f = self.decode2(torch.cat([f, self.low2(f2)], dim=1))
        return F.interpolate(self.head(f), scale_factor=2.0, mode="bilinear",
                             align_corners=False)


def count_parameters(net: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in net.parameters() if p.requires_grad)
