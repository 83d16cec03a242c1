# Compose 6/10: the corridor (01) + a lane robot beside them: r4 drives a fixed trajectory
# (no body, not on the map) and shares the one operator for its two critical segments.
operators: 1
workspace:
  width: 20
  height: 9
  connectivity: 8
  obstacles: [[12, 0, 12, 5]]
  dangerous: [[6, 0, 9, 8]]
robots:
  - {name: r1, start: [0, 1], goal: [19, 1]}
  - {name: r2, start: [0, 4], goal: [19, 4]}
  - {name: r3, start: [0, 7], goal: [19, 7]}
  - {name: r4, length: 24, critical: [[5, 9], [15, 19]]}
