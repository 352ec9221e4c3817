# @package _global_
# The default run as it was before 2026-12-24 (`experiment=full`): 4 DAgger rounds of 50 ML-II steps, a first fit
# of 150 steps, the timing section over 10 held-out environments, the single-start expert. 765 s on a 2-core AMD
# EPYC against 481 s for the faster training timed the same hour (studies/speed/result.md). The default
# has also used the multi-start expert since (studies/multistart/); this configuration keeps one start.
experiment:
  name: pipeline
mpc:
  starts: 1
gp:
  steps: 150
gpc:
  dagger_rounds: 4
  dagger_steps: 50
  timing_envs: 10
  refine_rounds: 0   # no closed-loop refinement then (the default's since 2026-12-25)
