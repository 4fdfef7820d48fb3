"""The public controller driving MuJoCo C (``mujoco.mj_step``): a runnable example.

    python experiments/mujoco_c_loop.py --gait trot --seconds 5 --vx 0.3
    python experiments/mujoco_c_loop.py --gait bound --mjcf my_solo12.xml
    python experiments/mujoco_c_loop.py --robot go2 --vx 0.6

Loads vnqp's MjModel of ``--robot`` (or ``--mjcf``, a model of that robot), builds
``Controller.load(gait, plant=model, robot=robot)``
and steps the physics ``ctrl.dt / timestep`` times between control steps, holding
``d.ctrl``. Prints the CoM velocity tracking RMSE (after ``--settle`` s, against the
command) and whether the robot fell (CoM z < 0.1 m or |roll|, |pitch| > 0.8 rad).
"""

import argparse
import time

import mujoco
import numpy as np

FALL_HEIGHT, FALL_TILT = 0.1, 0.8  # as vnqp.sim.metrics


def run(ctrl, model: mujoco.MjModel, seconds: float, v_cmd, settle: float = 0.5,
        qpos0=None) -> dict:
    """Run ``ctrl`` on ``model`` from ``qpos0`` (None: ``ctrl.standing_qpos``) at rest.

    Returns a dict: velocity_rmse [m/s] (|ċ_xy − v_cmd| RMS over control steps from
    ``settle`` on, the estimate at each step's start), fell (bool), fall_time [s] (None),
    x [T, 12] the estimates, u [T, nu] the ctrl applied, qp_status [T], first_step_s (the
    first call, compilation included), wall_s (the other steps, physics included).
    """
    substeps = int(round(ctrl.dt / model.opt.timestep))
    if substeps < 1 or abs(substeps * model.opt.timestep - ctrl.dt) > 1e-9:
        raise ValueError(f"control period {ctrl.dt} s is not a multiple of the physics step "
                         f"{model.opt.timestep} s")
    d = mujoco.MjData(model)
    d.qpos[:] = ctrl.standing_qpos if qpos0 is None else qpos0
    mujoco.mj_forward(model, d)
    v_cmd = np.asarray(v_cmd, np.float64)
    state = ctrl.init(d.qpos, d.qvel, v_cmd)
    steps = int(round(seconds / ctrl.dt))
    xs, us, status = [], [], []
    start = first = time.perf_counter()
    for k in range(steps):
        state, u, info = ctrl.step(state, d.qpos, d.qvel, v_cmd)
        if k == 0:
            u.block_until_ready()
            start = time.perf_counter()
            first = start - first
        d.ctrl[:] = np.asarray(u)
        for _ in range(substeps):
            mujoco.mj_step(model, d)
        xs.append(info.x)
        us.append(u)
        status.append(info.qp_status)
    x = np.asarray(xs, np.float64)
    wall = time.perf_counter() - start
    t = np.arange(steps) * ctrl.dt
    err = x[:, 6:8] - v_cmd
    track = t >= settle
    down = (x[:, 2] < FALL_HEIGHT) | np.any(np.abs(x[:, 3:5]) > FALL_TILT, axis=1)
    return {"velocity_rmse": float(np.sqrt(np.mean(np.sum(err[track] ** 2, axis=1)))),
            "fell": bool(down.any()),
            "fall_time": float(t[np.argmax(down)]) if down.any() else None,
            "x": x, "u": np.asarray(us), "qp_status": np.asarray(status),
            "first_step_s": first, "wall_s": wall}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--gait", choices=("trot", "bound"), default="trot",
                    help="the committed net's gait")
    ap.add_argument("--seconds", type=float, default=5.0, help="simulated time [s]")
    ap.add_argument("--vx", type=float, default=0.3,
                    help="commanded forward velocity [m/s]; |(vx, vy)| up to the net's "
                    "ctrl.max_speed (0.6; the controller warns above it)")
    ap.add_argument("--vy", type=float, default=0.0, help="commanded lateral velocity [m/s]")
    ap.add_argument("--settle", type=float, default=0.5,
                    help="seconds before the velocity RMSE counts")
    ap.add_argument("--robot", default="solo12", help="vnqp.robot.ROBOTS name")
    ap.add_argument("--mjcf", default=None, help="an MJCF of the robot with its joint names")
    ap.add_argument("--checkpoint", default=None,
                    help="ValueNet checkpoint dir (None: the committed one)")
    args = ap.parse_args(argv)

    from vnqp import Controller
    from vnqp.robot import load_model

    model = (load_model(args.robot) if args.mjcf is None
             else mujoco.MjModel.from_xml_path(args.mjcf))
    t0 = time.perf_counter()
    ctrl = Controller.load(args.gait, checkpoint=args.checkpoint, plant=model,
                           robot=args.robot)
    print(f"controller: {args.robot} {args.gait}, dt {ctrl.dt} s, physics {model.opt.timestep} s, "
          f"built in {time.perf_counter() - t0:.1f} s")
    r = run(ctrl, model, args.seconds, (args.vx, args.vy), settle=args.settle)
    from vnqp.qp import QPStatus

    bad = int(np.sum(~np.asarray(QPStatus.accurate(r["qp_status"]))))
    print(f"{args.seconds} s at v_cmd ({args.vx}, {args.vy}) m/s: velocity RMSE "
          f"{r['velocity_rmse']:.4f} m/s (after {args.settle} s), fell: {r['fell']}"
          + (f" at {r['fall_time']:.3f} s" if r["fell"] else "")
          + f", QP steps not certified: {bad}, final CoM z {r['x'][-1, 2]:.3f} m, "
          f"first step {r['first_step_s']:.1f} s (compile), then {r['wall_s']:.1f} s wall "
          f"({1e6 * r['wall_s'] / (len(r['x']) - 1):.0f} µs per control step incl. physics)")
    return r


if __name__ == "__main__":
    main()
