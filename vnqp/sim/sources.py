"""Value sources: where the controller's (g, V^vv) come from.

A :class:`ValueSource` has two functions::

    evaluate(x [12], phi [F], ctx: SourceInput) -> (g [6], Vvv [6, 6], aux)
    init(aux0, dtype) -> aux          # its state at t = 0 (aux0: the caller's, or None)

``ctx`` is what the controller knows besides the state: the gait clock, the planned
velocity, the footholds, contact flags, the command it follows, the control-step index and
the source's own state ``aux`` (BoxDDP: its warm start). Sources:

- :func:`valuenet_source`: the learned value, ``predict(params, φ)``;
- :func:`ddp_source`: receding-horizon BoxDDP from the current state, its knot-1 expansion
  (what the net learns);
- :func:`tracking_source`: a hand-made quadratic value (no net, no solve) for debugging,
  benchmarks and gradients;
- :func:`held`: any source evaluated every k control steps and held in between.
"""

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from vnqp.data.features import value_targets
from vnqp.gait import Gait, plan_footholds


class SourceInput(NamedTuple):
    """What a value source sees besides x and φ (one robot).

    t [] gait clock [s]; vel_plan [3] planned CoM velocity; feet [4, 3] stance contact
    points / next footholds; contact [4] bool; v_cmd [2] the command followed; step []
    int32 control-step index (unbatched under ``vmap`` in :func:`vnqp.sim.rollout.rollout`);
    aux: the source's own state.
    """

    t: jax.Array
    vel_plan: jax.Array
    feet: jax.Array
    contact: jax.Array
    v_cmd: jax.Array
    step: jax.Array
    aux: object


class ValueSource(NamedTuple):
    """``evaluate(x, phi, ctx) -> (g, Vvv, aux)`` and ``init(aux0, dtype) -> aux``."""

    evaluate: Callable
    init: Callable


def _pass_aux(aux0, dtype):
    return jnp.zeros((), dtype) if aux0 is None else aux0


def _v3(v_cmd, dtype):
    return jnp.zeros(3, dtype).at[:2].set(jnp.asarray(v_cmd, dtype)[:2])


def plan_from(gait: Gait, x, ctx, shoulders, horizon: int, dt: float):
    """The pattern generator's plan from state ``x`` and ``ctx`` (anything with ``t``,
    ``vel_plan``, ``v_cmd``, ``feet``): stance feet stay at ``ctx.feet``, swing feet get
    their next footholds (the dataset's function, :func:`vnqp.gait.plan_footholds`);
    ``dt``: the knot interval."""
    return plan_footholds(gait, ctx.t / gait.cycle, x[:3], ctx.vel_plan,
                          _v3(ctx.v_cmd, x.dtype), shoulders, horizon, dt,
                          stance_pos0=ctx.feet)


def valuenet_source(params) -> ValueSource:
    """(g, Vvv) predicted by a trained ValueNet from φ, in the dtype of the net's params
    (float32 as trained; cast the params to float64 for a float64 derivative check)."""
    from vnqp.valuenet import predict

    def evaluate(x, phi, ctx):
        g, Vvv = predict(params, phi)  # predict casts φ to the params' dtype
        return g.astype(x.dtype), Vvv.astype(x.dtype), ctx.aux

    return ValueSource(evaluate, _pass_aux)


def ddp_source(gait: Gait, ocp, shoulders, *, max_iterations: int = 50,
               shift: int = 1, robot=None) -> ValueSource:
    """Receding-horizon BoxDDP from the current state; its knot-1 (g, Vvv).

    ``ocp``: the OCP settings (:class:`vnqp.ocp.OCPConfig`: knot interval, weights, bounds,
    horizon, tolerance, Hessian), taken whole; ``max_iterations`` per solve is the source's
    own budget (a warm-started solve every control step), not ``ocp.max_iterations``.
    Warm-started from the previous step's controls shifted by ``shift`` knots (the control
    period over the knot interval). Its aux holds those controls [horizon, 12];
    ``init(us0)`` takes an initial warm start (zeros: cold).
    """
    from vnqp.ocp import problem_from_config, solve

    horizon = ocp.horizon(gait)

    def evaluate(x, phi, ctx):
        plan = plan_from(gait, x, ctx, shoulders, horizon, ocp.dt)
        problem = problem_from_config(plan, ctx.v_cmd, ocp, robot=robot, dtype=x.dtype)
        sol = solve(problem, x, ctx.aux, max_iterations=max_iterations,
                    tolerance=ocp.tolerance, hessian=ocp.hessian)
        g, Vvv = value_targets(sol.Vx[1], sol.Vxx[1], sol.xs[1])
        warm = jnp.concatenate([sol.us[shift:], jnp.repeat(sol.us[-1:], shift, axis=0)])
        return g, Vvv, warm

    def init(aux0, dtype):
        return jnp.zeros((horizon, 12), dtype) if aux0 is None else jnp.asarray(aux0, dtype)

    return ValueSource(evaluate, init)


def tracking_source(robot, *, com_height: float | None = None, kv: float = 5.0,
                    kp_z: float = 100.0, kd_z: float = 20.0, kp_att: float = 100.0,
                    kd_att: float = 20.0, scale: float = 1e5, angular_weight: float = 1.0,
                    dt: float | None = None) -> ValueSource:
    """A hand-made value for debugging and benchmarks: ``V(v') = ½ s (v' − v*)ᵀ W (v' − v*)``
    with ``W = blockdiag(m I₃, w_ang I)`` (the kinetic-energy metric for ``w_ang = 1``) and
    ``v* = v + dt a*``, the velocity after one knot of PD accelerations:
    ``a*_xy = k_v (v_cmd − ċ_xy)``, ``a*_z = k_pz (h − c_z) − k_dz ċ_z``,
    ``α̇* = −k_p,att rpy − k_d,att ω``. Returns ``g = −s W v*``, ``V^vv = s W``; the aux is
    passed through. ``robot``: :class:`vnqp.robot.RobotConstants` (mass, inertia, CoM
    height); ``dt``: None is the OCP's default knot interval.
    """
    from vnqp.ocp.config import OCPConfig

    dt = OCPConfig().dt if dt is None else dt
    h = robot.com_height if com_height is None else com_height
    W = scale * jnp.asarray(np.block([
        [robot.mass * np.eye(3), np.zeros((3, 3))],
        [np.zeros((3, 3)), angular_weight * np.asarray(robot.inertia)]]))

    def evaluate(x, phi, ctx):
        dtype = x.dtype
        v = x[6:12]
        a_lin = jnp.stack([kv * (ctx.v_cmd[0] - x[6]), kv * (ctx.v_cmd[1] - x[7]),
                           kp_z * (h - x[2]) - kd_z * x[8]])
        a_ang = -kp_att * x[3:6] - kd_att * x[9:12]
        v_star = v + dt * jnp.concatenate([a_lin, a_ang])
        Wd = W.astype(dtype)
        return -Wd @ v_star, Wd, ctx.aux

    return ValueSource(evaluate, _pass_aux)


class HeldAux(NamedTuple):
    """State of :func:`held`: the inner source's aux, the last g [6], Vvv [6, 6]."""

    inner: object
    g: jax.Array
    Vvv: jax.Array


def held(source: ValueSource, every: int) -> ValueSource:
    """``source`` evaluated on control steps ``k`` with ``k % every == 0`` and its last
    (g, Vvv) held otherwise (``every = 1``: ``source`` itself). The step index comes from
    ``ctx.step``; keep it the same for every robot (unbatched) so that under ``vmap`` the
    ``lax.cond`` stays a branch and held steps skip the source."""
    if every == 1:
        return source

    def evaluate(x, phi, ctx):
        a: HeldAux = ctx.aux

        def fresh():
            g, V, inner = source.evaluate(x, phi, ctx._replace(aux=a.inner))
            return g.astype(a.g.dtype), V.astype(a.Vvv.dtype), inner

        g, V, inner = jax.lax.cond(ctx.step % every == 0, fresh,
                                   lambda: (a.g, a.Vvv, a.inner))
        return g, V, HeldAux(inner, g, V)

    def init(aux0, dtype):
        return HeldAux(source.init(aux0, dtype), jnp.zeros(6, dtype), jnp.eye(6, dtype=dtype))

    return ValueSource(evaluate, init)
