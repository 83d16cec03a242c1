# Compose 3/10: the corridor (01) + a switch time: the operator needs 1.5 s between
# supervising different robots.
operators: 1
switch_time: 1.5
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
