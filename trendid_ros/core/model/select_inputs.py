"""`select_and_train`, the entry point of training: inputs ``auto``, then the pick on all.

Inputs ``auto`` (the rule: `selection`) pick the inputs on held-out training sessions, then
train the pick on all sessions; other inputs, or over a base model, `training.train_model`.

Cost: one stage 1 per candidate inputs (shared by its noise levels), one stage 2 per
candidate, each on the training sessions less the held-out ones, the online runs of the
held-out sessions, and the final training of the pick on all sessions.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from trendid_ros.core.metrics import Scores
from trendid_ros.core.model.config import AUTO_INPUTS
from trendid_ros.core.model.errors import ModelInputError, TrendDivergedError
from trendid_ros.core.model.grasp_model import GraspModel
from trendid_ros.core.model.selection import (
    CandidateScore,
    ModelSelection,
    SelectionConfig,
    inner_split,
)
from trendid_ros.core.model.training import TrainConfig, TrainRun, stage1, stage2, train_model
from trendid_ros.core.model.trend_tracker import TrackerConfig, TrendTracker
from trendid_ros.core.session import Session


def online_scores(
    model: GraspModel, sessions: Sequence[Session], shots: int
) -> tuple[Scores, int]:
    """Pooled online scores of grasps i >= shots and the count of rolled-back updates.

    Per session, as the node runs the model: a `TrendTracker` (default `TrackerConfig`) learns
    grasps 0..shots-1 as one batch, then each grasp is predicted from the posterior before
    its own update; an update that diverges is skipped (rolled back).
    """
    ys, mus, sigmas = [], [], []
    rejected = 0
    for s in sessions:
        if len(s) <= shots:
            continue
        feats = model.features(s.images_mm, s.calibration)
        tracker = TrendTracker(model, TrackerConfig())
        if shots:
            try:
                tracker.add_many(
                    feats[:shots], s.depths_mm[:shots], s.weights_g[:shots], s.times_s[:shots]
                )
            except TrendDivergedError:
                rejected += shots
        for i in range(shots, len(s)):
            t = float(s.times_s[i])
            mu, sigma = tracker.posterior.predict(model, feats[i], s.depths_mm[i : i + 1], t)
            ys.append(float(s.weights_g[i]))
            mus.append(float(mu[0]))
            sigmas.append(float(sigma[0]))
            try:
                tracker.add(feats[i], float(s.depths_mm[i]), float(s.weights_g[i]), t)
            except TrendDivergedError:
                rejected += 1
    if not ys:
        raise ModelInputError(f'no held-out session has more than {shots} grasps to score')
    return Scores.of(np.array(ys), np.array(mus), np.array(sigmas)), rejected


def unpickable(sessions: Sequence[Session], sel: SelectionConfig) -> tuple[str, str] | None:
    """(inputs, why) of the fixed layout ``auto`` trains where it cannot pick; None: it can.

    Sessions without a cell calibration train ``cnn`` (the only layout that needs none); too
    few sessions to hold any out train ``volume``, the layout with the fewest parameters.
    """
    lacking = next((s.name for s in sessions if s.calibration is None), None)
    if lacking is not None:
        return 'cnn', (
            f"session {lacking} has no cell calibration: inputs 'auto' trains 'cnn' (a volume "
            "model needs each session's calibration: record it in the bag's custom_data "
            "'calibration' or give `trendid train --calibration FILE`)"
        )
    try:
        sel.held_out(len(sessions))
    except ModelInputError as e:
        return 'volume', f"{e}; inputs 'auto' trains 'volume'"
    return None


def select_and_train(
    sessions: Sequence[Session],
    tc: TrainConfig | None = None,
    *,
    base: GraspModel | None = None,
    progress: bool = False,
    run: TrainRun | None = None,
) -> GraspModel:
    """Train the model ``tc`` describes (default `TrainConfig`: inputs ``auto``).

    Inputs ``auto`` without a base: pick the inputs on held-out training sessions, then train
    the pick on all (`selection`); where no pick can be made (`unpickable`), the fixed layout
    it names is trained. Other inputs, or over a ``base`` model: `training.train_model`. Under
    DDP (``run.ranks``) every rank trains its shard of each candidate and scores the whole
    candidate model on the held-out sessions (the same on every rank, so all pick alike).
    """
    tc = tc or TrainConfig()
    if tc.model.inputs != AUTO_INPUTS or base is not None:
        return train_model(sessions, tc, base=base, progress=progress, run=run)
    start = time.perf_counter()
    sel = tc.selection
    if not sessions:
        raise ModelInputError('no training sessions')
    fixed = unpickable(sessions, sel)
    if fixed is not None:
        fixed_tc = replace(tc, model=replace(tc.model, inputs=fixed[0]))
        return train_model(sessions, fixed_tc, progress=progress, run=run)
    k = sel.held_out(len(sessions))
    inner_idx, held_idx = inner_split(len(sessions), k, tc.seed)
    inner = [sessions[i] for i in inner_idx]
    held = [sessions[i] for i in held_idx]
    scores: list[CandidateScore] = []
    for inputs in sel.inputs:
        itc = replace(tc, model=replace(tc.model, inputs=inputs))
        first = stage1(inner, itc, progress=progress, run=run)
        for cand, noise in sel.candidates():
            if cand != inputs:
                continue
            cand_tc = replace(itc, cnn_noise_std=noise)
            model = stage2(inner, cand_tc, first, progress=progress, run=run)
            online, rejected = online_scores(model, held, sel.shots)
            scores.append(
                CandidateScore(
                    inputs,
                    noise,
                    online.nll,
                    online.mae_g,
                    online.coverage90,
                    float(model.info.get('stage2_val_nll2', math.nan)),
                    rejected,
                )
            )
    nll = [c.held_out_nll if math.isfinite(c.held_out_nll) else math.inf for c in scores]
    chosen = int(np.argmin(nll))
    seconds = time.perf_counter() - start
    pick = scores[chosen]
    final = replace(
        tc, model=replace(tc.model, inputs=pick.inputs), cnn_noise_std=pick.cnn_noise_std
    )
    model = train_model(sessions, final, progress=progress, run=run)
    model.selection = ModelSelection(
        tuple(scores), chosen, tuple(s.name for s in held), len(inner), sel.shots, seconds
    )
    model.info['selection_seconds'] = seconds
    model.info['seconds'] = time.perf_counter() - start
    return model
