# @package _global_
# The whole pipeline on a tiny configuration (well under a minute).
experiment:
  name: smoke
scenario:
  duration: 6.0
  pad: 20
  trajectories: [lemniscate_1, ellipse_1, sine_1]
