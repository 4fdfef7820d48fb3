"""Differentiable closed loop: gradients of a tracking objective with respect to controller
parameters, through the plant and the force QP, and a few steps of gradient-based tuning.

Parameters θ are a dict of *log* values (``jnp.log`` of the physical value, so that Adam
steps are relative and every value stays positive), any subset of::

    r_xy, r_z                       QP force weight on tangential / normal components
    kp_swing, kd_swing,             impedance gains of the whole-body controller
    kp_stance, kd_stance            (whole-body plants; the centroidal model takes forces)
    kv                              velocity gain of :func:`tracking_source_of` (no net)

and optionally ``"net"``: the ValueNet's :class:`~vnqp.valuenet.ValueNetParams` themselves
(not logged). Keys not in θ keep the values of the base
:class:`~vnqp.sim.controller.ControllerParams`.

Objective of one robot over ``steps`` control steps, command ``v*`` [2] (the scenario's
first command)::

    J = mean_{k ≥ settle} |ċ_xy,k − v*|²  +  w_F · mean_k |F_k − F_{k−1}|² / (m g)²

``ċ_xy`` the CoM velocity at the start of step k, ``F_k`` [12] the QP forces; the mean of J
over the scenario's robots. :func:`objective` runs the one closed loop
(:func:`vnqp.sim.rollout.rollout`) on any plant, without metrics and with ``jax.checkpoint``
on each control step (``Task.checkpoint``), so reverse mode stores one plant state per step.

Derivatives: reverse mode through the rollout; the QP contributes its implicit derivative on
the final active set (exact where the active set does not change), MJX its soft-contact
dynamics. The gait clock is time-driven, so no contact *schedule* moves with θ; in MJX the
measured contact (penetration) does.
"""

import dataclasses
import functools
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from vnqp.robot.constants import GRAVITY
from vnqp.sim.controller import GAIN_FIELDS
from vnqp.sim.rollout import RolloutConfig, rollout
from vnqp.sim.sources import tracking_source, valuenet_source

GAINS = tuple(g for g in GAIN_FIELDS if g.startswith("k"))  # the impedance gains


@dataclasses.dataclass(frozen=True)
class Task:
    """Static settings of the objective.

    source_of: θ → value source (:func:`valuenet_source_of`, :func:`tracking_source_of`);
    base: :class:`vnqp.sim.controller.ControllerParams` giving the values of parameters not
    in θ; steps: control steps; settle: control steps before the tracking error counts;
    smooth_weight: w_F; checkpoint: ``jax.checkpoint`` each control step.
    """

    source_of: Callable
    base: object
    steps: int
    settle: int = 0
    smooth_weight: float = 0.0
    checkpoint: bool = True


def valuenet_source_of(params) -> Callable:
    """θ → ValueNet source of ``params`` (:class:`vnqp.valuenet.ValueNetParams`) with its
    Flax variables replaced by ``θ["net"]`` if present (the normalisers stay fixed)."""
    def of(theta):
        return valuenet_source(params.replace(net=theta["net"]) if "net" in theta else params)

    return of


def tracking_source_of(robot, **kwargs) -> Callable:
    """θ → :func:`vnqp.sim.sources.tracking_source` with ``kv = exp(θ["kv"])`` if present."""
    def of(theta):
        kw = dict(kwargs)
        if "kv" in theta:
            kw["kv"] = jnp.exp(theta["kv"])
        return tracking_source(robot, **kw)

    return of


def log_theta(base, names, *, net=None) -> dict:
    """θ (log values) of ``base`` for the parameters ``names`` (plus ``net`` if given).

    ``r_xy``/``r_z`` read ``base.qp.r`` (scalar or [12]); gains read ``base.<name>``;
    ``kv`` starts at the tracking source's default 5.
    """
    r = np.broadcast_to(np.asarray(base.qp.r, np.float64), (12,)).reshape(4, 3)
    out = {}
    for n in names:
        if n == "r_xy":
            out[n] = float(np.log(r[:, :2].mean()))
        elif n == "r_z":
            out[n] = float(np.log(r[:, 2].mean()))
        elif n == "kv":
            out[n] = float(np.log(5.0))
        else:
            out[n] = float(np.log(getattr(base, n)))
    out = {k: jnp.asarray(v) for k, v in out.items()}
    if net is not None:
        out["net"] = net
    return out


def with_theta(theta: dict, base):
    """``base`` with the parameters in θ set (exp of the log values)."""
    qp = base.qp
    if "r_xy" in theta or "r_z" in theta:
        r = jnp.broadcast_to(jnp.asarray(qp.r), (12,)).reshape(4, 3)
        if "r_xy" in theta:
            r = r.at[:, :2].set(jnp.exp(theta["r_xy"]))
        if "r_z" in theta:
            r = r.at[:, 2].set(jnp.exp(theta["r_z"]))
        qp = qp.replace(r=r.reshape(12))
    gains = {k: jnp.exp(theta[k]) for k in GAINS if k in theta}
    return base.replace(qp=qp, **gains)


def loss_of(vel, forces, v_cmd, task: Task, mass) -> jax.Array:
    """J of one robot: vel [T, 2], forces [T, 12], v_cmd [2] (module docstring)."""
    err = jnp.sum((vel[task.settle:] - v_cmd) ** 2, axis=-1)
    J = jnp.mean(err)
    if task.smooth_weight:
        dF = jnp.diff(forces, axis=0) / (mass * GRAVITY)
        J = J + task.smooth_weight * jnp.mean(jnp.sum(dF**2, axis=-1))
    return J


def objective(theta: dict, plant, scenario, task: Task) -> jax.Array:
    """Mean J over the robots of ``scenario`` on ``plant`` under θ."""
    params = with_theta(theta, task.base)
    config = RolloutConfig(steps=task.steps, log=(), metrics=False, checkpoint=task.checkpoint)
    log = rollout(plant, params, task.source_of(theta), scenario, config).log
    n, T = log.x.shape[:2]
    losses = jax.vmap(lambda v, f, c: loss_of(v, f, c, task, plant.mass))(
        log.x[..., 6:8], log.forces.reshape(n, T, 12), scenario.cmd[:, 0])
    return jnp.mean(losses)


# --- checks and tuning ----------------------------------------------------------------------

class GradCheck(NamedTuple):
    """One row of a finite-difference check: the parameter (or direction) name, the
    reverse-mode directional derivative, the central difference, their relative difference
    |ad − fd| / max(|fd|, floor), the step."""

    name: str
    autodiff: float
    finite_diff: float
    rel_err: float
    step: float


def _direction(theta, name, key):
    """Unit-norm tangent of θ: a basis vector for a scalar key, a random unit direction
    over every leaf for a pytree key (``net``); zeros elsewhere."""
    zeros = jax.tree.map(jnp.zeros_like, theta)
    sub = theta[name]
    if isinstance(sub, jax.Array) and sub.ndim == 0:
        zeros[name] = jnp.ones_like(sub)
        return zeros
    leaves, tree = jax.tree.flatten(sub)
    keys = jax.random.split(key, len(leaves))
    rnd = [jax.random.normal(k, leaf.shape, leaf.dtype) for k, leaf in zip(keys, leaves,
                                                                          strict=True)]
    norm = jnp.sqrt(sum(jnp.sum(r * r) for r in rnd))
    zeros[name] = jax.tree.unflatten(tree, [r / norm for r in rnd])
    return zeros


@functools.cache
def value_and_grad(f: Callable) -> Callable:
    """``jax.jit(jax.value_and_grad(f))``, one per ``f`` (a check and a tuning run share it)."""
    return jax.jit(jax.value_and_grad(f))


def gradient_check(f: Callable, theta: dict, names, *, step: float = 1e-5, floor: float = 1e-12,
                   seed: int = 0) -> list[GradCheck]:
    """``jax.grad(f)`` against central differences ``(f(θ + h e) − f(θ − h e)) / 2h`` along
    each name's direction (:func:`_direction`). ``f`` should be jitted; use float64."""
    grad = value_and_grad(f)(theta)[1]
    rows = []
    for i, name in enumerate(names):
        e = _direction(theta, name, jax.random.PRNGKey(seed + i))
        ad = float(sum(jnp.sum(a * b) for a, b in zip(jax.tree.leaves(grad),
                                                        jax.tree.leaves(e), strict=True)))
        plus = jax.tree.map(lambda t, d: t + step * d, theta, e)
        minus = jax.tree.map(lambda t, d: t - step * d, theta, e)
        fd = float((f(plus) - f(minus)) / (2 * step))
        rows.append(GradCheck(name, ad, fd, abs(ad - fd) / max(abs(fd), floor), step))
    return rows


class TuningResult(NamedTuple):
    """theta: the final θ; objective [steps + 1]: J before each step and after the last;
    grad_norm [steps]: |∇J| (over the log parameters; ``net`` included)."""

    theta: dict
    objective: np.ndarray
    grad_norm: np.ndarray


def tune(f: Callable, theta: dict, *, steps: int = 20, learning_rate: float = 0.05,
         net_learning_rate: float = 1e-4, max_grad_norm: float | None = None) -> TuningResult:
    """Adam on θ for ``steps`` steps: ``learning_rate`` on the log parameters (a relative
    step), ``net_learning_rate`` on the net's parameters if ``"net"`` is in θ; gradients
    clipped to global norm ``max_grad_norm`` if given (contact gradients can spike).
    ``f(θ) -> J``."""
    def labels(t):
        return {k: jax.tree.map(lambda _: "net", v) if k == "net" else "log"
                for k, v in t.items()}

    opt = optax.multi_transform({"log": optax.adam(learning_rate),
                                 "net": optax.adam(net_learning_rate)}, labels)
    if max_grad_norm is not None:
        opt = optax.chain(optax.clip_by_global_norm(max_grad_norm), opt)
    vg = value_and_grad(f)

    @jax.jit
    def update(theta, state, g):
        upd, state = opt.update(g, state, theta)
        return optax.apply_updates(theta, upd), state

    state = opt.init(theta)
    values, norms = [], []
    for _ in range(steps):
        J, g = vg(theta)
        values.append(float(J))
        norms.append(float(jnp.sqrt(sum(jnp.sum(x * x) for x in jax.tree.leaves(g)))))
        theta, state = update(theta, state, g)
    values.append(float(vg(theta)[0]))  # the compiled function, not a second compile
    return TuningResult(theta, np.asarray(values), np.asarray(norms))


def physical(theta: dict) -> dict:
    """The physical values exp(θ) of the scalar log parameters (``net`` left out)."""
    return {k: float(jnp.exp(v)) for k, v in theta.items() if k != "net"}
