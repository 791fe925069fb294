"""The fit loop of both training stages: epochs, validation, early stopping, the kept epoch.

A stage gives its loss (`Loss`: one epoch of optimisation, the validation score, the parts an
epoch changes). `fit` runs up to ``epochs`` epochs; where the run holds out grasps it scores
them every ``val_every`` epochs and at the last, keeps the parts `Loss.kept` of the best score
(the first of equal ones) and stops ``patience`` epochs after it; without held-out grasps it
keeps the last epoch. Training checkpoints (`resume`): every ``Phase.due`` epoch the state of
every part, the early-stopping record and the last loss are written, and a resumed phase
continues from them, so the loop computes what it would have uninterrupted.
"""

from __future__ import annotations

import copy
import math
from typing import Any, Protocol

import torch
from tqdm import tqdm

from trendid_ros.core.model.resume import Phase, load_state, state_of


class Loss(Protocol):
    """What `fit` trains: a stage's loss and everything its optimisation changes."""

    parts: dict[str, Any]
    """Every part an epoch changes (modules, optimiser, schedule, generator, tensors)."""
    kept: tuple[str, ...]
    """The parts whose values at the best epoch the fit keeps."""
    validates: bool
    """Whether there are held-out grasps to score (else the last epoch is kept)."""

    def step(self) -> float:
        """Train one epoch; its loss (for the record and the progress bar)."""

    def score(self) -> float:
        """The validation score of the parts as they are (lower is better; no gradient)."""


def fit(
    loss: Loss,
    epochs: int,
    val_every: int,
    patience: int,
    phase: Phase,
    progress: bool,
    stage: str,
) -> tuple[int, float, float]:
    """Fit ``loss`` (module docstring): (epoch kept, its validation score, last epoch's loss).

    ``progress``: show a progress bar titled 'train ``stage``'.
    """
    kept = {k: loss.parts[k] for k in loss.kept}
    best: tuple[float, int, dict[str, Any] | None] = (math.inf, 0, copy.deepcopy(state_of(kept)))
    last, first = math.nan, 0
    with tqdm(total=epochs, desc=f'train {stage}', unit='epoch', disable=not progress) as bar:
        loop = phase.restore(loss.parts)
        if loop is not None:
            best, last, first = loop['best'], loop['loss'], int(loop['epoch'])
            bar.update(first)
        for epoch in range(first + 1, epochs + 1):
            last = loss.step()
            bar.update(1)
            if not loss.validates:
                best = (math.nan, epoch, None)
            elif epoch % val_every == 0 or epoch == epochs:
                with torch.no_grad():
                    val = loss.score()
                if val < best[0]:
                    best = (val, epoch, copy.deepcopy(state_of(kept)))
                bar.set_postfix(loss=f'{last:.3f}', val_nll2=f'{val:.3f}')
                if epoch - best[1] >= patience:
                    bar.update(epochs - epoch)
                    break
            if phase.due(epoch):
                phase.save(epoch, loss.parts, best=best, loss=last)
    if best[2] is not None:
        load_state(kept, best[2])
    return best[1], best[0], last
