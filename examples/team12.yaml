# A 12-robot mission with three named operators: ana watches drones, ben arms, cleo both;
# ana and cleo take a break in the middle. Robots without a type need no skill. r5's second
# segment needs two operators with the arm skill; r8's first any two operators.
operators:
- name: ana
  skills: [drone]
  available:
  - [0, 30]
  - [45, 1000]
- name: ben
  skills: [arm]
  available:
  - [0, 1000]
- name: cleo
  skills: [drone, arm]
  available:
  - [0, 25]
  - [40, 1000]
robots:
- name: r1
  length: 50
  critical:
  - [5, 13]
  - [17, 20]
  - [32, 35]
  type: drone
- name: r2
  length: 58
  critical:
  - [3, 6]
  - [11, 17]
  type: arm
- name: r3
  length: 42
  critical:
  - [6, 13]
  - [23, 26]
- name: r4
  length: 43
  critical:
  - [6, 13]
  - [26, 32]
  type: drone
- name: r5
  length: 47
  critical:
  - [3, 8]
  - span: [18, 22]
    skill: arm
    operators: 2
  type: arm
- name: r6
  length: 43
  critical:
  - [7, 10]
  - [23, 30]
- name: r7
  length: 46
  critical:
  - [8, 15]
  - [20, 27]
  type: drone
- name: r8
  length: 59
  critical:
  - span: [6, 14]
    operators: 2
  - [26, 32]
  - [41, 47]
  type: arm
- name: r9
  length: 69
  critical:
  - [10, 15]
  - [22, 26]
  - [33, 36]
- name: r10
  length: 49
  critical:
  - [10, 18]
  - [29, 34]
  type: drone
- name: r11
  length: 43
  critical:
  - [9, 14]
  - [20, 26]
  type: arm
- name: r12
  length: 41
  critical:
  - [4, 9]
  - [18, 25]
