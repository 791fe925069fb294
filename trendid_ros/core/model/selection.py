"""Picking the model inputs on training sessions only: the rule, its options and its record.

Inputs ``auto`` (`config.AUTO_INPUTS`) train every candidate of `SelectionConfig` (an
inputs value and, for inputs with the CNN, a ``cnn_noise_std`` of the grid) on the training
sessions less a held-out share of whole sessions, run each candidate online on the held-out
sessions as the node runs (`TrendTracker`: the first ``shots`` grasps as one batch, then
predict each grasp before its update) and keep the candidate with the lowest pooled NLL

    NLL = (1/n) sum_i [(y_i - mu_i)^2 / (2 sigma_i^2) + log(2 pi sigma_i^2) / 2]

over the held-out sessions' grasps i >= shots (ties: the first in candidate order). The pick
is then trained on all the sessions. Sessions are held out, not grasps of the training
sessions: what the model must do is predict new sessions, and the within-session validation
grasps (``val_frac``) are predicted at their own session's trained Trend, which hides a G that
has learnt the training sessions rather than the material (their NLL is recorded beside the
rule's, ``val_nll2``, but picks nothing). The held-out sessions are those of
`evaluation.tuning.inner_split` for the same count and seed (the competitors' inner split).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from trendid_ros.core.model.config import MODEL_INPUTS, ModelConfig
from trendid_ros.core.model.errors import ModelConfigError, ModelInputError

RULE = 'lowest pooled online NLL on held-out training sessions'
"""The selection rule in words (module docstring), recorded with every selection."""


@dataclass(frozen=True)
class SelectionConfig:
    """Candidates and held-out sessions of inputs ``auto`` (module docstring)."""

    inputs: tuple[str, ...] = ('volume', 'both', 'law')
    """Candidate inputs (`MODEL_INPUTS` values), in tie-break order (``law``, the newest, last:
    it wins only by a lower NLL). ``cnn`` is not a default
    candidate: it sees a part of what ``both`` sees, less the volume the weight follows, and
    it would add a third CNN training (~4 s); it remains the layout for sessions without a
    cell calibration (give it, or add it here)."""
    cnn_noise: tuple[float, ...] = (0.0, 0.25, 0.5, 1.0)
    """Candidate ``TrainConfig.cnn_noise_std`` of each candidate inputs that use the CNN
    (stage 1 is trained once per inputs and shared by its noise levels)."""
    held_out_frac: float = 0.2
    """Share of the training sessions held out: max(1, round(frac x S)) sessions (4 of 18)."""
    shots: int = 5
    """Grasps of a held-out session learnt as one batch before its first scored prediction
    (the evaluation's M)."""

    def __post_init__(self) -> None:
        if not self.inputs or len(set(self.inputs)) != len(self.inputs):
            raise ModelConfigError(f'selection inputs must be distinct and given: {self.inputs}')
        bad = [i for i in self.inputs if i not in MODEL_INPUTS]
        if bad:
            raise ModelConfigError(f'selection inputs {bad} are not among {MODEL_INPUTS}')
        if (
            not self.cnn_noise
            or min(self.cnn_noise) < 0
            or len(set(self.cnn_noise)) != len(self.cnn_noise)
        ):
            raise ModelConfigError(f'cnn_noise must be distinct stds >= 0: {self.cnn_noise}')
        if not 0 < self.held_out_frac < 1 or self.shots < 0:
            raise ModelConfigError('need 0 < held_out_frac < 1 and shots >= 0')

    def candidates(self) -> tuple[tuple[str, float], ...]:
        """(inputs, cnn_noise_std) of every candidate, in tie-break order."""
        out: list[tuple[str, float]] = []
        for inputs in self.inputs:
            cnn = ModelConfig(inputs=inputs).uses_cnn
            out.extend((inputs, float(s)) for s in (self.cnn_noise if cnn else (0.0,)))
        return tuple(out)

    def held_out(self, n_sessions: int) -> int:
        """Sessions held out of n (module docstring); ModelInputError if too few to split."""
        k = max(1, round(self.held_out_frac * n_sessions))
        if n_sessions - k < 2:
            raise ModelInputError(
                f"inputs 'auto' hold out {k} of {n_sessions} training sessions to pick the "
                'inputs and need at least 2 left to train on: give more sessions or the inputs '
                '(both, volume or cnn)'
            )
        return k


def inner_split(n_sessions: int, held_out: int, seed: int) -> tuple[list[int], list[int]]:
    """Positions (trained on, held out) of n sessions, as `evaluation.tuning.inner_split`."""
    order = np.random.default_rng(seed + 7919).permutation(n_sessions)
    return sorted(int(i) for i in order[held_out:]), sorted(int(i) for i in order[:held_out])


@dataclass(frozen=True)
class CandidateScore:
    """One candidate of a selection and what it scored."""

    inputs: str
    """Its ``ModelConfig.inputs``."""
    cnn_noise_std: float
    """Its ``TrainConfig.cnn_noise_std``."""
    held_out_nll: float
    """Pooled online NLL on the held-out sessions, nats per grasp (the rule's score)."""
    held_out_mae_g: float
    """Pooled online MAE on the held-out sessions, g."""
    held_out_coverage90: float
    """Share of the held-out grasps inside the predicted 90% interval."""
    val_nll2: float
    """Stage 2's within-session validation score of the candidate (2x NLL in weight units at
    the trained Trends; NaN without validation grasps): recorded, picks nothing."""
    rejected: int
    """Online updates on the held-out sessions that diverged and were rolled back."""

    def to_dict(self) -> dict[str, Any]:
        """Plain values (what a checkpoint stores)."""
        return {
            'inputs': self.inputs,
            'cnn_noise_std': self.cnn_noise_std,
            'held_out_nll': self.held_out_nll,
            'held_out_mae_g': self.held_out_mae_g,
            'held_out_coverage90': self.held_out_coverage90,
            'val_nll2': self.val_nll2,
            'rejected': self.rejected,
        }


@dataclass(frozen=True)
class ModelSelection:
    """What inputs ``auto`` chose and why: recorded in the model and its checkpoint."""

    candidates: tuple[CandidateScore, ...]
    """Every candidate with its scores, in tie-break order."""
    chosen: int
    """Index of the chosen candidate (lowest ``held_out_nll``)."""
    held_out: tuple[str, ...]
    """Names of the held-out training sessions."""
    inner_sessions: int
    """Training sessions the candidates were trained on (the rest of them)."""
    shots: int
    """Batch-learnt grasps of each held-out session before its first scored prediction."""
    seconds: float
    """Wall time of the selection (candidates trained and scored; not the final training)."""
    rule: str = RULE
    """The rule in words (`RULE`)."""

    def __post_init__(self) -> None:
        if not 0 <= self.chosen < len(self.candidates):
            raise ModelConfigError(
                f'selection: chosen {self.chosen} is not one of {len(self.candidates)} candidates'
            )

    @property
    def picked(self) -> CandidateScore:
        """The chosen candidate."""
        return self.candidates[self.chosen]

    def summary(self) -> str:
        """One line: the pick, its score and the others'."""
        rows = ', '.join(
            f'{c.inputs}/{c.cnn_noise_std:g} {c.held_out_nll:.3f}' for c in self.candidates
        )
        p, n = self.picked, len(self.held_out)
        return (
            f'selected inputs {p.inputs} (cnn_noise_std {p.cnn_noise_std:g}): held-out NLL '
            f'{p.held_out_nll:.3f} on {n} of {n + self.inner_sessions} training sessions held '
            f'out [{rows}]'
        )

    def to_dict(self) -> dict[str, Any]:
        """Plain values (what a checkpoint stores under ``selection``)."""
        return {
            'rule': self.rule,
            'chosen': self.chosen,
            'held_out': list(self.held_out),
            'inner_sessions': self.inner_sessions,
            'shots': self.shots,
            'seconds': self.seconds,
            'candidates': [c.to_dict() for c in self.candidates],
        }

    @staticmethod
    def from_dict(raw: object) -> ModelSelection:
        """Inverse of `to_dict`; ModelConfigError naming what is missing or mistyped."""
        if not isinstance(raw, dict):
            raise ModelConfigError(f'selection must be a dict, got {type(raw).__name__}')
        cands = raw.get('candidates')
        held = raw.get('held_out')
        if not isinstance(cands, list) or not cands:
            raise ModelConfigError('selection.candidates must be a non-empty list')
        if not isinstance(held, list) or not all(isinstance(h, str) for h in held):
            raise ModelConfigError('selection.held_out must be a list of session names')
        rule = raw.get('rule')
        if not isinstance(rule, str):
            raise ModelConfigError('selection.rule must be a string')
        return ModelSelection(
            tuple(_candidate(c, k) for k, c in enumerate(cands)),
            _int(raw, 'chosen', 'selection'),
            tuple(held),
            _int(raw, 'inner_sessions', 'selection'),
            _int(raw, 'shots', 'selection'),
            _number(raw, 'seconds', 'selection'),
            rule,
        )


def _candidate(raw: object, k: int) -> CandidateScore:
    where = f'selection.candidates[{k}]'
    if not isinstance(raw, dict) or raw.get('inputs') not in MODEL_INPUTS:
        raise ModelConfigError(f'{where} must be a dict with inputs among {MODEL_INPUTS}')
    return CandidateScore(
        str(raw['inputs']),
        _number(raw, 'cnn_noise_std', where),
        _number(raw, 'held_out_nll', where),
        _number(raw, 'held_out_mae_g', where),
        _number(raw, 'held_out_coverage90', where),
        _number(raw, 'val_nll2', where),
        _int(raw, 'rejected', where),
    )


def _number(raw: dict[Any, Any], key: str, where: str) -> float:
    value = raw.get(key)
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ModelConfigError(f'{where}.{key} must be a number, got {value!r}')
    out = float(value)
    if key in ('cnn_noise_std', 'seconds') and not math.isfinite(out):
        raise ModelConfigError(f'{where}.{key} must be finite, got {value!r}')
    return out


def _int(raw: dict[Any, Any], key: str, where: str) -> int:
    value = raw.get(key)
    if isinstance(value, bool) or not isinstance(value, int):
        raise ModelConfigError(f'{where}.{key} must be an int, got {value!r}')
    return value
