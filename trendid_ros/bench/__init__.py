"""`trendid bench`: speed and memory figures measured beside their baselines on one machine.

One module per benchmark (`train`, `decision`, `update`, `replay`, `memory`), the machine
facts (`machine`), the targets and table (`report`), and `runner.run_bench` that runs them
all. May import core, bagio and nodes.
"""
