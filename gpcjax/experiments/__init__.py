"""Experiments: ``pipeline`` (the default run), ``paper`` (the paper's s1, s2, s5, Table III,
timing, showcase), with ``closed_loop`` (splits, GPC training incl. DAgger, held-out closed loops),
``timing`` (per-step decision time) and ``report`` (markdown). Each run writes into its folder."""
