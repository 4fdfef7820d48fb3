# The OCP stage (vnqp.ocp.OCPConfig; its defaults are the only ones, DESIGN §3): knot
# interval dt [s], horizon_cycles (receding-horizon solves), state weights q [c, rpy, ċ, ω]
# (no cost on the horizontal CoM position), q_final_factor, force weight r, fz_max and
# f_xy_max [N], com_height [m] (these four null: derived from ocp.robot's model, scaled by
# its weight), and the BoxDDP stopping rules max_iterations, tolerance,
# hessian. Presets set only what they change (gait/bound.yaml sets bound's q); print the
# composed values with `vnqp --cfg job`.
