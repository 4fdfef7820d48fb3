"""Swing-foot trajectories and the leg impedance law of the whole-body controller (DESIGN §7).

Each leg's torque::

    τ_leg = J_legᵀ (P (ê − e) + D (ė̂ − ė) − F_leg) + b_leg                       (1)

``e, ė`` the foot centre's world position and velocity, ``J_leg`` [3, 3] its translational
Jacobian w.r.t. the leg's three joints, ``b_leg`` the leg joints' bias forces (gravity +
Coriolis; optional). ``τ = J_legᵀ f`` makes the leg push on whatever holds the foot with
``f``; the ground then pushes back on the foot with ``−f``, so the force term is ``−F`` for
the QP's ground-reaction force ``F`` (checked against MuJoCo's contact forces in
``tests/test_wholebody.py``). Swing legs follow :func:`swing_trajectory`.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp


def _quintic(s):
    """10s³ − 15s⁴ + 6s⁵ and its derivative w.r.t. s (zero vel/acc at s = 0, 1)."""
    s2 = s * s
    return s2 * s * (10 - 15 * s + 6 * s2), 30 * s2 * (1 - 2 * s + s2)


def _cubic(u):
    """3u² − 2u³ and its derivative (zero slope at u = 0, 1)."""
    return u * u * (3 - 2 * u), 6 * u * (1 - u)


def swing_trajectory(p0, pf, s, duration, apex_height):
    """Swing-foot position and velocity [3] at normalised time ``s`` ∈ [0, 1].

    p0 [3] liftoff position, pf [3] touchdown target, duration [s] of the swing.
    x/y: ``p0 + (pf − p0)(10s³ − 15s⁴ + 6s⁵)``; z: a cubic from ``p0_z`` to the apex
    ``max(p0_z, pf_z) + apex_height`` over s ∈ [0, ½], another from the apex to ``pf_z``
    over [½, 1], each with zero vertical velocity at its ends.
    """
    s = jnp.clip(s, 0.0, 1.0)
    b, db = _quintic(s)
    xy = p0[:2] + (pf[:2] - p0[:2]) * b
    vxy = (pf[:2] - p0[:2]) * db / duration
    apex = jnp.maximum(p0[2], pf[2]) + apex_height
    first = s < 0.5
    u = jnp.where(first, 2 * s, 2 * s - 1)
    c, dc = _cubic(u)
    z_from = jnp.where(first, p0[2], apex)
    z_to = jnp.where(first, apex, pf[2])
    z = z_from + (z_to - z_from) * c
    vz = (z_to - z_from) * dc * 2 / duration
    return jnp.append(xy, z), jnp.append(vxy, vz)


class LegTorques(NamedTuple):
    """tau [12] clipped joint torques (leg order FL, FR, HL, HR; HAA, HFE, KFE);
    saturated [12] bool (|τ| was above the limit)."""

    tau: jax.Array
    saturated: jax.Array


def leg_torques(leg_jac, foot_pos, foot_vel, des_pos, des_vel, forces, kp, kd,
                torque_limit, bias=0.0) -> LegTorques:
    """Eq. (1) for the four legs, plus ``bias`` [12] (or 0). leg_jac [4, 3, 3]; foot_pos,
    foot_vel, des_pos, des_vel, forces (ground on foot) [4, 3]; kp, kd scalars or [4]."""
    kp = jnp.broadcast_to(kp, (4,))[:, None]
    kd = jnp.broadcast_to(kd, (4,))[:, None]
    f = kp * (des_pos - foot_pos) + kd * (des_vel - foot_vel) - forces
    tau = jnp.einsum("lij,li->lj", leg_jac, f).reshape(12) + bias
    return LegTorques(jnp.clip(tau, -torque_limit, torque_limit),
                      jnp.abs(tau) > torque_limit)
