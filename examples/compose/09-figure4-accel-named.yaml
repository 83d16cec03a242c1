# Compose 9/10: the Figure 4 lanes with acceleration 0.5 (07) + a named operator: ana, a
# rover pilot, watches the three rovers (the one operator as a person with a skill).
operators:
  - {name: ana, skills: [rover]}
robots:
  - {name: r1, type: rover, length: 60, acceleration: 0.5, critical: [[5, 12], [18, 26], [44, 50]]}
  - {name: r2, type: rover, length: 58, acceleration: 0.5, critical: [[15, 24], [36, 40], [45, 52]]}
  - {name: r3, type: rover, length: 55, acceleration: 0.5, critical: [[20, 30]]}
