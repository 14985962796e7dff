# TWIST2's ten walking clips (the authors' own recordings, MIT).
sources:
  - path: ../external/twist2/motions
    source: twist2
height_adjust: true
