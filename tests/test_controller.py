"""The public controller (vnqp/sim/public.py): MuJoCo C driven by ``Controller`` against the
MJX rollout of the same scenario, the name map on a plant with reordered legs and actuators
and gear 2, the step's bias forces against MuJoCo C's ``qfrc_bias``, and the errors that
name what a plant lacks.

References: MuJoCo C (``mj_step``, ``mj_forward``) for the physics and the bias forces; the
MJX rollout (:func:`vnqp.sim.rollout.make_rollout` with :class:`MJXPlant`, the same params
and value source) for the closed loop.
"""

import importlib.util
import os
import subprocess
import sys
import warnings

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from vnqp.qp import QPStatus
from vnqp.robot import JOINT_NAMES, MJCF_PATH, load_model, solo12_constants
from vnqp.sim.public import CommandWarning, Controller, plant_layout

ROOT = os.path.join(os.path.dirname(__file__), "..")
V_CMD = (0.3, 0.0)
SECONDS = 2.0
ORDER = ("HR_KFE", "FL_HAA", "HL_HFE", "FR_KFE", "HR_HAA", "FL_HFE", "HL_KFE", "FR_HAA",
         "HR_HFE", "FL_KFE", "HL_HAA", "FR_HFE")


def _example():
    spec = importlib.util.spec_from_file_location(
        "mujoco_c_loop", os.path.join(ROOT, "experiments", "mujoco_c_loop.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _spec():
    s = mujoco.MjSpec.from_file(str(MJCF_PATH))
    for k in list(s.keys):
        s.delete(k)
    return s


def reordered_model(gear: float = 2.0) -> mujoco.MjModel:
    """Solo12 with the legs in the order HL, HR, FR, FL (so joints and dofs move), its
    actuators renamed and declared in :data:`ORDER`, gear ``gear`` and ctrl range
    ±2.7 / gear (the same torque range)."""
    s = _spec()
    for a in list(s.actuators):
        s.delete(a)
    base = s.body("base_link")
    for leg in ("FL", "FR"):
        s.delete(s.body(f"{leg}_SHOULDER"))
    for leg in ("FR", "FL"):
        src = _spec()
        for a in list(src.actuators):
            src.delete(a)
        base.add_frame().attach_body(src.body(f"{leg}_SHOULDER"), "moved_", "")
    for e in (*s.bodies, *s.joints, *s.geoms, *s.sites):  # the attached names, unprefixed
        e.name = e.name.removeprefix("moved_")
    lim = solo12_constants().torque_limit[0] / gear
    for j in ORDER:
        s.add_actuator(name=f"motor_{j}", target=j, trntype=mujoco.mjtTrn.mjTRN_JOINT,
                       gear=[gear, 0, 0, 0, 0, 0], ctrllimited=True, ctrlrange=[-lim, lim])
    return s.compile()


def random_states(n: int, seed: int = 0):
    """n random (qpos [19], qvel [18]) in vnqp's layout: base anywhere, any orientation,
    joints ±1.5 rad, velocities ~ N(0, 1) (base linear ~ N(0, 0.5))."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        quat = rng.normal(size=4)
        q = np.concatenate([rng.normal(size=3) * [0.2, 0.2, 0.05] + [0, 0, 0.25],
                            quat / np.linalg.norm(quat), rng.uniform(-1.5, 1.5, 12)])
        v = np.concatenate([0.5 * rng.normal(size=3), rng.normal(size=15)])
        out.append((q, v))
    return out


def to_plant(layout, q, v):
    qpos = layout.to_plant_qpos(q)
    qvel = np.zeros(layout.nv)
    qvel[layout.qvel_index] = v
    return qpos, qvel


def c_bias(model, qpos, qvel):
    d = mujoco.MjData(model)
    d.qpos[:], d.qvel[:] = qpos, qvel
    mujoco.mj_forward(model, d)
    return d.qfrc_bias.copy()


@pytest.fixture(scope="module")
def ctrl():
    return Controller.load("trot")


@pytest.fixture(scope="module")
def ctrl_reordered():
    m = reordered_model()
    return Controller.load("trot", plant=m), m


@pytest.fixture(scope="module")
def c_loop(ctrl):
    return _example().run(ctrl, load_model(), SECONDS, V_CMD)


@pytest.fixture(scope="module")
def mjx_loop(ctrl):
    return _mjx_run(ctrl)


def _mjx_run(ctrl, seconds=SECONDS):
    """The MJX rollout of ``ctrl``'s params and source on its robot, one robot at V_CMD."""
    from vnqp.sim.metrics import finalize
    from vnqp.sim.mjx_plant import load_mjx_model
    from vnqp.sim.rollout import RolloutConfig, make_rollout
    from vnqp.sim.scenario import make_scenario

    plant = load_mjx_model(robot=ctrl.robot)
    steps = int(round(seconds / ctrl.dt))
    fn = make_rollout(plant, ctrl.params, ctrl.source, RolloutConfig(steps=steps, log=()))
    res = fn(make_scenario(plant, 1, V_CMD))
    m = finalize(res.acc)
    return {"velocity_rmse": float(m["velocity_rmse"][0]), "fell": bool(m["fell"][0]),
            "x": np.asarray(res.log.x[0])}


# --- 1. MuJoCo C under Controller vs the MJX rollout -------------------------------------


def test_mujoco_c_matches_the_mjx_rollout(ctrl, c_loop, mjx_loop):
    """Trot, committed net, (0.3, 0) m/s, 2 s, physics 1 kHz, control 500 Hz: neither
    falls and the velocity RMSEs (after 0.5 s) agree within 0.01 m/s."""
    assert ctrl.dt == pytest.approx(0.002)
    assert not c_loop["fell"] and not mjx_loop["fell"]
    assert c_loop["velocity_rmse"] < 0.1
    assert abs(c_loop["velocity_rmse"] - mjx_loop["velocity_rmse"]) < 0.01, (
        c_loop["velocity_rmse"], mjx_loop["velocity_rmse"])
    # The same gait: the mean CoM height over the run within 5 mm.
    assert abs(c_loop["x"][:, 2].mean() - mjx_loop["x"][:, 2].mean()) < 5e-3


def test_step_compiles_once(ctrl, c_loop):
    """The 1000 steps of the MuJoCo C loop (float64 numpy in) and a call with a list qpos
    and a tuple command use one compiled program."""
    q = ctrl.standing_qpos
    ctrl.step(ctrl.init(q, np.zeros(18), V_CMD), list(q), np.zeros(18), V_CMD)
    assert ctrl.step_jit._cache_size() == 1


def test_a_command_above_the_nets_range_warns(ctrl, c_loop):
    """``ctrl.max_speed`` is the committed net's training range (0.6 m/s, vnqp-eval's limit
    too); a faster command warns, naming both; commands within it do not (after the C loop,
    so that the init is compiled already)."""
    assert ctrl.max_speed == 0.6
    q, v = ctrl.standing_qpos, np.zeros(18)
    with pytest.warns(CommandWarning, match=r"speed 0\.9 m/s is above ctrl.max_speed=0\.6"):
        ctrl.init(q, v, (0.9, 0.0))
    with pytest.warns(CommandWarning, match=r"speed 0\.61"):
        ctrl.step(ctrl.init(q, v, V_CMD), q, v, np.array([0.0, -0.61]))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ctrl.init(q, v, (0.6, 0.0))
        ctrl.init(q, v, np.array([0.0, -0.6]))


def test_the_c_loop_example_shows_its_defaults(capsys):
    with pytest.raises(SystemExit):
        _example().main(["--help"])
    out = capsys.readouterr().out
    for default in ("(default: trot)", "(default: 5.0)", "(default: 0.3)", "(default: solo12)"):
        assert default in out


# --- 2. the name map: legs, actuators reordered, gear 2 -----------------------------------


def test_reordered_plant_gives_identical_torques(ctrl, ctrl_reordered):
    """At random states, the reordered plant's ctrl × gear, read back by actuator name,
    equals the torques of vnqp's own layout, bit for bit up to float rounding."""
    c2, m2 = ctrl_reordered
    lay1, lay2 = ctrl.layout, c2.layout
    assert lay2.nu == 12 and not np.array_equal(lay2.qpos_index, lay1.qpos_index)
    np.testing.assert_allclose(lay2.act_scale, 0.5)
    act_of = {m2.actuator(a).name.removeprefix("motor_"): a for a in range(m2.nu)}
    for q, v in random_states(3, seed=1):
        q[:7] = solo12_constants().qpos_standing[:7]  # upright, so the QP has work to do
        s1 = ctrl.init(*to_plant(lay1, q, v), V_CMD)
        s2 = c2.init(*to_plant(lay2, q, v), V_CMD)
        _, u1, i1 = ctrl.step(s1, *to_plant(lay1, q, v), V_CMD)
        _, u2, i2 = c2.step(s2, *to_plant(lay2, q, v), V_CMD)
        tau2 = np.array([2.0 * float(u2[act_of[j]]) for j in JOINT_NAMES])
        assert np.abs(np.asarray(u1)).max() > 0.1
        np.testing.assert_allclose(tau2, np.asarray(u1), rtol=1e-6, atol=1e-6)
        np.testing.assert_array_equal(np.asarray(i1.tau), np.asarray(i2.tau))


def test_reordered_plant_standing_pose(ctrl_reordered):
    """standing_qpos in the reordered layout puts MuJoCo C's feet where vnqp's model has
    them at its standing keyframe."""
    c2, m2 = ctrl_reordered
    m1 = load_model()
    d1, d2 = mujoco.MjData(m1), mujoco.MjData(m2)
    d1.qpos[:] = m1.key("standing").qpos
    d2.qpos[:] = c2.standing_qpos
    mujoco.mj_forward(m1, d1)
    mujoco.mj_forward(m2, d2)
    for s in ("FL_FOOT", "FR_FOOT", "HL_FOOT", "HR_FOOT"):
        np.testing.assert_allclose(d2.site_xpos[m2.site(s).id], d1.site_xpos[m1.site(s).id],
                                   atol=1e-12)


def test_reordered_plant_under_mujoco_c(c_loop, ctrl_reordered):
    """The reordered, gear-2 plant in MuJoCo C walks as vnqp's own: RMSE within 0.01 m/s."""
    c2, m2 = ctrl_reordered
    r = _example().run(c2, m2, SECONDS, V_CMD)
    assert not r["fell"]
    assert abs(r["velocity_rmse"] - c_loop["velocity_rmse"]) < 0.01, (
        r["velocity_rmse"], c_loop["velocity_rmse"])


# --- 3. the step's bias forces against MuJoCo C --------------------------------------------


def _bias_error(c, model, states):
    """max |bias_step − qfrc_bias_C| / max |qfrc_bias_C| over the leg joints and states."""
    lay = c.layout
    s0 = c.init(*to_plant(lay, *states[0]), V_CMD)
    worst = 0.0
    for q, v in states:
        qpos, qvel = to_plant(lay, q, v)
        _, _, info = c.step(s0, qpos, qvel, V_CMD)
        ref = c_bias(model, qpos, qvel)[lay.qvel_index[6:]]
        err = np.abs(np.asarray(info.leg_bias, np.float64) - ref).max() / np.abs(ref).max()
        worst = max(worst, err)
    return worst


def test_step_bias_equals_mujoco_qfrc_bias(ctrl):
    """float32: relative error (to the largest entry) below 1e-4 at 8 random states."""
    assert _bias_error(ctrl, load_model(), random_states(8, seed=2)) < 1e-4


def test_step_bias_on_the_reordered_plant(ctrl_reordered):
    """The same against the reordered plant's own qfrc_bias (dof order of that plant)."""
    c2, m2 = ctrl_reordered
    assert _bias_error(c2, m2, random_states(4, seed=3)) < 1e-4


@pytest.mark.slow
def test_float64_bias_and_step():
    """Under jax_enable_x64 the step runs in float64 and its bias matches MuJoCo C to 1e-12
    (relative); a fresh process, since x64 must be set before JAX creates arrays."""
    code = (
        "import jax; jax.config.update('jax_enable_x64', True)\n"
        "import sys; sys.path.insert(0, 'tests')\n"
        "import numpy as np\n"
        "from test_controller import Controller, load_model, random_states, _bias_error\n"
        "c = Controller.load('trot')\n"
        "q, v = random_states(1)[0]\n"
        "s = c.init(c.standing_qpos, np.zeros(18), (0.3, 0.0))\n"
        "_, u, info = c.step(s, c.standing_qpos, np.zeros(18), (0.3, 0.0))\n"
        "assert u.dtype == np.float64 and info.x.dtype == np.float64, u.dtype\n"
        "assert np.all(np.isfinite(np.asarray(u))) and int(info.qp_status) in (0, 1)\n"
        "print('ERR', _bias_error(c, load_model(), random_states(4, seed=4)))\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                         text=True, check=True, env={**os.environ, "PYTHONPATH": ROOT})
    err = float(out.stdout.split("ERR")[-1])
    assert err < 1e-12, err


# --- the batched entry point ----------------------------------------------------------------


@pytest.mark.slow  # a second (vmapped) compile of the whole step (~40 s)
def test_step_batch_equals_single_steps(ctrl):
    """step_batch on 2 robots at different states equals two single-robot steps."""
    lay = ctrl.layout
    states = random_states(2, seed=5)
    for q, _ in states:
        q[:7] = solo12_constants().qpos_standing[:7]
    qpos = np.stack([to_plant(lay, q, v)[0] for q, v in states])
    qvel = np.stack([to_plant(lay, q, v)[1] for q, v in states])
    cmd = np.array([V_CMD, (0.0, 0.2)])
    sb = ctrl.init_batch(qpos, qvel, cmd)
    sb, ub, ib = ctrl.step_batch(sb, qpos, qvel, cmd)
    assert ub.shape == (2, 12) and int(sb.step) == 1
    for i in range(2):
        si = jax.tree.map(lambda a: a[i], sb.ctrl)  # noqa: B023
        s = ctrl.init(qpos[i], qvel[i], cmd[i])
        s, u, info = ctrl.step(s, qpos[i], qvel[i], cmd[i])
        np.testing.assert_allclose(np.asarray(ub[i]), np.asarray(u), rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(np.asarray(ib.forces[i]), np.asarray(info.forces),
                                   rtol=1e-4, atol=1e-4)
        np.testing.assert_allclose(np.asarray(si.anchor), np.asarray(s.ctrl.anchor),
                                   atol=1e-6)
        assert int(ib.qp_status[i]) == int(info.qp_status)
    assert bool(jnp.all(QPStatus.accurate(ib.qp_status)))


# --- 4. clear errors ----------------------------------------------------------------------


def test_missing_joint_is_named():
    s = _spec()
    s.joint("FL_KFE").name = "FL_KNEE"
    s.actuator("FL_KFE").target = "FL_KNEE"
    with pytest.raises(ValueError, match=r"plant has no joint named 'FL_KFE'; joints: \[.*"
                                         r"'FL_KNEE'"):
        Controller.load("trot", plant=s.compile())


def test_missing_actuator_is_named():
    s = _spec()
    s.delete(s.actuator("HR_HFE"))
    with pytest.raises(ValueError, match=r"no actuator drives joint 'HR_HFE'; actuators: "):
        plant_layout(s.compile())


def test_position_actuator_is_refused():
    s = _spec()
    s.actuator("FR_KFE").set_to_position(kp=5.0)
    with pytest.raises(ValueError, match=r"actuator 'FR_KFE' on joint 'FR_KFE' is not a "
                                         r"torque actuator"):
        plant_layout(s.compile())


def test_no_free_joint_is_named():
    s = _spec()
    s.delete(s.joint("root"))
    with pytest.raises(ValueError, match=r"plant has no free joint"):
        plant_layout(s.compile())


def test_wrong_gait_for_checkpoint_is_named():
    from vnqp.valuenet.committed import committed_checkpoint

    with pytest.raises(ValueError, match=r"is a 'bound' ValueNet, not 'trot'"):
        Controller.load("trot", checkpoint=committed_checkpoint("bound"))
    with pytest.raises(ValueError, match=r"no committed solo12 ValueNet for gait 'gallop'"):
        Controller.load("gallop")


# --- 6. another robot: Go2 through the same public controller -----------------------------

GO2_SECONDS = 2.0


@pytest.fixture(scope="module")
def go2_ctrl():
    return Controller.load("trot", robot="go2")


@pytest.fixture(scope="module")
def go2_c_loop(go2_ctrl):
    return _example().run(go2_ctrl, load_model("go2"), GO2_SECONDS, V_CMD)


def test_go2_controller_matches_its_names_and_bias(go2_ctrl):
    """Go2's committed trot net: its robot, joints matched by Go2's own names, the standing
    keyframe, the URDF's per-joint torque limits; the step's bias forces against MuJoCo C's
    qfrc_bias (relative error below 1e-4 at 4 random states, float32)."""
    from vnqp.robot import robot_spec

    model = load_model("go2")
    assert go2_ctrl.robot == "go2" and go2_ctrl.problem["robot"] == "go2"
    names = [model.joint(int(model.dof_jntid[d])).name for d in go2_ctrl.layout.qvel_index[6:]]
    assert tuple(names) == robot_spec("go2").joint_names
    np.testing.assert_array_equal(go2_ctrl.standing_qpos, model.key("standing").qpos)
    np.testing.assert_allclose(go2_ctrl.params.torque_limit, [23.7, 23.7, 45.43] * 4)
    assert _bias_error(go2_ctrl, model, random_states(4, seed=5)) < 1e-4


@pytest.mark.slow  # 2 s of MuJoCo C with its own controller compile (~30 s); CI time
def test_go2_trots_in_mujoco_c(go2_ctrl, go2_c_loop):
    """``Controller.load("trot", robot="go2")`` on Go2 in MuJoCo C, 2 s at (0.3, 0) m/s:
    no fall, velocity RMSE (after 0.5 s) below 0.1 m/s, torques within the limits, the
    QP certified on every step."""
    r = go2_c_loop
    assert not r["fell"] and r["velocity_rmse"] < 0.1, r["velocity_rmse"]
    assert np.all(np.abs(r["u"]) <= np.asarray(go2_ctrl.params.torque_limit) + 1e-6)
    assert np.all(np.asarray(QPStatus.accurate(r["qp_status"])))


@pytest.mark.slow
def test_go2_mujoco_c_matches_the_mjx_rollout(go2_ctrl, go2_c_loop):
    """As for Solo12: MuJoCo C under Controller and the MJX rollout of the same params agree
    in velocity RMSE within 0.01 m/s and mean CoM height within 5 mm."""
    m = _mjx_run(go2_ctrl, GO2_SECONDS)
    assert not m["fell"]
    assert abs(go2_c_loop["velocity_rmse"] - m["velocity_rmse"]) < 0.01
    assert abs(go2_c_loop["x"][:, 2].mean() - m["x"][:, 2].mean()) < 5e-3


def test_wrong_robot_for_checkpoint_is_named():
    from vnqp.valuenet.committed import committed_checkpoint

    with pytest.raises(ValueError, match=r"is a 'solo12' ValueNet, not 'go2'"):
        Controller.load("trot", checkpoint=committed_checkpoint("trot"), robot="go2")
    with pytest.raises(ValueError, match=r"unknown robot 'spot'"):
        Controller.load("trot", robot="spot")
