"""vnqp-eval: the eval config, the app end to end against a direct closed-loop rollout,
checkpoint checks, scenario features (pushes, schedules, value hold) and rendering."""

import json
import subprocess
import sys
import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hydra import compose, initialize_config_dir

from vnqp.apps import checkpoints, evaluate
from vnqp.apps.cli import CONF_DIR, to_config
from vnqp.apps.config import Config, EvalConfig
from vnqp.apps.scenario import scenario_from_config
from vnqp.gait import GaitConfig, trot
from vnqp.ocp import OCPConfig, problem_record
from vnqp.qp import QPStatus
from vnqp.robot import solo12_constants
from vnqp.sim import (
    CentroidalPlant,
    ControllerConfig,
    RolloutConfig,
    SourceInput,
    ValueSource,
    controller_params,
    finalize,
    held,
    make_scenario,
    rollout,
    tabulate,
    valuenet_source,
)
from vnqp.sim.scenario import command_at, push_at
from vnqp.valuenet import CheckpointMismatchError, TrainConfig, ValueNetConfig, train
from vnqp.valuenet.testing import synthetic_dataset

ROBOT = solo12_constants()
CMDS = [[0.3, 0.0], [0.0, -0.2]]
TINY = ["eval.seconds=0.2", "eval.settle=0.1", f"eval.commands={json.dumps(CMDS)}".replace(
    " ", "")]


def _compose(overrides):
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        return compose(config_name="config", overrides=overrides)


def _checkpoint(path, gait="trot", cycle=0.4, feature_dim=32):
    """A tiny ValueNet trained 2 epochs on synthetic data whose manifest names ``gait``."""
    ds = synthetic_dataset(8, 20, feature_dim=feature_dim)
    problem = problem_record(GaitConfig(name=gait, cycle=cycle), OCPConfig())
    data = types.SimpleNamespace(**ds._asdict(), manifest={"config": {"problem": problem}})
    cfg = TrainConfig(model=ValueNetConfig(width=16, depth=2), epochs=2, batch_size=32,
                      val_fraction=0.25, log_every=0, ckpt_dir=str(path))
    return train(cfg, data)


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    path = tmp_path_factory.mktemp("ev_ckpt") / "checkpoints"
    res = _checkpoint(path)
    return str(path), res.params


# ----------------------------------------------------------------------------- config


def test_eval_config_composes_with_defaults():
    cfg = to_config(_compose([]))
    assert isinstance(cfg, Config) and isinstance(cfg.eval, EvalConfig)
    ev = cfg.eval
    c = ev.controller
    assert (ev.source, ev.sim, c.control_hz, c.value_divisor) == ("valuenet", "centroidal",
                                                                  500.0, 1)
    assert ev.robots() == 1 and ev.steps() == 1000 and c.constrained
    cfg = to_config(_compose(["eval.source=boxddp", "eval.num_robots=6",
                              "eval.controller.value_divisor=8",
                              "eval.pushes=[{time:0.5,duration:0.1,force:[5.0,0.0,0.0],robots:[1]}]",
                              "eval.command_schedule=[[0.0,0.1,0.0],[1.0,0.3,0.0]]"]))
    ev = cfg.eval
    assert ev.robots() == 6 and ev.controller.control_hz / ev.controller.value_divisor == 62.5
    assert ev.pushes[0].force == [5.0, 0.0, 0.0] and ev.pushes[0].robots == [1]


@pytest.mark.parametrize("override,field", [
    ("eval.source=mpc", "eval.source"), ("eval.sim=bullet", "eval.sim"),
    ("eval.seconds=-1", "eval.seconds"),
    ("eval.controller.value_divisor=0", "eval.controller.value_divisor"),
    ("eval.controller.control_hz=0", "eval.controller.control_hz"),
    ("eval.controller.qp_solver=osqp", "eval.controller.qp_solver"),
    ("eval.controller.qp_solver=ipm", "eval.controller.friction_faces=8"),
    ("eval.controller.mu=0", "eval.controller.mu"),
    ("eval.controller.kp_swing=-1", "eval.controller.kp_swing"),
    ("eval.controller.latency_buffer=-1", "eval.controller.latency_buffer"),
    ("eval.commands=[[0.9,0.0]]", r"eval.commands\[0\]"),
    ("eval.commands=[[0.1,0.0,0.0]]", r"eval.commands\[0\]"),
    ("eval.command_schedule=[[0.5,0.1,0.0]]", r"eval.command_schedule\[0\]"),
    ("eval.pushes=[{time:-1.0}]", r"eval.pushes\[0\]"),
    ("eval.pushes=[{robots:[3]}]", r"eval.pushes\[0\].robots"),
    ("eval.noise_std=[0.1]", "eval.noise_std"), ("eval.latency=-0.01", "eval.latency"),
    ("eval.obstacle_height=0.5", "eval.obstacle_height"), ("eval.settle=5", "eval.settle"),
    ("eval.controller.command_accel=-1.0", "eval.controller.command_accel"),
    ("eval.checkpoint=/nonexistent/ckpt", "eval.checkpoint='/nonexistent/ckpt'"),
])
def test_bad_eval_values_fail_naming_the_field(override, field):
    with pytest.raises(ValueError, match=field):
        to_config(_compose([override]))


def test_valuenet_source_needs_a_checkpoint(tmp_path):
    cfg = to_config(_compose(TINY))
    cfg.out_dir = str(tmp_path)
    with pytest.raises(ValueError, match="eval.checkpoint is required"):
        evaluate.run(cfg)


# ----------------------------------------------------------------------------- the app


def _reference(params, steps):
    """The centroidal closed loop built by hand from the stages (not through the app)."""
    plant = CentroidalPlant(ROBOT)
    ctrl = controller_params(ControllerConfig(),
                             trot(), OCPConfig(), ROBOT)
    sc = make_scenario(plant, 2, jnp.asarray(CMDS))
    res = jax.jit(lambda s, net: rollout(plant, ctrl, valuenet_source(net), s,
                                         RolloutConfig(steps=steps, settle=0.1)))(sc, params)
    return jax.tree.map(np.asarray, res.log), finalize(res.acc)


def test_vnqp_eval_writes_metrics_equal_to_a_direct_rollout(ckpt, tmp_path):
    """The app's wiring (config → plant, controller, source, scenario) against the stages
    assembled by hand; the summary metrics against values recomputed from the full log.
    In this process (the console script itself runs in tests/test_cli.py), so that the two
    rollouts share their traces and compiled programs."""
    path, params = ckpt
    out = tmp_path / "run"
    cfg = to_config(_compose([f"eval.checkpoint={path}", *TINY]))
    cfg.out_dir = str(out)
    evaluate.run(cfg)
    m = json.loads((out / "metrics.json").read_text())
    for name in ("velocity.png", "forces.png"):
        assert (out / name).stat().st_size > 10_000
    assert m["config"]["eval"]["checkpoint"] == path and m["seed"] == 0
    assert m["checkpoint"]["problem"]["gait_name"] == "trot"
    assert m["steps"] == 100 and len(m["robots"]) == 2
    assert (m["gait"], m["source"], m["sim"]) == ("trot", "valuenet", "centroidal")

    log, ref = _reference(params, 100)
    for i, r in enumerate(m["robots"]):
        assert r["v_cmd"] == CMDS[i]
        # float32 rollouts of the same program: agreement to float32 rounding.
        np.testing.assert_allclose(r["velocity_rmse"], ref["velocity_rmse"][i], rtol=1e-4)
        np.testing.assert_allclose(r["height_min"], log.x[i, :, 2].min(), rtol=1e-5)
        np.testing.assert_allclose(r["height_max"], log.x[i, :, 2].max(), rtol=1e-5)
        assert r["fell"] == bool(ref["fell"][i])
        min_fz = log.forces[i][..., 2][log.contact[i]].min()
        # (min_fz [N]: the float32 active-set QP is certified to ~1e-3 N, vnqp.qp.active_set)
        np.testing.assert_allclose(r["min_fz"], min_fz, rtol=1e-4, atol=1e-3)
        assert r["qp_failures"] == int((~np.asarray(QPStatus.accurate(log.qp_status[i]))).sum())
        dF = np.linalg.norm(np.diff(log.forces[i].reshape(100, 12), axis=0), axis=-1).mean()
        np.testing.assert_allclose(r["mean_force_change"], dF, rtol=1e-4)
        after = np.arange(100) * 0.002 >= 0.1
        e = log.x[i, after, 6:8] - np.asarray(CMDS[i])
        np.testing.assert_allclose(r["velocity_rmse"], np.sqrt(np.mean(np.sum(e**2, -1))),
                                   rtol=1e-4)
        assert r["slip"] == 0.0 and r["torque_saturation"] == 0.0  # centroidal: no legs
    a = m["aggregate"]
    assert a["falls"] == int(ref["fell"].sum())
    np.testing.assert_allclose(a["velocity_rmse_mean"], ref["velocity_rmse"].mean(), rtol=1e-4)


def test_wrong_gait_or_feature_layout_is_rejected(tmp_path):
    bound = tmp_path / "bound"
    _checkpoint(bound, gait="bound", cycle=0.2)
    cfg = to_config(_compose([f"eval.checkpoint={bound}", *TINY]))
    with pytest.raises(checkpoints.EvalSetupError, match=r"another gait.*gait_name: checkpoint "
                       r"'bound', config 'trot'.*select gait=bound"):
        checkpoints.load_valuenet(cfg)
    cfg = to_config(_compose([f"eval.checkpoint={bound}", "gait=bound", *TINY]))
    ck, info = checkpoints.load_valuenet(cfg)
    assert info["problem"]["gait_name"] == "bound"

    other = tmp_path / "f20"
    _checkpoint(other, feature_dim=20)
    cfg = to_config(_compose([f"eval.checkpoint={other}", *TINY]))
    with pytest.raises(CheckpointMismatchError, match="feature_dim: checkpoint 20, expected 32"):
        checkpoints.load_valuenet(cfg)

    cfg.eval.checkpoint = str(tmp_path / "missing")  # vanished after validation
    with pytest.raises(checkpoints.EvalSetupError, match="missing"):
        checkpoints.load_valuenet(cfg)


def test_checkpoint_without_gait_is_refused(tmp_path):
    """A checkpoint whose training data recorded no problem settings is refused (unless
    eval.require_gait=false, which evaluates it with the config's gait and says so)."""
    ds = synthetic_dataset(8, 20)
    data = types.SimpleNamespace(**ds._asdict(), manifest={})
    train(TrainConfig(model=ValueNetConfig(width=8, depth=1), epochs=1, batch_size=32,
                      log_every=0, ckpt_dir=str(tmp_path / "checkpoints")), data)
    cfg = to_config(_compose([f"eval.checkpoint={tmp_path / 'checkpoints'}", *TINY]))
    with pytest.raises(checkpoints.EvalSetupError, match="records no gait"):
        checkpoints.load_valuenet(cfg)
    cfg.eval.require_gait = False
    _, info = checkpoints.load_valuenet(cfg)
    assert info["problem"] is None and "records no gait" in info["warnings"][0]

# ----------------------------------------------------------------------------- scenario


def test_schedules_and_pushes_against_closed_forms():
    t = jnp.asarray([0.0, 1.0, 2.5])
    c = jnp.asarray([[0.1, 0.0], [0.3, 0.0], [0.0, 0.2]])
    got = [command_at(t, c, s).tolist() for s in (0.0, 0.999, 1.0, 2.0, 9.0)]
    assert np.allclose(got, [[0.1, 0], [0.1, 0], [0.3, 0], [0.3, 0], [0, 0.2]])
    start, end = jnp.asarray([0.5, 0.55]), jnp.asarray([0.6, 0.7])
    force = jnp.asarray([[1.0, 0, 0], [0, 2.0, 0]])
    assert np.allclose(push_at(start, end, force, 0.4), 0)
    assert np.allclose(push_at(start, end, force, 0.58), [1, 2, 0])
    assert np.allclose(push_at(start, end, force, 0.65), [0, 2, 0])
    assert np.allclose(push_at(start, end, force, 0.5 - 1e-4, eps=1e-3), [1, 0, 0])
    ev = EvalConfig(num_robots=3, pushes=[dict_push(0.5, 0.1, [4.0, 0, 0], [2])])
    sc = scenario_from_config(ev, CentroidalPlant(ROBOT))
    assert np.allclose(sc.push_force[:, 0, 0], [0, 0, 4.0]) and sc.start.shape == (3, 12)


def dict_push(time, duration, force, robots):
    from vnqp.apps.config import PushConfig

    return PushConfig(time=time, duration=duration, force=force, robots=robots)


def test_push_value_hold_and_nan_robot_in_the_centroidal_loop():
    """One batch (compiled once, run with two push forces and commands): robot 0 is
    pushed, robot 1 starts with a NaN velocity, robot 2 is left alone. With a value source
    that asks for no force (g = 0, tiny H, large r), a push of force F for k steps changes
    the CoM velocity by k·dt·F/m; the held source runs every 4th step only (a real branch
    under vmap, not a select); the NaN robot is flagged failed (and fallen) from the start
    and the others stay finite."""
    calls = []

    def zero(x, phi, ctx: SourceInput):
        jax.debug.callback(lambda: calls.append(1))
        return jnp.zeros(6), jnp.eye(6) * 1e-3, ctx.aux

    source = held(ValueSource(zero, lambda aux, dtype: jnp.zeros((), dtype)), 4)
    ev = EvalConfig(seconds=0.02, settle=0.0,
                    controller=ControllerConfig(control_hz=500, value_divisor=4),
                    commands=[[0.0, 0.0]], num_robots=3,
                    pushes=[dict_push(0.004, 0.004, [5.0, 0.0, 0.0], [0])])
    plant = CentroidalPlant(ROBOT)
    sc = scenario_from_config(ev, plant)
    sc = sc._replace(start=sc.start.at[1, 7].set(jnp.nan))
    ctrl = controller_params(ControllerConfig(command_accel=0.0, friction_faces=4), trot(),
                             OCPConfig(r=1e3), ROBOT)  # the 4-face QP: a shorter compile
    traces = []

    @jax.jit
    def loop(sc):
        traces.append(1)
        return rollout(plant, ctrl, source, sc, RolloutConfig(steps=ev.steps(), settle=0.0))

    res = jax.tree.map(np.asarray, loop(sc))
    jax.effects_barrier()
    # Another push force and command: runtime arrays of the same compiled loop.
    calls.clear()
    res2 = jax.tree.map(np.asarray, loop(sc._replace(push_force=2 * sc.push_force,
                                                      cmd=sc.cmd + 0.1)))
    jax.effects_barrier()
    log, log2 = res.log, res2.log
    assert len(traces) == 1
    np.testing.assert_allclose(log2.x[0, -1, 6], 2 * log.x[0, -1, 6], rtol=1e-4)
    np.testing.assert_allclose(log2.v_cmd[:, -1], 0.1, rtol=1e-6)
    # Steps 0, 4, 8 (the callback takes no batched argument: one call per batch); a cond
    # turned into a select under vmap would run the source at all 10 steps.
    assert len(calls) == 3
    vx = log.x[:, :, 6]  # at the start of each step
    dv = 0.002 * 5.0 / ROBOT.mass  # one step of the push (steps 2, 3: t = 0.004, 0.006)
    np.testing.assert_allclose(vx[0, :3], 0.0, atol=1e-7)
    np.testing.assert_allclose(vx[0, 3], dv, rtol=1e-4)
    np.testing.assert_allclose(vx[0, 4:], 2 * dv, rtol=1e-4)
    np.testing.assert_allclose(vx[2], 0.0, atol=1e-7)

    m = finalize(res.acc)
    assert m["failed"].tolist() == [False, True, False] and bool(m["fell"][1])
    assert m["qp_failures"].tolist() == [0, 0, 0]
    assert np.isfinite(log.x).all()
    rows, agg = tabulate(m, sc.cmd_time, sc.cmd, ev.steps())
    assert agg["nonfinite"] == 1 and rows[1]["failed"]
    np.testing.assert_allclose(agg["velocity_rmse_mean"],
                               np.mean(np.asarray(m["velocity_rmse"])[[0, 2]]), rtol=1e-6)


def test_cycle_averaged_velocity_error_closed_form():
    """A velocity that oscillates within each cycle around command + offset: the per-cycle
    RMSE is |offset| (the oscillation averages out over a whole cycle), the plain RMSE is
    sqrt(offset² + A²/2); a run shorter than settle + one cycle gives NaN. Fed through the
    accumulators step by step."""
    from vnqp.sim.metrics import accumulate, init_accumulators

    dt, cycle, T = 0.002, 0.2, 600  # three cycles of 100 steps
    t = np.arange(T) * dt
    off, A = np.array([0.03, -0.04]), 0.2
    x = np.zeros((T, 12))
    x[:, 2] = 0.21
    x[:, 6:8] = 0.3 + off + A * np.sin(2 * np.pi * t / cycle)[:, None] * np.array([1, 0])

    def run(settle):
        def one(acc, inp):
            tk, xk = inp
            return accumulate(acc, t=tk, x=xk, v_cmd=jnp.full(2, 0.3),
                              forces=jnp.zeros((4, 3)), contact=jnp.ones(4, bool),
                              qp_status=jnp.zeros((), jnp.int32),
                              saturated=jnp.zeros(12, bool), sole_vel=jnp.zeros((4, 3)),
                              failed=jnp.zeros((), bool), dt=dt, settle=settle,
                              cycle_steps=int(round(cycle / dt))), None

        acc0 = init_accumulators(jnp.ones(4, bool), jnp.zeros((), bool), jnp.float64)
        acc = jax.lax.scan(one, acc0, (jnp.asarray(t), jnp.asarray(x)))[0]
        return finalize(jax.tree.map(lambda a: a[None], acc))

    with jax.enable_x64(True):
        m, short = run(0.2 - dt / 2), run(1.1)
    assert float(m["velocity_rmse_cycle"][0]) == pytest.approx(np.linalg.norm(off), rel=1e-9)
    assert float(m["velocity_rmse"][0]) == pytest.approx(
        np.sqrt(off @ off + A**2 / 2), rel=1e-9)
    assert np.isnan(short["velocity_rmse_cycle"][0])


# ----------------------------------------------------------------------------- rendering


def test_base_pose_from_centroidal_state_puts_the_com_at_c():
    import mujoco

    from vnqp.apps.render import qpos_from_centroidal
    from vnqp.robot import load_model

    x = np.zeros((3, 12))
    x[:, :3] = [[0.0, 0.0, 0.21], [0.3, -0.1, 0.2], [0.1, 0.2, 0.25]]
    x[:, 3:6] = [[0, 0, 0], [0.1, -0.05, 0.3], [-0.2, 0.1, -1.0]]
    model = load_model()
    data = mujoco.MjData(model)
    for q, xi in zip(qpos_from_centroidal(x), x, strict=True):
        data.qpos[:] = q
        mujoco.mj_forward(model, data)
        np.testing.assert_allclose(data.subtree_com[0], xi[:3], atol=1e-9)
        rpy_R = data.xmat[1].reshape(3, 3)  # base body
        r, p, y = xi[3:6]
        Rz = np.array([[np.cos(y), -np.sin(y), 0], [np.sin(y), np.cos(y), 0], [0, 0, 1]])
        Ry = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
        Rx = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
        np.testing.assert_allclose(rpy_R, Rz @ Ry @ Rx, atol=1e-9)


def test_render_gif(tmp_path):
    from PIL import Image

    from vnqp.apps import render

    gl, why = render.gl_backend()
    if gl is None:
        pytest.skip(f"no OpenGL backend for MuJoCo: {why}")
    x = np.zeros((8, 12))
    x[:, 2] = 0.21
    x[:, 0] = np.linspace(0, 0.3, 8)
    x[:, 5] = np.linspace(0, 1.0, 8)
    path = render.render_gif(render.qpos_from_centroidal(x), str(tmp_path / "r.gif"), dt=0.04,
                             fps=25, width=64, height=48)
    assert path is not None
    im = Image.open(path)
    assert im.n_frames == 8 and im.size == (64, 48)
    frames = []
    for k in (0, 7):
        im.seek(k)
        frames.append(np.asarray(im.convert("RGB"), np.float64))
    assert np.abs(frames[0] - frames[1]).mean() > 1.0  # the robot turned


@pytest.mark.slow
def test_multirun_over_sources(ckpt, tmp_path):
    path, _ = ckpt
    cmd = [sys.executable, "-c", "from vnqp.apps.cli import evaluate; evaluate()", "-m",
           "eval.source=valuenet,boxddp", f"eval.checkpoint={path}", "eval.seconds=0.08",
           "eval.settle=0.0", "eval.controller.control_hz=250", "ocp.horizon_cycles=0.5",
           "eval.commands=[[0.2,0.0]]", f"hydra.sweep.dir={tmp_path}",
           "hydra.callbacks={}"]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=1200)
    assert res.returncode == 0, res.stderr[-3000:]
    runs = sorted(p.parent for p in tmp_path.rglob("metrics.json"))
    assert len(runs) == 2
    ms = [json.loads((r / "metrics.json").read_text()) for r in runs]
    assert sorted(m["source"] for m in ms) == ["boxddp", "valuenet"]
    boxddp = next(m for m in ms if m["source"] == "boxddp")
    assert boxddp["aggregate"]["falls"] == 0 and boxddp["aggregate"]["qp_failures"] == 0


def test_run_directory_of_a_checkpoint_override_is_one_directory():
    from vnqp.apps.cli import run_name

    name = run_name("eval.checkpoint=/runs/a/checkpoints,eval.source=boxddp")
    assert "/" not in name and name.startswith("eval.checkpoint=%runs%a%checkpoints,")
    assert run_name("eval.checkpoint=a/b") != run_name("eval.checkpoint=a_b")
