"""Experiment 10 (issue 7): gradients of a closed-loop tracking objective w.r.t. controller
parameters, through the simulator and the force QP; finite-difference check; a few Adam steps;
before/after on held-out commands and initial states.

    python experiments/differentiable.py --out experiments/results/differentiable
    python experiments/differentiable.py --skip-mjx ...        # centroidal loop only

Writes ``differentiable.json`` (settings, gradient-check tables, tuning curves, held-out
metrics before/after) and ``differentiable.png`` (objective vs Adam step) into ``--out``.
Everything runs in float64 (the finite-difference check needs it; the tuning reuses the same
compiled functions). Library: :mod:`vnqp.sim.tuning`.
"""

import argparse
import json
import platform
import time
from functools import partial
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from vnqp.gait import get_gait  # noqa: E402
from vnqp.ocp import OCPConfig  # noqa: E402
from vnqp.robot import solo12_constants  # noqa: E402
from vnqp.sim import tuning as tn  # noqa: E402
from vnqp.sim.controller import ControllerConfig, controller_params  # noqa: E402
from vnqp.sim.metrics import finalize  # noqa: E402
from vnqp.sim.plants import CentroidalPlant  # noqa: E402
from vnqp.sim.rollout import RolloutConfig, rollout  # noqa: E402
from vnqp.sim.scenario import make_scenario  # noqa: E402
from vnqp.valuenet import load_checkpoint  # noqa: E402
from vnqp.valuenet.committed import committed_checkpoint  # noqa: E402


def _tuning_record(a, checks, t_check, res, t_tune, theta0, f_held, before, after) -> dict:
    """The gradient-check, tuning-curve and held-out parts of a section's JSON record."""
    return {
        "gradient_check": checks, "check_seconds": t_check,
        "tuning": {"objective": res.objective.tolist(), "grad_norm": res.grad_norm.tolist(),
                   "theta_before": tn.physical(theta0), "theta_after": tn.physical(res.theta),
                   "seconds": t_tune},
        "held_out": {"objective_before": float(f_held(theta0)),
                     "objective_after": float(f_held(res.theta)),
                     "eval_duration_s": a.eval_duration, "eval_settle_s": a.eval_settle,
                     "before": before, "after": after},
    }

def commands(n, seed, vmax):
    """n commands [n, 2] uniform in the disk of radius vmax, and initial CoM-velocity
    perturbations [n, 3] (±0.1 m/s horizontal, ±0.05 vertical)."""
    rng = np.random.default_rng(seed)
    ang = rng.uniform(0, 2 * np.pi, n)
    rad = vmax * np.sqrt(rng.uniform(0, 1, n))
    v = np.stack([rad * np.cos(ang), rad * np.sin(ang)], -1)
    dv = rng.uniform(-1, 1, (n, 3)) * np.array([0.1, 0.1, 0.05])
    return v, dv


def centroidal_batch(plant, v, dv, robot):
    x0 = np.zeros((len(v), 12))
    x0[:, 2] = robot.com_height
    x0[:, 6:9] = dv
    return make_scenario(plant, len(v), jnp.asarray(v), start=jnp.asarray(x0))


def mjx_batch(plant, v, dv, robot):
    q = np.broadcast_to(robot.qpos_standing, (len(v), 19)).copy()
    qd = np.zeros((len(v), 18))
    qd[:, :3] = dv
    return make_scenario(plant, len(v), jnp.asarray(v), start=(jnp.asarray(q), jnp.asarray(qd)))


def held_out_metrics(plant, task, theta, sc, a, steps_per_s):
    """Tracking metrics of a longer closed loop under θ (the one rollout, with metrics)."""
    p = tn.with_theta(theta, task.base)
    cfg = RolloutConfig(steps=int(round(a.eval_duration * steps_per_s)), settle=a.eval_settle,
                        log=())
    res = jax.jit(lambda s: rollout(plant, p, task.source_of(theta), s, cfg))(sc)
    return {k: np.asarray(v).tolist() for k, v in finalize(res.acc).items()}


def rows_json(rows):
    return [r._asdict() for r in rows]


def run_centroidal(a, robot, params, base, plant, train, held):
    names = ["r_xy", "r_z"]
    hz = 1.0 / base.control_dt
    task = tn.Task(tn.valuenet_source_of(params), base, steps=int(round(a.horizon * hz)),
                   settle=int(round(a.settle * hz)), smooth_weight=a.smooth_weight)
    theta0 = tn.log_theta(base, names, net=params.net if a.tune_net else None)
    f_train = jax.jit(partial(tn.objective, plant=plant, scenario=train, task=task))
    f_held = jax.jit(partial(tn.objective, plant=plant, scenario=held, task=task))
    t0 = time.time()
    checks = {}
    for h in a.fd_steps:
        checks[f"{h:g}"] = rows_json(tn.gradient_check(
            f_train, tn.log_theta(base, names, net=params.net), names + ["net"], step=h))
    t_check = time.time() - t0
    t0 = time.time()
    res = tn.tune(f_train, theta0, steps=a.tune_steps, learning_rate=a.lr,
                  net_learning_rate=a.net_lr)
    t_tune = time.time() - t0

    # Held-out closed loop: a longer rollout, tracking RMSE after settling, and the
    # objective itself on the held-out batch.
    def metrics_of(theta):
        return held_out_metrics(plant, task, theta, held, a, hz)

    before, after = metrics_of(theta0), metrics_of(res.theta)
    return {
        "task": {"gait": a.gait, "horizon_s": a.horizon, "settle_s": a.settle,
                 "smooth_weight": a.smooth_weight, "parameters": names + (
                     ["net"] if a.tune_net else [])},
        **_tuning_record(a, checks, t_check, res, t_tune, theta0, f_held, before, after),
    }


def run_mjx(a, robot, params, base, sim, train, held):
    names = ["r_xy", "r_z", *tn.GAINS]
    hz = 1.0 / base.control_dt
    task = tn.Task(tn.valuenet_source_of(params), base, steps=int(round(a.mjx_horizon * hz)),
                   settle=int(round(a.mjx_settle * hz)), smooth_weight=a.smooth_weight)
    theta0 = tn.log_theta(base, names)
    f_train = jax.jit(partial(tn.objective, plant=sim, scenario=train, task=task))
    f_held = jax.jit(partial(tn.objective, plant=sim, scenario=held, task=task))
    t0 = time.time()
    checks = {f"{h:g}": rows_json(tn.gradient_check(f_train, theta0, names, step=h))
              for h in a.fd_steps}
    t_check = time.time() - t0
    t0 = time.time()
    res = tn.tune(f_train, theta0, steps=a.mjx_tune_steps, learning_rate=a.lr)
    t_tune = time.time() - t0

    def metrics_of(theta):
        return held_out_metrics(sim, task, theta, held, a, hz)

    return {
        "task": {"gait": a.gait, "horizon_s": a.mjx_horizon, "settle_s": a.mjx_settle,
                 "smooth_weight": a.smooth_weight, "parameters": names,
                 "mjx_solver": {"iterations": int(sim.mj.opt.iterations),
                                "ls_iterations": int(sim.mj.opt.ls_iterations),
                                "timestep": sim.timestep}},
        **_tuning_record(a, checks, t_check, res, t_tune, theta0, f_held,
                         metrics_of(theta0), metrics_of(res.theta)),
    }


def plot(out, results):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = [k for k in ("centroidal", "mjx") if k in results]
    fig, axes = plt.subplots(1, len(keys), figsize=(5 * len(keys), 3.6), squeeze=False)
    for ax, k in zip(axes[0], keys, strict=True):
        r = results[k]
        J = r["tuning"]["objective"]
        ax.plot(np.arange(len(J)), J, "o-", label="training batch")
        h = r["held_out"]
        ax.plot([0, len(J) - 1], [h["objective_before"], h["objective_after"]], "s--",
                label="held-out batch")
        ax.set_xlabel("Adam step")
        ax.set_ylabel("objective J")
        ax.set_title(f"{k}: {', '.join(r['task']['parameters'])}", fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "differentiable.png", dpi=120)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=Path("experiments/results/differentiable"))
    ap.add_argument("--gait", default="trot", choices=("trot", "bound"))
    ap.add_argument("--checkpoint", type=Path, default=None, help="default: committed net")
    ap.add_argument("--r", type=float, default=1e-3, help="initial QP force weight")
    ap.add_argument("--train-robots", type=int, default=4)
    ap.add_argument("--held-robots", type=int, default=8)
    ap.add_argument("--vmax", type=float, default=0.5)
    ap.add_argument("--horizon", type=float, default=1.0, help="centroidal objective [s]")
    ap.add_argument("--settle", type=float, default=0.2)
    ap.add_argument("--smooth-weight", type=float, default=0.1)
    ap.add_argument("--fd-steps", type=float, nargs="+", default=[1e-4, 1e-6])
    ap.add_argument("--tune-steps", type=int, default=20)
    ap.add_argument("--tune-net", action="store_true", help="also tune the net's weights")
    ap.add_argument("--lr", type=float, default=0.1, help="Adam step on log parameters")
    ap.add_argument("--net-lr", type=float, default=1e-4)
    ap.add_argument("--eval-duration", type=float, default=2.0)
    ap.add_argument("--eval-settle", type=float, default=0.5)
    ap.add_argument("--skip-mjx", action="store_true")
    ap.add_argument("--skip-centroidal", action="store_true")
    ap.add_argument("--plot-only", action="store_true", help="redraw the PNG from the JSON")
    ap.add_argument("--mjx-horizon", type=float, default=0.2)
    ap.add_argument("--mjx-settle", type=float, default=0.0)
    ap.add_argument("--mjx-train-robots", type=int, default=2)
    ap.add_argument("--mjx-tune-steps", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)

    if a.plot_only:
        plot(a.out, json.loads((a.out / "differentiable.json").read_text()))
        return
    robot = solo12_constants()
    ckpt = a.checkpoint or committed_checkpoint(a.gait)
    a.checkpoint = str(ckpt)
    params = jax.tree.map(lambda x: jnp.asarray(x, jnp.float64), load_checkpoint(ckpt).params)
    problem = load_checkpoint(ckpt).problem
    gait = get_gait(a.gait, cycle=problem["cycle"])
    with jax.enable_x64(True):
        base = controller_params(ControllerConfig(command_accel=0.0), gait, OCPConfig(r=a.r),
                                 robot)
    v_tr, dv_tr = commands(a.train_robots, a.seed, a.vmax)
    v_ho, dv_ho = commands(a.held_robots, a.seed + 1000, a.vmax)
    results = {"settings": vars(a) | {"out": str(a.out)},
               "environment": {"jax": jax.__version__, "backend": jax.default_backend(),
                               "devices": [str(d) for d in jax.devices()],
                               "machine": platform.machine(), "float": "float64"},
               "commands": {"train": v_tr.tolist(), "train_dv0": dv_tr.tolist(),
                            "held_out": v_ho.tolist(), "held_out_dv0": dv_ho.tolist()}}
    t0 = time.time()
    a.out.mkdir(parents=True, exist_ok=True)
    if not a.skip_centroidal:
        plant = CentroidalPlant(robot)
        results["centroidal"] = run_centroidal(a, robot, params, base, plant,
                                               centroidal_batch(plant, v_tr, dv_tr, robot),
                                               centroidal_batch(plant, v_ho, dv_ho, robot))
        print("centroidal done", time.time() - t0, flush=True)
        (a.out / "differentiable.json").write_text(json.dumps(results, indent=1))
    if not a.skip_mjx:
        n = a.mjx_train_robots
        from vnqp.sim.mjx_plant import load_mjx_model

        sim = load_mjx_model()
        results["mjx"] = run_mjx(a, robot, params, base, sim,
                                 mjx_batch(sim, v_tr[:n], dv_tr[:n], robot),
                                 mjx_batch(sim, v_ho, dv_ho, robot))
        print("mjx done", time.time() - t0, flush=True)
    results["seconds"] = time.time() - t0
    (a.out / "differentiable.json").write_text(json.dumps(results, indent=1))
    plot(a.out, results)


if __name__ == "__main__":
    main()
