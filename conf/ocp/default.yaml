# DESIGN §3 weights: no cost on the horizontal CoM position.
dt: 0.004
horizon_cycles: 2.5
q: [0.0, 0.0, 1.0e4, 1.0e2, 1.0e2, 1.0e2, 1.0e1, 1.0e1, 1.0e2, 1.0, 1.0, 1.0]
q_final_factor: 10.0
r: 1.0e-3
fz_max: 30.0
f_xy_max: 18.0
com_height: 0.21
max_iterations: 150
tolerance: null
hessian: gauss_newton
