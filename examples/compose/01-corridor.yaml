# Compose 1/10: examples/corridor.yaml as it is, the base of missions 1-6. Three robots with
# bodies cross a 20 x 9 floor (a swampy band needs an operator, a wall with a gap); one operator.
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
