# vnqp-eval's scenario (vnqp.apps.config.EvalConfig; its defaults are the only ones, and
# `vnqp-eval --cfg job` prints them). Experiment presets (vnqp/conf/experiment/) set eval.* (and
# gait); sweeps vary runtime arrays (commands, push forces, noise) where possible. Keys:
#   checkpoint        ValueNet checkpoint dir (<run dir>/checkpoints), needed for
#                     source=valuenet; auto: the committed one of the gait
#   checkpoint_step   epoch; null: latest
#   source            valuenet | boxddp (receding-horizon BoxDDP, the reference)
#   sim               centroidal | mjx
#   num_robots        0: one per command (robot i follows commands[i % len])
#   seconds
#   controller        the controller, whole (vnqp.sim.ControllerConfig):
#     control_hz      QP rate [Hz]
#     value_divisor   value source every k-th control step: 1,2,4,8,16 -> 500..31.25 Hz
#     command_accel   [m/s^2] the followed command ramps to the commanded one (0: steps)
#     constrained     QP friction / unilateral / fz bounds
#     qp_solver       force-QP solver (active_set, ipm, ipm_lapack, jaxopt); null: default
#     mu, psd_floor   QP friction coefficient; eigenvalue floor of the PSD projection
#     kp_swing, kd_swing, kp_stance, kd_stance, apex_height
#                     impedance gains and swing apex [m]; null: the robot's
#     bias_compensation, rolling_anchor
#                     whole-body controller switches (docs/controller.md)
#     latency_buffer  delay buffer [control steps] (>= latency; fix it over a latency sweep)
#     friction_faces  faces of the QP's friction pyramid (8, near the cone; 4: the paper's)
#     plan_feedback   [1/s] the footholds' planned velocity follows the measured one
#                     (500: the measured one; 0: off, the paper's open-loop plan)
#   commands          [vx, vy] per robot [m/s]
#   command_schedule  rows [t, vx, vy] (t from 0, increasing) for all robots; overrides
#                     commands
#   pushes            [{time, duration, force: [fx, fy, fz], robots: []}], robots [] = all
#   obstacle_height   [m], 0: none (mjx only); obstacle_distance [m] ahead of the start
#   noise_std         state-estimate noise: position m, angle rad, velocity m/s, rate rad/s
#   latency           state-estimate delay [s] (controller.latency_buffer is raised to it)
#   settle            [s] before the velocity RMSE counts
#   ddp_iterations    per receding-horizon BoxDDP solve (source=boxddp)
#   require_gait      refuse a checkpoint that does not record its gait
#   log_every         log decimation for plots / rendering (metrics use every step)
#   plot_robots, render (rollout.gif; needs an OpenGL backend: README), render_robot,
#   render_fps
#   push_grid         one push per robot: impulses [N s] x directions (sets the robot count),
#                     time, duration
#   experiment        adds that experiment's metrics and plots (vnqp.apps.experiments; presets
#                     set it)
#   timing_repeats    rerun the compiled rollout to time a control step (0: off)
