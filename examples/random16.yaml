# A 16-robot random mission with 3 operators: attnplan.instances.random_problem(16, 3, rng=default_rng(14)).
# bench/robust.py executes it under faults (bench/results/robust.md).
operators: 3
switch_time: 0.0
robots:
- name: r1
  length: 106.5
  speed: 1.0
  critical:
  - [54.5, 61.6]
  - [70.5, 78.6]
  - [85.1, 92.7]
- name: r2
  length: 77.4
  speed: 1.0
  critical:
  - [52.8, 59.4]
- name: r3
  length: 45.1
  speed: 1.0
  critical: []
- name: r4
  length: 98.9
  speed: 1.0
  critical:
  - [26.6, 36.4]
  - [47.5, 52.7]
  - [61.8, 65.6]
- name: r5
  length: 77.0
  speed: 1.0
  critical:
  - [29.8, 36.2]
- name: r6
  length: 93.5
  speed: 1.0
  critical:
  - [13.4, 22.4]
  - [83.6, 91.6]
- name: r7
  length: 100.8
  speed: 1.0
  critical:
  - [16.4, 25.7]
  - [72.4, 77.2]
  - [80.3, 83.6]
- name: r8
  length: 105.5
  speed: 1.0
  critical:
  - [27.6, 34.9]
  - [41.6, 50.4]
  - [67.4, 74.6]
  - [97.6, 105.1]
- name: r9
  length: 43.8
  speed: 1.0
  critical:
  - [7.6, 20.6]
  - [32.3, 34.9]
- name: r10
  length: 77.3
  speed: 1.0
  critical:
  - [70.6, 77.2]
- name: r11
  length: 111.8
  speed: 1.0
  critical: []
- name: r12
  length: 111.5
  speed: 1.0
  critical: []
- name: r13
  length: 56.3
  speed: 1.0
  critical:
  - [7.4, 14.8]
  - [50.1, 52.5]
- name: r14
  length: 40.4
  speed: 1.0
  critical:
  - [2.3, 8.0]
  - [18.5, 26.1]
  - [36.3, 39.5]
- name: r15
  length: 58.4
  speed: 1.0
  critical:
  - [20.6, 31.3]
  - [40.6, 48.4]
- name: r16
  length: 71.4
  speed: 1.0
  critical:
  - [24.5, 26.7]
