# Lifelong task pools on the League of Robot Runners problems (issue 20): the maze (40 robots), random
# (400) and room (150) examples at their own team sizes, and the warehouse (fulfill-example_2500) at 250,
# 500, 1,000 and 2,500 robots, each world a row of the report's "Lifelong task pools" table, with
# throughput against team size drawn for the warehouse. Every strategy moves its robots by PIBT (0
# conflicts) for 1,000 steps; the policy is the scheduler that gives free robots open tasks.
# Run:   goalassign run experiments/lifelong.yaml      (writes runs/lifelong/report.html)
# Cost: see docs/beyond.md ("Task pools as strategy rows"): minutes on the 2-core development machine,
# most of it the warehouse's optimal rows.
title: "Lifelong task pools: LoRR problems, throughput against team size"
description: >-
  Closed-loop task pools of the LoRR 2026 example problems: numTasksReveal x team tasks revealed at any
  time, a finished task revealing the next, for a horizon of 1,000 steps. lorr-greedy is the start kit's
  scheduler (each free robot in turn takes the open task of least whole cost), greedy the paper's rule (the
  task whose first errand is nearest), optimal the bottleneck assignment of free robots to open tasks.
  Robots move by PIBT. The rules of the 2026 problems we do not model (ticks per action, footprints,
  delays) are listed under the table.
worlds:
  problems:
    - {file: ../tests/data/lorr/maze.domain/maze-example_40.json}
    - {file: ../tests/data/lorr/random.domain/random-example_400.json}
    - {file: ../tests/data/lorr/room.domain/room-example_150.json}
    - {file: ../benchmarks/data/lorr/warehouse.domain/fulfill-example_2500.json, teams: [250, 500, 1000, 2500]}
trials: 1
out: runs/lifelong
strategies:
  - {name: lorr-greedy, policy: lorr-greedy, horizon: 1000, execution: pibt}
  - {name: greedy, policy: greedy, horizon: 1000, execution: pibt}
  - {name: optimal, policy: optimal, horizon: 1000, execution: pibt}
