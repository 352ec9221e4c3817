name: holonomic   # a holonomic planar base (gpcjax.holonomic): state (x, y, theta and rates), 3 inputs
# Same as gpcjax.holonomic.HolonomicParams(); inputs are normalised commands |u_i| <= tau_max.
accel_gain: 10.0  # m/s^2 per unit command, forward and lateral
yaw_gain: 20.0    # rad/s^2 per unit command
drag: 0.5         # 1/s, linear drag on the rates
