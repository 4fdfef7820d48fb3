"""Features φ(x) and value targets (DESIGN §4), shared by data generation and the controller.

φ [32] = [x without CoM x/y (10: z, roll, pitch, yaw, then ċ, ω), foot positions relative
to the CoM (12), contact flags (4; 1 = in contact), v_cmd (2), per-leg time to the next
contact switch (4)]; :data:`PHI` names these blocks as slices, so no consumer indexes φ by
number. A swing foot's position entry is its next planned foothold.

Targets at knot 1 of a solved short problem: expand the value about the solution,
``V(x) ≈ V⁰ + V^x (x − x̂) + ½ (x − x̂)ᵀ V^xx (x − x̂)``, substitute ``s_{t+1} = s_t + dt v_t``
and keep the terms in ``v_{t+1}``::

    g_1   = V^x_{v,1} + V^xx_{vs,1} (s_1 − ŝ_1) − V^xx_{vv,1} v̂_1      [6]
    V^vv_1 = V^xx_{vv,1}                                                [6, 6]

At sampling time ``s_1 = ŝ_1`` (the solved trajectory itself), so the middle term vanishes;
:func:`value_targets` keeps it for a general ``s_1``.
"""

from typing import NamedTuple

import jax.numpy as jnp


class FeatureLayout(NamedTuple):
    """Where each block of φ sits (slices into its last axis); ``φ[..., PHI.velocity]``.

    Attributes:
      pose: [z, roll, pitch, yaw] (the position part of x without CoM x/y).
      velocity: [ċ, ω] (the velocity part of x).
      feet: foot positions relative to the CoM, FL, FR, HL, HR × (x, y, z).
      contact: contact flags (1 = in contact), FL, FR, HL, HR.
      command: v_cmd [vx, vy].
      time_to_switch: per-leg time to the next contact switch [s].
    """

    pose: slice
    velocity: slice
    feet: slice
    contact: slice
    command: slice
    time_to_switch: slice

    @property
    def state(self) -> slice:
        """x without CoM x/y: pose then velocity."""
        return slice(self.pose.start, self.velocity.stop)

    @property
    def size(self) -> int:
        return self.time_to_switch.stop


def _layout(**sizes) -> FeatureLayout:
    """Consecutive blocks of the given sizes, in FeatureLayout's field order."""
    assert tuple(sizes) == FeatureLayout._fields
    edges, at = {}, 0
    for name, n in sizes.items():
        edges[name] = slice(at, at + n)
        at += n
    return FeatureLayout(**edges)


PHI = _layout(pose=4, velocity=6, feet=12, contact=4, command=2, time_to_switch=4)
NUM_FEATURES = PHI.size  # 32
LEGS = ("FL", "FR", "HL", "HR")
FEATURE_NAMES = (
    ["z", "roll", "pitch", "yaw"] + ["vx", "vy", "vz", "wx", "wy", "wz"]
    + [f"{leg}_{a}" for leg in LEGS for a in ("x", "y", "z")]
    + [f"{leg}_contact" for leg in LEGS]
    + ["cmd_vx", "cmd_vy"]
    + [f"{leg}_time_to_switch" for leg in LEGS]
)


def features(x, foot_pos, contact, v_cmd, time_to_switch):
    """φ [32] (layout :data:`PHI`) from x [12], foot_pos [4, 3] (world), contact [4],
    v_cmd [2], time_to_switch [4]."""
    dtype = x.dtype
    rel = (foot_pos - x[None, 0:3]).reshape(12)
    blocks = {"pose": x[2:6], "velocity": x[6:12], "feet": rel.astype(dtype),
              "contact": contact.astype(dtype), "command": jnp.asarray(v_cmd, dtype)[:2],
              "time_to_switch": jnp.asarray(time_to_switch, dtype)}
    return jnp.concatenate([blocks[name] for name in PHI._fields])


def value_targets(Vx1, Vxx1, x_hat1, s1=None):
    """(g [6], Vvv [6, 6]) at knot 1 from the expansion (Vx1 [12], Vxx1 [12, 12]) about x̂_1.

    ``s1``: the position part at which g is evaluated (default ``ŝ_1``: sampling time).
    """
    ds = jnp.zeros(6, Vx1.dtype) if s1 is None else s1 - x_hat1[:6]
    Vvv = 0.5 * (Vxx1[6:, 6:] + Vxx1[6:, 6:].T)
    g = Vx1[6:] + Vxx1[6:, :6] @ ds - Vvv @ x_hat1[6:]
    return g, Vvv
