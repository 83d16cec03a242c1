# A workspace example: three robots cross a 20 x 9 grid with a swampy band in the middle
# (dangerous cells need an operator) and a wall with a gap. One operator. The robots have
# bodies and are kept apart (the default); `collisions: false` in the workspace makes them
# the paper's robots, which may drive through each other.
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
  - {name: r3, start: [0, 7], goal: [19, 7], speed: 1.0}
