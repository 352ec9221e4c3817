# The GP controller (sec:gp, eq:rbf). kind: exact | sgpr; kernel: rbf | matern32 | matern52 | rq
kind: sgpr
kernel: matern52          # the paper's is rbf; Matérn-5/2 chosen in studies/ablation/ablation.md (3 seeds,
                          #   both splits) after studies/imitation/insample.md and a higher ML-II objective
n_inducing: 512
learn_inducing: true      # the inducing inputs learnt with the hyperparameters (ML-II on the bound), not
                          #   left where k-means put them; chosen in studies/ablation/ablation.md (row
                          #   learnz: fewer DAgger training collisions over three seeds)
optimizer: adam           # adam | lbfgs (optax.lbfgs with its zoom line search)
steps: 100                # ML-II steps of the first fit (150 in experiment=full; studies/speed)
lr: 0.05
seed: 0
max_exact: 5000
hyper_subset: 6000        # ML-II on a seeded subset; the posterior conditions on every point
refine_steps: 0           # then this many Adam steps of ML-II on every point (~1.2 s each at m=512)
features:
  preview: [0, 5, 10]     # reference points ahead (steps) in the GP's input
  frame: body             # body (relative to the robot) | world (the paper's raw frame)
  obstacle_scale: 1.0     # metres: weight obstacle features by exp(-(d/scale)^2); null = raw
  encounter: true         # + the obstacle predicted (eq:pred) at each preview time, relative to the
                          #   reference point and to the robot coasting (4 per preview offset)
  cpa: true               # + the closest approach over the preview (time, gap in the frame) to the
                          #   robot coasting and to the moving reference point (6); chosen in
                          #   studies/ablation/ablation.md (row cpa: fewer DAgger training collisions)
  barrier: true           # + the obstacle seen from the safety filter's look-ahead point (gpcjax.barrier):
                          #   proximity weight, weighted radial and transverse rates (3; d = 45); chosen in
                          #   studies/barrier/barrier_features.md (judge: 2 collisions against 6, same median)
