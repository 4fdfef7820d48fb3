"""The one-step QP controller closed on the centroidal model."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vnqp.data import features
from vnqp.gait import plan_footholds, trot
from vnqp.ocp import make_problem, solve
from vnqp.qp import ForceQPParams, QPStatus
from vnqp.robot import solo12_constants
from vnqp.sim import controller_step, ddp_source, init_controller, rollout, tracking_metrics

ROBOT = solo12_constants()
SHOULDERS = jnp.asarray(ROBOT.nominal_feet)


def test_controller_features_match_the_dataset_plan():
    """At the start of a plan, the controller's φ is the dataset's φ for that state."""
    gait = trot()
    x0 = jnp.zeros(12).at[2].set(0.21).at[6].set(0.2).at[7].set(-0.1)
    v_cmd = jnp.array([0.4, 0.1])
    seen = {}

    def probe(x, phi, cs):
        seen["phi"] = phi
        return jnp.zeros(6), jnp.eye(6), cs.aux

    cs = init_controller(gait, x0, v_cmd, SHOULDERS)
    qp = ForceQPParams(mass=ROBOT.mass, inertia=jnp.asarray(ROBOT.inertia))
    controller_step(gait, SHOULDERS, x0, cs, probe, qp, 0.002, 101)
    plan = plan_footholds(gait, 0.0, x0[:3], x0[6:9], jnp.array([0.4, 0.1, 0.0]), SHOULDERS,
                          400, 0.004)
    ref = features(x0, plan.foot_pos[0], plan.contact[0], v_cmd, plan.time_to_switch[0])
    np.testing.assert_allclose(seen["phi"], ref, rtol=1e-6, atol=1e-7)


@pytest.fixture(scope="module")
def exact_loop():
    """1 s of trot at 0.3 m/s, 250 Hz, forces from the QP fed by receding-horizon BoxDDP."""
    with jax.enable_x64(True):
        gait, T, v = trot(), 250, jnp.array([0.3, 0.0])
        x0 = jnp.zeros(12).at[2].set(0.21)
        us0 = solve(make_problem(gait, x0, v, T), x0, max_iterations=200).us
        src = ddp_source(gait, SHOULDERS, T, max_iterations=30)
        qp = ForceQPParams(mass=ROBOT.mass, inertia=jnp.asarray(ROBOT.inertia), dt=0.004,
                           r=1e-3)
        log = jax.jit(lambda x, u: rollout(gait, x, v, src, qp, shoulders=SHOULDERS,
                                           mass=ROBOT.mass, inertia=ROBOT.inertia, steps=250,
                                           control_dt=0.004, aux0=u))(x0, us0)
        m = jax.tree.map(float, tracking_metrics(log, v, 0.004, settle=0.5))
        return jax.tree.map(np.asarray, log), m


def test_closed_loop_with_exact_value_tracks_the_command(exact_loop):
    log, m = exact_loop
    assert not bool(m["fell"])
    assert float(m["velocity_rmse"]) < 0.05
    assert abs(float(m["height_min"]) - 0.21) < 0.01 and abs(float(m["height_max"]) - 0.21) < 0.01
    assert all(QPStatus.accurate(int(s)) for s in log.qp_status)
    # Swing feet get exactly zero force; stance forces inside the pyramid and fz bounds.
    f = log.forces.reshape(-1, 4, 3)
    assert np.all(f[~log.contact] == 0.0)
    fs = f[log.contact]
    assert np.all(fs[:, 2] >= -1e-9) and np.all(fs[:, 2] <= 30 + 1e-9)
    assert np.all(np.abs(fs[:, :2]) <= 0.6 * fs[:, 2:3] + 1e-6)


@pytest.mark.parametrize("gait_name", ["trot", "bound"])
def test_committed_valuenet_tracks_on_the_centroidal_model(gait_name):
    """The committed paper-scale ValueNets (trained and saved on a GPU, restored here on the
    CPU) close the loop: 3 s at 500 Hz per command, velocity RMSE after 0.5 s below
    0.05 m/s and no fall (measured on the H200: trot 0.016-0.065 m/s over 10 s, bound
    0.017-0.021 over 4 s; README). Bound's net was trained with bound's own OCP weights,
    the ones its preset composes."""
    import os

    from vnqp.apps.cli import compose_config
    from vnqp.apps.config import COMMITTED_VALUENETS
    from vnqp.gait import get_gait
    from vnqp.sim import valuenet_source
    from vnqp.valuenet import load_checkpoint

    ck = load_checkpoint(os.path.join(COMMITTED_VALUENETS, gait_name))
    assert ck.problem["gait_name"] == gait_name and ck.config.model.targets == "velocity"
    if gait_name == "bound":
        assert list(ck.problem["q"]) == compose_config(["gait=bound"]).ocp.q
    gait = get_gait(gait_name, cycle=ck.problem["cycle"])
    qp = ForceQPParams(mass=ROBOT.mass, inertia=jnp.asarray(ROBOT.inertia), dt=0.004, r=1e-3)
    x0 = jnp.zeros(12).at[2].set(0.21)

    def one(v):
        log = rollout(gait, x0, v, valuenet_source(ck.params), qp, shoulders=SHOULDERS,
                      mass=ROBOT.mass, inertia=ROBOT.inertia, steps=1500, control_dt=0.002)
        return tracking_metrics(log, v, 0.002, settle=0.5)

    cmds = jnp.array([[0.3, 0.0], [-0.6, 0.0], [0.0, 0.3]])
    m = jax.tree.map(np.asarray, jax.jit(jax.vmap(one))(cmds))
    assert not m["fell"].any(), m
    assert (m["velocity_rmse"] < 0.05).all(), m["velocity_rmse"]
