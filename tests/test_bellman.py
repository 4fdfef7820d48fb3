"""The stages tied together: the one-step QP posed with BoxDDP's value expansion at knot 1
returns BoxDDP's first control (Bellman's principle; the step the paper builds on).

Independent pieces: the OCP solver (vnqp.ocp), the targets (vnqp.data.value_targets) and
the force QP (vnqp.qp) with its own dynamics matrices; float64.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vnqp.data import value_targets
from vnqp.gait import bound, trot
from vnqp.ocp import OCPConfig, make_problem, solve
from vnqp.qp import ForceQPParams, QPStatus, solve_force_qp
from vnqp.robot import solo12_constants

OCP = OCPConfig()


def _interior(u0, contact, mu=0.6, fz_max=30.0, margin=1e-2):
    """No inequality of the QP (pyramid, 0 ≤ Fz ≤ fz_max) active at the forces u0 [4, 3]."""
    f = u0[contact]
    return bool(np.all(f[:, 2] > margin) and np.all(f[:, 2] < fz_max - margin)
                and np.all(np.abs(f[:, :2]) < mu * f[:, 2:3] - margin))


@pytest.mark.parametrize("gait_name,v_cmd,knots", [
    ("trot", (0.3, 0.0), (20, 30, 40)), ("trot", (0.0, -0.4), (30, 40)),
    ("bound", (0.3, 0.0), (124, 150, 175))])
def test_qp_with_ddp_value_returns_ddp_first_control(gait_name, v_cmd, knots):
    robot = solo12_constants()
    gait = {"trot": trot(), "bound": bound()}[gait_name]
    with jax.enable_x64(True):
        # Start mid-stride, at a knot of a solved trajectory from standing where the
        # re-solved first control is inside the friction pyramid (the OCP's box bounds
        # allow more horizontal force than the QP's pyramid; the theorem needs no active
        # inequality).
        stand = jnp.zeros(12).at[2].set(0.21)
        ref = solve(make_problem(gait, stand, jnp.asarray(v_cmd), OCP, horizon=300), stand,
                    max_iterations=300)
        for t in knots:
            x0 = ref.xs[t]
            ocp = make_problem(gait, x0, jnp.asarray(v_cmd), OCP, horizon=150,
                               phase=t * OCP.dt / float(gait.cycle))
            sol = solve(ocp, x0, ref.us[t:t + 150], tolerance=1e-13, max_iterations=300,
                        hessian="full")
            assert bool(sol.converged)
            if _interior(np.asarray(sol.us[0]).reshape(4, 3), np.asarray(ocp.contact[0])):
                break
        else:
            pytest.fail(f"no knot of {knots} has its first control inside the pyramid")
        g, Vvv = value_targets(sol.Vx[1], sol.Vxx[1], sol.xs[1])
        assert float(jnp.linalg.eigvalsh(Vvv).min()) > 0  # no PSD projection at play
        params = ForceQPParams(mass=robot.mass, inertia=jnp.asarray(robot.inertia), dt=OCP.dt,
                               mu=0.6, fz_max=OCP.fz_max, r=ocp.r)
        res = solve_force_qp(g, Vvv, x0[6:12], x0[:3], ocp.foot_pos[0], ocp.contact[0], params)
        assert QPStatus.accurate(int(res.status))
        np.testing.assert_allclose(np.asarray(res.forces), np.asarray(sol.us[0]), atol=1e-6)
