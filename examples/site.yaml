# Every feature at once: AGVs with bodies share the 20 x 9 floor of corridor.yaml, speed up
# and brake at 0.5 cells/s^2; the swampy band needs an operator, its lower half two of them
# and a manual check (1-2 s) where a robot leaves it; ana and ben are people with skills and
# ben takes a break; an operator switching robots needs 1 s; a crane beside the floor (a
# lane robot: a fixed trajectory, no body) needs a lifting operator twice.
switch_time: 1.0
operators:
  - {name: ana, skills: [agv, lift]}
  - {name: ben, skills: [agv], available: [[0, 8], [16, 1000]]}
  - {name: cleo, skills: [agv, lift]}
workspace:
  width: 20
  height: 9
  connectivity: 8
  obstacles: [[12, 0, 12, 5]]
  dangerous:
    - [6, 0, 9, 4]
    - {rect: [6, 5, 9, 8], operators: 2, supervision: {extra: [1, 2]}}
robots:
  - {name: r1, start: [0, 1], goal: [19, 1], type: agv, acceleration: 0.5}
  - {name: r2, start: [0, 4], goal: [19, 4], type: agv, acceleration: 0.5}
  - {name: r3, start: [0, 7], goal: [19, 7], type: agv, acceleration: 0.5}
  - {name: crane, length: 24, speed: 1.0, acceleration: 0.5, critical: [{span: [5, 9], skill: lift}, {span: [15, 19], skill: lift}]}
