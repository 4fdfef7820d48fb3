"""Every field of the OCP config reaches the problems built downstream: the BoxDDP value
source and the main job's reference loop (both through :func:`vnqp.apps.evaluate.
value_source`). Change a field: the problem (or the solve's settings) changes with it."""

import dataclasses
import types

import jax.numpy as jnp
import pytest

import vnqp.ocp
from vnqp.apps import evaluate, pipeline
from vnqp.apps.config import Config
from vnqp.ocp import OCPConfig
from vnqp.robot import robot_constants
from vnqp.sim.controller import controller_params
from vnqp.sim.sources import SourceInput

CHANGED = {"dt": 0.005, "horizon_cycles": 1.5, "q": [0.0, 0.0, 2e4] + [1e2] * 9,
           "q_final_factor": 5.0, "r": 2e-3, "fz_max": 25.0, "f_xy_max": 15.0,
           "com_height": 0.22, "max_iterations": 7, "tolerance": 1e-6, "hessian": "full",
           "robot": "go2"}


def test_the_changed_values_cover_every_field():
    assert set(CHANGED) == {f.name for f in dataclasses.fields(OCPConfig)}


def _capture(monkeypatch, cfg: Config):
    """The problems and solve settings of the reference source's warm start and of its first
    receding-horizon solve at the standing state."""
    seen = []

    def solve(problem, x0, us_init=None, **kw):  # records; a solution of the right shapes
        seen.append((problem, kw))
        T = problem.foot_pos.shape[0]
        return types.SimpleNamespace(us=jnp.zeros((T, 12)), xs=jnp.zeros((T + 1, 12)),
                                     Vx=jnp.zeros((T + 1, 12)),
                                     Vxx=jnp.broadcast_to(jnp.eye(12), (T + 1, 12, 12)))

    monkeypatch.setattr(vnqp.ocp, "solve", solve)
    cfg = dataclasses.replace(cfg, eval=dataclasses.replace(cfg.eval, source="boxddp"))
    robot = robot_constants(cfg.ocp.robot)
    ctrl = controller_params(evaluate.controller_config(cfg), cfg.gait_model(), cfg.ocp, robot)
    source, warm = evaluate.make_source(cfg, None, ctrl)
    v = jnp.array([0.3, 0.0])
    us0 = warm(v)
    x = jnp.zeros(12).at[2].set(cfg.ocp.com_height)
    feet = jnp.asarray(robot.nominal_feet).at[:, 2].set(0.0)
    ctx = SourceInput(jnp.zeros(()), jnp.zeros(3), feet, jnp.ones(4, bool), v,
                      jnp.zeros((), jnp.int32), source.init(us0, jnp.float32))
    source.evaluate(x, jnp.zeros(32), ctx)
    return seen


def test_every_ocp_field_reaches_the_boxddp_source_and_its_warm_start(monkeypatch):
    """With every OCPConfig field changed at once, the problems of the warm start and of the
    receding-horizon solve hold each problem setting (checked by value, the same check as
    the dataset's), have ``ocp.horizon(gait)`` knots, and the solves get the solve
    settings (``max_iterations`` of the warm start; the source's own per-step budget is
    ``eval.ddp_iterations``)."""
    from test_data import problem_carries

    ocp = OCPConfig(**CHANGED)
    cfg = Config(ocp=ocp)
    (warm, kw_warm), (step, kw_step) = _capture(monkeypatch, cfg)
    for problem in (warm, step):
        carried = problem_carries(problem, ocp)
        assert all(carried.values()), carried
        assert problem.foot_pos.shape[0] == ocp.horizon(cfg.gait_model())
    assert kw_warm["max_iterations"] == ocp.max_iterations
    assert kw_step["max_iterations"] == cfg.eval.ddp_iterations
    for kw in (kw_warm, kw_step):
        assert kw["tolerance"] == ocp.tolerance and kw["hessian"] == ocp.hessian
    # And the defaults do not already hold the changed values (the check can fail).
    (warm0, kw0), _ = _capture(monkeypatch, Config())
    assert not any(problem_carries(warm0, ocp).values())
    assert (kw0["tolerance"], kw0["hessian"]) != (ocp.tolerance, ocp.hessian)


def test_the_main_jobs_reference_loop_passes_the_config_whole(monkeypatch):
    """``pipeline.closed_loop_eval`` builds its BoxDDP reference source
    (:func:`vnqp.apps.evaluate.value_source`) from the run's OCP settings unchanged, with
    one knot a control step, and no app config reaches the numeric call."""
    calls = []

    class Stop(Exception):
        pass

    def fake(kind, params, ctrl, ocp, **kw):
        calls.append((kind, ctrl, ocp, kw))
        raise Stop

    monkeypatch.setattr(evaluate, "value_source", fake)
    ocp = dataclasses.replace(OCPConfig(), **{k: v for k, v in CHANGED.items()})
    with pytest.raises(Stop):
        pipeline.closed_loop_eval(Config(ocp=ocp, eval_seconds=0.0, eval_exact_seconds=0.2),
                                  None)
    ((kind, ctrl, got, kw),) = calls
    assert kind == "boxddp" and got == ocp and kw == {"ddp_iterations": 30}
    assert ctrl.control_dt == pytest.approx(ocp.dt)  # a knot a step
    assert ctrl.knot_dt == pytest.approx(ocp.dt)


CONTROLLER_CHANGED = {"control_hz": 250.0, "value_divisor": 4, "command_accel": 0.5,
                      "constrained": False, "qp_solver": "ipm", "mu": 0.8, "psd_floor": 1e-4,
                      "kp_swing": 300.0, "kd_swing": 5.0, "kp_stance": 40.0, "kd_stance": 4.0,
                      "apex_height": 0.04, "bias_compensation": False, "rolling_anchor": False,
                      "latency_buffer": 3, "friction_faces": 4, "plan_feedback": 20.0}


def test_every_controller_field_on_the_command_line_reaches_the_controller(monkeypatch):
    """``eval.controller.<field>=...`` for every ControllerConfig field at once, composed by
    Hydra as the apps do: the controller the evaluation builds holds each value (the QP's
    solver and bounds, gains, switches, rates, delay line) and the value source is held for
    ``value_divisor`` steps."""
    from hydra import compose, initialize_config_dir

    from vnqp.apps.cli import CONF_DIR, to_config
    from vnqp.sim.controller import ControllerConfig

    assert set(CONTROLLER_CHANGED) == {f.name for f in dataclasses.fields(ControllerConfig)}
    overrides = [f"eval.controller.{k}={v}" for k, v in CONTROLLER_CHANGED.items()]
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = to_config(compose(config_name="config", overrides=overrides))
    want = ControllerConfig(**CONTROLLER_CHANGED)
    assert evaluate.controller_config(cfg) == want
    assert ControllerConfig() != want and all(  # the defaults differ in every field
        getattr(ControllerConfig(), k) != v for k, v in CONTROLLER_CHANGED.items())
    p = controller_params(evaluate.controller_config(cfg), cfg.gait_model(), cfg.ocp,
                          robot_constants(cfg.ocp.robot))
    assert (p.qp.solver, p.qp.constrained) == ("ipm", False)
    assert float(p.qp.mu) == pytest.approx(0.8) and float(p.qp.psd_floor) == pytest.approx(1e-4)
    for k in ("kp_swing", "kd_swing", "kp_stance", "kd_stance", "apex_height"):
        assert float(getattr(p, k)) == pytest.approx(CONTROLLER_CHANGED[k]), k
    assert (p.bias_compensation, p.rolling_anchor, p.latency_buffer) == (False, False, 3)
    assert (p.qp.faces, p.plan_feedback) == (4, 20.0)
    assert p.command_accel == 0.5 and p.control_dt == pytest.approx(1 / 250.0)
    every = []
    monkeypatch.setattr(evaluate, "held", lambda src, k: every.append(k) or src)
    evaluate.make_source(cfg, None, p)
    assert every == [4]
    # A scenario latency beyond the buffer lengthens the delay line (0.02 s at 250 Hz: 5
    # steps > 3).
    late = dataclasses.replace(cfg, eval=dataclasses.replace(cfg.eval, latency=0.02))
    assert evaluate.controller_config(late).latency_buffer == 5
