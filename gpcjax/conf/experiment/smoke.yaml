# @package _global_
# The whole pipeline on a tiny configuration (well under a minute): 3 trajectories -> 6
# environments, the first 6 s of each pass, the obstacle met between 3 and 5.4 s.
experiment:
  name: smoke        # experiment=smoke experiment.name=s1 (s2, s5, ...): a paper experiment at this size
  n_train: 4
  n_test: 2
  n_seen: 1
  n_heldout: 1
  slsqp_envs: 1
scenario:
  run_steps: 60
  pad: 20
  clear_start: 1.5
  meet_window: [0.5, 0.9]
  trajectories: [lemniscate_1, ellipse_1, sine_1]
mpc:
  chunk_steps: 30    # two equal chunks of the 60 steps: one compiled chunk, not a 50 and a 10
  iters: 8           # the tiny run's expert: the tests' guards on this GPC were measured with it; with the
                     #   default cap of 40 the 4-environment GPC alone cost 4.47x its MPC on the env split
                     #   (measured 2026-12-20), a coin toss at this size, not a measure of the imitation
gp:
  n_inducing: 32
  steps: 20
  hyper_subset: null
  features:
    barrier: false        # the full-size choice (72 training envs, m = 512) does not carry to 4 envs and m = 32:
                          #   with the 3 barrier inputs the smoke GPC alone cost 3.68 (env split: 1.78, 5.58) and
                          #   1.99 (trajectory) times the MPC, without 1.86 and 2.15 (the tests' guard: <= 3)
gpc:
  switch_quantile: null   # alpha = 0: with 4 training environments and m = 32 the GPC costs 3-4x the MPC,
                          #   and a full-size quantile (0.9 measured: alpha ~ -1.4 here) hands it the
                          #   trajectory split's encounter (look-ahead ratio median 1.77; alpha = 0: 1.23)
  dagger_rounds: 1
  dagger_select: last     # with 4 training environments a choice on 4 validation ones is a coin toss;
                          #   tests/test_experiments.py covers gpc.dagger_select=validation at this size
  gains: [1.0]            # the same for the output gain (the tests cover its choice at this size)
  refine_rounds: 0        # and for the closed-loop refinement (tests/test_refine.py runs it at this size)
  dagger_steps: 10
  test_fraction: 0.34
  timing_envs: 1
  timing_steps: 20
