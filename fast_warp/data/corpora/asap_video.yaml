# ASAP's 52 video-derived clips (23-DoF, wrists held at the default pose): an adaptation target.
sources:
  - path: asap_video
    source: asap
height_adjust: true
