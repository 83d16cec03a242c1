# Compose 2/10: the corridor (01) + acceleration limits: every robot speeds up and brakes
# at 0.5 cells/s^2 (bodies on a shared map that cannot stop at once).
operators: 1
workspace:
  width: 20
  height: 9
  connectivity: 8
  obstacles: [[12, 0, 12, 5]]
  dangerous: [[6, 0, 9, 8]]
robots:
  - {name: r1, start: [0, 1], goal: [19, 1], acceleration: 0.5}
  - {name: r2, start: [0, 4], goal: [19, 4], acceleration: 0.5}
  - {name: r3, start: [0, 7], goal: [19, 7], acceleration: 0.5}
