# The paper's Table I protocol (Zanlongo et al., IRC 2018) as a sweep:
#   attnplan experiment sweep table1 --db table1.sqlite
#   attnplan experiment report --db table1.sqlite --sweep table1
# 12 cells x 10 random 40x40 environments x 5 methods = 600 runs. Savings are each re-planning
# run's own time saved over its no-re-planning schedule with the same scheduler and seed:
# paper over Attention RRT* (the paper's measure), sipp and joint over exact scheduling.
name: table1
description: "Table I: re-planning savings over 2/4/8 robots and 1/2/4/8 operators"
# The paper lets robots drive through each other: collisions off, as it assumed.
generator: {size: 40x40, dangerous: 4, obstacles: 4, connectivity: 8, collisions: false}
robots: [2, 4, 8]
operators: [1, 2, 4, 8]
methods:
  - {solver: rrt, replan: none}     # Attention RRT* on the shortest routes
  - {solver: exact, replan: none}   # CP-SAT on the shortest routes
  - {solver: rrt, replan: paper}    # the paper's Algorithm 4, RRT* as the judge
  - {solver: exact, replan: sipp}
  - {solver: exact, replan: joint}
seeds: {start: 0, count: 10}
time_limit: 10
samples: 25000
exact_workers: 1
