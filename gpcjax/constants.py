"""The package's shared defaults, each defined once: every parameter class that carries one of them
(``ScenarioParams``, ``SimParams``, ``MPCParams``, ``FeatureSpec``, ``BarrierParams``, ``RunParams``) takes
its default from here, and the config sets them all from one key (``scenario.dt``, ``tau_max``,
``gpc.barrier_offset``). Imports nothing, so the numpy runtime can read them too."""

DT = 0.1  # s: the control period
TAU_MAX = 0.2  # the input bound |u_i| <= TAU_MAX (the robot's units; the DDMR's N m)
BARRIER_OFFSET = 0.1  # m: the safety filter's look-ahead point ahead of the axle, and the barrier features'
