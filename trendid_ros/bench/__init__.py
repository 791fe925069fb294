"""`trendid bench`: speed and memory figures measured beside their baselines on one machine.

One module per benchmark (`train`, `decision`, `update`, `replay_speed`, `memory`,
`fleet_host_load`), the machine facts (`machine`), the targets and table (`report`), and
`runner.run_bench` that runs them all. May import core, bagio, nodes and the evaluation.
"""
