# GPC and the MPC->GPC supervisor (eq:cg, eq:switch_condition)
alpha: 0.0          # GPC in control while C_g < mu_m - alpha * sigma_m (used with switch_quantile=null)
switch_quantile: 0.91  # q in (0, 1): alpha from the training data instead, the threshold = the
                       #   q-quantile of the MPC's training running costs (metrics: supervisor_alpha);
                       #   null: alpha as given (the paper's rule with alpha = 0)
lookahead: 10       # steps of the look-ahead supervisor evaluated beside the paper's rule; 0: not evaluated
lookahead_cost: distance    # what it checks ahead: distance (the predicted clearance) | collision (J_c) | running (J_x + J_c), these two against the paper's threshold
lookahead_distance: 0.6     # m: with lookahead_cost=distance the MPC decides where the GPC's predicted rollout comes nearer (studies/lookahead_distance)
std_gate: null      # optional: back to the MPC where the GP's predictive std (N m) exceeds this
variance: exact     # the controller's variance path: exact | float32 | lowrank (gate, records)
variance_rank: 32   # rank of W for variance=lowrank
split: env          # env | trajectory (no test reference curve in training)
dagger_rounds: 2    # DAgger: GPC drives on the training envs, the MPC labels its states, refit (4 in experiment=full;
                    #   2 since 2026-12-24: the default run's time bound, studies/speed)
dagger_steps: 25    # ML-II steps of each refit, from the previous round's hyperparameters (0: the posterior
                    #   alone at those hyperparameters, inducing inputs placed afresh)
dagger_keep: until_collision   # until_collision: label each DAgger rollout up to its first collision only | all
dagger_select: validation # which DAgger model is the GPC: last (the final refit) | validation (fewest collisions,
                          #   then lowest median cost ratio, of the GPC alone on validation environments)
refine_rounds: 3          # after the gain: rounds of closed-loop refinement of the GP's mean weights through the
                          #   differentiable simulator, on the training encounters (gpcjax.refine); the round chosen on
                          #   the validation environments like DAgger's model; 0: none (adopted 2026-12-25 by the gate,
                          #   studies/closed_loop_refine/gate.md: GPC alone pooled median 1.069 -> 0.914)
refine_steps: 20          # gradient steps per round
refine_reg: 1.0           # weight of the mean's squared change at 4,000 of the MPC's training states (tau_max units)
validation_seed: 1000     # validation environments: the training pairs in scenarios.modified(seed=this)
gains: [1.0, 1.1, 1.2, 1.3, 1.4, 1.5]  # the GPC applies clip(gain * mu) with the gain of this list whose GPC
                          #   alone does best on the validation environments (as dagger_select ranks);
                          #   one value: that gain; [1.0]: the paper's GPC
barrier: true             # also evaluate the GPC through the control-barrier safety filter (gpcjax.barrier;
                          #   beyond the paper, reported beside the GPC alone: closed_loop.barrier_*)
barrier_radius: 0.4       # R (m): the look-ahead point kept outside R of the obstacle; null: cost.r_th
                          #   (R and gamma chosen on the select environments: studies/barrier/barrier.md;
                          #   R - l = 0.3 is the collision radius itself: 0.5 leaves a 0.1 m margin)
barrier_offset: 0.1       # l (m): the look-ahead point ahead of the axle (the axle stays R - l away)
barrier_gamma: 8.0        # gamma (1/s): psi1 = dh + gamma h, psi2 = dpsi1 + gamma psi1 >= 0
second_split: trajectory   # also evaluated and reported (gp_<split>, closed_loop_<split>); null: skip
test_fraction: 0.2
timing_envs: 4      # per-step timing, one environment at a time: the first of the held-out environments,
timing_steps: 400   #   each controller along its own closed loop for this many steps (400: the whole run)
