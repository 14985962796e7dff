# Five text-to-motion clips from ProtoMotions (generated, not captured).
sources:
  - path: kimodo_synthetic
    source: kimodo
height_adjust: true
