# Running cost C = J_x + J_c (eq:jx, eq:jc); the MPC sums it over its horizon (eq:opt).
name: paper     # a registered cost (gpcjax.objective.COSTS)
q_pos: 10.0     # Q_x on x, y position error
q_theta: 1.0    # Q_x on wrapped heading error
q_vel: 1.0      # Q_x on xdot, ydot error
q_omega: 0.1    # Q_x on yaw-rate error
q_c: 50.0       # Q_c, collision weight
k: 20.0         # sigmoid steepness (1/m)
r_th: 0.5       # threshold distance r_th (m)
