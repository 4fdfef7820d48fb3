"""DAgger labels (``experiments/dagger_labels.py``): the logged source inputs of a closed
loop re-pose the problem that the receding-horizon BoxDDP source solves there — same φ as
the controller computed, same (g, V^vv) as ``ddp_source`` solved to convergence."""

import importlib.util
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vnqp.data import DataConfig
from vnqp.gait import GaitConfig
from vnqp.ocp import OCPConfig, gravity_compensation
from vnqp.robot import solo12_constants
from vnqp.sim import (
    CentroidalPlant,
    ControllerConfig,
    RolloutConfig,
    SourceInput,
    controller_params,
    ddp_source,
    make_scenario,
    rollout,
    tracking_source,
)

ROBOT = solo12_constants()
_PATH = pathlib.Path(__file__).resolve().parents[1] / "experiments" / "dagger_labels.py"
_spec = importlib.util.spec_from_file_location("dagger_labels", _PATH)
dagger = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(dagger)


@pytest.fixture(scope="module")
def log():
    """0.3 s of trot on the centroidal model (tracking source), 2 robots, every 10th step."""
    plant = CentroidalPlant(ROBOT)
    gait = GaitConfig()
    params = controller_params(ControllerConfig(), gait.gait(), OCPConfig(), ROBOT)
    sc = make_scenario(plant, 2, jnp.asarray([[0.3, 0.0], [0.0, 0.2]]))
    cfg = RolloutConfig(steps=150, log_every=10, log=("source_inputs",))
    res = jax.jit(lambda s: rollout(plant, params, tracking_source(ROBOT), s, cfg))(sc)
    return jax.tree.map(np.asarray, res.log)


@pytest.mark.slow  # ~19 s; DAgger labelling is experiment code (experiments/dagger.py)
def test_visited_states_labelled_like_the_boxddp_source(log):
    gait, ocp = GaitConfig(), OCPConfig()
    states = dagger.visited_states(log)
    assert np.bincount(states["traj_id"]).tolist() == [15, 15]  # no robot fell
    pick = np.flatnonzero(states["traj_id"] == 1)[[2, 9, 14]]
    sub = {k: v[pick] for k, v in states.items()}
    data = DataConfig(short_cycles=0.5, tolerance=1e-10)
    ds = dagger.label_states(sub, gait, ocp, data, log=lambda *_: None)
    assert len(ds) == 3 and ds.manifest["counts"]["failed"] == 0
    np.testing.assert_allclose(ds.features, sub["phi"], rtol=1e-5, atol=1e-5)
    src_ocp = OCPConfig(horizon_cycles=data.short_cycles, tolerance=1e-10, hessian=data.hessian)
    Ts = src_ocp.horizon(gait)
    with jax.enable_x64(True):
        src = ddp_source(gait.gait(), src_ocp, jnp.asarray(ROBOT.nominal_feet),
                         max_iterations=200)
        for i in range(3):
            x = jnp.asarray(sub["x"][i], jnp.float64)
            contact = jnp.asarray(sub["contact"][i])
            us0 = jnp.broadcast_to(gravity_compensation(contact, ROBOT.mass), (Ts, 12))
            ctx = SourceInput(jnp.asarray(sub["clock"][i], jnp.float64),
                              jnp.asarray(sub["vel_plan"][i], jnp.float64),
                              jnp.asarray(sub["plan_feet"][i], jnp.float64), contact,
                              jnp.asarray(sub["v_cmd"][i], jnp.float64),
                              jnp.zeros((), jnp.int32), us0)
            g, Vvv, _ = src.evaluate(x, jnp.asarray(sub["phi"][i]), ctx)
            np.testing.assert_allclose(ds.g[i], g, rtol=1e-6, atol=1e-6 * np.abs(g).max())
            np.testing.assert_allclose(ds.Vvv[i], Vvv, rtol=1e-6,
                                       atol=1e-6 * np.abs(Vvv).max())
    both = dagger.merge_datasets(ds, ds)
    assert len(both) == 6 and len(np.unique(both.traj_id)) == 2
    with pytest.raises(ValueError, match="source_inputs"):
        dagger.visited_states(log._replace(phi=None))
    # The label's command is the one the controller followed (ramped), not the scenario's.
    assert not np.allclose(log.v_follow[:, 0], log.v_cmd[:, 0])  # ramping from rest
    shifted = dagger.visited_states(log._replace(v_follow=log.v_follow + 0.1))["v_cmd"]
    np.testing.assert_allclose(shifted, states["v_cmd"] + 0.1, rtol=0, atol=1e-6)
