# Three robots and one operator, shaped like the paper's Figure 4 example (Zanlongo et al.,
# IRC 2018): robots drive left to right across spongy ground that needs supervision. Full
# speed, the supervision requests would be: r1 alone; r1 and r2; all three; r3 while r1
# and r2 leave; r2 alone; r1 and r2 again.
operators: 1
switch_time: 0.0
robots:
  - name: r1
    length: 60
    speed: 1.0
    critical: [[5, 12], [18, 26], [44, 50]]
  - name: r2
    length: 58
    speed: 1.0
    critical: [[15, 24], [36, 40], [45, 52]]
  - name: r3
    length: 55
    speed: 1.0
    critical: [[20, 30]]
