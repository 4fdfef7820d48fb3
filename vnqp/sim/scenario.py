"""A closed-loop scenario as per-robot runtime arrays (one type for every plant).

Sweeps that change only these arrays (commands, push forces, noise levels, delays up to the
controller's latency buffer, initial states) reuse one compiled rollout; what changes
shapes (robots, command segments, pushes) compiles anew. Obstacles change the plant's model,
not the arrays (:func:`obstacles`).
"""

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

    @property
    def num_robots(self) -> int:
        return int(self.cmd.shape[0])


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


def robot_commands(ev) -> tuple[np.ndarray, np.ndarray]:
    """(cmd_time [B, K], cmd [B, K, 2]) of an eval config (:class:`vnqp.apps.config.EvalConfig`):
    ``command_schedule`` (rows [t, vx, vy]) for every robot if given, else robot i holds
    ``commands[i % len(commands)]``."""
    B = ev.robots()
    if ev.command_schedule:
        rows = np.asarray(ev.command_schedule, np.float64)
        return (np.broadcast_to(rows[:, 0], (B, len(rows))).copy(),
                np.broadcast_to(rows[:, 1:3], (B, len(rows), 2)).copy())
    c = np.asarray([ev.commands[i % len(ev.commands)] for i in range(B)], np.float64)
    return np.zeros((B, 1)), c[:, None, :]


def scenario_from_config(ev, plant, dtype=jnp.float32) -> Scenario:
    """The runtime arrays of an eval config (:class:`vnqp.apps.config.EvalConfig`): its commands
    or schedule, pushes and push grid, noise and latency, seed; robots start standing."""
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
    if ev.push_grid.impulses:
        pg = ev.push_grid
        i = np.arange(B)
        imp = np.asarray(pg.impulses, np.float64)[(i // pg.directions) % len(pg.impulses)]
        ang = 2 * np.pi * (i % pg.directions) / pg.directions
        grid = np.stack([np.cos(ang), np.sin(ang), np.zeros(B)], -1) * (imp / pg.duration)[:, None]
        start = np.concatenate([start, np.full((B, 1), pg.time)], 1)
        end = np.concatenate([end, np.full((B, 1), pg.time + pg.duration)], 1)
        force = np.concatenate([force, grid[:, None]], 1)
    f = lambda a: jnp.asarray(a, dtype)  # noqa: E731
    return Scenario(plant.standing(B, dtype), f(cmd_time), f(cmd), f(start), f(end), f(force),
                    f(np.broadcast_to(noise, (B, 12))),
                    jnp.full((B,), ev.latency_steps(), jnp.int32),
                    jax.random.split(jax.random.PRNGKey(ev.seed), B))


def obstacles(ev) -> list[tuple[float, float, float, float, float]]:
    """Boxes ``(x, y, sx, sy, height)`` of an eval config: one 0.1 m deep, 1 m wide box
    across the path, its near edge ``obstacle_distance`` ahead of the start (none at 0)."""
    if ev.obstacle_height <= 0:
        return []
    return [(ev.obstacle_distance + 0.05, 0.0, 0.1, 1.0, ev.obstacle_height)]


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
