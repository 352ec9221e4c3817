# Batched NMPC (eq:OCP / eq:opt). dt comes from scenario.dt, the bounds from tau_max.
horizon: 10           # N prediction steps
solver: gauss_newton  # gauss_newton | newton | pgd | lbfgsb | adam (see benchmarks/mpc.py)
iters: 40             # iterations per control step at most (warm-started; most steps stop early)
tol: 1.0e-5           # projected-gradient tolerance for "converged"
delta: 0.0            # eq:pred obstacle-prediction delay (s)
r_u: 1.0e-3           # input penalty on (tau/tau_max)^2 -- not in the paper
r_du: 0.0             # input-rate penalty -- not in the paper
lr: 0.05              # step size of the first-order solvers
starts: 3             # warm starts per step, cheapest kept: 1 shifted solution | 3 also turned right and left
turn: 0.5             # the extra starts' turn, in scaled torque (tau/tau_max)
encounter_dist: 0.75  # starts 3: solve the turned starts only where the plan passes within this of the obstacle (m); null: every step
encounter_share: 0.25 # ... batched: in rounds of this share of the batch's lanes
encounter_iters: 10   # ... their iteration cap
chunk_steps: 50       # data-set generation: steps per atomically written chunk
stall_factor: 10      # a chunk may take 10x the last chunk's time (the first: stall_floor_s) ...
stall_floor_s: 300    # ... and never less than this (s) before generation stops with an error
heartbeat_s: 30       # progress line while a chunk runs (s)
