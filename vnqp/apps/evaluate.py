"""Closed-loop evaluation app (``vnqp-eval``): a config's scenario on a plant.

:func:`evaluate` turns a :class:`vnqp.apps.config.Config` into the numeric stages' objects
and runs them: the plant (``eval.sim``: the centroidal model, :class:`vnqp.sim.plants.
CentroidalPlant`, or the robot, ``ocp.robot``, in MJX with the scenario's obstacles,
:mod:`vnqp.sim.mjx_plant`),
the controller (:func:`controller_config` → :func:`vnqp.sim.controller.controller_params`),
the value source (``eval.source``: the ValueNet, or receding-horizon BoxDDP with the OCP
settings whole; held for ``eval.controller.value_divisor`` steps), the scenario's runtime arrays
(:func:`make_scenario`: ``eval``'s commands, pushes, noise and latency, or the randomised
``eval.scenario``, :class:`vnqp.sim.scenario.ScenarioConfig`) and one jitted
:func:`vnqp.sim.evaluation.evaluate` (the one rollout). Metrics are
:mod:`vnqp.sim.metrics`' (the same names on both plants). :func:`run` writes
``metrics.json``, ``velocity.png``, ``forces.png`` (and ``rollout.gif``) into
``cfg.out_dir``. This module never imports Hydra.
"""

import dataclasses
import json
import os
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from vnqp.apps.checkpoints import EvalSetupError, load_valuenet, resolve_checkpoint
from vnqp.apps.config import Config, EvalConfig
from vnqp.apps.scenario import obstacles, robot_commands, scenario_from_config
from vnqp.robot import FOOT_NAMES, robot_constants
from vnqp.sim.controller import ControllerConfig, controller_params
from vnqp.sim.evaluation import evaluate as evaluate_scenario
from vnqp.sim.evaluation import results
from vnqp.sim.metrics import tabulate
from vnqp.sim.rollout import RolloutConfig
from vnqp.sim.scenario import max_latency_steps, scenario_of_draw
from vnqp.sim.sources import ddp_source, held, valuenet_source

__all__ = ["EvalResult", "EvalSetupError", "checked", "controller_config", "evaluate", "make_plant",
           "make_source", "run", "summary", "value_source"]


class EvalResult(NamedTuple):
    """What :func:`evaluate` returns: per-robot metrics [B] (numpy,
    :func:`vnqp.sim.metrics.finalize`), the logs of the first ``eval.plot_robots`` robots
    (numpy, [b, T, ...]: :class:`vnqp.sim.rollout.Log` with ``forces`` as [b, T, 12]), the
    scenario, the warm rollout timing (``eval.timing_repeats``; empty when off) and, for a
    randomised scenario (``eval.scenario``), its draw ({factor: [B]} numpy,
    :meth:`vnqp.sim.scenario.ScenarioConfig.draw`)."""

    metrics: dict
    log: object
    scenario: object
    timing: dict = {}
    draw: dict = {}


def controller_config(cfg: Config) -> ControllerConfig:
    """``cfg.eval.controller``, whole, with its delay line long enough for the scenario's
    latency."""
    ev = cfg.eval
    return dataclasses.replace(ev.controller, latency_buffer=max(
        ev.latency_steps(), max_latency_steps(ev.scenario, ev.controller.control_dt),
        ev.controller.latency_buffer))


def make_scenario(cfg: Config, plant, dtype):
    """(the :class:`vnqp.sim.scenario.Scenario` of ``cfg.eval``, its draw or {}): the
    randomised scenario of ``eval.scenario`` when it has robots, else the commands, pushes,
    noise and latency of ``eval``."""
    ev = cfg.eval
    if not ev.scenario.enabled:
        return scenario_from_config(ev, plant, dtype), {}
    noise = np.repeat(np.asarray(ev.noise_std, np.float64), 3)
    draw = ev.scenario.draw(cfg.gait.max_speed())
    sc = scenario_of_draw(ev.scenario, draw, plant, control_dt=ev.controller.control_dt,
                          commands=ev.commands, noise_std=noise, dtype=dtype)
    return sc, draw


def make_plant(cfg: Config):
    """The plant of ``cfg.eval.sim`` for ``cfg.ocp.robot``: the centroidal model, or the
    robot in MJX with the scenario's obstacles as floor-like boxes."""
    robot = cfg.ocp.robot
    if cfg.eval.sim == "centroidal":
        from vnqp.sim.plants import CentroidalPlant

        return CentroidalPlant(robot_constants(robot))
    from vnqp.sim.mjx_plant import load_mjx_model

    try:
        return load_mjx_model(_obstacle_model(cfg.eval, robot), robot=robot)
    except ValueError as e:
        raise EvalSetupError(f"eval.obstacle_height={cfg.eval.obstacle_height}: the MJX "
                             f"plant cannot use this model ({e})") from e


def _obstacle_model(ev: EvalConfig, robot: str):
    """``robot``'s committed model with the scenario's obstacles as floor-like boxes (None:
    none)."""
    boxes = obstacles(ev)
    if not boxes:
        return None
    import mujoco

    from vnqp.robot import robot_spec

    spec = mujoco.MjSpec.from_file(str(robot_spec(robot).mjcf))
    floor = spec.geom("floor")
    for i, (x, y, sx, sy, h) in enumerate(boxes):
        spec.worldbody.add_geom(name=f"obstacle{i}", type=mujoco.mjtGeom.mjGEOM_BOX,
                                pos=[x, y, h / 2], size=[sx / 2, sy / 2, h / 2],
                                rgba=[0.6, 0.4, 0.3, 1], contype=floor.contype,
                                conaffinity=floor.conaffinity, condim=floor.condim,
                                friction=floor.friction)
    return spec.compile()


def make_source(cfg: Config, params, ctrl):
    """(value source, per-robot initial aux [B, ...] or None) for ``cfg.eval.source``
    (:func:`value_source` with ``eval``'s divisor and BoxDDP iterations)."""
    ev = cfg.eval
    return value_source(ev.source, params, ctrl, cfg.ocp, value_divisor=ev.controller.value_divisor,
                        ddp_iterations=ev.ddp_iterations)


def value_source(kind: str, params, ctrl, ocp, *, value_divisor: int = 1,
                 ddp_iterations: int = 30):
    """(value source, a function command [2] → the source's initial aux, or None) of
    ``kind``: ``valuenet`` (ValueNet ``params``) or ``boxddp``, held for ``value_divisor``
    control steps.

    ``ctrl``: the controller's parameters. BoxDDP solves the OCP of ``ocp`` (every field,
    :class:`vnqp.ocp.OCPConfig`) from the measured state, ``ddp_iterations`` iterations
    warm-started from its last solution shifted by the value period, and starts from a full
    solve at the standing state."""
    if kind == "valuenet":
        return held(valuenet_source(params), value_divisor), None
    from vnqp.gait import plan_footholds
    from vnqp.ocp import problem_from_config, solve

    o, gait = ocp, ctrl.gait
    robot = robot_constants(o.robot)
    shift = int(round(value_divisor * ctrl.control_dt / o.dt))
    src = ddp_source(gait, o, ctrl.shoulders, max_iterations=ddp_iterations, shift=shift,
                     robot=robot)

    def warm(v):
        x0 = jnp.zeros(12, v.dtype).at[2].set(o.com_height)
        plan = plan_footholds(gait, 0.0, x0[:3], x0[6:9], v, ctrl.shoulders.astype(v.dtype),
                              o.horizon(gait), o.dt)
        problem = problem_from_config(plan, v, o, robot=robot, dtype=v.dtype)
        return solve(problem, x0, max_iterations=o.max_iterations, tolerance=o.tolerance,
                     hessian=o.hessian).us

    return held(src, value_divisor), warm


def evaluate(cfg: Config, params=None) -> EvalResult:
    """Run ``cfg.eval``'s scenario with ValueNet ``params`` (source ``valuenet``) or BoxDDP;
    per-robot metrics and the logs of the first ``eval.plot_robots`` robots (numpy)."""
    ev = cfg.eval
    dtype = jnp.float64 if cfg.x64 else jnp.float32
    if ev.steps() % ev.log_every:
        raise EvalSetupError(f"{ev.steps()} control steps is not a multiple of "
                             f"eval.log_every={ev.log_every}")
    with jax.enable_x64(cfg.x64):
        plant = make_plant(cfg)
        ctrl = controller_params(controller_config(cfg), cfg.gait_model(), cfg.ocp,
                                 robot_constants(cfg.ocp.robot))
        sc, draw = make_scenario(cfg, plant, dtype)
        groups = ("measured", "feet", "tau") + (("qpos",) if ev.render else ())
        rc = RolloutConfig(steps=ev.steps(), log_every=ev.log_every, settle=ev.settle,
                           log=groups)
        n_plot = min(ev.plot_robots, sc.num_robots)

        def run(scenario, net):
            source, warm = make_source(cfg, net, ctrl)
            aux0 = None if warm is None else jax.vmap(warm)(scenario.cmd[:, 0])
            return evaluate_scenario(plant, ctrl, source, scenario, rc, aux0=aux0,
                                     log_robots=n_plot)

        fn = jax.jit(run)
        out = jax.block_until_ready(fn(sc, params))
        timing = _time_repeats(lambda: fn(sc, params), ev)
        metrics, log = results(out)
        log = log._replace(forces=log.forces.reshape(*log.forces.shape[:2], 12))
    return EvalResult(metrics, log, sc, timing, draw)


def _time_repeats(call, ev: EvalConfig) -> dict:
    """Wall time of ``ev.timing_repeats`` further calls of the compiled rollout ``call``:
    best and median seconds per call and per control step of the whole batch (empty when
    ``timing_repeats`` is 0)."""
    if not ev.timing_repeats:
        return {}
    ts = []
    for _ in range(ev.timing_repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(call())
        ts.append(time.perf_counter() - t0)
    best, med, n = min(ts), float(np.median(ts)), ev.steps()
    return {"repeats": len(ts), "repeat_total_s": float(sum(ts)), "rollout_s_best": best,
            "rollout_s_median": med,
            "ms_per_control_step": 1e3 * best / n, "ms_per_control_step_median": 1e3 * med / n,
            "robots": ev.robots()}



def checked(cfg: Config) -> Config:
    """``cfg`` validated for a ``vnqp-eval`` run, with ``eval.checkpoint=auto`` resolved
    (:func:`resolve_checkpoint`); ValueError (:class:`EvalSetupError`) naming the field:
    a bad value, no checkpoint for the ValueNet source, an obstacle on the centroidal
    model."""
    cfg.validate()
    cfg = dataclasses.replace(cfg, eval=dataclasses.replace(cfg.eval,
                                                            checkpoint=resolve_checkpoint(cfg)))
    ev = cfg.eval
    ev.validate(max_speed=cfg.gait.max_speed(), require_checkpoint=ev.source == "valuenet")
    if ev.sim == "centroidal" and ev.obstacle_height > 0:
        raise EvalSetupError("eval.obstacle_height > 0 needs eval.sim=mjx (the centroidal "
                             "model has no terrain)")
    return cfg


def run(cfg: Config) -> dict:
    """``vnqp-eval``: evaluate, write ``metrics.json`` and plots into ``cfg.out_dir``."""
    from vnqp.benchmarking import environment

    cfg = checked(cfg)
    ev = cfg.eval
    os.makedirs(cfg.out_dir, exist_ok=True)
    timings = {}
    t0 = time.perf_counter()
    params, ck_info = None, None
    if ev.source == "valuenet" or ev.checkpoint:
        ckpt, ck_info = load_valuenet(cfg)
        params = ckpt.params
    timings["load_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = evaluate(cfg, params)
    jax.block_until_ready(res.metrics)
    timings["rollout_s_incl_compile"] = (time.perf_counter() - t0
                                         - res.timing.get("repeat_total_s", 0.0))
    if ev.scenario.enabled:  # the drawn commands (float32 arrays, rounded for the table)
        cmd_time, cmd = (np.round(np.asarray(a, np.float64), 6)
                         for a in (res.scenario.cmd_time, res.scenario.cmd))
    else:
        cmd_time, cmd = robot_commands(ev)
    rows, agg = tabulate(res.metrics, cmd_time, cmd, ev.steps())
    plots = plot_eval(res, cfg, cfg.out_dir)
    files = dict(plots)
    experiment = None
    if ev.experiment:
        from vnqp.apps.experiments import analyze

        experiment, extra = analyze(ev.experiment, res, cfg, rows)
        files.update(extra)
    timings.update({f"warm_{k}": v for k, v in res.timing.items()})
    if ev.render:
        from vnqp.apps import render

        t0 = time.perf_counter()
        files["render"] = render.render_log(res.log, cfg, os.path.join(
            cfg.out_dir, "rollout.gif"), obstacles(ev))
        timings["render_s"] = time.perf_counter() - t0
    metrics = {
        "gait": cfg.gait.name, "source": ev.source, "sim": ev.sim, "seed": ev.seed,
        "control_hz": ev.controller.control_hz,
        "value_hz": ev.controller.control_hz / ev.controller.value_divisor,
        "steps": ev.steps(), "seconds": ev.seconds, "settle": ev.settle,
        "constrained": ev.controller.constrained, "checkpoint": ck_info,
        "aggregate": agg, "robots": rows, "experiment": experiment, "files": files,
        "timings": timings,
        "config": dataclasses.asdict(cfg), "environment": environment(),
    }
    with open(os.path.join(cfg.out_dir, "metrics.json"), "w") as f:
        json.dump(metrics, f, indent=2)
    return metrics



# ----------------------------------------------------------------------------- output


def plot_eval(res: EvalResult, cfg: Config, out_dir: str) -> dict:
    """velocity.png (measured vs commanded per plotted robot) and forces.png (commanded
    force per foot, up to 4 robots). Returns {name: file}."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    log, ev = res.log, cfg.eval
    n, T = log.x.shape[:2]
    n = min(n, 8)  # robots drawn (more may be logged for an experiment's analysis)
    if n == 0:
        return {}
    t = (np.arange(T) * ev.log_every + 1) / ev.controller.control_hz
    fig, ax = plt.subplots(n, 1, figsize=(8, 2.2 * n + 0.6), sharex=True, squeeze=False)
    for i in range(n):
        a = ax[i, 0]
        for j, (lab, col) in enumerate((("x", "C0"), ("y", "C1"))):
            a.plot(t, log.x[i, :, 6 + j], col, lw=1, label=f"$\\dot c_{lab}$")
            a.plot(t, log.v_cmd[i, :, j], col, ls="--", lw=0.8, label=f"command {lab}")
        a.set_ylabel(f"robot {i} [m/s]")
        a.axvline(ev.settle, color="0.6", lw=0.6)
    ax[0, 0].legend(ncol=4, fontsize=7)
    ax[-1, 0].set_xlabel("time [s]")
    fig.suptitle(f"{cfg.gait.name}, {ev.source} on {ev.sim}: CoM velocity vs command")
    fig.tight_layout()
    fig.savefig(os.path.join(out_dir, "velocity.png"), dpi=100)
    plt.close(fig)

    nr = min(n, 4)
    f = log.forces[:n].reshape(n, T, 4, 3)
    fig, ax = plt.subplots(4, nr, figsize=(4 * nr + 1, 8), sharex=True, squeeze=False)
    for i in range(nr):
        for k, foot in enumerate(FOOT_NAMES):
            a = ax[k, i]
            for j, lab in enumerate("xyz"):
                a.plot(t, f[i, :, k, j], lw=0.8, label=f"$F_{lab}$")
            if i == 0:
                a.set_ylabel(f"{foot} [N]")
            if k == 0:
                a.set_title(f"robot {i}", fontsize=9)
    ax[0, 0].legend(ncol=3, fontsize=7)
    for i in range(nr):
        ax[-1, i].set_xlabel("time [s]")
    fig.suptitle(f"{cfg.gait.name}, {ev.source} on {ev.sim}: commanded foot forces")
    fig.tight_layout()
    fig.savefig(os.path.join(out_dir, "forces.png"), dpi=100)
    plt.close(fig)
    return {"velocity_plot": "velocity.png", "forces_plot": "forces.png"}


# What the columns of summary()'s table mean (vnqp.sim.metrics has the definitions).
TABLE_LEGEND = (
    "vel RMSE: CoM velocity vs command [m/s] after eval.settle; per cycle: the same of the "
    "gait-cycle means (the oscillation within a cycle removed)",
    "min Fz: smallest commanded vertical force of a stance foot [N]; QP fail: control steps "
    "whose force QP was not solved accurately",
    "slip: summed horizontal distance the stance feet slid [m]; τ sat: fraction of joint "
    "torques clipped at their limits (both 0 on the centroidal model, which has no legs)",
)


def summary(metrics: dict) -> str:
    """A short table: the ValueNet run (path, epoch), one line per robot (first 16), the
    columns' legend (:data:`TABLE_LEGEND`) and the aggregate."""
    a = metrics["aggregate"]
    fmt = lambda v, s=".3f": "-" if v is None else format(v, s)  # noqa: E731
    ck = metrics.get("checkpoint")
    lines = [f"{metrics['gait']} / {metrics['source']} on {metrics['sim']}: {a['robots']} "
             f"robots, {metrics['seconds']} s at {metrics['control_hz']:g} Hz (value "
             f"{metrics['value_hz']:g} Hz), seed {metrics['seed']}"
             + (f"; ValueNet {ck['path']} (epoch {ck['epoch']})" if ck else ""),
             f"{'robot':>5} {'v_cmd':>14} {'vel RMSE':>9} {'per cycle':>9} {'fell':>5} "
             f"{'min Fz':>8} "
             f"{'QP fail':>7} {'slip':>7} {'τ sat':>6}"]
    for r in metrics["robots"][:16]:
        v = r["v_cmd"]
        cmd = (f"schedule ({len(v)})" if isinstance(v[0], list)
               else f"({v[0]:+.2f}, {v[1]:+.2f})")
        lines.append(f"{r['robot']:>5} {cmd:>14} {fmt(r['velocity_rmse']):>9} "
                     f"{fmt(r.get('velocity_rmse_cycle')):>9} "
                     f"{'yes' if r['fell'] else 'no':>5} {fmt(r['min_fz'], '.2f'):>8} "
                     f"{r['qp_failures']:>7} {fmt(r['slip']):>7} "
                     f"{fmt(r['torque_saturation'], '.2f'):>6}")
    if len(metrics["robots"]) > 16:
        lines.append(f"  ... {len(metrics['robots']) - 16} more in metrics.json")
    lines.append(f"all: falls {a['falls']}/{a['robots']}, velocity RMSE mean "
                 f"{fmt(a['velocity_rmse_mean'])} (standing robots "
                 f"{fmt(a['velocity_rmse_mean_standing'])}), min Fz {fmt(a['min_fz'], '.2f')} N,"
                 f" QP failures {a['qp_failures']} ({a['qp_failure_rate']:.2%} of steps)")
    lines += [f"  {line}" for line in TABLE_LEGEND]
    ex = metrics.get("experiment") or {}
    if ex.get("name") == "robustness" and "totals" in ex:
        from vnqp.apps.experiments import robustness_table

        t = ex["totals"]
        lines.append(f"robustness: walked {t['walked']:.1%} of {t['robots']} randomised "
                     f"robots, tracked (RMSE <= {t['rmse_tol']} m/s) {t['tracked']:.1%}; "
                     f"RMSE median {fmt(t['rmse_median'])}, p95 {fmt(t['rmse_p95'])}. "
                     "Per bin of each factor, tracked (walked):")
        lines.append(robustness_table(ex))
    return "\n".join(lines)
