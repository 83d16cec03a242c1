# examples/corridor.yaml with robots without bodies (the paper's assumption): the problem of
# corridor.plan.json, a `--replan joint` plan whose robots drive through each other.
operators: 1
workspace:
  width: 20
  height: 9
  connectivity: 8
  obstacles: [[12, 0, 12, 5]]
  dangerous: [[6, 0, 9, 8]]
  collisions: false
robots:
  - {name: r1, start: [0, 1], goal: [19, 1]}
  - {name: r2, start: [0, 4], goal: [19, 4]}
  - {name: r3, start: [0, 7], goal: [19, 7], speed: 1.0}
