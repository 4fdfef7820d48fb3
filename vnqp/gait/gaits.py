"""Gaits as data and their contact schedules.

A gait is a cycle duration, a stance fraction and one phase offset per leg (legs in the
order FL, FR, HL, HR). Leg ``i`` is in stance at time ``t`` when
``frac(phase + t / cycle + offset_i) < stance_fraction``; the schedule is evaluated at the
middle of each knot interval ``[k dt, (k + 1) dt)``, where the knot's force acts, so that a
knot never sits on a switching instant and rounding cannot flip a flag.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp


class Gait(NamedTuple):
    """A periodic gait (a pytree of scalars and a [4] array; jit/vmap-able).

    Attributes:
      cycle: cycle duration [s].
      stance_fraction: fraction of the cycle each leg spends in stance, in (0, 1].
      offsets: per-leg phase offsets in cycles, 4 floats (FL, FR, HL, HR); a tuple, so that
        a gait of Python numbers is hashable (a static argument of a jitted function).
    """

    cycle: float | jax.Array
    stance_fraction: float | jax.Array
    offsets: tuple | jax.Array


def trot(cycle: float = 0.4, stance_fraction: float = 0.5) -> Gait:
    """Diagonal pairs: FL+HR, then FR+HL."""
    return Gait(cycle, stance_fraction, (0.0, 0.5, 0.5, 0.0))


def bound(cycle: float = 0.2, stance_fraction: float = 0.5) -> Gait:
    """Front pair FL+FR, then hind pair HL+HR.

    The default cycle is 0.2 s, not the trot's 0.4 s: with one pair in stance the ground
    force can only pass through the CoM by braking/accelerating it, and over a 0.2 s stance
    (0.4 s cycle) the optimal trajectory lets the CoM sink to 0.14 m and pitch by 0.36 rad
    at rest with DESIGN's weights, while a 0.1 s stance keeps it within 1-2 cm of 0.21 m
    (docs/data.md). The bound preset (``vnqp/conf/gait/bound.yaml``) also sets its own OCP
    weights.
    """
    return Gait(cycle, stance_fraction, (0.0, 0.0, 0.5, 0.5))


def pace(cycle: float = 0.4, stance_fraction: float = 0.5) -> Gait:
    """Lateral pairs: FL+HL, then FR+HR."""
    return Gait(cycle, stance_fraction, (0.0, 0.5, 0.0, 0.5))


def pronk(cycle: float = 0.4, stance_fraction: float = 0.5) -> Gait:
    """All four legs together."""
    return Gait(cycle, stance_fraction, (0.0, 0.0, 0.0, 0.0))


GAITS = {"trot": trot, "bound": bound, "pace": pace, "pronk": pronk}
# Largest commanded speed [m/s] each gait is generated and evaluated at (paper: 0.6).
MAX_SPEED = {"trot": 0.6, "bound": 0.6, "pace": 0.6, "pronk": 0.6}


def get_gait(name: str, **kwargs) -> Gait:
    """Gait by name; raises ``ValueError`` naming the unknown gait and the known ones."""
    if name not in GAITS:
        raise ValueError(f"unknown gait {name!r}; known gaits: {sorted(GAITS)}")
    return GAITS[name](**kwargs)


class ContactSchedule(NamedTuple):
    """Contact flags and time to the next switch per knot.

    Attributes:
      contact: [T, 4] bool, True where the leg is in stance during knot interval k.
      time_to_switch: [T, 4] seconds from the knot's start to the leg's next switch
        (lift-off for a stance leg, touchdown for a swing leg).
    """

    contact: jax.Array
    time_to_switch: jax.Array


def contact_schedule(gait: Gait, phase, horizon: int, dt: float) -> ContactSchedule:
    """Contact schedule over ``horizon`` knots starting at gait ``phase`` (in cycles).

    Args:
      gait: the gait; phase: scalar, the gait phase at knot 0 in cycles (any real);
      horizon: number of knots T (static); dt: knot interval [s].
    """
    dtype = jnp.result_type(float)
    k = jnp.arange(horizon, dtype=dtype)
    cycle = jnp.asarray(gait.cycle, dtype)
    duty = jnp.asarray(gait.stance_fraction, dtype)
    # Leg phase at each knot's start, and at its middle for the flag.
    start = phase + k[:, None] * dt / cycle + jnp.asarray(gait.offsets, dtype)[None, :]
    mid = jnp.mod(start + 0.5 * dt / cycle, 1.0)
    contact = mid < duty
    p = jnp.mod(start, 1.0)
    # From the knot start to lift-off (stance) or touchdown (swing), in seconds.
    to_switch = jnp.where(contact, duty - p, 1.0 - p)
    to_switch = jnp.mod(to_switch, 1.0) * cycle
    return ContactSchedule(contact=contact, time_to_switch=to_switch)
