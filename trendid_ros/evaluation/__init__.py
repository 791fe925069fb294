"""Evaluation on the simulator: prequential metrics, baselines, closed loop, figures, report.

`run.run_evaluation(EvalConfig(), out)` runs the whole experiment of `trendid evaluate`
(`experiment` per split); `harness` holds the world, the splits and their trained models that
every experiment runs over; `prequential` holds the protocol (a label is only ever seen after
its grasp was predicted), `adapters` and `baselines` the methods, `closed_loop` the cell
harness, `figures` and `report` the outputs; the scores are the core's (`core.metrics`).
"""

from trendid_ros.core.metrics import Scores, coverage, gaussian_nll, mae
from trendid_ros.evaluation.config import ABLATIONS, EvalConfig, EvalConfigError
from trendid_ros.evaluation.prequential import (
    Adapter,
    Predictions,
    Query,
    Unlabelled,
    run_hindsight,
    run_prequential,
)
from trendid_ros.evaluation.report import ReportError, write_report
from trendid_ros.evaluation.run import build_report, run_evaluation

__all__ = [
    'ABLATIONS',
    'Adapter',
    'EvalConfig',
    'EvalConfigError',
    'Predictions',
    'Query',
    'ReportError',
    'Scores',
    'Unlabelled',
    'build_report',
    'coverage',
    'gaussian_nll',
    'mae',
    'run_evaluation',
    'run_hindsight',
    'run_prequential',
    'write_report',
]
