"""`trendid demo`: the Trend model and the no-Trend model in closed loop on unseen cells.

`host` (the one driver: cells of a ``fleet_host`` over DDS, the lots they meet, the printer),
its scenarios `loop` (``trendid demo``), `fleet_show` (``--cells N``) and `plant_show`
(``--plant``); `config` (what runs), `models` (shipped or freshly trained checkpoints),
`sim_check` (the simulator in-process: weights check, oracle), `results` / `fleet_report` /
`plant_report` (scores, tables, JSON), `figures`, and `run` (``trendid demo`` in order).
"""
