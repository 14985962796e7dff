# Held-out performer: G1 Moves performer M (20 karate clips). Never in the base's training data.
sources:
  - path: g1moves
    source: g1moves
    performers: [M]
height_adjust: true
