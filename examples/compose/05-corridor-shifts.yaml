# Compose 5/10: the typed corridor (04) + a shift break: ben, the only forklift operator,
# is off from 6 s to 14 s, while the robots reach the swampy band.
operators:
  - {name: ana, skills: [agv]}
  - {name: ben, skills: [agv, forklift], available: [[0, 6], [14, 1000]]}
workspace:
  width: 20
  height: 9
  connectivity: 8
  obstacles: [[12, 0, 12, 5]]
  dangerous: [[6, 0, 9, 8]]
robots:
  - {name: r1, start: [0, 1], goal: [19, 1], type: agv}
  - {name: r2, start: [0, 4], goal: [19, 4], type: forklift}
  - {name: r3, start: [0, 7], goal: [19, 7], type: agv}
