# Compose 7/10: the Figure 4 lanes (examples/figure4.yaml) + acceleration limits: every robot
# speeds up and brakes at 0.5 length units/s^2 (as examples/figure4-accel.yaml).
operators: 1
robots:
  - {name: r1, length: 60, acceleration: 0.5, critical: [[5, 12], [18, 26], [44, 50]]}
  - {name: r2, length: 58, acceleration: 0.5, critical: [[15, 24], [36, 40], [45, 52]]}
  - {name: r3, length: 55, acceleration: 0.5, critical: [[20, 30]]}
