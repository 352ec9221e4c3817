"""Experiments, one module per job; each run writes into its folder.

- ``stages``: what every experiment shares (environments, scenario figures, the MPC data set);
- ``gpcache``: fitted GPs cached by everything that determines them;
- ``training``: split, first fit, DAgger, the choice of model and gain on validation environments;
- ``loops``: the controller of a fitted GP in closed loop (GPC, supervisors, safety filter) and the
  one summary against the MPC;
- ``evaluation``: held-out closed loops and per-step timing of a trained GPC;
- ``pipeline`` (the default run), ``paper`` (the paper's s1, s2, s5, Table III, timing, showcase),
  ``timing`` (decision-time measurement), ``insample`` (in-sample imitation), ``report`` (markdown).
"""
