"""The decision-speed fix: F's inference copy computes F's features, with no BN or depthwise op."""

from __future__ import annotations

import dataclasses

import pytest
import torch
from torch import nn

from trendid_ros.core.model.config import ModelConfig
from trendid_ros.core.model.extractor import FeatureCNN
from trendid_ros.core.model.inference import inference_copy


def _trained_like(cfg: ModelConfig, seed: int) -> FeatureCNN:
    """F with random weights and random BatchNorm statistics and affine terms, in eval mode."""
    gen = torch.Generator().manual_seed(seed)
    f = FeatureCNN(cfg)
    with torch.no_grad():
        for m in f.modules():
            if isinstance(m, nn.BatchNorm2d):
                c = m.num_features
                m.running_mean.copy_(torch.randn(c, generator=gen))
                m.running_var.copy_(0.1 + torch.rand(c, generator=gen))
                m.weight.copy_(torch.randn(c, generator=gen))
                m.bias.copy_(torch.randn(c, generator=gen))
    return f.eval()


@pytest.mark.parametrize('seed', [0, 1, 2])
@pytest.mark.parametrize('batch', [1, 7])
def test_inference_copy_equals_f(seed: int, batch: int) -> None:
    cfg = ModelConfig()
    f = _trained_like(cfg, seed)
    fast = inference_copy(f)
    x = torch.randn(
        batch, 2, cfg.input_px, cfg.input_px, generator=torch.Generator().manual_seed(9)
    )
    with torch.no_grad():
        want, got = f(x), fast(x)
    assert torch.allclose(got, want, rtol=1e-5, atol=1e-5), (got - want).abs().max()


def test_inference_copy_has_no_batchnorm_nor_grouped_conv_and_leaves_f_alone() -> None:
    cfg = dataclasses.replace(ModelConfig(), channels=(8, 16, 24))
    f = _trained_like(cfg, 3)
    before = {k: v.clone() for k, v in f.state_dict().items()}
    fast = inference_copy(f)
    kinds = [m for m in fast.modules() if isinstance(m, nn.BatchNorm2d)]
    grouped = [m for m in fast.modules() if isinstance(m, nn.Conv2d) and m.groups != 1]
    assert not kinds and not grouped
    assert not any(p.requires_grad for p in fast.parameters())
    after = f.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)
    assert any(isinstance(m, nn.BatchNorm2d) for m in f.modules())
