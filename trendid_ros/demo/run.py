"""The whole demo in order: models, closed loops, table, JSON summary, figures."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from trendid_ros.core.lots import LIBRARY_NAME, LotLibrary, LotLibraryError, model_fingerprint
from trendid_ros.core.session import Session
from trendid_ros.demo import figures
from trendid_ros.demo.config import DemoConfig, DemoError, make_out_dir
from trendid_ros.demo.loop import run_loops
from trendid_ros.demo.models import demo_models
from trendid_ros.demo.results import Run, lot_table, pack_table, summary, table, write_summary
from trendid_ros.demo.sim_check import oracle_success
from trendid_ros.evaluation.report import ReportError
from trendid_ros.nodes.params import NodeParams


@dataclass(frozen=True)
class DemoOutcome:
    """What a demo run produced."""

    runs: list[Run]
    """One run per (environment, model)."""
    table: str
    """The final table."""
    files: dict[str, Path]
    """Written files by role: ``summary``, ``trend_space``, ``adaptation``, ``lots``."""
    seconds: float
    """Wall time of the whole demo, s."""


def run_demo(
    cfg: DemoConfig,
    out: Path,
    log: Callable[[str], None] = print,
    model: Path | None = None,
    no_trend_model: Path | None = None,
    load: Callable[[], list[Session]] | None = None,
) -> DemoOutcome:
    """Run the demo into ``out`` (DemoError with the reason if it cannot).

    ``load``: the training sessions of models to train (default: the simulator's; on
    ``cfg.world``: `models.world_sessions`).
    """
    t0 = time.monotonic()
    make_out_dir(out)
    models = demo_models(out, log, model, no_trend_model, cfg.world, load)
    paths = {'trend': models.trend_path, 'no_trend': models.no_trend_path}
    where = 'the simulator' if cfg.world is None else f'the MuJoCo world {cfg.world.where}'
    log(
        f'Trend model {models.trend_path} vs no-Trend model {models.no_trend_path}: '
        f'{cfg.environments} unseen environments of {where} x {cfg.grasps} grasps each, a '
        f'grasp every {cfg.period_s:g} s + compute; node and cell logs in {out}'
    )
    runs = run_loops(cfg, paths, out, log)
    sim = cfg.sim
    oracle = None
    if cfg.world is None:  # the closed-form simulator's E[w]: the oracle's own closed loop
        envs = dict.fromkeys(r.env for r in runs)
        oracle = {
            e.name: oracle_success(e, sim, cfg.grasps, NodeParams().num_candidates) for e in envs
        }
    text = table(runs, sim.target_weight_g, sim.tolerance_g, cfg.shots, oracle)
    text += '\n\n' + pack_table(runs, sim.target_weight_g, sim.tolerance_g)
    lots_text = lot_table(runs)
    if lots_text:
        text += '\n\n' + lots_text
    library = None
    try:  # the Trend node's library, as it saved it on stopping
        path = out / 'state_trend' / 'trend' / LIBRARY_NAME
        library = LotLibrary.load(path, model_fingerprint(models.trend))
    except LotLibraryError as e:
        log(f'warning: no lot library for the figure: {e}')
    files = {'summary': out / 'demo.json'}
    write_summary(
        files['summary'], summary(runs, sim.target_weight_g, sim.tolerance_g, cfg.shots, oracle)
    )
    try:
        if figures.trend_space(models.trend, runs, out / 'trend_space.png'):
            files['trend_space'] = out / 'trend_space.png'
        figures.adaptation(runs, cfg.shots, out / 'adaptation.png')
        files['adaptation'] = out / 'adaptation.png'
        if figures.lots(runs, library, out / 'lots.png'):
            files['lots'] = out / 'lots.png'
    except ReportError as e:
        raise DemoError(str(e)) from e
    return DemoOutcome(runs, text, files, time.monotonic() - t0)
