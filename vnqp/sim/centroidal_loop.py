"""The one-step QP controller closed on the centroidal model itself (no MJX yet).

This separates learning and QP errors from whole-body and contact errors. Every control
step (``control_dt``):

    gait clock → contact flags, time to switch; footholds: a stance foot keeps the one it
    touched down on (the last prediction of its swing), a swing foot's entry is its next
    planned foothold from the measured CoM (the same pattern generator the dataset used,
    :func:`vnqp.gait.plan_footholds`) → φ(x) → (g, Vvv) from a value source →
    force QP (knot interval 0.004 s) → forces → centroidal dynamics over ``control_dt``.

Value sources: :func:`valuenet_source` (the learned value) or :func:`ddp_source` (BoxDDP
solved from the current state every step, its knot-1 expansion: what the net learns).
The controller state is a pytree; :func:`rollout` is one ``lax.scan`` over time and
``vmap`` runs many robots.
"""

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

from vnqp.data.features import features, value_targets
from vnqp.dynamics import CentroidalParams, centroidal_dynamics
from vnqp.gait import Gait, contact_schedule, plan_footholds
from vnqp.gait.pattern import raibert_foothold, relax_velocity
from vnqp.ocp import problem_from_plan, solve
from vnqp.qp import ForceQPParams, solve_force_qp


class ControllerState(NamedTuple):
    """t [] time [s]; vel_plan [3] planned CoM velocity; feet [4, 3] footholds (stance) or
    next footholds (swing); contact [4] bool at the last step; v_cmd [2]; aux: the value
    source's own state (e.g. BoxDDP's warm start)."""

    t: jax.Array
    vel_plan: jax.Array
    feet: jax.Array
    contact: jax.Array
    v_cmd: jax.Array
    aux: jax.Array


# source(x [12], phi [32], state) -> (g [6], Vvv [6, 6], new aux)
ValueSource = Callable[[jax.Array, jax.Array, ControllerState],
                       tuple[jax.Array, jax.Array, jax.Array]]


class StepLog(NamedTuple):
    """Per control step: x [12] after the step, forces [12], contact [4], qp_status []."""

    x: jax.Array
    forces: jax.Array
    contact: jax.Array
    qp_status: jax.Array


def _v3(v_cmd, dtype):
    return jnp.zeros(3, dtype).at[:2].set(jnp.asarray(v_cmd, dtype)[:2])


def plan_from(gait: Gait, x, cs: ControllerState, shoulders, horizon: int, dt: float = 0.004):
    """The pattern generator's plan from the current state: stance feet stay where they
    are, swing feet get their next footholds (same function as the dataset's)."""
    return plan_footholds(gait, cs.t / gait.cycle, x[:3], cs.vel_plan, _v3(cs.v_cmd, x.dtype),
                          shoulders, horizon, dt, stance_pos0=cs.feet)


def init_controller(gait: Gait, x0, v_cmd, shoulders, aux=None) -> ControllerState:
    """State at t = 0: planned velocity = measured horizontal velocity, stance feet placed
    by Raibert at the initial CoM (as the dataset's plans start)."""
    dtype = x0.dtype
    vel = jnp.zeros(3, dtype).at[:2].set(x0[6:8])
    t_stance = gait.stance_fraction * gait.cycle
    feet = jax.vmap(lambda s: raibert_foothold(x0[:3], vel, _v3(v_cmd, dtype), s, t_stance))(
        jnp.asarray(shoulders, dtype))
    contact0 = contact_schedule(gait, 0.0, 1, 0.004).contact[0]
    return ControllerState(jnp.zeros((), dtype), vel, feet.astype(dtype), contact0,
                           jnp.asarray(v_cmd, dtype)[:2],
                           jnp.zeros(()) if aux is None else aux)


def ramp_command(prev, target, accel: float, dt: float):
    """The command a controller follows: ``prev`` [2] moved towards ``target`` [2] by at most
    ``accel · dt`` (norm of the change) [m/s², s]; ``accel = 0``: ``target`` (a step).

    From rest, a step to 0.6 m/s makes the first half cycle of trot surge sideways
    (exact BoxDDP does it too: the OCP starts far from its command); on Solo12 in MJX a
    lateral 0.6 m/s step could then fall. A ramp of 1.5 m/s² reaches 0.6 m/s in one trot
    cycle."""
    if not accel:
        return target
    dv = target - prev
    norm = jnp.sqrt(jnp.sum(dv * dv) + 1e-18)  # smooth at dv = 0 (gradients stay finite)
    scale = jnp.minimum(1.0, accel * dt / norm)
    return prev + scale * dv


def initial_command(x0, v_cmd, accel: float):
    """The followed command at t = 0: the measured velocity ``x0[6:8]`` when ramping
    (``accel > 0``, :func:`ramp_command`), else ``v_cmd``."""
    return x0[6:8] if accel else jnp.asarray(v_cmd, x0.dtype)


def controller_step(gait: Gait, shoulders, x, cs: ControllerState, source: ValueSource,
                    qp: ForceQPParams, control_dt: float, plan_knots: int):
    """One control step: (forces [12], new ControllerState, φ [32], QP result)."""
    dtype = x.dtype
    # Stance feet stay put (a foot that just touched down lands on the foothold it was
    # swinging to, the plan's prediction from the measured CoM); swing feet get their next
    # planned foothold.
    plan = plan_from(gait, x, cs, shoulders, plan_knots)
    contact, to_switch, feet = plan.contact[0], plan.time_to_switch[0], plan.foot_pos[0]
    phi = features(x, feet, contact, cs.v_cmd, to_switch)
    g, Vvv, aux = source(x, phi, cs._replace(feet=feet, contact=contact))
    res = solve_force_qp(g, Vvv, x[6:12], x[:3], feet, contact, qp)
    new = ControllerState(cs.t + control_dt,
                          relax_velocity(cs.vel_plan, _v3(cs.v_cmd, dtype), control_dt),
                          feet, contact, cs.v_cmd, aux)
    return res.forces, new, phi, res


def valuenet_source(params) -> ValueSource:
    """(g, Vvv) predicted by a trained ValueNet from φ, in the dtype of the net's params
    (float32 as trained; cast the params to float64 for a float64 derivative check)."""
    from vnqp.valuenet import predict

    def source(x, phi, cs):
        g, Vvv = predict(params, phi)  # predict casts φ to the params' dtype
        return g.astype(x.dtype), Vvv.astype(x.dtype), cs.aux

    return source


def ddp_source(gait: Gait, shoulders, horizon: int, *, max_iterations: int = 50,
               shift: int = 1, hessian: str = "full", **ocp_kwargs) -> ValueSource:
    """Receding-horizon BoxDDP from the current state; its knot-1 (g, Vvv).

    Warm-started from the previous step's controls shifted by ``shift`` knots (use
    ``control_dt / 0.004``). The controller's ``aux`` holds those controls [horizon, 12].
    ``hessian``: of the solve (:func:`vnqp.ocp.solve`).
    """

    def source(x, phi, cs):
        plan = plan_from(gait, x, cs, shoulders, horizon)
        ocp = problem_from_plan(plan, cs.v_cmd, dtype=x.dtype, **ocp_kwargs)
        sol = solve(ocp, x, cs.aux, max_iterations=max_iterations, hessian=hessian)
        g, Vvv = value_targets(sol.Vx[1], sol.Vxx[1], sol.xs[1])
        warm = jnp.concatenate([sol.us[shift:], jnp.repeat(sol.us[-1:], shift, axis=0)])
        return g, Vvv, warm

    return source


def rollout(gait: Gait, x0, v_cmd, source: ValueSource, qp: ForceQPParams, *, shoulders,
            mass, inertia, steps: int, control_dt: float = 0.002, aux0=None,
            command_accel: float = 0.0) -> StepLog:
    """Closed loop of one robot for ``steps`` control steps (``vmap`` for many robots).

    x0 [12], v_cmd [2]; ``aux0``: the source's initial state (BoxDDP: a warm start);
    ``command_accel`` [m/s²]: the followed command ramps from the initial velocity to
    ``v_cmd`` (:func:`ramp_command`; 0: a step).
    Returns a :class:`StepLog` with a leading time axis [steps, ...].
    """
    dtype = x0.dtype
    shoulders = jnp.asarray(shoulders, dtype)
    v_cmd = jnp.asarray(v_cmd, dtype)
    cs0 = init_controller(gait, x0, initial_command(x0, v_cmd, command_accel), shoulders,
                          aux0)
    inertia_inv = jnp.linalg.inv(jnp.asarray(inertia, dtype))
    plan_knots = int(round(float(gait.cycle) / 0.004)) + 1

    def step(carry, _):
        x, cs = carry
        cs = cs._replace(v_cmd=ramp_command(cs.v_cmd, v_cmd, command_accel, control_dt))
        forces, cs, _, res = controller_step(gait, shoulders, x, cs, source, qp, control_dt,
                                             plan_knots)
        p = CentroidalParams(jnp.asarray(mass, dtype), inertia_inv, cs.feet, control_dt)
        x = centroidal_dynamics(x, forces.astype(dtype), p)
        return (x, cs), StepLog(x, forces, cs.contact, res.status)

    _, log = jax.lax.scan(step, (x0, cs0), None, length=steps)
    return log


def tracking_metrics(log: StepLog, v_cmd, control_dt: float, settle: float = 0.5) -> dict:
    """Velocity-tracking RMSE after ``settle`` s, height range, fall flag (one robot)."""
    x = log.x
    k = int(round(settle / control_dt))
    err = x[k:, 6:8] - jnp.asarray(v_cmd)[None, :2]
    fell = jnp.any((x[:, 2] < 0.1) | (jnp.abs(x[:, 3]) > 0.8) | (jnp.abs(x[:, 4]) > 0.8))
    return {"velocity_rmse": jnp.sqrt(jnp.mean(jnp.sum(err**2, axis=-1))),
            "height_min": jnp.min(x[:, 2]), "height_max": jnp.max(x[:, 2]), "fell": fell}
