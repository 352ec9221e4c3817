defaults:
  - robot: ddmr
  - scenario: paper
  - cost: paper
  - mpc: default
  - gp: sgpr
  - gpc: default
  - experiment: pipeline
  - override hydra/launcher: parallel   # joblib, 2 jobs at once; local (submitit jobs) | slurm
  - _self_

seed: 0
tau_max: 0.2        # input bound |u_i| <= tau_max, the set U (the robot's units: the DDMR's torques in N m)
figures: true
cache_dir: runs/cache   # data sets and the JAX compilation cache, shared by runs and sweeps
cache: use              # use | refresh: rebuild this run's data set and GP fits (one run, not a sweep)

hydra:
  run:
    dir: runs/${now:%Y-%m-%d}/${now:%H-%M-%S}
  sweep:
    dir: runs/multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}_${hydra.job.override_dirname}
  job:
    chdir: false
    config:
      override_dirname:
        exclude_keys: [cache_dir, figures, hydra.sweep.dir]   # paths do not belong in job folder names
