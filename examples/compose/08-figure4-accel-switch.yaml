# Compose 8/10: the Figure 4 lanes with acceleration 0.5 (07) + a switch time: the operator
# needs 1.5 s between supervising different robots.
operators: 1
switch_time: 1.5
robots:
  - {name: r1, length: 60, acceleration: 0.5, critical: [[5, 12], [18, 26], [44, 50]]}
  - {name: r2, length: 58, acceleration: 0.5, critical: [[15, 24], [36, 40], [45, 52]]}
  - {name: r3, length: 55, acceleration: 0.5, critical: [[20, 30]]}
