"""Evaluation on the simulator: prequential metrics, baselines, closed loop, figures, report.

`run.run_evaluation(EvalConfig(), out)` runs the whole experiment of `trendid evaluate`
(`experiment` per split); `harness` holds the world, the splits and their trained models that
every experiment runs over; `prequential` holds the protocol (a label is only ever seen after
its grasp was predicted), `adapters` and `baselines` the methods, `closed_loop` the cell
harness, `figures` and `report` the outputs; the scores are the core's (`core.metrics`).
"""
