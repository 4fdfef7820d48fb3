"""The main job, as far as the pipeline goes so far: batched BoxDDP solves and their plots.

:func:`run` solves one locomotion OCP per commanded velocity (one vmapped batch), writes a
plot of each solution (CoM velocity against the command, CoM height, forces per foot) and
``metrics.json`` into ``cfg.out_dir``, and returns the metrics.
"""

import json
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from vnqp.config import Config
from vnqp.gait import get_gait
from vnqp.ocp import make_problem, solve
from vnqp.robot import FOOT_NAMES


def solve_commands(cfg: Config):
    """Solve the OCP from standing for each command: returns (ocps, solutions), batched."""
    o = cfg.ocp
    dtype = jnp.float64 if cfg.x64 else jnp.float32
    gait = get_gait(cfg.gait.name, cycle=cfg.gait.cycle, stance_fraction=cfg.gait.stance_fraction)
    T = cfg.horizon()
    x0 = jnp.zeros(12, dtype).at[2].set(o.com_height)
    cmds = jnp.asarray(cfg.commands, dtype)
    q = jnp.asarray(o.q, dtype)

    def one(v):
        ocp = make_problem(gait, x0, v, T, dt=o.dt, q=q, q_final=o.q_final_factor * q, r=o.r,
                           fz_max=o.fz_max, f_xy_max=o.f_xy_max, com_height=o.com_height)
        return ocp, solve(ocp, x0, max_iterations=o.max_iterations, tolerance=o.tolerance,
                          hessian=o.hessian)

    return jax.jit(jax.vmap(one))(cmds)


def plot_solution(ocp, sol, v_cmd, path: str, title: str) -> None:
    """CoM velocity vs command, CoM height and per-foot forces of one solution."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    dt = float(ocp.dt)
    xs, us = np.asarray(sol.xs), np.asarray(sol.us).reshape(-1, 4, 3)
    t_x = np.arange(xs.shape[0]) * dt
    t_u = np.arange(us.shape[0]) * dt
    fig, ax = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    for i, (lab, col) in enumerate((("x", "C0"), ("y", "C1"))):
        ax[0].plot(t_x, xs[:, 6 + i], col, label=f"$\\dot c_{lab}$")
        ax[0].axhline(v_cmd[i], color=col, ls="--", lw=0.8, label=f"command {lab}")
    ax[0].set_ylabel("CoM velocity [m/s]")
    ax[0].legend(ncol=4, fontsize=8)
    ax[1].plot(t_x, xs[:, 2], "k")
    ax[1].axhline(float(ocp.x_ref[0, 2]), color="k", ls="--", lw=0.8)
    ax[1].set_ylabel("CoM height [m]")
    for i, name in enumerate(FOOT_NAMES):
        ax[2].plot(t_u, us[:, i, 2], label=f"{name} $F_z$")
    ax[2].set_ylabel("vertical force [N]")
    ax[2].set_xlabel("time [s]")
    ax[2].legend(ncol=4, fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run(cfg: Config) -> dict:
    """Solve, plot and summarise; writes into ``cfg.out_dir``."""
    cfg.validate()
    os.makedirs(cfg.out_dir, exist_ok=True)
    t0 = time.perf_counter()
    with jax.enable_x64(cfg.x64):
        ocps, sols = jax.block_until_ready(solve_commands(cfg))
    seconds = time.perf_counter() - t0
    T = cfg.horizon()
    per_cmd = []
    for i, v in enumerate(cfg.commands):
        ocp_i = jax.tree.map(lambda a, i=i: a[i], ocps)
        sol_i = jax.tree.map(lambda a, i=i: a[i], sols)
        xs = np.asarray(sol_i.xs)
        mid = slice(T // 3, 2 * T // 3)
        name = f"ocp_{cfg.gait.name}_{i}.png"
        plot_solution(ocp_i, sol_i, v, os.path.join(cfg.out_dir, name),
                      f"{cfg.gait.name}, v_cmd = ({v[0]:+.2f}, {v[1]:+.2f}) m/s, "
                      f"cost {float(sol_i.cost):.1f}, {int(sol_i.iterations)} iterations")
        per_cmd.append({
            "v_cmd": v, "converged": bool(sol_i.converged), "status": int(sol_i.status),
            "iterations": int(sol_i.iterations), "cost": float(sol_i.cost),
            "com_height_min": float(xs[:, 2].min()), "com_height_max": float(xs[:, 2].max()),
            "mean_velocity_middle_third": xs[mid, 6:8].mean(axis=0).tolist(),
            "plot": name})
    metrics = {"stage": "ocp", "gait": cfg.gait.name, "horizon": T,
               "dtype": "float64" if cfg.x64 else "float32", "hessian": cfg.ocp.hessian,
               "solve_seconds_incl_compile": seconds, "solves": per_cmd}
    with open(os.path.join(cfg.out_dir, "metrics.json"), "w") as f:
        json.dump(metrics, f, indent=2)
    return metrics


def summary(metrics: dict) -> str:
    """A few printed lines for the end of the main job."""
    lines = [f"gait {metrics['gait']}: {len(metrics['solves'])} BoxDDP solves, horizon "
             f"{metrics['horizon']} knots, {metrics['dtype']}, "
             f"{metrics['solve_seconds_incl_compile']:.1f} s incl. compile"]
    for s in metrics["solves"]:
        v = s["mean_velocity_middle_third"]
        lines.append(
            f"  v_cmd ({s['v_cmd'][0]:+.2f}, {s['v_cmd'][1]:+.2f}) -> mean ({v[0]:+.2f}, "
            f"{v[1]:+.2f}) m/s, CoM z in [{s['com_height_min']:.3f}, {s['com_height_max']:.3f}]"
            f", {'converged' if s['converged'] else 'NOT converged'} in {s['iterations']} it")
    return "\n".join(lines)
