"""One closed loop for every plant: N robots, one ``lax.scan`` over control steps.

Per control step ``k`` (``t = k · control_dt``) and robot::

    plant.observe → Estimate → controller.step (command of the scenario at t) → Output
    → plant.step (torques or forces, the scenario's push) over control_dt
    → failure check → metrics accumulators → log (every ``log_every`` steps)

The scan is outside the ``vmap`` over robots, so the step index stays unbatched and a value
source held for k steps (:func:`vnqp.sim.sources.held`) is a real branch. Failures never give
a silent NaN: a robot whose state becomes non-finite, whose start is non-finite, or whose QP
sees non-finite input is marked ``failed``; from then on it is frozen at its last finite
state with zero torque, and the batch goes on. Metrics (:mod:`vnqp.sim.metrics`) come from
full-rate accumulators, so they do not depend on the log decimation.

Differentiable use (:mod:`vnqp.sim.tuning`): ``RolloutConfig(metrics=False, checkpoint=True,
log_every=1)`` runs the same loop without the accumulators (their ``inf``/``NaN`` sentinels
have no derivative) and with ``jax.checkpoint`` on each control step, so reverse mode stores
one plant state per step.
"""

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

from vnqp.qp import QPStatus
from vnqp.sim import controller as ctl
from vnqp.sim.controller import ControllerParams
from vnqp.sim.metrics import Accumulators, accumulate, init_accumulators
from vnqp.sim.scenario import Scenario, command_at, push_at
from vnqp.sim.sources import ValueSource

LOG_GROUPS = ("measured", "feet", "tau", "qpos", "value", "source_inputs")


@dataclasses.dataclass(frozen=True)
class RolloutConfig:
    """Static settings of a rollout.

    Attributes:
      steps: control steps (a multiple of ``log_every``).
      log_every: log decimation in control steps (the logged values are those of the last
        step of each interval).
      settle: velocity errors count from this time on [s].
      log: optional log groups besides x, v_cmd, forces, contact, qp_status, failed:
        ``measured`` (forces_meas, contact_meas), ``feet`` (foot_pos, foot_des), ``tau``,
        ``qpos``, ``value`` (g, Vvv), ``source_inputs`` (x_seen, phi, clock, vel_plan,
        plan_feet, v_follow: enough to re-pose the BoxDDP problem of a visited state).
      metrics: keep the full-rate accumulators (False for gradients).
      checkpoint: ``jax.checkpoint`` each control step (reverse mode through long loops).
    """

    steps: int
    log_every: int = 1
    settle: float = 0.5
    log: tuple = ("measured", "feet", "tau")
    metrics: bool = True
    checkpoint: bool = False

    def __post_init__(self):
        if self.steps < 1 or self.log_every < 1 or self.steps % self.log_every:
            raise ValueError(f"steps={self.steps} must be a positive multiple of log_every="
                             f"{self.log_every}")
        bad = set(self.log) - set(LOG_GROUPS)
        if bad:
            raise ValueError(f"unknown log groups {sorted(bad)}; known: {LOG_GROUPS}")


class Log(NamedTuple):
    """Decimated log, robot-major [N, T_log, ...] (``t`` is [T_log]); values at the start of
    the logged control step (the true state, the torques applied). Groups not logged are
    None (:class:`RolloutConfig`)."""

    t: jax.Array
    x: jax.Array
    v_cmd: jax.Array
    forces: jax.Array
    contact: jax.Array
    qp_status: jax.Array
    failed: jax.Array
    forces_meas: jax.Array | None = None
    contact_meas: jax.Array | None = None
    foot_pos: jax.Array | None = None
    foot_des: jax.Array | None = None
    tau: jax.Array | None = None
    qpos: jax.Array | None = None
    g: jax.Array | None = None
    Vvv: jax.Array | None = None
    x_seen: jax.Array | None = None
    phi: jax.Array | None = None
    clock: jax.Array | None = None
    vel_plan: jax.Array | None = None
    plan_feet: jax.Array | None = None
    v_follow: jax.Array | None = None


class RolloutResult(NamedTuple):
    log: Log
    acc: Accumulators | None


def _where(c, a, b):
    return jax.tree.map(lambda u, v: jnp.where(c, u, v), a, b)


def rollout(plant, params: ControllerParams, source: ValueSource, scenario: Scenario,
            config: RolloutConfig, aux0=None) -> RolloutResult:
    """Run ``scenario`` (N robots) on ``plant`` under the controller (a pure function: jit
    it, or use :func:`make_rollout`). ``aux0``: the value source's per-robot initial state
    (leading axis N; e.g. a BoxDDP warm start [N, T, 12]); None: the source's default."""
    dt = params.control_dt
    cycle_steps = int(round(float(params.gait.cycle) / dt))
    eps = 0.5 * dt
    dtype = scenario.cmd.dtype
    standing = jax.tree.map(lambda a: a[0], plant.standing(1, dtype))
    groups = set(config.log)

    def plant_of(sc: Scenario):  # one robot's plant: its own model fields, if it has any
        return plant if sc.plant is None else plant.with_fields(sc.plant)

    def init_robot(start, sc: Scenario, aux):
        plant = plant_of(sc)
        finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(a)) for a in jax.tree.leaves(start)]))
        start = _where(finite, start, standing)
        p, est = plant.observe(plant.init(start))
        v0 = command_at(sc.cmd_time, sc.cmd, 0.0, eps)
        cs = ctl.init(params, source, est, v0, sc.key, aux,
                      ctl.SensorModel(sc.noise_std, sc.delay))
        acc = init_accumulators(cs.contact, ~finite, dtype) if config.metrics else None
        failed = ~finite
        return p, cs, acc, failed

    def robot_step(p, cs, acc, failed, sc: Scenario, k):
        plant = plant_of(sc)
        t = k.astype(dtype) * dt
        p, est = plant.observe(p)
        v_cmd = command_at(sc.cmd_time, sc.cmd, t, eps)
        cs_new, out = ctl.step(params, source, cs, est, v_cmd, k)
        bad_qp = (out.qp_status & int(QPStatus.NONFINITE_INPUT)) != 0
        out = out._replace(tau=jnp.where(failed | bad_qp, 0.0, out.tau))
        p1 = plant.step(p, out, push_at(sc.push_start, sc.push_end, sc.push_force, t, eps), dt)
        failed_new = failed | ~(plant.finite(p1) & ~bad_qp)
        p_new = _where(failed_new, p, p1)
        cs_new = _where(failed_new, cs, cs_new)
        x = est.x
        if config.metrics:
            acc = accumulate(acc, t=t, x=x, v_cmd=v_cmd, forces=out.forces,
                             contact=out.contact, qp_status=out.qp_status,
                             saturated=out.saturated, sole_vel=est.sole_vel,
                             failed=failed_new, dt=dt, settle=config.settle,
                             cycle_steps=cycle_steps)
        rec = dict(x=x, v_cmd=v_cmd, forces=out.forces, contact=out.contact,
                   qp_status=out.qp_status, failed=failed_new)
        if "measured" in groups:
            f_meas = jnp.where(failed_new, 0.0, plant.contact_forces(p1, out))
            rec.update(forces_meas=f_meas, contact_meas=f_meas[:, 2] > 0)
        if "feet" in groups:
            rec.update(foot_pos=est.foot_pos, foot_des=out.foot_des)
        if "tau" in groups:
            rec["tau"] = out.tau
        if "qpos" in groups and plant.qpos(p) is not None:
            rec["qpos"] = plant.qpos(p)
        if "value" in groups:
            rec.update(g=out.g, Vvv=out.Vvv)
        if "source_inputs" in groups:
            rec.update(x_seen=out.x, phi=out.phi, clock=out.clock, vel_plan=out.vel_plan,
                       plan_feet=out.plan_feet, v_follow=out.v_follow)
        if config.metrics:  # logs stay finite (a failed robot's last values are zeroed)
            rec = {n: (v if n in ("failed", "qp_status") or v.dtype.kind != "f" else
                       jnp.where(jnp.all(jnp.isfinite(v)), v, jnp.zeros_like(v)))
                   for n, v in rec.items()}
        return p_new, cs_new, acc, failed_new, rec

    vstep = jax.vmap(robot_step, in_axes=(0, 0, 0, 0, 0, None))
    if config.checkpoint:
        vstep = jax.checkpoint(vstep)
    # jitted, so that the step is traced once: eval_shape below and the scan body then share
    # the one trace (a trace of the step takes seconds on a CPU; docs/testing.md)
    vstep = jax.jit(vstep)
    if aux0 is None:
        p, cs, acc, failed = jax.vmap(lambda s, sc: init_robot(s, sc, None))(
            scenario.start, scenario)
    else:
        p, cs, acc, failed = jax.vmap(init_robot)(scenario.start, scenario, aux0)
    n_log = config.steps // config.log_every

    def chunk(carry, j):
        def inner(c, i):
            p, cs, acc, failed, _ = c
            return vstep(p, cs, acc, failed, scenario, j * config.log_every + i), None

        return jax.lax.scan(inner, carry, jnp.arange(config.log_every))[0], None

    # The record of a chunk is the last step's: carry it, emit it.
    rec_shape = jax.eval_shape(vstep, p, cs, acc, failed, scenario, jnp.zeros((), jnp.int32))[4]
    rec0 = jax.tree.map(lambda a: jnp.zeros(a.shape, a.dtype), rec_shape)

    def outer(carry, j):
        carry, _ = chunk(carry, j)
        return carry, carry[4]

    (_, _, acc, _, _), recs = jax.lax.scan(outer, (p, cs, acc, failed, rec0),
                                           jnp.arange(n_log))
    recs = jax.tree.map(lambda a: jnp.swapaxes(a, 0, 1), recs)
    t = (jnp.arange(n_log) * config.log_every + config.log_every - 1) * dt
    return RolloutResult(Log(t=t, **recs), acc)


def make_rollout(plant, params: ControllerParams, source: ValueSource,
                 config: RolloutConfig):
    """A jitted ``fn(scenario, aux0=None) -> RolloutResult`` (build once, call many times;
    another scenario of the same shapes reuses the compiled loop)."""

    def run(scenario, aux0=None):
        return rollout(plant, params, source, scenario, config, aux0)

    return jax.jit(run)
