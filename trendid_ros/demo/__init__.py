"""`trendid demo`: the Trend model and the no-Trend model in closed loop on unseen cells.

`config` (what runs), `models` (shipped or freshly trained checkpoints), `loop` (the nodes
and ``sim_cell`` over DDS), `sim_check` (the simulator in-process: weights check, oracle),
`results` (scores, table, JSON), `figures`, and `run` (all of it in order).
"""
