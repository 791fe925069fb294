"""An inference copy of F: the same function with fewer and cheaper operations on the CPU.

Built once from the frozen F (`GraspModel` uses it for `features`; F itself stays as trained):

- every BatchNorm is folded into the convolution before it (``fuse_conv_bn_eval``):
  W' = W g / sqrt(v + e), b' = (b - m) g / sqrt(v + e) + beta per output channel;
- every depthwise convolution (groups = input channels) becomes the dense convolution with
  the block-diagonal weight W'[o, c] = W[o, 0] if c = o // (out / in), else 0 (at these map
  sizes oneDNN's depthwise kernel costs ~115 us a call, the dense one 35-50 us).

The outputs equal F's to float32 rounding (about 1e-6).
"""

from __future__ import annotations

import copy

import torch
from torch import nn
from torch.nn.utils.fusion import fuse_conv_bn_eval

from trendid_ros.core.model.extractor import FeatureCNN


def _dense(conv: nn.Conv2d) -> nn.Conv2d:
    """The dense convolution equal to a depthwise one (the convolution itself otherwise)."""
    if conv.groups == 1 or conv.groups != conv.in_channels:
        return conv
    c_in, c_out = conv.in_channels, conv.out_channels
    k_h, k_w = conv.weight.shape[-2:]
    weight = torch.zeros(c_out, c_in, k_h, k_w, dtype=conv.weight.dtype)
    out = torch.arange(c_out)
    weight[out, out // (c_out // c_in)] = conv.weight[:, 0]
    dense = copy.deepcopy(conv)
    dense.groups = 1
    dense.weight = nn.Parameter(weight, requires_grad=False)
    return dense


def _fold(seq: nn.Sequential) -> nn.Sequential:
    """Conv + BatchNorm pairs folded, depthwise convolutions made dense, recursively."""
    mods = list(seq.children())
    out: list[nn.Module] = []
    i = 0
    while i < len(mods):
        m = mods[i]
        nxt = mods[i + 1] if i + 1 < len(mods) else None
        if isinstance(m, nn.Sequential):
            out.append(_fold(m))
        elif isinstance(m, nn.Conv2d) and isinstance(nxt, nn.BatchNorm2d):
            out.append(_dense(fuse_conv_bn_eval(m, nxt)))
            i += 1
        elif isinstance(m, nn.Conv2d):
            out.append(_dense(m))
        else:
            out.append(m)
        i += 1
    return nn.Sequential(*out)


def inference_copy(extractor: FeatureCNN) -> FeatureCNN:
    """A frozen copy of F computing the same features faster (module docstring)."""
    fast = copy.deepcopy(extractor).eval()
    with torch.no_grad():
        fast.body = _fold(fast.body)
    return fast.requires_grad_(False)
