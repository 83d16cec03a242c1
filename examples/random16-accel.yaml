# examples/random16.yaml with acceleration limits: each robot's acceleration (= deceleration) uniform in [0.2, 2] (seed 16).
# bench/dynamics.py plans it (bench/results/dynamics.md).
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
  acceleration: 1.22
- name: r2
  length: 77.4
  speed: 1.0
  critical:
  - [52.8, 59.4]
  acceleration: 0.98
- name: r3
  length: 45.1
  speed: 1.0
  critical: []
  acceleration: 0.37
- name: r4
  length: 98.9
  speed: 1.0
  critical:
  - [26.6, 36.4]
  - [47.5, 52.7]
  - [61.8, 65.6]
  acceleration: 0.83
- name: r5
  length: 77.0
  speed: 1.0
  critical:
  - [29.8, 36.2]
  acceleration: 1.32
- name: r6
  length: 93.5
  speed: 1.0
  critical:
  - [13.4, 22.4]
  - [83.6, 91.6]
  acceleration: 0.24
- name: r7
  length: 100.8
  speed: 1.0
  critical:
  - [16.4, 25.7]
  - [72.4, 77.2]
  - [80.3, 83.6]
  acceleration: 1.77
- name: r8
  length: 105.5
  speed: 1.0
  critical:
  - [27.6, 34.9]
  - [41.6, 50.4]
  - [67.4, 74.6]
  - [97.6, 105.1]
  acceleration: 1.74
- name: r9
  length: 43.8
  speed: 1.0
  critical:
  - [7.6, 20.6]
  - [32.3, 34.9]
  acceleration: 0.28
- name: r10
  length: 77.3
  speed: 1.0
  critical:
  - [70.6, 77.2]
  acceleration: 1.64
- name: r11
  length: 111.8
  speed: 1.0
  critical: []
  acceleration: 0.53
- name: r12
  length: 111.5
  speed: 1.0
  critical: []
  acceleration: 1.45
- name: r13
  length: 56.3
  speed: 1.0
  critical:
  - [7.4, 14.8]
  - [50.1, 52.5]
  acceleration: 0.48
- name: r14
  length: 40.4
  speed: 1.0
  critical:
  - [2.3, 8.0]
  - [18.5, 26.1]
  - [36.3, 39.5]
  acceleration: 1.44
- name: r15
  length: 58.4
  speed: 1.0
  critical:
  - [20.6, 31.3]
  - [40.6, 48.4]
  acceleration: 1.93
- name: r16
  length: 71.4
  speed: 1.0
  critical:
  - [24.5, 26.7]
  acceleration: 1.97
