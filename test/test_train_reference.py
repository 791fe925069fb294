"""Training gives today's weights: a tiny training against the models a4f3c7d's code trained.

The reference (test/data/train_reference_*.pt, written by ``python
test/test_train_reference.py --write`` at commit a4f3c7d, before training.py was split into
the fit loop and its hooks) holds every trained number of a tiny inputs-``auto`` training
(both candidates' stages 1 and 2, the selection, the pick on all sessions) and of a
``trend_dim`` 0 model over its F. torch's CPU kernels differ between instruction sets (AVX2,
AVX-512) and so do the last bits of their sums, so equality is exact (tolerance 0) on a
machine with the recording one's CPU (capability, model name, feature flags, L2 cache size:
train_reference.json) and within `REL` elsewhere.
"""

from __future__ import annotations

import hashlib
import json
import sys
from dataclasses import replace
from pathlib import Path

import pytest
import torch

from trendid_ros.core.model import GraspModel, ModelConfig, TrainConfig
from trendid_ros.core.model.select_inputs import select_and_train
from trendid_ros.core.model.selection import SelectionConfig
from trendid_ros.core.model.training import train_model
from trendid_ros.core.session import Session
from trendid_ros.core.sim import SimConfig, generate_dataset

DATA = Path(__file__).parent / 'data'
SIM = SimConfig(seed=7, sessions_per_material=2, grasps_per_session=12)
"""4 sessions of 12 grasps."""
TRAIN = TrainConfig(
    model=ModelConfig(inputs='auto'),
    seed=3,
    stage1_epochs=2,
    stage2_epochs=20,
    val_every=5,
    selection=SelectionConfig(inputs=('volume', 'both'), cnn_noise=(0.0,)),
)
"""Inputs auto over volume and both (the candidates a4f3c7d had: ``law`` came later and has
its own tests, test_model_law_head.py), two stage-1 epochs, 20 stage-2 epochs."""
REL = 0.05
"""Bound on max |trained - reference| of a tensor on another CPU, as a share of the tensor's
largest |entry|. Measured on the recording machine (AMD EPYC, AVX-512), its scalar kernels
(ATEN_CPU_CAPABILITY=default ONEDNN_MAX_CPU_ISA=SSE41) against its AVX-512 ones: 0.34% (auto),
2.7% (trend_dim 0: G over 20 epochs from a fresh start); AVX2 ones: 0 (identical)."""


def machine() -> dict[str, str]:
    """What decides the float kernels' last bits: the CPU (capability, model, flags, L2)."""
    lines = Path('/proc/cpuinfo').read_text().splitlines()
    info = {k.strip(): v.strip() for k, v in (ln.split(':', 1) for ln in lines if ':' in ln)}
    l2 = Path('/sys/devices/system/cpu/cpu0/cache/index2/size')
    return {
        'capability': torch.backends.cpu.get_cpu_capability(),
        'cpu': info.get('model name', ''),
        'flags': hashlib.sha256(info.get('flags', '').encode()).hexdigest()[:16],
        'l2': l2.read_text().strip() if l2.is_file() else '',
    }


def trained() -> tuple[GraspModel, GraspModel]:
    """The tiny auto model and the trend_dim 0 model over its F (one torch thread)."""
    torch.set_num_threads(1)
    sessions: list[Session] = generate_dataset(SIM)
    auto = select_and_train(sessions, TRAIN)
    flat_tc = replace(TRAIN, model=replace(TRAIN.model, trend_dim=0))
    return auto, train_model(sessions, flat_tc, base=auto)


def numbers(m: GraspModel) -> dict[str, torch.Tensor]:
    """Every trained number of a model, by name."""
    out = {f'F.{k}': v for k, v in m.extractor.state_dict().items()}
    out.update({f'G.{k}': v for k, v in m.head.state_dict().items()})
    out.update(mean=m.feature_mean, std=m.feature_std)
    out.update(prior_mean=torch.tensor(m.prior.mean), prior_cov=torch.tensor(m.prior.cov))
    out.update({f'trend.{s.name}': torch.tensor(s.states) for s in m.sessions})
    return out


def test_training_gives_the_reference_weights() -> None:
    meta = json.loads((DATA / 'train_reference.json').read_text())
    exact = machine() == meta['machine']
    for model, name in zip(trained(), ('auto', 'flat'), strict=True):
        ref = GraspModel.load(DATA / f'train_reference_{name}.pt')
        if exact:
            assert model.config == ref.config
        for field, value in ref.config.to_dict().items():  # sigma_scale: 4e-5 apart measured
            ok = model.config.to_dict()[field]
            assert ok == (pytest.approx(value, rel=1e-3) if isinstance(value, float) else value)
        got, want = numbers(model), numbers(ref)
        assert got.keys() == want.keys()
        for key, value in want.items():
            if exact:
                assert torch.equal(got[key], value), f'{name} {key} differs on this machine'
            elif value.numel():
                scale = float(value.abs().max())
                assert float((got[key] - value).abs().max()) <= REL * scale, f'{name} {key}'

        if model.selection is not None:
            assert ref.selection is not None
            assert model.selection.chosen == ref.selection.chosen


if __name__ == '__main__' and sys.argv[1:] == ['--write']:
    for model, name in zip(trained(), ('auto', 'flat'), strict=True):
        model.save(DATA / f'train_reference_{name}.pt')
    (DATA / 'train_reference.json').write_text(json.dumps({'machine': machine()}, indent=1))
