"""The apps' figures: each function takes the numbers it draws and the PNG's path.

The main job's BoxDDP demo solves (:func:`plot_solution`) and the per-run figures of the
paper's experiments (:func:`tracking_rmse`, :func:`push_success`, :func:`force_profile`;
:mod:`vnqp.apps.experiments` computes what they show). matplotlib is imported on first
use, with the non-interactive Agg backend.
"""

import numpy as np

from vnqp.robot import FOOT_NAMES


def pyplot():
    """``matplotlib.pyplot`` on the Agg backend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_solution(ocp, sol, v_cmd, path: str, title: str) -> None:
    """CoM velocity vs command, CoM height and per-foot forces of one BoxDDP solution."""
    plt = pyplot()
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


def tracking_rmse(commands, rmse, fell, title: str, path: str) -> None:
    """Velocity RMSE per command as bars (red: the robot fell); a scheduled command is
    labelled "sched"."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 3))
    lab = [f"({c[0]:+.1f},{c[1]:+.1f})" if not isinstance(c[0], list) else "sched"
           for c in commands]
    v = [np.nan if x is None else x for x in rmse]
    ax.bar(range(len(v)), v, color=["C3" if f else "C0" for f in fell])
    ax.set_xticks(range(len(v)), lab, rotation=30, fontsize=7)
    ax.set_ylabel("velocity RMSE [m/s]")
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def push_success(impulses, success_rate, title: str, path: str) -> None:
    """Success rate against push impulse."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5, 3))
    ax.plot(impulses, success_rate, "o-")
    ax.set_xlabel("impulse [N s]")
    ax.set_ylabel("success rate")
    ax.set_ylim(-0.05, 1.05)
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def force_profile(forces, dt: float, title: str, path: str) -> None:
    """One robot's commanded forces [T, 12] (FL FR HL HR × xyz) against time, a panel per
    foot, at the control interval ``dt``."""
    plt = pyplot()
    n = forces.shape[0]
    t = (np.arange(n) + 1) * dt
    f = np.asarray(forces).reshape(n, 4, 3)
    fig, ax = plt.subplots(4, 1, figsize=(7, 7), sharex=True)
    for k, foot in enumerate(FOOT_NAMES):
        for j, lab in enumerate("xyz"):
            ax[k].plot(t, f[:, k, j], lw=0.9, label=f"$F_{lab}$")
        ax[k].set_ylabel(f"{foot} [N]")
    ax[0].legend(ncol=3, fontsize=7)
    ax[-1].set_xlabel("time [s]")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def robustness(draw: dict, fell, rmse, table: dict, rmse_tol: float, title: str,
               path: str) -> None:
    """Randomised plants: per factor, each robot's RMSE against its drawn value (x: fell)
    and the tracked rate per bin (right axis; ``table`` from
    :func:`vnqp.sim.metrics.by_factor`)."""
    plt = pyplot()
    names = list(draw)
    cols = 4
    nrow = -(-len(names) // cols)
    fig, ax = plt.subplots(nrow, cols, figsize=(3.2 * cols, 2.4 * nrow), squeeze=False)
    for a, name in zip(ax.flat, names, strict=False):
        v = np.asarray(draw[name])
        a.scatter(v[~fell], rmse[~fell], s=4, c="C0", label="walked")
        if fell.any():
            a.scatter(v[fell], np.full(fell.sum(), 0.0), s=8, c="C3", marker="x", label="fell")
        a.axhline(rmse_tol, color="0.6", lw=0.6)
        a.set_xlabel(name, fontsize=8)
        a.set_ylabel("RMSE [m/s]", fontsize=8)
        t = table[name]
        mid = 0.5 * (np.asarray(t["edges"][:-1]) + np.asarray(t["edges"][1:]))
        b = a.twinx()
        b.plot(mid, [np.nan if w is None else w for w in t["tracked"]], "k.-", lw=1)
        b.set_ylim(-0.05, 1.05)
        b.tick_params(labelsize=7)
        a.tick_params(labelsize=7)
    for a in list(ax.flat)[len(names):]:
        a.axis("off")
    ax[0, 0].legend(fontsize=6)
    fig.suptitle(title, fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
