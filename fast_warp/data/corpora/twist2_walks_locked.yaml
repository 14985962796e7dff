# TWIST2's ten walks with their foot skating removed (fast_warp.motions.footlock): the root is moved so
# that planted feet do not slide, so the legs explain all of the travel. A diagnostic set, beside
# corpus:twist2_walks (the #17 target), not a replacement for it (BENCHMARKS.md: why the walks fail).
sources:
  - path: ../external/twist2/motions
    source: twist2
height_adjust: true
foot_lock: true
