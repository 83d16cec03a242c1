# Compose 4/10: the corridor (01) + typed robots and skilled operators: two named people,
# ana watches AGVs only, ben AGVs and forklifts; r2 is a forklift, so only ben may watch it.
operators:
  - {name: ana, skills: [agv]}
  - {name: ben, skills: [agv, forklift]}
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
