"""An eval config's scenario (:class:`vnqp.apps.config.EvalConfig`) as the simulator's
runtime arrays (:class:`vnqp.sim.scenario.Scenario`): the apps' translation of ``eval.*``
(commands or schedule, pushes and push grid, noise, latency, obstacles, seed); the
randomised ``eval.scenario`` is a :class:`vnqp.sim.scenario.ScenarioConfig` already and
builds itself (:meth:`~vnqp.sim.scenario.ScenarioConfig.build`)."""

import jax
import jax.numpy as jnp
import numpy as np

from vnqp.apps.config import EvalConfig
from vnqp.sim.scenario import Scenario


def robot_commands(ev: EvalConfig) -> tuple[np.ndarray, np.ndarray]:
    """(cmd_time [B, K], cmd [B, K, 2]) of an eval config: its ``command_schedule``
    (rows [t, vx, vy]) for every robot if given, else robot i holds
    ``commands[i % len(commands)]``."""
    B = ev.robots()
    if ev.command_schedule:
        rows = np.asarray(ev.command_schedule, np.float64)
        return (np.broadcast_to(rows[:, 0], (B, len(rows))).copy(),
                np.broadcast_to(rows[:, 1:3], (B, len(rows), 2)).copy())
    c = np.asarray([ev.commands[i % len(ev.commands)] for i in range(B)], np.float64)
    return np.zeros((B, 1)), c[:, None, :]


def scenario_from_config(ev: EvalConfig, plant, dtype=jnp.float32) -> Scenario:
    """The runtime arrays of an eval config: its commands or schedule, pushes and push
    grid, noise and latency, seed; robots start standing."""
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


def obstacles(ev: EvalConfig) -> list[tuple[float, float, float, float, float]]:
    """Boxes ``(x, y, sx, sy, height)`` of an eval config one 0.1 m deep, 1 m wide box
    across the path, its near edge ``obstacle_distance`` ahead of the start (none at 0)."""
    if ev.obstacle_height <= 0:
        return []
    return [(ev.obstacle_distance + 0.05, 0.0, 0.1, 1.0, ev.obstacle_height)]


