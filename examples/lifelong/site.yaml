# A small site with two named operators on shifts: a weld bay needs the welder, the crane
# aisle two operators at once. Tasks arrive at random (seeded), two errands each.
workspace:
  width: 18
  height: 10
  obstacles: [[3, 2, 6, 2], [3, 5, 6, 5], [11, 2, 14, 2], [11, 5, 14, 5]]
  dangerous:
    - {rect: [8, 1, 9, 3], skill: weld}
    - {rect: [8, 7, 9, 8], operators: 2}
operators:
  - {name: ana, skills: [weld]}
  - {name: ben, available: [[0, 300], [360, 100000]]}
  - {name: cy}
robots:
  - {start: [0, 0]}
  - {start: [0, 3]}
  - {start: [0, 6]}
  - {start: [0, 9]}
  - {start: [17, 0]}
  - {start: [17, 4]}
  - {start: [17, 9]}
  - {start: [12, 9]}
arrivals: {rate: 0.15, errands: 2, seed: 3}
delays: {seed: 1, minDelay: 1, maxDelay: 3, eventModel: bernoulli, pDelay: 0.01}
