# The Figure 4 example with acceleration limits: every robot speeds up and brakes at 0.5 length units/s^2.
# Stops now cost time: bench/results/dynamics.md compares the exact plan with the instant-stop plan re-timed.
operators: 1
switch_time: 0.0
robots:
  - name: r1
    length: 60
    speed: 1.0
    acceleration: 0.5
    critical: [[5, 12], [18, 26], [44, 50]]
  - name: r2
    length: 58
    speed: 1.0
    acceleration: 0.5
    critical: [[15, 24], [36, 40], [45, 52]]
  - name: r3
    length: 55
    speed: 1.0
    acceleration: 0.5
    critical: [[20, 30]]
