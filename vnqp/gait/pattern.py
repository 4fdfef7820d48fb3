"""Raibert foot placement along a planned CoM (paper eq. "foot", DESIGN §2).

At each touchdown, leg ``i`` is placed at

    r_i = c + shoulder_i + (t_stance / 2) ċ_plan + k_raibert (v_cmd − ċ_plan)     (x, y)
    r_i,z = ground height (0 on flat ground)

with the planned velocity relaxed towards the command every knot,
``ċ_plan ← (1 − v_α) ċ_plan + v_α v_cmd`` (``v_α`` per 4 ms knot; :func:`plan_footholds`
rescales it to the knot interval used), and ``c`` the planned CoM integrated from
``ċ_plan`` (offline) or the measured CoM (online, the controller).
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp

from vnqp.gait.gaits import Gait, contact_schedule

K_RAIBERT = 0.03
V_ALPHA = 0.02
V_ALPHA_DT = 0.004  # the knot interval v_alpha is defined for


class FootPlan(NamedTuple):
    """Footholds, contacts and planned CoM over a horizon.

    Attributes:
      foot_pos: [T, 4, 3] world foot positions; a stance foot's foothold, a swing foot's
        next planned foothold.
      contact: [T, 4] bool.
      time_to_switch: [T, 4] seconds to each leg's next contact switch.
      com_plan: [T + 1, 3] planned CoM (height held at its initial value).
      vel_plan: [T + 1, 3] planned CoM velocity (horizontal; z = 0).
    """

    foot_pos: jax.Array
    contact: jax.Array
    time_to_switch: jax.Array
    com_plan: jax.Array
    vel_plan: jax.Array


def raibert_foothold(com, vel_plan, v_cmd, shoulder, t_stance, k_raibert=K_RAIBERT,
                     ground_height=0.0):
    """Foothold [.., 3] of one or more legs; com/vel_plan/v_cmd [3], shoulder [.., 3]."""
    xy = (com[:2] + shoulder[..., :2] + 0.5 * t_stance * vel_plan[:2]
          + k_raibert * (v_cmd[:2] - vel_plan[:2]))
    z = jnp.broadcast_to(jnp.asarray(ground_height, xy.dtype), xy.shape[:-1] + (1,))
    return jnp.concatenate([xy, z], axis=-1)


def relax_rate(dt, v_alpha=V_ALPHA):
    """``a`` of one knot of ``dt`` of :func:`relax_velocity`: ``v_α`` rescaled from its 4 ms."""
    return 1.0 - (1.0 - v_alpha) ** (dt / V_ALPHA_DT)


def relax_velocity(vel_plan, v_cmd, dt, v_alpha=V_ALPHA):
    """One knot of ``ċ_plan ← (1 − v_α) ċ_plan + v_α v_cmd``, rescaled to ``dt``."""
    a = relax_rate(dt, v_alpha)
    return (1.0 - a) * vel_plan + a * v_cmd


def plan_footholds(gait: Gait, phase, com0, vel0, v_cmd, shoulders, horizon: int,
                   dt: float, stance_pos0=None, k_raibert=K_RAIBERT, v_alpha=V_ALPHA,
                   ground_height=0.0) -> FootPlan:
    """Footholds over ``horizon`` knots from gait ``phase`` (jit/vmap-able).

    Args:
      gait: the gait. phase: scalar gait phase at knot 0 [cycles].
      com0: [3] CoM at knot 0. vel0: [3] CoM velocity at knot 0 (its x/y start ċ_plan).
      v_cmd: [3] (or [2]) commanded horizontal velocity. shoulders: [4, 3] hip positions
        relative to the CoM (only x/y are used).
      horizon: T (static). dt: knot interval [s].
      stance_pos0: optional [4, 3] current positions of the feet; used for legs already in
        stance at knot 0 (the controller passes measured feet). If None, those legs are
        placed by the heuristic at knot 0.
    Returns:
      A :class:`FootPlan`.
    """
    dtype = jnp.asarray(com0).dtype
    v_cmd = jnp.zeros(3, dtype).at[: jnp.shape(v_cmd)[0]].set(jnp.asarray(v_cmd, dtype))
    v_cmd = v_cmd.at[2].set(0.0)
    vel0 = jnp.asarray(vel0, dtype).at[2].set(0.0)
    t_stance = gait.stance_fraction * gait.cycle
    # One more cycle than the horizon, so every swing in the horizon sees its touchdown.
    extra = int(round(float(gait.cycle) / dt)) + 1 if not isinstance(gait.cycle, jax.Array) \
        else horizon
    n = horizon + extra
    sched = contact_schedule(gait, phase, n, dt)
    contact = sched.contact
    prev = jnp.concatenate([jnp.zeros((1, 4), bool), contact[:-1]], axis=0)
    touchdown = contact & ~prev

    def step(carry, inp):
        com, vel, feet = carry
        td = inp
        new = raibert_foothold(com, vel, v_cmd, shoulders, t_stance, k_raibert, ground_height)
        feet = jnp.where(td[:, None], new.astype(dtype), feet)
        com_next = com + dt * vel
        vel_next = relax_velocity(vel, v_cmd, dt, v_alpha)
        return (com_next, vel_next, feet), (feet, com, vel)

    feet0 = raibert_foothold(com0, vel0, v_cmd, shoulders, t_stance, k_raibert,
                             ground_height).astype(dtype)
    if stance_pos0 is not None:
        feet0 = jnp.where(contact[0][:, None], jnp.asarray(stance_pos0, dtype), feet0)
    # Legs in stance at knot 0 keep feet0: do not re-place them at "touchdown" k = 0.
    touchdown = touchdown.at[0].set(False)
    if horizon == 1:
        return _first_knot(sched, feet0, touchdown, jnp.asarray(com0, dtype), vel0, v_cmd,
                           shoulders, t_stance, dt, k_raibert, v_alpha, ground_height)
    (com_end, vel_end, _), (feet, com_plan, vel_plan) = jax.lax.scan(
        step, (jnp.asarray(com0, dtype), vel0, feet0), touchdown)

    # A swing foot's entry is its next foothold: fill swing knots backwards.
    def fill(nxt, inp):
        f, c = inp
        out = jnp.where(c[:, None], f, nxt)
        return out, out

    _, foot_pos = jax.lax.scan(fill, feet[-1], (feet, contact), reverse=True)
    com_plan = jnp.concatenate([com_plan[:horizon], com_plan[horizon][None]], axis=0)
    vel_plan = jnp.concatenate([vel_plan[:horizon], vel_plan[horizon][None]], axis=0)
    return FootPlan(foot_pos=foot_pos[:horizon], contact=contact[:horizon],
                    time_to_switch=sched.time_to_switch[:horizon], com_plan=com_plan,
                    vel_plan=vel_plan)


def _first_knot(sched, feet0, touchdown, com0, vel0, v_cmd, shoulders, t_stance, dt,
                k_raibert, v_alpha, ground_height) -> FootPlan:
    """``plan_footholds`` at ``horizon = 1`` (the controller's plan, every control step)
    without its two time scans: a swing foot's entry is the foothold of its first
    touchdown ``k``, placed from the planned CoM and velocity at ``k`` in closed form. The
    relaxation ``ċ_{j+1} = (1 − a) ċ_j + a v`` gives ``ċ_k = v + rᵏ (ċ_0 − v)``,
    ``r = 1 − a``, and ``c_k = c_0 + dt (k v + (ċ_0 − v)(1 − rᵏ) / a)`` (``k dt ċ_0`` for
    ``a = 0``): equal to the scans' recursion up to rounding."""
    dtype = feet0.dtype
    a = relax_rate(dt, v_alpha)
    k = jnp.argmax(touchdown, axis=0)  # first touchdown of each leg (0: none)
    rk = jnp.power(jnp.asarray(1.0 - a, dtype), k.astype(dtype))[:, None]
    kf = k.astype(dtype)[:, None]
    geo = jnp.where(a > 0, (1.0 - rk) / jnp.where(a > 0, a, 1.0), kf)  # Σ_{j<k} rʲ
    vel_k = v_cmd + rk * (vel0 - v_cmd)
    com_k = com0 + dt * (kf * v_cmd + geo * (vel0 - v_cmd))
    new = jax.vmap(lambda c, v, sh: raibert_foothold(c, v, v_cmd, sh, t_stance, k_raibert,
                                                     ground_height))(com_k, vel_k, shoulders)
    swing = ~sched.contact[0] & jnp.any(touchdown, axis=0)
    foot_pos = jnp.where(swing[:, None], new.astype(dtype), feet0)
    com1, vel1 = com0 + dt * vel0, relax_velocity(vel0, v_cmd, dt, v_alpha)
    return FootPlan(foot_pos=foot_pos[None], contact=sched.contact[:1],
                    time_to_switch=sched.time_to_switch[:1],
                    com_plan=jnp.stack([com0, com1]), vel_plan=jnp.stack([vel0, vel1]))
