name: ddmr      # a registered robot (gpcjax.robot.ROBOTS)
# DDMR constants (SI). Same as gpcjax.dynamics.DDMRParams() -- see its docstring for sources.
m_B: 3.0        # chassis mass (first author's MPC code)
m_w: 0.2        # wheel mass (first author's MPC code)
I_B: 0.0325     # 0.30 m x 0.20 m uniform box: m_B (0.3^2 + 0.2^2) / 12
I_w: 0.00025    # thin disc about its axle: m_w rho^2 / 2
I_m: 0.000125   # thin disc about a diameter: m_w rho^2 / 4
d: 0.1          # axle midpoint -> chassis centre of mass (first author's MPC code)
W: 0.15         # half the wheel separation (first author's MPC code)
rho: 0.05       # wheel radius (our choice)
