"""A closed-loop scenario as per-robot runtime arrays (one type for every plant).

Sweeps that change only these arrays (commands, push forces, noise levels, delays up to the
controller's latency buffer, initial states, per-robot plant fields) reuse one compiled
rollout; what changes shapes (robots, command segments, pushes, which plant fields vary)
compiles anew. Obstacles change the plant's model, not the arrays (:func:`obstacles`).

A randomised scenario (:class:`ScenarioConfig`, JAX-free) draws every robot its own plant
(ground friction, payload, actuator strength, contact compliance, joint damping and
armature), latency, one push and one command from seeded uniform ranges;
:meth:`ScenarioConfig.build` turns a draw into a :class:`Scenario` whose ``plant`` holds
the per-robot model fields (the plant's :meth:`randomized` maps the draw onto them).
"""

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np


class Scenario(NamedTuple):
    """Per-robot inputs, leading axis N (K command segments, P pushes).

    Attributes:
      start: the plant's initial states (:meth:`Plant.standing`'s layout: MJX (qpos [N, nq],
        qvel [N, nv]); centroidal x0 [N, 12]). A robot with a non-finite start begins
        standing and is marked failed.
      cmd_time: [N, K] start of each command segment [s] (first 0, increasing);
        cmd: [N, K, 2] commanded CoM velocity x/y [m/s].
      push_start, push_end: [N, P] [s]; push_force: [N, P, 3] world force on the base [N]
        while ``start ≤ t < end``.
      noise_std: [N, 12] std of additive Gaussian noise on the controller's estimate.
      delay: [N] int32 estimate latency in control steps.
      key: [N, 2] PRNG keys (noise).
      plant: per-robot plant fields ({name: [N, ...]}, the plant's own names: for MJX the
        ``mjx.Model`` fields a draw changes, :meth:`vnqp.sim.mjx_plant.MJXPlant.randomized`),
        or None: every robot on the plant's own model.
    """

    start: object
    cmd_time: jax.Array
    cmd: jax.Array
    push_start: jax.Array
    push_end: jax.Array
    push_force: jax.Array
    noise_std: jax.Array
    delay: jax.Array
    key: jax.Array
    plant: dict | None = None

    @property
    def num_robots(self) -> int:
        return int(self.cmd.shape[0])


# Every factor of a randomised scenario, in the order they are drawn: each robot draws one
# uniform number per factor whether the factor varies or not, so that giving one factor a
# range leaves every other factor's draw unchanged.
FACTORS = ("friction", "payload", "payload_x", "payload_y", "strength", "contact_softness",
           "contact_timeconst", "damping", "armature", "latency", "push_impulse", "push_angle",
           "push_time", "command_speed", "command_angle")
# The factors that change the plant's model (the rest change the scenario's arrays).
PLANT_FACTORS = ("friction", "payload", "strength", "contact_softness", "contact_timeconst",
                 "damping", "armature")
RANGES = ("friction", "payload", "strength", "contact_softness", "contact_timeconst",
          "damping", "armature", "latency", "push_impulse", "push_time", "command_speed")


def _range(default=()):
    return field(default_factory=lambda: list(default))


@dataclass
class ScenarioConfig:
    """A randomised scenario (JAX-free; :meth:`build` makes its :class:`Scenario`).

    Every range is ``[lo, hi]``, drawn uniformly per robot; ``[]`` leaves the quantity as the
    plant's own model (or the scenario's other settings) has it. ``robots`` 0: no randomised
    scenario.

    Attributes:
      robots: robots in the batch (each its own draw). seed: the draw's seed.
      friction: ground/foot friction coefficient (every geom's sliding friction, so MuJoCo's
        max-combination gives it to every contact).
      payload: mass added on the base as a fraction of the robot's total mass (negative:
        lighter), a point mass at the base's CoM offset by ``payload_offset``.
      payload_offset: the payload's horizontal offset, U(−a, a) in x and in y [m].
      strength: actuator strength, a factor on every actuator's gain (so on its torque and
        its torque limit).
      contact_softness: 0 the model's ``solimp``, 1 :data:`SOFT_SOLIMP` (impedance that
        rises from 0.015 over 22 mm of penetration), linearly between; contact_timeconst:
        ``solref`` time constant [s] (the model's: 0.02). Together they span contacts that
        sink from 0.5 mm to about 2 cm under the robot's weight (docs/robustness.md).
      damping: leg-joint damping [N m s/rad]. armature: factor on the leg joints' armature.
      latency: estimate latency [s] (rounded to control steps; the controller's
        ``latency_buffer`` must hold the largest).
      push_impulse: one push per robot [N s] in a uniformly random horizontal direction,
        starting at ``push_time`` [s] (a range), lasting ``push_duration`` [s].
      command_speed: the command's speed as a fraction of the gait's largest (a uniformly
        random direction); ``[]``: the commands the caller gives :meth:`build`.
    """

    robots: int = 0
    seed: int = 0
    friction: list[float] = _range()
    payload: list[float] = _range()
    payload_offset: float = 0.0
    strength: list[float] = _range()
    contact_softness: list[float] = _range()
    contact_timeconst: list[float] = _range()
    damping: list[float] = _range()
    armature: list[float] = _range()
    latency: list[float] = _range()
    push_impulse: list[float] = _range()
    push_time: list[float] = _range((1.0, 8.0))
    push_duration: float = 0.1
    command_speed: list[float] = _range()

    @property
    def enabled(self) -> bool:
        return self.robots > 0

    def varies_plant(self) -> bool:
        return bool(self.payload_offset) or any(getattr(self, f) for f in PLANT_FACTORS)

    def validate(self, prefix: str = "eval.scenario.") -> "ScenarioConfig":
        """Raise ValueError naming the first bad field (``<prefix><name>``)."""
        if self.robots < 0:
            raise ValueError(f"{prefix}robots must be >= 0, got {self.robots}")
        lower = {"friction": (0.0, False), "payload": (-1.0, False), "strength": (0.0, False),
                 "contact_softness": (0.0, True), "contact_timeconst": (0.0, False),
                 "damping": (0.0, True), "armature": (0.0, True), "latency": (0.0, True),
                 "push_impulse": (0.0, True), "push_time": (0.0, True),
                 "command_speed": (0.0, True)}
        upper = {"contact_softness": 1.0, "command_speed": 1.0}
        for name in RANGES:
            r = getattr(self, name)
            if not r:
                continue
            lo, closed = lower[name]
            if (len(r) != 2 or not all(math.isfinite(v) for v in r) or r[0] > r[1]
                    or (r[0] < lo if closed else r[0] <= lo)
                    or r[1] > upper.get(name, math.inf)):
                want = (f"[lo, hi] with {lo} {'<=' if closed else '<'} lo <= hi"
                        + (f" <= {upper[name]}" if name in upper else ""))
                raise ValueError(f"{prefix}{name} must be {want} (or [] for none), got {r}")
        if not self.payload_offset >= 0:
            raise ValueError(f"{prefix}payload_offset must be >= 0 [m], got "
                             f"{self.payload_offset}")
        if not self.push_duration > 0:
            raise ValueError(f"{prefix}push_duration must be > 0 [s], got {self.push_duration}")
        if self.push_impulse and not self.push_time:
            raise ValueError(f"{prefix}push_time must be a range [lo, hi] when push_impulse "
                             "is given")
        return self

    def draw(self, max_speed: float = 0.0) -> dict:
        """{factor: [robots] float64} of every factor that varies (:data:`FACTORS`; pushes
        as push_impulse, push_angle [rad], push_time; commands as command_speed [m/s],
        command_angle [rad]), seeded by ``seed``. ``max_speed``: the gait's largest command
        [m/s] (``command_speed`` is a fraction of it)."""
        self.validate()
        u = np.random.default_rng(self.seed).random((self.robots, len(FACTORS)))
        u = dict(zip(FACTORS, u.T, strict=True))
        scale = lambda name: self._lerp(getattr(self, name), u[name])  # noqa: E731
        out = {name: scale(name) for name in RANGES if getattr(self, name)}
        if self.payload_offset or "payload" in out:
            a = self.payload_offset
            out["payload_x"], out["payload_y"] = a * (2 * u["payload_x"] - 1), a * (
                2 * u["payload_y"] - 1)
        if "push_impulse" in out:
            out["push_angle"] = 2 * np.pi * u["push_angle"]
        else:
            out.pop("push_time", None)
        if "command_speed" in out:
            out["command_speed"] = out["command_speed"] * max_speed
            out["command_angle"] = 2 * np.pi * u["command_angle"]
        return out

    def ranges(self, max_speed: float = 0.0) -> dict:
        """{factor: (lo, hi)} of every factor :meth:`draw` returns (angles: (0, 2π))."""
        out = {n: tuple(getattr(self, n)) for n in RANGES if getattr(self, n)}
        if self.payload_offset or "payload" in out:
            out["payload_x"] = out["payload_y"] = (-self.payload_offset, self.payload_offset)
        if "push_impulse" in out:
            out["push_angle"] = (0.0, 2 * np.pi)
        else:
            out.pop("push_time", None)
        if "command_speed" in out:
            lo, hi = out["command_speed"]
            out["command_speed"] = (lo * max_speed, hi * max_speed)
            out["command_angle"] = (0.0, 2 * np.pi)
        return out

    @staticmethod
    def _lerp(r, u):
        return r[0] + (r[1] - r[0]) * u

    def build(self, plant, *, control_dt: float, max_speed: float = 0.0,
              commands=((0.0, 0.0),), noise_std=0.0, dtype=None) -> Scenario:
        """The :class:`Scenario` of one draw (:meth:`draw`) for ``plant``: robots start
        standing; robot i follows its drawn command (or ``commands[i % len]`` [m/s] without
        a ``command_speed`` range), its push, its latency (rounded to ``control_dt``
        steps) and, in ``Scenario.plant``, its model fields (``plant.randomized``;
        ValueError for a plant that has none). ``noise_std``: as :func:`make_scenario`."""
        draws = self.draw(max_speed)
        return scenario_of_draw(self, draws, plant, control_dt=control_dt, commands=commands,
                                noise_std=noise_std, dtype=dtype)


# Contact impedance of the softest contact (ScenarioConfig.contact_softness = 1): MuJoCo's
# solimp (dmin, dmax, width) of a foot that is soft at first touch and stiffens over 22 mm.
SOFT_SOLIMP = (0.015, 1.0, 0.022)


def scenario_of_draw(sc: ScenarioConfig, draws: dict, plant, *, control_dt: float,
                     commands=((0.0, 0.0),), noise_std=0.0, dtype=None) -> Scenario:
    """:meth:`ScenarioConfig.build` from a given draw ({factor: [N]})."""
    n = sc.robots
    if "command_speed" in draws:
        s, a = draws["command_speed"], draws["command_angle"]
        cmd = np.stack([s * np.cos(a), s * np.sin(a)], -1)
    else:
        c = np.asarray(commands, np.float64).reshape(-1, 2)
        cmd = c[np.arange(n) % len(c)]
    pushes = ()
    delay = 0
    if "latency" in draws:
        delay = np.round(draws["latency"] / control_dt).astype(np.int32)
    base = make_scenario(plant, n, cmd, pushes=pushes, noise_std=noise_std, delay=delay,
                         seed=sc.seed, dtype=dtype)
    if "push_impulse" in draws:
        f = draws["push_impulse"] / sc.push_duration
        a = draws["push_angle"]
        force = np.stack([f * np.cos(a), f * np.sin(a), np.zeros(n)], -1)[:, None]
        t0 = draws["push_time"][:, None]
        dt_ = base.cmd.dtype
        base = base._replace(push_start=jnp.asarray(t0, dt_),
                             push_end=jnp.asarray(t0 + sc.push_duration, dt_),
                             push_force=jnp.asarray(force, dt_))
    plant_draw = {k: draws[k] for k in (*PLANT_FACTORS, "payload_x", "payload_y") if k in draws}
    if plant_draw:
        if not hasattr(plant, "randomized"):
            raise ValueError(f"{type(plant).__name__} has no model fields to randomise "
                             f"({sorted(plant_draw)}): use the MJX plant (eval.sim=mjx)")
        fields = plant.randomized(plant_draw)
        base = base._replace(plant={k: jnp.asarray(v, base.cmd.dtype if
                                                   np.issubdtype(v.dtype, np.floating)
                                                   else v.dtype)
                                    for k, v in fields.items()})
    return base


def max_latency_steps(sc: ScenarioConfig, control_dt: float) -> int:
    """The largest latency of a randomised scenario in control steps (0: none)."""
    return int(round(sc.latency[1] / control_dt)) if sc.enabled and sc.latency else 0


def make_scenario(plant, n: int, v_cmd=(0.0, 0.0), *, cmd_time=None, cmd=None, pushes=(),
                  noise_std=0.0, delay=0, start=None, seed: int = 0,
                  dtype=None) -> Scenario:
    """A :class:`Scenario` for ``n`` robots (standing at rest unless ``start`` is given).

    ``v_cmd``: [2] or [N, 2] constant command; or ``cmd_time`` [K] / [N, K] with ``cmd``
    [K, 2] / [N, K, 2]. ``pushes``: (start, duration, (fx, fy, fz)) applied to every robot;
    ``noise_std``: scalar, [12] or [N, 12]; ``delay``: int or [N].
    """
    dtype = dtype or jnp.result_type(float)
    if cmd is None:
        cmd = jnp.broadcast_to(jnp.asarray(v_cmd, dtype).reshape(-1, 1, 2), (n, 1, 2))
        cmd_time = jnp.zeros((n, 1), dtype)
    cmd = jnp.broadcast_to(jnp.asarray(cmd, dtype), (n,) + jnp.shape(cmd)[-2:])
    cmd_time = jnp.broadcast_to(jnp.asarray(cmd_time, dtype), cmd.shape[:2])
    p = np.asarray([(s, s + d, *f) for s, d, f in pushes], np.float64).reshape(-1, 5)
    bc = lambda a, shape: jnp.broadcast_to(jnp.asarray(a, dtype), shape)  # noqa: E731
    P = p.shape[0]
    start = plant.standing(n, dtype) if start is None else start
    return Scenario(start, cmd_time, cmd, bc(p[:, 0], (n, P)), bc(p[:, 1], (n, P)),
                    bc(p[:, 2:], (n, P, 3)), bc(noise_std, (n, 12)),
                    jnp.broadcast_to(jnp.asarray(delay, jnp.int32), (n,)),
                    jax.random.split(jax.random.PRNGKey(seed), n))


def command_at(cmd_time, cmd, t, eps=0.0):
    """The command [2] at time t of one robot's schedule (cmd_time [K], cmd [K, 2]); a
    segment starting within ``eps`` after t counts as started (use half a step)."""
    k = jnp.clip(jnp.sum(cmd_time <= t + eps) - 1, 0, cmd_time.shape[0] - 1)
    return cmd[k]


def push_at(start, end, force, t, eps=0.0):
    """Total external force [3] at time t (start, end [P], force [P, 3]): pushes with
    ``start <= t < end``, both bounds shifted by ``eps`` (use half a step)."""
    on = (t + eps >= start) & (t + eps < end)
    return jnp.sum(jnp.where(on[:, None], force, 0.0), axis=0)
