"""Feature extractor F: a small MobileNet-style CNN on the normalised depth image.

    stem:   conv3x3(2 -> c_0, stride 2) -> BN -> ReLU6
    block:  dwconv3x3(c_k, stride s_k) -> BN -> ReLU6 -> conv1x1(c_k -> c_k+1) -> BN -> ReLU6
            (depthwise-separable; s_k = 2 except the last block, s = 1)
    head:   conv1x1(c_last -> bottleneck) -> ReLU6 -> flatten (keeps where the relief is
            relative to the centred gripper footprint) -> linear -> f_cnn (feature_dim)

The feature vector f starts with f_cnn (`inputs`: then the surface level of `preprocess` and,
with volumes, the footprint volumes).
"""

from __future__ import annotations

import torch
from torch import nn

from trendid_ros.core.model.config import ModelConfig


def _separable(c_in: int, c_out: int, stride: int) -> nn.Sequential:
    """Depthwise 3x3 then pointwise 1x1 convolution, each with BN and ReLU6."""
    return nn.Sequential(
        nn.Conv2d(c_in, c_in, 3, stride=stride, padding=1, groups=c_in, bias=False),
        nn.BatchNorm2d(c_in),
        nn.ReLU6(inplace=True),
        nn.Conv2d(c_in, c_out, 1, bias=False),
        nn.BatchNorm2d(c_out),
        nn.ReLU6(inplace=True),
    )


class FeatureCNN(nn.Module):
    """F: (B, 2, S, S) normalised image -> (B, feature_dim) features (module formulas)."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        ch = cfg.channels
        layers: list[nn.Module] = [
            nn.Conv2d(2, ch[0], 3, stride=2, padding=1, bias=False),
            nn.BatchNorm2d(ch[0]),
            nn.ReLU6(inplace=True),
        ]
        side = cfg.input_px // 2
        for k in range(len(ch) - 1):
            stride = 2 if k < len(ch) - 2 else 1
            layers.append(_separable(ch[k], ch[k + 1], stride))
            side = (side + stride - 1) // stride
        layers += [nn.Conv2d(ch[-1], cfg.bottleneck, 1), nn.ReLU6(inplace=True)]
        self.body = nn.Sequential(*layers)
        self.out = nn.Linear(cfg.bottleneck * side * side, cfg.feature_dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """f_cnn = out(flatten(body(x)))."""
        out: torch.Tensor = self.out(self.body(x).flatten(1))
        return out
