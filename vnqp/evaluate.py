"""Closed-loop evaluation of the one-step QP controller on a scenario (``vnqp-eval``).

A scenario (:class:`vnqp.config.EvalConfig`) is turned into per-robot *runtime arrays*
(:class:`Scenario`): initial states, piecewise-constant command schedules, pushes, sensor
noise and latency, a PRNG key. Sweeps that change only those (commands, push forces, noise
levels, delays up to the buffer length) reuse one compiled rollout; what changes shapes or
the program (number of robots, pushes, command segments, steps, rates, source, simulator)
compiles anew.

One batch of ``B`` robots runs as one jitted ``vmap`` over a ``lax.scan`` in time. Per
control step (``control_dt = 1 / control_hz``) the controller sees the delayed, noisy state
and the command of that time; the value source (ValueNet or receding-horizon BoxDDP) is
evaluated every ``value_divisor``-th step and held in between; the force QP runs every
step. Simulators (``eval.sim``):

- ``centroidal``: the controller closed on the centroidal model (:mod:`vnqp.sim`), pushes
  as a force on the CoM. No terrain, slip or joint torques (those metrics are ``None``).
- ``mjx``: Solo12 in MuJoCo MJX with the whole-body controller (:mod:`vnqp.sim.mjx_loop`).

Metrics per robot (:func:`compute_metrics`, at the full control rate, on device):
velocity RMSE after ``settle`` (against the command of each step), fall (CoM below 0.1 m or
|roll|, |pitch| above 0.8 rad, as :func:`vnqp.sim.tracking_metrics`) and its time, CoM
height range, minimum commanded F_z over stance feet, mean |ΔF| per step, QP failures
(steps whose status is not accurate, :meth:`vnqp.qp.QPStatus.accurate`), non-finite states.
On MJX they come from :func:`vnqp.sim.mjx_loop.metrics` (full-rate accumulators), with
stance-foot slip and the torque-saturation fraction added and, until that loop provides
them, fall time and mean |ΔF| left ``None``; a robot marked ``failed`` there counts as fallen.
The centroidal loop keeps its full-rate log on the device for the metrics
(about 110 bytes per robot-step: 2.2 GB for 4096 robots × 5000 steps).

:func:`run` does it all for a :class:`vnqp.config.Config` and writes ``metrics.json``,
``velocity.png``, ``forces.png`` (and ``rollout.gif``) into ``cfg.out_dir``. This module
never imports Hydra.
"""

import dataclasses
import json
import os
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from vnqp.config import COMMITTED_VALUENETS, Config, EvalConfig, committed_valuenets
from vnqp.data.features import NUM_FEATURES
from vnqp.dynamics import CentroidalParams, centroidal_dynamics
from vnqp.gait import Gait, get_gait
from vnqp.qp import ForceQPParams, QPStatus
from vnqp.robot import FOOT_NAMES, solo12_constants
from vnqp.sim import controller_step, init_controller, initial_command, ramp_command

FALL_HEIGHT = 0.1  # [m] CoM below: fallen (as vnqp.sim.tracking_metrics)
FALL_TILT = 0.8  # [rad] |roll| or |pitch| above: fallen
GAIT_FIELDS = ("gait_name", "cycle", "stance_fraction", "dt")  # must match the checkpoint's


class EvalSetupError(ValueError):
    """The evaluation cannot run as configured (checkpoint, simulator or scenario)."""


class Scenario(NamedTuple):
    """Per-robot runtime arrays (B robots, K command segments, P pushes).

    x0 [B, 12]; cmd_time [B, K] start of each command segment [s] (first 0, increasing);
    cmd [B, K, 2]; push_start, push_end [B, P] [s]; push_force [B, P, 3] world frame [N];
    noise_std [B, 12] (std of additive Gaussian noise on the controller's state);
    delay [B] int32 latency in control steps; key [B, 2] PRNG keys (noise).
    """

    x0: jax.Array
    cmd_time: jax.Array
    cmd: jax.Array
    push_start: jax.Array
    push_end: jax.Array
    push_force: jax.Array
    noise_std: jax.Array
    delay: jax.Array
    key: jax.Array

    @property
    def num_robots(self) -> int:
        return int(self.x0.shape[0])


class EvalLog(NamedTuple):
    """Per control step (leading axes [B, T]): x [12] centroidal state (centroidal sim:
    after the step; MJX: the estimate the controller saw), v_cmd [2] command of the step,
    forces [12] commanded, contact [4] scheduled, qp_status []; qpos [nq] (MJX, when
    rendering)."""

    x: jax.Array
    v_cmd: jax.Array
    forces: jax.Array
    contact: jax.Array
    qp_status: jax.Array
    qpos: jax.Array | None = None


# ----------------------------------------------------------------------------- scenario


def robot_commands(ev: EvalConfig) -> tuple[np.ndarray, np.ndarray]:
    """(cmd_time [B, K], cmd [B, K, 2]): ``command_schedule`` (rows [t, vx, vy]) for every
    robot if given, else robot i holds ``commands[i % len(commands)]``."""
    B = ev.robots()
    if ev.command_schedule:
        rows = np.asarray(ev.command_schedule, np.float64)
        return (np.broadcast_to(rows[:, 0], (B, len(rows))).copy(),
                np.broadcast_to(rows[:, 1:3], (B, len(rows), 2)).copy())
    c = np.asarray([ev.commands[i % len(ev.commands)] for i in range(B)], np.float64)
    return np.zeros((B, 1)), c[:, None, :]


def build_scenario(ev: EvalConfig, com_height: float, dtype=jnp.float32) -> Scenario:
    """The runtime arrays of ``ev`` (robots start standing at ``com_height``, at rest)."""
    B, P = ev.robots(), len(ev.pushes)
    cmd_time, cmd = robot_commands(ev)
    start, end, force = np.zeros((B, P)), np.zeros((B, P)), np.zeros((B, P, 3))
    for j, p in enumerate(ev.pushes):
        on = np.zeros(B, bool)
        on[list(p.robots) if p.robots else slice(None)] = True
        start[:, j], end[:, j] = p.time, p.time + p.duration
        force[on, j] = p.force
    sp, sa, sv, sw = ev.noise_std
    noise = np.asarray([sp] * 3 + [sa] * 3 + [sv] * 3 + [sw] * 3)
    x0 = np.zeros((B, 12))
    x0[:, 2] = com_height
    if ev.push_grid.impulses:
        pg = ev.push_grid
        i = np.arange(B)
        imp = np.asarray(pg.impulses, np.float64)[(i // pg.directions) % len(pg.impulses)]
        ang = 2 * np.pi * (i % pg.directions) / pg.directions
        grid = np.stack([np.cos(ang), np.sin(ang), np.zeros(B)], -1) * (imp / pg.duration)[:, None]
        start = np.concatenate([start, np.full((B, 1), pg.time)], 1)
        end = np.concatenate([end, np.full((B, 1), pg.time + pg.duration)], 1)
        force = np.concatenate([force, grid[:, None]], 1)
    keys = jax.random.split(jax.random.PRNGKey(ev.seed), B)
    f = lambda a: jnp.asarray(a, dtype)  # noqa: E731
    return Scenario(f(x0), f(cmd_time), f(cmd), f(start), f(end), f(force),
                    f(np.broadcast_to(noise, (B, 12))),
                    jnp.full((B,), ev.latency_steps(), jnp.int32), keys)


def command_at(cmd_time, cmd, t, eps=1e-6):
    """The command [2] at time t of one robot's schedule (cmd_time [K], cmd [K, 2]);
    a segment starting within ``eps`` after t counts as started (use half a step)."""
    k = jnp.clip(jnp.sum(cmd_time <= t + eps) - 1, 0, cmd_time.shape[0] - 1)
    return cmd[k]


def push_at(start, end, force, t, eps=1e-6):
    """Total external force [3] at time t (start, end [P], force [P, 3]): pushes with
    ``start <= t < end``, both bounds shifted by ``eps`` (use half a step)."""
    on = (t + eps >= start) & (t + eps < end)
    return jnp.sum(jnp.where(on[:, None], force, 0.0), axis=0)


def obstacles(ev: EvalConfig) -> list[tuple[float, float, float, float, float]]:
    """Boxes ``(x, y, sx, sy, height)`` of the scenario: one 0.1 m deep, 1 m wide box
    across the path, its near edge ``obstacle_distance`` ahead of the start (none at 0)."""
    if ev.obstacle_height <= 0:
        return []
    return [(ev.obstacle_distance + 0.05, 0.0, 0.1, 1.0, ev.obstacle_height)]


# ----------------------------------------------------------------------------- sources


class HeldAux(NamedTuple):
    """Aux state of :func:`held_source`: the inner source's aux, the last g [6], Vvv [6, 6]."""

    inner: jax.Array
    g: jax.Array
    Vvv: jax.Array


def held_source(source, fresh):
    """``source`` evaluated where ``fresh`` (a bool scalar) and its last (g, Vvv) held
    otherwise. Pass a ``fresh`` that is the same for every robot (from the shared step
    index): under ``vmap`` the ``lax.cond`` then stays a branch and held steps skip the
    source; a per-robot flag would turn it into a select that evaluates both."""

    def src(x, phi, cs):
        a: HeldAux = cs.aux

        def new(_):
            g, V, inner = source(x, phi, cs._replace(aux=a.inner))
            return g.astype(a.g.dtype), V.astype(a.Vvv.dtype), inner

        g, V, inner = jax.lax.cond(fresh, new, lambda _: (a.g, a.Vvv, a.inner), None)
        return g, V, HeldAux(inner, g, V)

    return src


def held_aux0(inner, dtype) -> HeldAux:
    return HeldAux(inner, jnp.zeros(6, dtype), jnp.eye(6, dtype=dtype))


# ----------------------------------------------------------------------------- simulators


@dataclasses.dataclass(frozen=True)
class LoopSpec:
    """What fixes the compiled rollout (static): gait, steps, rates, latency buffer."""

    gait: Gait
    steps: int
    control_dt: float
    value_divisor: int
    max_delay: int
    command_accel: float = 0.0


def simulate_centroidal(spec: LoopSpec, scenario: Scenario, source, qp: ForceQPParams,
                        aux0, *, shoulders, mass, inertia) -> EvalLog:
    """The closed loop on the centroidal model for every robot; logs [B, steps, ...].

    ``source``: a :data:`vnqp.sim.centroidal_loop.ValueSource`; ``aux0``: its initial
    state per robot (leading axis B) or ``None``. Without pushes, noise, latency, command
    changes and with ``value_divisor = 1`` this is :func:`vnqp.sim.rollout`.
    """
    dt = spec.control_dt
    plan_knots = int(round(float(spec.gait.cycle) / 0.004)) + 1
    D = spec.max_delay

    def one(sc: Scenario, aux):
        dtype = sc.x0.dtype
        sh = jnp.asarray(shoulders, dtype)
        inertia_inv = jnp.linalg.inv(jnp.asarray(inertia, dtype))
        m = jnp.asarray(mass, dtype)
        v0 = initial_command(sc.x0, command_at(sc.cmd_time, sc.cmd, 0.0), spec.command_accel)
        cs0 = init_controller(spec.gait, sc.x0, v0, sh, held_aux0(
            jnp.zeros(()) if aux is None else aux, dtype))
        hist0 = jnp.broadcast_to(sc.x0, (D + 1, 12))

        def step(carry, i):
            x, cs, hist = carry
            t = i * dt
            v_cmd = command_at(sc.cmd_time, sc.cmd, t, 0.5 * dt)
            src = held_source(source, i % spec.value_divisor == 0)
            noise = sc.noise_std * jax.random.normal(jax.random.fold_in(sc.key, i), (12,),
                                                     dtype)
            x_seen = hist[jnp.minimum(sc.delay, D)] + noise
            followed = ramp_command(cs.v_cmd, v_cmd, spec.command_accel, dt)
            forces, cs, _, res = controller_step(spec.gait, sh, x_seen,
                                                 cs._replace(v_cmd=followed), src, qp, dt,
                                                 plan_knots)
            p = CentroidalParams(m, inertia_inv, cs.feet, dt)
            x = centroidal_dynamics(x, forces.astype(dtype), p)
            push = push_at(sc.push_start, sc.push_end, sc.push_force, t, 0.5 * dt)
            x = x.at[6:9].add(dt * push / m)
            hist = jnp.concatenate([x[None], hist[:-1]])
            return (x, cs, hist), EvalLog(x, v_cmd, forces, cs.contact, res.status)

        _, log = jax.lax.scan(step, (sc.x0, cs0, hist0), jnp.arange(spec.steps))
        return log

    return jax.vmap(one)(scenario, aux0)


# ----------------------------------------------------------------------------- metrics


def compute_metrics(log: EvalLog, control_dt: float, settle: float,
                    cycle: float | None = None) -> dict:
    """Per-robot metrics [B] from full-rate logs [B, T, ...] (module docstring).

    ``cycle`` [s]: the gait cycle; adds ``velocity_rmse_cycle``, the RMS over windows of one
    cycle from ``settle`` on of the window-mean velocity error (NaN without a whole window),
    as :func:`vnqp.sim.mjx_loop.metrics` does."""
    x, T = log.x, log.x.shape[1]
    k = min(int(round(settle / control_dt)), T - 1)
    err = x[:, k:, 6:8] - log.v_cmd[:, k:]
    cyc = jnp.full(x.shape[0], jnp.nan, x.dtype)
    if cycle:
        w = int(round(cycle / control_dt))
        n_w = err.shape[1] // w
        if n_w:
            e = err[:, :n_w * w].reshape(err.shape[0], n_w, w, 2).mean(axis=2)
            cyc = jnp.sqrt(jnp.mean(jnp.sum(e**2, axis=-1), axis=-1))
    finite = jnp.all(jnp.isfinite(x), axis=-1)  # [B, T]
    down = (x[..., 2] < FALL_HEIGHT) | (jnp.abs(x[..., 3]) > FALL_TILT) | (
        jnp.abs(x[..., 4]) > FALL_TILT) | ~finite
    t = (jnp.arange(T) + 1) * control_dt
    fz = log.forces.reshape(*log.forces.shape[:2], 4, 3)[..., 2]
    df = jnp.linalg.norm(jnp.diff(log.forces, axis=1), axis=-1)
    m = {
        "velocity_rmse": jnp.sqrt(jnp.mean(jnp.sum(err**2, axis=-1), axis=-1)),
        "velocity_rmse_cycle": cyc,
        "fell": jnp.any(down, axis=1),
        "fall_time": jnp.min(jnp.where(down, t, jnp.inf), axis=1),
        "height_min": jnp.min(x[..., 2], axis=1),
        "height_max": jnp.max(x[..., 2], axis=1),
        "min_fz": jnp.min(jnp.where(log.contact, fz, jnp.inf), axis=(1, 2)),
        "mean_force_change": jnp.mean(df, axis=1),
        "qp_failures": jnp.sum(~QPStatus.accurate(log.qp_status), axis=1),
        "nonfinite": ~jnp.all(finite, axis=1),
    }
    return m


PER_ROBOT_KEYS = ("velocity_rmse", "velocity_rmse_cycle", "fell", "fall_time", "height_min",
                  "height_max", "min_fz",
                  "mean_force_change", "qp_failures", "nonfinite", "slip",
                  "torque_saturation")


def _num(v):
    """A JSON-safe Python number (non-finite -> None)."""
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    v = float(v)
    return v if np.isfinite(v) else None


def _finite(fn, a):
    """``fn`` over the finite entries of ``a`` (None when there are none)."""
    a = np.asarray(a, np.float64)
    return _num(fn(a[np.isfinite(a)])) if np.isfinite(a).any() else None


def tabulate(per_robot: dict, ev: EvalConfig, steps: int) -> tuple[list[dict], dict]:
    """Per-robot rows (with the robot's command, or schedule as rows [t, vx, vy]) and the
    aggregate: counts, and means / worst values over the robots whose state stayed finite
    (``_standing``: and did not fall)."""
    m = {k: np.asarray(v) for k, v in per_robot.items()}
    cmd_time, cmd = robot_commands(ev)
    B = cmd.shape[0]
    rows = []
    for i in range(B):
        r = {"robot": i, "v_cmd": cmd[i, 0].tolist() if cmd.shape[1] == 1 else
             [[float(t), *c] for t, c in zip(cmd_time[i], cmd[i].tolist(), strict=True)]}
        r.update({k: (_num(m[k][i]) if k in m else None) for k in PER_ROBOT_KEYS})
        rows.append(r)
    rmse = np.where(m["nonfinite"], np.nan, m["velocity_rmse"])  # robots with NaN: counted
    up = ~m["fell"]
    agg = {"robots": B, "falls": int(m["fell"].sum()), "fall_rate": float(m["fell"].mean()),
           "nonfinite": int(m["nonfinite"].sum()),
           "velocity_rmse_mean": _finite(np.mean, rmse),
           "velocity_rmse_max": _finite(np.max, rmse),
           "velocity_rmse_mean_standing": _finite(np.mean, rmse[up]),
           "velocity_rmse_cycle_mean_standing": _finite(
               np.mean, np.asarray(m["velocity_rmse_cycle"], float)[up])
           if "velocity_rmse_cycle" in m else None,
           "min_fz": _finite(np.min, m["min_fz"]),
           "mean_force_change": _finite(np.mean, m["mean_force_change"])
           if "mean_force_change" in m else None,
           "qp_failures": int(m["qp_failures"].sum()),
           "qp_failure_rate": float(m["qp_failures"].sum()) / (B * steps)}
    agg["slip_mean"] = _finite(np.mean, m["slip"]) if "slip" in m else None
    agg["torque_saturation_mean"] = (_finite(np.mean, m["torque_saturation"])
                                     if "torque_saturation" in m else None)
    return rows, agg


# ----------------------------------------------------------------------------- checkpoint


ASSET_VALUENETS = COMMITTED_VALUENETS


def resolve_checkpoint(cfg: Config) -> str | None:
    """``eval.checkpoint``, with ``auto`` meaning the committed ValueNet of ``gait``
    (``vnqp/assets/valuenet/<gait>``; None when there is none and the source is BoxDDP)."""
    ck = cfg.eval.checkpoint
    if ck != "auto":
        return ck
    path = os.path.join(ASSET_VALUENETS, cfg.gait.name)
    if os.path.isdir(path):
        return path
    if cfg.eval.source == "valuenet":
        raise EvalSetupError(f"eval.checkpoint=auto: no committed ValueNet for gait="
                             f"{cfg.gait.name} (committed: {committed_valuenets()}); pass a "
                             "checkpoint directory")
    return None


def checkpoint_problem(ckpt) -> tuple[dict | None, str]:
    """The gait/OCP settings the checkpoint's dataset was generated with, and where they
    were found: stored in the checkpoint, or the manifest of a dataset directory beside it
    (``<run>/dataset`` next to ``<run>/checkpoints``) whose hash is the checkpoint's."""
    if getattr(ckpt, "problem", None):
        return dict(ckpt.problem), "checkpoint"
    from vnqp.data.dataset import manifest_hash

    path = os.path.join(os.path.dirname(ckpt.path.rstrip("/")), "dataset", "manifest.json")
    if os.path.exists(path):
        with open(path) as f:
            man = json.load(f)
        if manifest_hash(man) == ckpt.dataset_hash:
            return dict(man["config"]["problem"]), path
    return None, ""


def load_valuenet(cfg: Config):
    """Restore ``cfg.eval.checkpoint`` and check that it fits ``cfg``: the feature layout
    (φ of :mod:`vnqp.data.features`) and the gait it was trained for.

    Returns ``(Checkpoint, info dict)``; raises :class:`EvalSetupError` (a missing path,
    another gait) or :class:`vnqp.valuenet.CheckpointMismatchError` (feature layout).
    """
    from vnqp.valuenet import CheckpointMismatchError, load_checkpoint

    ev = cfg.eval
    if not ev.checkpoint:
        raise EvalSetupError("eval.checkpoint is required with eval.source=valuenet "
                             "(a ValueNet checkpoint directory, e.g. <run dir>/checkpoints)")
    if not os.path.isdir(ev.checkpoint):
        raise EvalSetupError(f"eval.checkpoint={ev.checkpoint!r}: no such directory")
    try:
        ckpt = load_checkpoint(ev.checkpoint, ev.checkpoint_step, feature_dim=NUM_FEATURES)
    except CheckpointMismatchError:
        raise
    except (FileNotFoundError, ValueError, KeyError, OSError) as e:
        first = (str(e).splitlines() or [""])[0][:300]
        raise EvalSetupError(f"eval.checkpoint={ev.checkpoint!r} cannot be restored "
                             f"({type(e).__name__}: {first})") from e
    problem, where = checkpoint_problem(ckpt)
    want = dataclasses.asdict(cfg.problem())
    info = {"path": ckpt.path, "epoch": ckpt.epoch, "step": ckpt.step,
            "dataset_hash": ckpt.dataset_hash, "problem": problem, "problem_from": where,
            "warnings": []}
    if problem is None:
        msg = (f"checkpoint {ckpt.path} records no gait (trained before checkpoints stored "
               f"it, and no matching dataset manifest beside it)")
        if ev.require_gait:
            raise EvalSetupError(msg + "; set eval.require_gait=false to evaluate it with "
                                 f"gait={cfg.gait.name} anyway")
        info["warnings"].append(msg)
        return ckpt, info
    bad = [f"{k}: checkpoint {problem.get(k)!r}, config {want[k]!r}" for k in GAIT_FIELDS
           if not _same(problem.get(k), want[k])]
    if bad:
        raise EvalSetupError(
            f"checkpoint {ckpt.path} was trained for another gait or knot interval ("
            + "; ".join(bad) + f"): select gait={problem.get('gait_name')} (and its cycle) "
            "or another checkpoint")
    info["warnings"] += [f"{k}: checkpoint {problem.get(k)!r}, config {want[k]!r}"
                         for k in want if k not in GAIT_FIELDS and k in problem
                         and not _same(problem[k], want[k])]
    return ckpt, info


def _same(a, b) -> bool:
    if isinstance(a, (list, tuple)) or isinstance(b, (list, tuple)):
        return a is not None and b is not None and len(a) == len(b) and all(
            _same(u, v) for u, v in zip(a, b, strict=True))
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        return abs(a - b) <= 1e-9 * max(1.0, abs(a), abs(b))
    return a == b


# ----------------------------------------------------------------------------- run


class EvalResult(NamedTuple):
    """What :func:`evaluate` returns: per-robot metrics [B] (device arrays), the logs of
    the plotted robots (numpy, [b, T, ...]), the scenario, and the warm rollout timing
    (``eval.timing_repeats``; empty when off)."""

    metrics: dict
    log: EvalLog
    scenario: Scenario
    timing: dict = {}


def loop_spec(cfg: Config) -> LoopSpec:
    ev = cfg.eval
    gait = get_gait(cfg.gait.name, cycle=cfg.gait.cycle, stance_fraction=cfg.gait.stance_fraction)
    return LoopSpec(gait, ev.steps(), 1.0 / ev.control_hz, ev.value_divisor,
                    max(ev.latency_steps(), ev.latency_buffer), ev.command_accel)


def qp_params(cfg: Config) -> ForceQPParams:
    robot = solo12_constants()
    return ForceQPParams(mass=robot.mass, inertia=jnp.asarray(robot.inertia), dt=cfg.ocp.dt,
                         fz_max=cfg.ocp.fz_max, r=cfg.ocp.r, constrained=cfg.eval.constrained)


def make_source(cfg: Config, params=None):
    """(value source, function x0 [12], v_cmd [2] -> its initial aux) for ``cfg.eval``."""
    from vnqp.ocp import make_problem, solve
    from vnqp.sim import ddp_source, valuenet_source

    ev, o = cfg.eval, cfg.ocp
    if ev.source == "valuenet":
        return valuenet_source(params), None
    spec = loop_spec(cfg)
    T = cfg.horizon()
    shoulders = jnp.asarray(solo12_constants().nominal_feet)
    shift = int(round(spec.value_divisor * spec.control_dt / o.dt))
    kw = dict(q=jnp.asarray(o.q), r=o.r, fz_max=o.fz_max, f_xy_max=o.f_xy_max,
              com_height=o.com_height)
    # ocp.hessian (Gauss-Newton by default): a solve stopped after a few warm-started
    # iterations can be far from its optimum, where the full Hessian's V^vv is indefinite
    # (measured: trot at 50 Hz / 10 iterations, eigenvalues to -1e10, falls 7/7).
    src = ddp_source(spec.gait, shoulders, T, max_iterations=ev.ddp_iterations, shift=shift,
                     hessian=o.hessian, **kw)

    def warm(x0, v):
        q = jnp.asarray(o.q, x0.dtype)
        ocp = make_problem(spec.gait, x0, v, T, dt=o.dt, q=q, q_final=o.q_final_factor * q,
                           r=o.r, fz_max=o.fz_max, f_xy_max=o.f_xy_max,
                           com_height=o.com_height)
        return solve(ocp, x0, max_iterations=o.max_iterations).us

    return src, warm


def make_runner(cfg: Config):
    """The jitted centroidal closed loop of ``cfg.eval``: ``fn(scenario, params) ->
    (per-robot metrics [B], logs of the first eval.plot_robots robots)``.

    ``params`` (ValueNet parameters; ``None`` for BoxDDP) and the scenario are arguments,
    so another checkpoint of the same architecture, or a scenario with other commands,
    push forces, noise levels or delays (same shapes), reuses the compiled function.
    """
    ev = cfg.eval
    robot = solo12_constants()
    spec = loop_spec(cfg)
    qp = qp_params(cfg)

    def run(sc: Scenario, params):
        source, warm = make_source(cfg, params)
        aux0 = None if warm is None else jax.vmap(warm)(sc.x0, sc.cmd[:, 0])
        log = simulate_centroidal(spec, sc, source, qp, aux0, shoulders=robot.nominal_feet,
                                  mass=robot.mass, inertia=robot.inertia)
        sub = jax.tree.map(lambda a: a[:ev.plot_robots, ::ev.log_every], log)
        return compute_metrics(log, spec.control_dt, ev.settle, float(spec.gait.cycle)), sub

    return jax.jit(run)


def evaluate(cfg: Config, params=None) -> EvalResult:
    """Run ``cfg.eval``'s scenario with ValueNet ``params`` (source ``valuenet``) or BoxDDP;
    per-robot metrics, logs of the first ``eval.plot_robots`` robots (numpy)."""
    ev = cfg.eval
    dtype = jnp.float64 if cfg.x64 else jnp.float32
    with jax.enable_x64(cfg.x64):
        sc = build_scenario(ev, cfg.ocp.com_height, dtype)
        if ev.sim == "centroidal":
            runner = make_runner(cfg)
            metrics, log = jax.block_until_ready(runner(sc, params))
            timing = _time_repeats(lambda: runner(sc, params), ev)
        else:
            source, warm = make_source(cfg, params)
            metrics, log, timing = run_mjx(cfg, loop_spec(cfg), sc, source, warm,
                                           qp_params(cfg), min(ev.plot_robots, sc.num_robots))
        log = jax.tree.map(np.asarray, log)
    return EvalResult(metrics, log, sc, timing)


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


def mjx_model(ev: EvalConfig):
    """The MuJoCo model for ``eval.sim=mjx``: the committed Solo12 with the scenario's
    obstacles as floor-like boxes (``vnqp.robot.build`` conventions), None without."""
    boxes = obstacles(ev)
    if not boxes:
        return None
    import mujoco

    from vnqp.robot import MJCF_PATH

    spec = mujoco.MjSpec.from_file(str(MJCF_PATH))
    floor = spec.geom("floor")
    for i, (x, y, sx, sy, h) in enumerate(boxes):
        spec.worldbody.add_geom(name=f"obstacle{i}", type=mujoco.mjtGeom.mjGEOM_BOX,
                                pos=[x, y, h / 2], size=[sx / 2, sy / 2, h / 2],
                                rgba=[0.6, 0.4, 0.3, 1], contype=floor.contype,
                                conaffinity=floor.conaffinity, condim=floor.condim,
                                friction=floor.friction)
    return spec.compile()


def run_mjx(cfg: Config, spec: LoopSpec, sc: Scenario, source, warm, qp, n_plot: int):
    """The scenario on MJX with the whole-body controller (:mod:`vnqp.sim.mjx_loop`):
    per-robot metrics (numpy, as :func:`compute_metrics`' keys where defined) and the logs
    of the first ``n_plot`` robots (decimated by ``eval.log_every``)."""
    from vnqp.sim import mjx_loop
    from vnqp.sim.wholebody import WholeBodyParams, load_mjx_model

    ev = cfg.eval
    if spec.steps % ev.log_every:
        raise EvalSetupError(f"eval.sim=mjx needs whole log intervals: {spec.steps} control "
                             f"steps is not a multiple of eval.log_every={ev.log_every}")
    try:
        sim = load_mjx_model(mjx_model(ev))
    except ValueError as e:
        raise EvalSetupError(f"eval.obstacle_height={ev.obstacle_height}: the MJX loop "
                             f"cannot use this model ({e})") from e
    noise = tuple(float(v) for v in np.asarray(sc.noise_std[0]))
    params = WholeBodyParams(qp=qp, control_dt=spec.control_dt,
                             value_every=spec.value_divisor,
                             command_accel=spec.command_accel,
                             noise_std=noise if any(noise) else 0.0,
                             latency=ev.latency_steps())
    rc = mjx_loop.RolloutConfig(duration=spec.steps * spec.control_dt, log_every=ev.log_every,
                                settle=ev.settle, fall_height=FALL_HEIGHT,
                                fall_tilt=FALL_TILT, log_qpos=ev.render)
    fn = mjx_loop.make_rollout(sim, spec.gait, source, params, rc)
    dtype = sc.x0.dtype
    B = sc.num_robots
    q0 = jnp.broadcast_to(jnp.asarray(sim.mj.key("standing").qpos, dtype), (B, sim.mj.nq))
    msc = mjx_loop.Scenario(q0, jnp.zeros((B, sim.mj.nv), dtype), sc.cmd_time, sc.cmd,
                            sc.push_start, sc.push_end - sc.push_start, sc.push_force, sc.key)
    aux0 = None if warm is None else jax.jit(jax.vmap(warm))(sc.x0, sc.cmd[:, 0])
    res = jax.block_until_ready(fn(msc, aux0))
    timing = _time_repeats(lambda: fn(msc, aux0), ev)
    m = mjx_loop.metrics(res)
    out = {"velocity_rmse": m["velocity_rmse"], "velocity_rmse_cycle": m["velocity_rmse_cycle"],
           "fell": m["fell"] | m["failed"],
           "height_min": m["height_min"], "height_max": m["height_max"],
           "min_fz": m["min_fz_stance"], "qp_failures": m["qp_failures"],
           "nonfinite": m["failed"], "slip": m["slip_distance"],
           "torque_saturation": m["torque_saturation"]}
    for k in ("fall_time", "force_change"):
        if k in m:
            out["fall_time" if k == "fall_time" else "mean_force_change"] = m[k]
    lg = res.log
    cut = lambda a: None if a is None else a[:n_plot]  # noqa: E731
    log = EvalLog(x=cut(lg.x), v_cmd=cut(lg.v_cmd),
                  forces=cut(lg.forces_cmd).reshape(*lg.forces_cmd[:n_plot].shape[:2], 12),
                  contact=cut(lg.contact), qp_status=cut(lg.qp_status), qpos=cut(lg.qpos))
    return out, log, timing


def run(cfg: Config) -> dict:
    """``vnqp-eval``: evaluate, write ``metrics.json`` and plots into ``cfg.out_dir``."""
    from vnqp.benchmarking import environment

    cfg.validate()
    cfg = dataclasses.replace(cfg, eval=dataclasses.replace(cfg.eval,
                                                            checkpoint=resolve_checkpoint(cfg)))
    ev = cfg.eval
    ev.validate(require_checkpoint=ev.source == "valuenet")
    if ev.sim == "centroidal" and ev.obstacle_height > 0:
        raise EvalSetupError("eval.obstacle_height > 0 needs eval.sim=mjx (the centroidal "
                             "model has no terrain)")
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
    spec = loop_spec(cfg)
    rows, agg = tabulate(res.metrics, ev, spec.steps)
    plots = plot_eval(res, cfg, cfg.out_dir)
    files = dict(plots)
    experiment = None
    if ev.experiment:
        from vnqp.experiments import analyze

        experiment, extra = analyze(ev.experiment, res, cfg, rows)
        files.update(extra)
    timings.update({f"warm_{k}": v for k, v in res.timing.items()})
    if ev.render:
        from vnqp.sim import render

        t0 = time.perf_counter()
        files["render"] = render.render_log(res.log, cfg, os.path.join(
            cfg.out_dir, "rollout.gif"), obstacles(ev))
        timings["render_s"] = time.perf_counter() - t0
    metrics = {
        "gait": cfg.gait.name, "source": ev.source, "sim": ev.sim, "seed": ev.seed,
        "control_hz": ev.control_hz, "value_hz": ev.control_hz / ev.value_divisor,
        "steps": spec.steps, "seconds": ev.seconds, "settle": ev.settle,
        "constrained": ev.constrained, "checkpoint": ck_info,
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
    t = (np.arange(T) * ev.log_every + 1) / ev.control_hz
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


def summary(metrics: dict) -> str:
    """A short table: one line per robot (first 16) and the aggregate."""
    a = metrics["aggregate"]
    fmt = lambda v, s=".3f": "-" if v is None else format(v, s)  # noqa: E731
    lines = [f"{metrics['gait']} / {metrics['source']} on {metrics['sim']}: {a['robots']} "
             f"robots, {metrics['seconds']} s at {metrics['control_hz']:g} Hz (value "
             f"{metrics['value_hz']:g} Hz), seed {metrics['seed']}",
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
    return "\n".join(lines)
