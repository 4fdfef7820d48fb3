"""vnqp.sim.tuning (the one rollout, without metrics, checkpointed): reverse-mode
gradients of the closed-loop objective against central finite differences (float64), and
one Adam step lowering the objective.

Tolerances: relative 1e-5 with step h = 1e-5 in log space. On these short horizons the QP
active sets and (MJX) contacts do not change within ±h, so the two agree to ~1e-7 or better
(measured); a disagreement beyond 1e-5 means a wrong derivative, not FD noise.
"""

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vnqp.gait import get_gait
from vnqp.ocp import OCPConfig
from vnqp.robot import solo12_constants
from vnqp.sim import tuning as tn
from vnqp.sim.controller import ControllerConfig, controller_params
from vnqp.sim.plants import CentroidalPlant
from vnqp.sim.scenario import make_scenario

RTOL = 1e-5
STEP = 1e-5


@pytest.fixture(scope="module")
def x64():
    prev = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", True)
    yield
    jax.config.update("jax_enable_x64", prev)


def _base(robot):
    """The controller at 500 Hz without a command ramp, on the paper's 4-face pyramid (a
    smaller QP to differentiate through; float64 under x64)."""
    return controller_params(ControllerConfig(command_accel=0.0, friction_faces=4),
                             get_gait("trot"), OCPConfig(), robot)


@pytest.fixture(scope="module")
def centroidal(x64):
    """(f, θ): the centroidal loop with the tracking source (its velocity gain kv is the
    'gain'; the impedance gains exist only in MJX), two robots, 60 control steps. One ``f``
    for the module, so the check and the tuning share one compiled gradient."""
    robot = solo12_constants()
    steps = 60
    x0 = np.zeros((2, 12))
    x0[:, 2] = robot.com_height
    x0[:, 6:8] = [[0.05, -0.03], [-0.04, 0.02]]
    plant = CentroidalPlant(robot)
    sc = make_scenario(plant, 2, jnp.asarray([[0.3, 0.0], [-0.1, 0.2]]), start=jnp.asarray(x0))
    base = _base(robot)
    task = tn.Task(tn.tracking_source_of(robot), base, steps=steps, settle=10,
                   smooth_weight=0.1)
    f = jax.jit(partial(tn.objective, plant=plant, scenario=sc, task=task))
    return f, tn.log_theta(base, ["r_xy", "r_z", "kv"])


def test_centroidal_gradient_matches_finite_differences(centroidal):
    f, theta = centroidal
    rows = tn.gradient_check(f, theta, ["r_xy", "r_z", "kv"], step=STEP)
    for r in rows:
        assert abs(r.autodiff) > 1e-9, r  # a real dependence, not 0 == 0
        assert r.rel_err < RTOL, r


@pytest.mark.slow  # ~27 s; gradients through the closed loop: the test above
def test_valuenet_direction_gradient(x64):
    """Directional derivative along a random unit direction of the ValueNet's weights."""
    from vnqp.valuenet import ValueNetConfig, fit_normalizer, init_net
    from vnqp.valuenet.model import ValueNetParams

    robot = solo12_constants()
    cfg = ValueNetConfig(width=16, depth=2, activation="tanh")
    net = jax.tree.map(lambda a: a.astype(jnp.float64),
                       init_net(cfg, 32, jax.random.PRNGKey(0), jnp.float64))
    rng = np.random.default_rng(0)
    feat = fit_normalizer(rng.normal(size=(64, 32)))
    # Targets: a = Δv ~ 0.1 m/s, V^vv ~ 1e3 I, so that the net gives a sane, PD value.
    y = np.concatenate([0.1 * rng.normal(size=(64, 6)),
                        (1e3 * np.eye(6)).reshape(1, 36) + rng.normal(size=(64, 36))], -1)
    params = ValueNetParams(net, feat, fit_normalizer(y), cfg)
    params = jax.tree.map(lambda a: jnp.asarray(a, jnp.float64), params)
    plant = CentroidalPlant(robot)
    sc = make_scenario(plant, 1, jnp.asarray([[0.2, 0.0]]))
    task = tn.Task(tn.valuenet_source_of(params), _base(robot), steps=30)
    f = jax.jit(partial(tn.objective, plant=plant, scenario=sc, task=task))
    theta = tn.log_theta(task.base, ["r_z"], net=params.net)
    (row,) = tn.gradient_check(f, theta, ["net"], step=STEP)
    assert abs(row.autodiff) > 1e-9 and row.rel_err < RTOL, row


@pytest.mark.slow  # ~13 s; its gradient is checked by finite differences above
def test_tuning_step_reduces_objective(centroidal):
    f, theta = centroidal
    res = tn.tune(f, theta, steps=2, learning_rate=0.05)
    assert res.objective.shape == (3,)
    assert res.objective[-1] < res.objective[0]
    # the first value is f at the start, recomputed independently
    np.testing.assert_allclose(res.objective[0], float(f(theta)), rtol=1e-12)


@pytest.mark.slow  # compiling the reverse pass through MJX takes ~3 min on 2 CPU cores
def test_mjx_gradient_matches_finite_differences(x64):
    from vnqp.sim.mjx_plant import load_mjx_model

    robot = solo12_constants()
    plant = load_mjx_model()
    base = _base(robot)
    task = tn.Task(tn.tracking_source_of(robot), base, steps=25, smooth_weight=0.1)
    start = (jnp.asarray(robot.qpos_standing)[None], jnp.zeros((1, 18)).at[0, 0].set(0.05))
    sc = make_scenario(plant, 1, jnp.asarray([[0.3, 0.0]]), start=start)
    f = jax.jit(partial(tn.objective, plant=plant, scenario=sc, task=task))
    names = ["r_xy", "kp_swing", "kd_stance"]
    for r in tn.gradient_check(f, tn.log_theta(base, names), names, step=STEP):
        assert abs(r.autodiff) > 1e-9, r
        assert r.rel_err < RTOL, r
