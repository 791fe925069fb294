"""Held-out splits: which sessions train a model and which stay unseen.

Split s holds out the sessions ``perm[s * u : (s + 1) * u]`` of one seeded permutation of the
session indices (u = unseen per split), so the unseen sets of different splits are disjoint
while there are enough sessions; beyond that the permutation is redrawn.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Split:
    """One held-out split of a dataset's sessions."""

    index: int
    """Position of this split in the experiment (0-based)."""
    train: tuple[int, ...]
    """Indices of the training sessions, ascending."""
    unseen: tuple[int, ...]
    """Indices of the held-out (unseen) sessions, ascending."""
    seed: int
    """Seed of everything random in this split (training, estimation, closed loop)."""


def make_splits(n_sessions: int, n_unseen: int, n_splits: int, seed: int) -> list[Split]:
    """`n_splits` held-out splits with `n_unseen` unseen sessions each, disjoint where possible."""
    if not 0 < n_unseen < n_sessions:
        raise ValueError(
            f'need 0 < unseen sessions per split < sessions, got {n_unseen} of {n_sessions}'
        )
    if n_splits < 1:
        raise ValueError(f'need at least one split, got {n_splits}')
    rng = np.random.default_rng(seed)
    per_perm = n_sessions // n_unseen
    splits: list[Split] = []
    perm = rng.permutation(n_sessions)
    for s in range(n_splits):
        k = s % per_perm
        if s > 0 and k == 0:
            perm = rng.permutation(n_sessions)
        unseen = sorted(int(i) for i in perm[k * n_unseen : (k + 1) * n_unseen])
        train = tuple(i for i in range(n_sessions) if i not in unseen)
        splits.append(Split(s, train, tuple(unseen), seed * 1000 + s))
    return splits
