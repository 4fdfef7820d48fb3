"""Discrete centroidal dynamics of a quadruped (paper eq. "dyn", DESIGN §1).

State ``x = [c (3), α (3), ċ (3), ω (3)]`` (CoM position, roll/pitch/yaw integrated as a
vector, CoM velocity, world-frame angular velocity); control ``u = F = [F_FL, F_FR, F_HL,
F_HR]`` (world-frame ground-reaction forces, 3 each). Explicit Euler with step ``dt``::

    c'  = c + dt ċ                 α' = α + dt ω
    ċ'  = ċ + dt (Σ_i F_i / m − G)
    ω'  = ω + dt I⁻¹ Σ_i (r_i − c) × F_i

Sign note: the paper prints ``F_i × (r_i − c)``. The moment about ``c`` of a force ``F``
applied at ``r`` is ``(r − c) × F``; this module uses the physically right sign.

The model is bilinear in ``c`` and ``F`` (through the cross product), so ``∂²f/∂u∂x`` is
non-zero; the velocity update is affine in ``F`` for a fixed ``c``, which is what the
one-step QP uses (:func:`velocity_input_matrix`).
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp

from vnqp.robot.constants import GRAVITY

NX = 12
NU = 12


class CentroidalParams(NamedTuple):
    """Per-knot parameters of the centroidal model.

    Attributes:
      mass: total mass [kg], scalar.
      inertia_inv: inverse of the constant world-frame inertia about the CoM, [3, 3].
      foot_pos: foot positions ``r_i`` in the world frame, [4, 3].
      dt: integration step [s], scalar.
    """

    mass: jax.Array
    inertia_inv: jax.Array
    foot_pos: jax.Array
    dt: jax.Array


def skew(a: jax.Array) -> jax.Array:
    """[a]ₓ such that [a]ₓ b = a × b; a [..., 3] -> [..., 3, 3]."""
    z = jnp.zeros_like(a[..., 0])
    return jnp.stack([jnp.stack([z, -a[..., 2], a[..., 1]], -1),
                      jnp.stack([a[..., 2], z, -a[..., 0]], -1),
                      jnp.stack([-a[..., 1], a[..., 0], z], -1)], -2)


def centroidal_dynamics(x: jax.Array, u: jax.Array, params: CentroidalParams) -> jax.Array:
    """One explicit-Euler step; x [12], u [12], returns x' [12]."""
    c, alpha, cdot, omega = x[0:3], x[3:6], x[6:9], x[9:12]
    forces = u.reshape(4, 3)
    gravity = jnp.array([0.0, 0.0, GRAVITY], dtype=x.dtype)
    moment = jnp.sum(jnp.cross(params.foot_pos - c, forces), axis=0)
    dt = params.dt
    return jnp.concatenate(
        [
            c + dt * cdot,
            alpha + dt * omega,
            cdot + dt * (jnp.sum(forces, axis=0) / params.mass - gravity),
            omega + dt * (params.inertia_inv @ moment),
        ]
    )


def velocity_input_matrix(
    com: jax.Array, foot_pos: jax.Array, mass, inertia_inv: jax.Array, dt
) -> tuple[jax.Array, jax.Array]:
    """The affine velocity update ``v' = v + B^F F + B^0`` at CoM ``com``.

    Args:
      com: CoM position [3]; foot_pos: [4, 3]; mass: scalar; inertia_inv: [3, 3]; dt: scalar.

    Returns:
      ``B^F`` [6, 12] = dt [I₃/m …; I⁻¹[r_i − c]ₓ …] and ``B^0`` [6] = dt [−G; 0].
    """
    dtype = foot_pos.dtype
    lin = jnp.tile(jnp.eye(3, dtype=dtype) / mass, (1, 4))
    ang = jnp.concatenate([inertia_inv @ skew(r - com) for r in foot_pos], axis=1)
    b_f = dt * jnp.concatenate([lin, ang], axis=0)
    b_0 = dt * jnp.array([0.0, 0.0, -GRAVITY, 0.0, 0.0, 0.0], dtype=dtype)
    return b_f, b_0


def linearize(x: jax.Array, u: jax.Array, params: CentroidalParams) -> tuple[jax.Array, ...]:
    """Jacobians (f_x [12, 12], f_u [12, 12]) of :func:`centroidal_dynamics` at (x, u)."""
    return jax.jacfwd(centroidal_dynamics, argnums=(0, 1))(x, u, params)
