"""The controller's robustness settings (issue 34, :class:`vnqp.sim.ControllerConfig`)
against independent references: the friction pyramid's faces reach the QP; the footholds'
velocity feedback moves a swing foot's next foothold as Raibert's heuristic places it for
the measured velocity."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vnqp.gait import trot
from vnqp.ocp import OCPConfig
from vnqp.robot import solo12_constants
from vnqp.sim import ControllerConfig, controller_params
from vnqp.sim import controller as ctl

ROBOT = solo12_constants()


def _params(**kw):
    return controller_params(ControllerConfig(**kw), trot(), OCPConfig(), ROBOT)


def test_friction_faces_reach_the_qp():
    """``friction_faces`` is the QP's pyramid (its geometry and solves:
    tests/test_qp_cone.py); an odd count is refused naming the setting."""
    assert _params().qp.faces == 8  # the default (docs/robustness.md)
    assert _params(friction_faces=4).qp.faces == 4  # the paper's
    with pytest.raises(ValueError, match="friction_faces"):
        _params(friction_faces=7)


def test_plan_feedback_moves_the_swing_footholds_with_the_measured_velocity():
    """One control step from a state whose measured velocity is 0.5 m/s off the plan's:
    with ``plan_feedback`` r the planned velocity moves by min(1, r dt) of the difference
    and a swing foot's next foothold with it as Raibert's heuristic places it (DESIGN §2,
    a closed form of the plan's relaxation, 2 %); the stance feet stay where they stand."""
    from vnqp.gait.pattern import K_RAIBERT, V_ALPHA
    from vnqp.sim import ValueSource

    src = ValueSource(lambda x, phi, ctx: (jnp.zeros(6), jnp.eye(6), ctx.aux),
                      lambda aux, dtype: jnp.zeros(()))
    x = jnp.zeros(12).at[2].set(0.21)
    est = ctl.Estimate(x, jnp.asarray(ROBOT.nominal_feet).at[:, 2].set(ROBOT.foot_radius),
                       jnp.zeros((4, 3)), jnp.zeros((4, 3)))
    pushed = est._replace(x=x.at[6].set(0.5))

    def one(p):
        cs = ctl.init(p, src, est, jnp.zeros(2), jax.random.PRNGKey(0))
        return ctl.step(p, src, cs, pushed, jnp.zeros(2), jnp.zeros((), jnp.int32))[1]

    off, on = (one(_params(command_accel=0.0, plan_feedback=r)) for r in (0.0, 100.0))
    a = min(1.0, 100.0 * 0.002)
    np.testing.assert_allclose(on.vel_plan - off.vel_plan, [0.5 * a, 0, 0], atol=1e-7)
    gait = trot()
    swing = ~np.asarray(on.contact)
    assert swing.any() and not swing.all()
    # The pattern generator carries the planned velocity to the touchdown (t_swing away),
    # relaxing it towards the command (0) by (1 − v_α) a knot: the CoM there moves by the
    # sum of the relaxed velocity, and the heuristic adds (t_stance / 2 − k) v_touchdown.
    n = round((1 - gait.stance_fraction) * gait.cycle / 0.004)
    decay = (1 - V_ALPHA) ** np.arange(n + 1)
    dv = 0.5 * a
    shift = dv * (0.004 * decay[:n].sum()
                  + (0.5 * gait.stance_fraction * gait.cycle - K_RAIBERT) * decay[n])
    d = np.asarray(on.plan_feet - off.plan_feet)
    np.testing.assert_allclose(d[swing, 0], shift, rtol=0.02)  # knot rounding
    np.testing.assert_allclose(d[~swing], 0.0, atol=1e-7)
