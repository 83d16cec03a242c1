# Compose 10/10: the Figure 4 lanes (examples/figure4.yaml, instant stops) + two named
# operators with shifts: ana is off from 20 s to 35 s, ben works from 30 s on, so at most
# one operator is on shift at most times and the two overlap from 35 s.
operators:
  - {name: ana, available: [[0, 20], [35, 1000]]}
  - {name: ben, available: [[30, 1000]]}
robots:
  - {name: r1, length: 60, critical: [[5, 12], [18, 26], [44, 50]]}
  - {name: r2, length: 58, critical: [[15, 24], [36, 40], [45, 52]]}
  - {name: r3, length: 55, critical: [[20, 30]]}
