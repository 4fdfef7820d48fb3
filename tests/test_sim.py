"""The one controller closed on the centroidal model (:class:`vnqp.sim.CentroidalPlant`)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vnqp.data import features
from vnqp.gait import get_gait, plan_footholds, trot
from vnqp.ocp import OCPConfig, problem_from_config, solve
from vnqp.qp import QPStatus
from vnqp.robot import solo12_constants
from vnqp.sim import (
    CentroidalPlant,
    ControllerConfig,
    RolloutConfig,
    SourceInput,
    ValueSource,
    controller_params,
    ddp_source,
    finalize,
    make_scenario,
    rollout,
)
from vnqp.sim import controller as ctl

ROBOT = solo12_constants()
PLANT = CentroidalPlant(ROBOT)


@pytest.mark.parametrize("gait_name", ["trot", "bound"])
def test_the_one_knot_plan_equals_the_first_knot_of_the_scans(gait_name):
    """The controller's plan (``horizon=1``: its next footholds in closed form) against the
    first knot of the same plan over two knots (the scans' recursion), at 256 random
    phases, CoM states, commands and stance feet: contacts and switch times equal, foot
    positions and the planned CoM within float32 rounding (1e-6 m, 1e-6 m/s)."""
    gait = get_gait(gait_name)
    shoulders = jnp.asarray(ROBOT.nominal_feet, jnp.float32)
    rng = np.random.default_rng(7)
    n = 256
    args = [jnp.asarray(a, jnp.float32) for a in (
        rng.uniform(0.0, 3.0, n), rng.normal(0, 0.1, (n, 3)) + [0, 0, 0.21],
        rng.normal(0, 0.3, (n, 3)), rng.uniform(-0.6, 0.6, (n, 2)),
        rng.normal(0, 0.2, (n, 4, 3)))]

    def plan(horizon):
        return jax.jit(jax.vmap(lambda ph, c, v, cmd, feet: plan_footholds(
            gait, ph, c, v, cmd, shoulders, horizon, 0.004, stance_pos0=feet)))(*args)

    one, two = plan(1), plan(2)
    np.testing.assert_array_equal(one.contact, two.contact[:, :1])
    np.testing.assert_array_equal(one.time_to_switch, two.time_to_switch[:, :1])
    np.testing.assert_allclose(one.foot_pos, two.foot_pos[:, :1], atol=1e-6)
    np.testing.assert_allclose(one.com_plan, two.com_plan[:, :2], atol=1e-6)
    np.testing.assert_allclose(one.vel_plan, two.vel_plan[:, :2], atol=1e-6)
    swing = ~np.asarray(one.contact[:, 0])
    assert swing.sum() > 100  # swing feet, placed by the closed form, are tested


def test_controller_features_match_the_dataset_plan():
    """At the start of a plan, the controller's φ is the dataset's φ for that state."""
    gait = trot()
    x0 = jnp.zeros(12).at[2].set(0.21).at[6].set(0.2).at[7].set(-0.1)
    v_cmd = jnp.array([0.4, 0.1])

    def probe(x, phi, ctx: SourceInput):
        return jnp.zeros(6), jnp.eye(6), ctx.aux

    src = ValueSource(probe, lambda aux, dtype: jnp.zeros(()))
    params = controller_params(ControllerConfig(command_accel=0.0, friction_faces=4), gait,
                               OCPConfig(), ROBOT)  # the 4-face QP: a shorter compile
    shoulders = jnp.asarray(ROBOT.nominal_feet)
    plan = plan_footholds(gait, 0.0, x0[:3], x0[6:9], jnp.array([0.4, 0.1, 0.0]), shoulders,
                          400, 0.004)
    # A robot whose stance feet stand where the dataset's plan puts them.
    feet = plan.foot_pos[0].at[:, 2].add(ROBOT.foot_radius)
    est = ctl.Estimate(x0, feet, jnp.zeros((4, 3)), jnp.zeros((4, 3)))
    _, out = jax.jit(lambda e: ctl.step(
        params, src, ctl.init(params, src, e, v_cmd, jax.random.PRNGKey(0)), e, v_cmd,
        jnp.zeros((), jnp.int32)))(est)
    ref = features(x0, plan.foot_pos[0], plan.contact[0], v_cmd, plan.time_to_switch[0])
    np.testing.assert_allclose(out.phi, ref, rtol=1e-6, atol=1e-7)  # what the source saw


@pytest.fixture(scope="module")
def exact_loop():
    """1 s of trot at 0.3 m/s, one knot (250 Hz) per control step, forces from the QP fed by
    receding-horizon BoxDDP (float64)."""
    with jax.enable_x64(True):
        gait, ocp, v = trot(), OCPConfig(), jnp.array([0.3, 0.0])
        T = ocp.horizon(gait)
        x0 = jnp.zeros(12).at[2].set(ocp.com_height)
        shoulders = jnp.asarray(ROBOT.nominal_feet)
        plan = plan_footholds(gait, 0.0, x0[:3], x0[6:9], v, shoulders, T, ocp.dt)
        us0 = solve(problem_from_config(plan, v, ocp), x0, max_iterations=200).us
        params = controller_params(ControllerConfig(control_hz=1 / ocp.dt, command_accel=0.0),
                                   gait, ocp, ROBOT)
        src = ddp_source(gait, ocp, shoulders, max_iterations=30)
        sc = make_scenario(PLANT, 1, v, dtype=jnp.float64)
        res = jax.jit(lambda s, u: rollout(PLANT, params, src, s, RolloutConfig(steps=250),
                                           u))(sc, us0[None])
        return jax.tree.map(np.asarray, res.log), finalize(res.acc)


@pytest.mark.slow  # ~42 s; the BoxDDP-fed loop also runs in the main-job test (no fall)
def test_closed_loop_with_exact_value_tracks_the_command(exact_loop):
    log, m = exact_loop
    assert not m["fell"][0]
    assert m["velocity_rmse"][0] < 0.05
    assert abs(m["height_min"][0] - 0.21) < 0.01 and abs(m["height_max"][0] - 0.21) < 0.01
    assert all(QPStatus.accurate(int(s)) for s in log.qp_status.ravel())
    # Swing feet get exactly zero force; stance forces inside the pyramid and fz bounds.
    f = log.forces[0]
    c = log.contact[0]
    assert np.all(f[~c] == 0.0)
    fs = f[c]
    assert np.all(fs[:, 2] >= -1e-9) and np.all(fs[:, 2] <= 30 + 1e-9)
    assert np.all(np.abs(fs[:, :2]) <= 0.6 * fs[:, 2:3] + 1e-6)


@pytest.mark.parametrize("gait_name", ["trot", pytest.param("bound", marks=pytest.mark.slow)])
def test_committed_valuenet_tracks_on_the_centroidal_model(gait_name):
    """The committed paper-scale ValueNets (trained and saved on a GPU, restored here on the
    CPU) close the loop: 3 s at 500 Hz per command, velocity RMSE after 0.5 s below
    0.05 m/s and no fall (measured on the H200: trot 0.016-0.065 m/s over 10 s, bound
    0.017-0.021 over 4 s; docs/results.md). Bound's net was trained with bound's own OCP
    weights, the ones its preset composes."""
    from vnqp.apps.cli import compose_config
    from vnqp.sim import valuenet_source
    from vnqp.valuenet import load_checkpoint
    from vnqp.valuenet.committed import committed_checkpoint

    ck = load_checkpoint(committed_checkpoint(gait_name))
    assert ck.problem["gait_name"] == gait_name and ck.config.model.targets == "velocity"
    if gait_name == "bound":
        assert list(ck.problem["q"]) == compose_config(["gait=bound"]).ocp.q
    gait = get_gait(gait_name, cycle=ck.problem["cycle"])
    params = controller_params(ControllerConfig(command_accel=0.0), gait, OCPConfig(), ROBOT)
    sc = make_scenario(PLANT, 3, jnp.array([[0.3, 0.0], [-0.6, 0.0], [0.0, 0.3]]))
    # The weights an argument, not constants compiled into the program.
    res = jax.jit(lambda s, net: rollout(PLANT, params, valuenet_source(net), s,
                                         RolloutConfig(steps=1500, log_every=100, log=())))(
        sc, ck.params)
    m = finalize(res.acc)
    assert not m["fell"].any(), m
    assert (m["velocity_rmse"] < 0.05).all(), m["velocity_rmse"]


def test_a_rollout_traces_the_controller_step_once(monkeypatch):
    """The rollout's step is jitted, so that ``eval_shape`` (for the log's record) and the
    scan body share one trace of the controller (a trace costs seconds on a CPU)."""
    calls = []
    inner = ctl.step

    def counting(*a, **kw):
        calls.append(1)
        return inner(*a, **kw)

    monkeypatch.setattr(ctl, "step", counting)
    gait = trot()
    params = controller_params(ControllerConfig(), gait, OCPConfig(), ROBOT)
    src = ValueSource(lambda x, phi, ctx: (jnp.zeros(6), jnp.eye(6), ctx.aux),
                      lambda aux, dtype: jnp.zeros(()))
    sc = make_scenario(PLANT, 2, jnp.array([0.2, 0.0]))
    jax.jit(lambda s: rollout(PLANT, params, src, s, RolloutConfig(steps=10, log_every=5))
            ).trace(sc)
    assert len(calls) == 1
