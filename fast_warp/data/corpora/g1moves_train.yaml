# The base policy's training corpus: G1 Moves performers B and J (real mocap, CC BY 4.0) and
# TWIST2's ten walks, height-corrected, with two augmented copies of every clip (FAST appendix,
# "Dataset preprocessing"). Performer M and ASAP are held out (evaluation and adaptation targets).
sources:
  - path: g1moves
    source: g1moves
    performers: [B, J]
  - path: ../external/twist2/motions
    source: twist2
height_adjust: true
augment:
  copies: 2
  seed: 0
  speed_range: [0.8, 1.25]
  knee_range: [-0.15, 0.2]
  knee_variation: 0.05
