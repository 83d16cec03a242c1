# The LoRR-format example next to this file, with a dangerous aisle block watched by one operator.
lorr: lorr/aisles-example_6.json
operators: 1
workspace:
  dangerous: [[6, 2, 9, 6]]
