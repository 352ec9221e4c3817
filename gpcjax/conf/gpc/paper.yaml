# @package _global_
# The paper's GPC as close as this package comes to it (`gpc=paper`): purely off-policy (no DAgger), gain 1, no refinement,
# the RBF kernel, the paper's inputs (state and reference preview, d = 24); still the SGPR for the exact GP
# (27,000 points do not fit an exact GP here) and today's supervisor settings. benchmarks/ablation.py's
# `paper` row is this option; its runs of 2026-12-21 (studies/slope_levers) fitted with the default of that day,
# 150 ML-II steps: `gpc=paper gp.steps=150` (the default since 2026-12-24 fits 100).
defaults:
  - default@gpc
  - _self_
gpc:
  dagger_rounds: 0
  gains: [1.0]
  refine_rounds: 0
gp:
  kernel: rbf
  features:
    encounter: false
    cpa: false
    barrier: false
