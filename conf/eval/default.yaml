# vnqp-eval's scenario (vnqp.apps.config.EvalConfig). Experiment presets (conf/experiment/) set
# eval.* (and gait); sweeps vary runtime arrays (commands, push forces, noise) where possible.
checkpoint: null          # ValueNet checkpoint dir (<run dir>/checkpoints); needed for source=valuenet
checkpoint_step: null     # epoch; null: latest
source: valuenet          # valuenet | boxddp (receding-horizon BoxDDP, the reference)
sim: centroidal           # centroidal | mjx
num_robots: 0             # 0: one per command (robot i follows commands[i % len])
seconds: 2.0
control_hz: 500.0
value_divisor: 1          # value source every k-th control step: 1,2,4,8,16 -> 500..31.25 Hz
commands: [[0.3, 0.0]]    # [vx, vy] per robot [m/s]
command_schedule: []      # rows [t, vx, vy] (t from 0, increasing), for all robots; overrides commands
pushes: []                # [{time: 1.0, duration: 0.1, force: [fx, fy, fz], robots: []}], robots [] = all
obstacle_height: 0.0      # [m], 0: none (mjx only)
obstacle_distance: 0.3    # [m] ahead of the start
noise_std: [0.0, 0.0, 0.0, 0.0]   # state-estimate noise: position m, angle rad, velocity m/s, rate rad/s
latency: 0.0              # state-estimate delay [s]
latency_buffer: 0         # delay buffer [control steps] (>= latency; fix it over a latency sweep)
constrained: true         # QP friction / unilateral / fz bounds
seed: 0
settle: 0.5               # [s] before the velocity RMSE counts
command_accel: 1.5        # [m/s^2] the followed command ramps to the commanded one (0: steps)
ddp_iterations: 30        # per receding-horizon BoxDDP solve (source=boxddp)
require_gait: true        # refuse a checkpoint that does not record its gait
log_every: 1              # log decimation for plots / rendering (metrics use every step)
plot_robots: 4
render: false             # write rollout.gif (needs an OpenGL backend: README)
render_robot: 0
render_fps: 25
push_grid:                # one push per robot: impulses [N s] x directions (sets the robot count)
  impulses: []
  directions: 8
  time: 1.0
  duration: 0.1
experiment: ""            # adds that experiment's metrics and plots (vnqp.apps.experiments; presets set it)
timing_repeats: 0         # rerun the compiled rollout to time a control step (0: off)
