# The training split without augmentation (evaluation of the base on the clips it trained on).
sources:
  - path: g1moves
    source: g1moves
    performers: [B, J]
height_adjust: true
