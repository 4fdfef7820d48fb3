"""Closed loop of the whole-body controller on MJX, for one robot or thousands (issue 6).

:func:`make_rollout` builds one jitted function: a ``lax.scan`` over control steps whose
body ``vmap``s :func:`vnqp.sim.wholebody.controller_step` and ``control_dt / timestep``
MJX physics steps over the robots (the scan is outside the ``vmap`` so that the control-step
counter stays unbatched and a value source held for k steps is a real ``lax.cond``).

Each robot has its own :class:`Scenario` row: initial state, piecewise-constant command
schedule, pushes (a world force on the base through ``xfrc_applied``) and a noise key.
Failures never give a silent NaN: a robot whose state becomes non-finite, whose initial
state is non-finite, or whose QP sees non-finite input is marked ``failed``; from then on it
is frozen at its last finite state (its initial non-finite state is replaced by the standing
keyframe) with zero torque, and the batch goes on.

Metrics (:func:`metrics`) come from accumulators updated at every control step, so they do
not depend on the log decimation.
"""

import dataclasses
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx
from mujoco.mjx._src.support import contact_force

from vnqp.gait import Gait
from vnqp.qp import QPStatus
from vnqp.robot import solo12_constants
from vnqp.sim.centroidal_loop import ValueSource
from vnqp.sim.wholebody import (
    SimModel,
    WholeBodyParams,
    WholeBodyState,
    controller_step,
    estimate,
    init_wholebody,
    refresh,
)


class Scenario(NamedTuple):
    """Per-robot inputs, leading axis N.

    Attributes:
      qpos0: [N, 19]; qvel0: [N, 18] initial state.
      cmd_times: [N, K] start time of each command segment (the first should be 0);
        cmd_vel: [N, K, 2] commanded CoM velocity x/y in each segment [m/s].
      push_start, push_duration: [N, P] [s]; push_force: [N, P, 3] world force on the base
        CoM [N] while ``start ≤ t < start + duration``.
      key: [N, 2] PRNG keys (state-estimate noise).
    """

    qpos0: jax.Array
    qvel0: jax.Array
    cmd_times: jax.Array
    cmd_vel: jax.Array
    push_start: jax.Array
    push_duration: jax.Array
    push_force: jax.Array
    key: jax.Array


def make_scenario(n: int, v_cmd=(0.0, 0.0), *, cmd_times=None, cmd_vel=None, pushes=None,
                  push_arrays=None, qpos0=None, qvel0=None, seed: int = 0) -> Scenario:
    """A :class:`Scenario` for ``n`` robots standing at the keyframe.

    ``v_cmd``: [2] or [N, 2] constant command; or ``cmd_times`` [K] / [N, K] with ``cmd_vel``
    [K, 2] / [N, K, 2]. ``pushes``: a list of (start, duration, (fx, fy, fz)) applied to
    every robot; or ``push_arrays`` = (start [N, P], duration [N, P], force [N, P, 3]).
    """
    dtype = jnp.result_type(float)
    if cmd_vel is None:
        cmd_vel = jnp.broadcast_to(jnp.asarray(v_cmd, dtype).reshape(-1, 1, 2), (n, 1, 2))
        cmd_times = jnp.zeros((n, 1), dtype)
    cmd_vel = jnp.broadcast_to(jnp.asarray(cmd_vel, dtype), (n,) + jnp.shape(cmd_vel)[-2:])
    cmd_times = jnp.broadcast_to(jnp.asarray(cmd_times, dtype), cmd_vel.shape[:2])
    if push_arrays is not None:
        pushes = tuple(jnp.asarray(p, dtype) for p in push_arrays)
    else:
        pushes = pushes or [(0.0, 0.0, (0.0, 0.0, 0.0))]
        start = jnp.asarray([p[0] for p in pushes], dtype)
        dur = jnp.asarray([p[1] for p in pushes], dtype)
        force = jnp.asarray([p[2] for p in pushes], dtype)
        pushes = (jnp.broadcast_to(start, (n,) + start.shape),
                  jnp.broadcast_to(dur, (n,) + dur.shape),
                  jnp.broadcast_to(force, (n,) + force.shape))
    q_std = jnp.asarray(solo12_constants().qpos_standing, dtype)
    qpos0 = jnp.broadcast_to(q_std if qpos0 is None else jnp.asarray(qpos0, dtype), (n, 19))
    qvel0 = jnp.zeros((n, 18), dtype) if qvel0 is None else jnp.broadcast_to(
        jnp.asarray(qvel0, dtype), (n, 18))
    keys = jax.random.split(jax.random.PRNGKey(seed), n)
    return Scenario(qpos0, qvel0, cmd_times, cmd_vel, *(jnp.asarray(p) for p in pushes), keys)


@dataclasses.dataclass(frozen=True)
class RolloutConfig:
    """Static settings of a rollout.

    Attributes:
      duration: simulated time [s] (rounded down to whole log intervals).
      log_every: log decimation in control steps.
      settle: velocity RMSE is measured after this time [s].
      fall_height: CoM height below which a robot has fallen [m].
      fall_tilt: |roll| or |pitch| beyond which it has fallen [rad].
      log_value: also log the value source's g [6] and V^vv [6, 6].
      log_qpos: log qpos [19] (rendering).
      log_source_inputs: log what the value source saw (x_seen, phi, clock, vel_plan,
        plan_feet, v_follow), for labelling visited states with BoxDDP (:mod:`vnqp.data.dagger`).
    """

    duration: float = 2.0
    log_every: int = 10
    settle: float = 0.5
    fall_height: float = 0.1
    fall_tilt: float = 0.8
    log_value: bool = False
    log_qpos: bool = True
    log_source_inputs: bool = False


class MJXLog(NamedTuple):
    """Decimated log, robot-major: [N, T_log, ...] (``t`` is [T_log]). Values at the start of
    the logged control step (the state the controller saw, the torques it applied); see
    /tmp/vnqp_api_mjx.md for the field table. ``g``/``Vvv`` and ``qpos`` are None when not
    logged."""

    t: jax.Array
    x: jax.Array
    com: jax.Array
    base_vel: jax.Array
    v_cmd: jax.Array
    forces_cmd: jax.Array
    forces_meas: jax.Array
    contact: jax.Array
    contact_meas: jax.Array
    foot_pos: jax.Array
    foot_des: jax.Array
    tau: jax.Array
    qp_status: jax.Array
    failed: jax.Array
    qpos: jax.Array | None
    g: jax.Array | None
    Vvv: jax.Array | None
    x_seen: jax.Array | None = None  # the (noisy, delayed) estimate the source saw
    phi: jax.Array | None = None
    clock: jax.Array | None = None
    vel_plan: jax.Array | None = None
    plan_feet: jax.Array | None = None
    v_follow: jax.Array | None = None  # the command the controller followed (ramped)


_OPTIONAL = ("qpos", "g", "Vvv", "x_seen", "phi", "clock", "vel_plan", "plan_feet",
             "v_follow")


class Accumulators(NamedTuple):
    """Full-rate running sums per robot (leading axis N in a result).

    sq_err, n_err: Σ |ċ_xy − v_cmd|² and count after ``settle``; fell, failed: bool;
    min_fz: min commanded F_z over stance feet [N]; slip: [4] horizontal slip while in
    stance [m] (∫ |sole velocity_xy| dt, rolling excluded); saturated: count of clipped
    joint torques; steps: control steps;
    qp_failures: steps with a non-accurate QP status; height_min / height_max: CoM z;
    prev_contact [4]: last step's contact flags; cyc_err [2], cyc_n: the velocity error
    summed over the current window of one gait cycle after ``settle``, and its steps;
    cyc_sq, cyc_count: Σ |window-mean error|² over completed windows, and their count.
    """

    sq_err: jax.Array
    n_err: jax.Array
    fell: jax.Array
    failed: jax.Array
    min_fz: jax.Array
    slip: jax.Array
    saturated: jax.Array
    steps: jax.Array
    qp_failures: jax.Array
    height_min: jax.Array
    height_max: jax.Array
    prev_contact: jax.Array
    cyc_err: jax.Array
    cyc_n: jax.Array
    cyc_sq: jax.Array
    cyc_count: jax.Array


class RolloutResult(NamedTuple):
    log: MJXLog
    acc: Accumulators


def command_at(cmd_times, cmd_vel, t):
    """Piecewise-constant command at time t: cmd_times [K], cmd_vel [K, 2] -> [2]."""
    k = jnp.clip(jnp.sum(cmd_times <= t) - 1, 0, cmd_times.shape[0] - 1)
    return cmd_vel[k]


def push_at(start, duration, force, t):
    """Sum of the active pushes at time t: [P], [P], [P, 3] -> [3]."""
    on = (start <= t) & (t < start + duration)
    return jnp.sum(jnp.where(on[:, None], force, 0.0), axis=0)


def measured_foot_forces(sim: SimModel, d: mjx.Data):
    """[4, 3] world contact force of the terrain (floor and obstacles) on each foot sphere,
    from ``d``'s last constraint solve: the sum over the foot's terrain contacts. MuJoCo's
    contact force acts on geom2 from geom1 (normal from geom1 to geom2), hence the sign
    stored with each contact (:class:`vnqp.sim.wholebody.SimModel`)."""
    rows = [sum(sign * contact_force(sim.mx, d, i, to_world_frame=True)[:3]
                for i, sign in foot) for foot in sim.foot_contacts]
    return jnp.stack(rows)


def _tree_where(c, a, b):
    return jax.tree.map(lambda u, v: jnp.where(c, u, v), a, b)


def _zero_if(c, tree):
    return jax.tree.map(lambda u: jnp.where(c, jnp.zeros_like(u), u), tree)


def make_rollout(sim: SimModel, gait: Gait, source: ValueSource, params: WholeBodyParams,
                 config: RolloutConfig, shoulders=None) -> Callable:
    """A jitted ``fn(scenario, aux0=None) -> RolloutResult`` (build once, call many times).

    ``aux0``: the value source's per-robot initial aux (leading axis N), e.g. a BoxDDP warm
    start [N, T, 12]; None for sources without state.
    """
    ratio = params.control_dt / sim.timestep
    substeps = int(round(ratio))
    if substeps < 1 or abs(ratio - substeps) > 1e-6:
        raise ValueError(f"control_dt {params.control_dt} must be a multiple of the physics "
                         f"step {sim.timestep}")
    n_log = int(round(config.duration / params.control_dt)) // config.log_every
    cycle_steps = int(round(float(gait.cycle) / params.control_dt))  # velocity-window length
    if n_log < 1:
        raise ValueError("duration shorter than one log interval")
    if shoulders is None:
        shoulders = solo12_constants().nominal_feet
    mx = sim.mx
    q_standing = np.asarray(sim.mj.key("standing").qpos)
    dt_c = params.control_dt

    def init_robot(sc: Scenario, aux):
        dtype = sc.qpos0.dtype
        finite = jnp.all(jnp.isfinite(sc.qpos0)) & jnp.all(jnp.isfinite(sc.qvel0))
        qpos = jnp.where(finite, sc.qpos0, jnp.asarray(q_standing, dtype))
        qvel = jnp.where(finite, sc.qvel0, 0.0)
        d = refresh(sim, mjx.make_data(mx).replace(qpos=qpos, qvel=qvel))
        kin = estimate(sim, d)
        v0 = command_at(sc.cmd_times, sc.cmd_vel, 0.0)
        ws = init_wholebody(sim, gait, kin, v0, jnp.asarray(shoulders, dtype), params, sc.key,
                            aux)
        inf = jnp.asarray(jnp.inf, dtype)
        zero = jnp.zeros((), dtype)
        acc = Accumulators(zero, zero, jnp.zeros((), bool), ~finite, inf, jnp.zeros(4, dtype),
                           zero, zero, zero, inf, -inf, ws.cl.contact, jnp.zeros(2, dtype),
                           zero, zero, zero)
        return d, ws, acc

    def robot_step(d: mjx.Data, ws: WholeBodyState, acc: Accumulators, sc: Scenario, step):
        dtype = d.qpos.dtype
        t = step.astype(dtype) * dt_c
        d = refresh(sim, d)
        kin = estimate(sim, d)
        v_cmd = command_at(sc.cmd_times, sc.cmd_vel, t)
        ws_new, info = controller_step(sim, gait, jnp.asarray(shoulders, dtype), source, params,
                                       kin, ws, v_cmd, step)
        bad_qp = (info.qp_status & int(QPStatus.NONFINITE_INPUT)) != 0
        tau = jnp.where(acc.failed | bad_qp, 0.0, info.tau)
        xfrc = jnp.zeros_like(d.xfrc_applied).at[sim.base_body, :3].set(
            push_at(sc.push_start, sc.push_duration, sc.push_force, t))
        d1 = d.replace(ctrl=tau.astype(dtype), xfrc_applied=xfrc)
        d1 = jax.lax.fori_loop(0, substeps, lambda _, dd: mjx.step(mx, dd), d1)
        ok = jnp.all(jnp.isfinite(d1.qpos)) & jnp.all(jnp.isfinite(d1.qvel)) & ~bad_qp
        failed = acc.failed | ~ok
        d_new = _tree_where(failed, d, d1)
        ws_new = _tree_where(failed, ws, ws_new)
        f_meas = jnp.where(failed, 0.0, measured_foot_forces(sim, d1))

        # Accumulators (from the state the controller saw and the command it followed).
        x = kin.x
        track = (t >= config.settle) & ~failed
        e = x[6:8] - v_cmd
        err = jnp.sum(e**2)
        cyc_err = acc.cyc_err + jnp.where(track, e, 0.0)
        cyc_n = acc.cyc_n + track.astype(dtype)
        close = cyc_n >= cycle_steps
        cyc_sq = acc.cyc_sq + jnp.where(close, jnp.sum((cyc_err / cycle_steps) ** 2), 0.0)
        cyc_count = acc.cyc_count + close.astype(dtype)
        cyc_err, cyc_n = jnp.where(close, 0.0, cyc_err), jnp.where(close, 0.0, cyc_n)
        fell = acc.fell | ~failed & ((x[2] < config.fall_height)
                                     | jnp.any(jnp.abs(x[3:5]) > config.fall_tilt))
        fz = jnp.where(info.contact, info.forces[:, 2], jnp.inf)
        both = info.contact & acc.prev_contact
        step_slip = dt_c * jnp.linalg.norm(kin.sole_vel[:, :2], axis=-1)
        live = ~failed
        acc = Accumulators(
            acc.sq_err + jnp.where(track, err, 0.0), acc.n_err + track.astype(dtype),
            fell, failed,
            jnp.where(live, jnp.minimum(acc.min_fz, jnp.min(fz)), acc.min_fz),
            acc.slip + jnp.where(both & live, step_slip, 0.0),
            acc.saturated + jnp.where(live, jnp.sum(info.saturated), 0).astype(dtype),
            acc.steps + 1, acc.qp_failures + (~QPStatus.accurate(info.qp_status)).astype(dtype),
            jnp.minimum(acc.height_min, jnp.where(live, x[2], jnp.inf)),
            jnp.maximum(acc.height_max, jnp.where(live, x[2], -jnp.inf)),
            info.contact, cyc_err, cyc_n, cyc_sq, cyc_count)
        rec = dict(x=x, com=x[:3], base_vel=kin.base_vel, v_cmd=v_cmd, forces_cmd=info.forces,
                   forces_meas=f_meas, contact=info.contact, contact_meas=f_meas[:, 2] > 0,
                   foot_pos=kin.foot_pos, foot_des=info.foot_des, tau=tau,
                   qp_status=info.qp_status, failed=failed)
        if config.log_qpos:
            rec["qpos"] = d.qpos
        if config.log_value:
            rec["g"], rec["Vvv"] = info.g, info.Vvv
        if config.log_source_inputs:
            rec.update(x_seen=info.x, phi=info.phi, clock=info.clock,
                       vel_plan=info.vel_plan, plan_feet=info.plan_feet,
                       v_follow=info.v_follow)
        rec = {k: (v if k in ("failed", "qp_status") else _zero_if(
            ~jnp.all(jnp.isfinite(v)) if v.dtype.kind == "f" else False, v))
            for k, v in rec.items()}
        return d_new, ws_new, acc, rec

    vstep = jax.vmap(robot_step, in_axes=(0, 0, 0, 0, None))

    def run(scenario: Scenario, aux0=None):
        n = scenario.qpos0.shape[0]
        if aux0 is None:
            aux0 = jnp.zeros((n,))
        d, ws, acc = jax.vmap(init_robot)(scenario, aux0)
        rec_shape = jax.eval_shape(vstep, d, ws, acc, scenario, jnp.zeros((), jnp.int32))[3]

        def chunk(carry, j):
            def inner(c, k):
                d, ws, acc, _ = c
                return vstep(d, ws, acc, scenario, j * config.log_every + k), None

            (d, ws, acc, rec), _ = jax.lax.scan(inner, carry, jnp.arange(config.log_every))
            return (d, ws, acc, rec), rec

        rec0 = jax.tree.map(lambda a: jnp.zeros(a.shape, a.dtype), rec_shape)
        (_, _, acc, _), recs = jax.lax.scan(chunk, (d, ws, acc, rec0), jnp.arange(n_log))
        recs = jax.tree.map(lambda a: jnp.swapaxes(a, 0, 1), recs)
        t = (jnp.arange(n_log) * config.log_every + config.log_every - 1) * dt_c
        log = MJXLog(t=t, **{k: recs.pop(k, None) for k in _OPTIONAL}, **recs)
        return RolloutResult(log, acc)

    return jax.jit(run)


def rollout(sim: SimModel, gait: Gait, source: ValueSource, params: WholeBodyParams,
            scenario: Scenario, config: RolloutConfig = RolloutConfig(), aux0=None,
            shoulders=None) -> RolloutResult:
    """Build and run once (:func:`make_rollout` to reuse the compiled function)."""
    return make_rollout(sim, gait, source, params, config, shoulders)(scenario, aux0)


def metrics(result: RolloutResult) -> dict:
    """Per-robot metrics, numpy [N]: velocity_rmse [m/s] (CoM x/y vs command after the
    settling time), fell, failed, min_fz_stance [N] (min commanded F_z of scheduled-stance
    feet), slip_distance [m] (∫ |horizontal velocity of the sole point| dt over the control
    steps a foot is in scheduled stance (this step and the last), summed over feet),
    torque_saturation (fraction of joint-steps clipped), qp_failures (count),
    height_min, height_max [m], velocity_rmse_cycle [m/s] (RMS over windows of one gait
    cycle, from the settling time on, of the window-mean velocity error: the tracking
    measure for gaits that oscillate within a cycle, like bounding; NaN before the first
    complete window)."""
    a = jax.tree.map(np.asarray, result.acc)
    return {
        "velocity_rmse": np.sqrt(a.sq_err / np.maximum(a.n_err, 1)),
        "velocity_rmse_cycle": np.where(a.cyc_count > 0,
                                        np.sqrt(a.cyc_sq / np.maximum(a.cyc_count, 1)), np.nan),
        "fell": a.fell,
        "failed": a.failed,
        "min_fz_stance": a.min_fz,
        "slip_distance": a.slip.sum(axis=-1),
        "torque_saturation": a.saturated / np.maximum(12 * a.steps, 1),
        "qp_failures": a.qp_failures.astype(np.int64),
        "height_min": a.height_min,
        "height_max": a.height_max,
    }


def summarize(m: dict) -> dict:
    """Batch summary for JSON: mean and max of each float metric, counts of the flags."""
    out = {}
    for k, v in m.items():
        v = np.asarray(v)
        if v.dtype == bool:
            out[f"{k}_count"] = int(v.sum())
        else:
            out[f"{k}_mean"] = float(np.mean(v))
            out[f"{k}_max"] = float(np.max(v))
            out[f"{k}_min"] = float(np.min(v))
    return out
