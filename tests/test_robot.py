"""The robots' models and constants against independent references (URDF text, mass
matrix, MuJoCo C for MJX): Solo12 in full, then Go2 (the same builder) on its own numbers."""

import importlib.metadata
from xml.etree import ElementTree

import mujoco
import numpy as np
import pytest

from vnqp.robot import (
    FOOT_NAMES,
    FOOT_SITES,
    JOINT_NAMES,
    MJCF_PATH,
    ROBOTS,
    RobotConstants,
    load_model,
    robot_constants,
    robot_spec,
    solo12_constants,
)

try:
    importlib.metadata.distribution("example-robot-data")
    HAVE_ERD = True
except importlib.metadata.PackageNotFoundError:
    HAVE_ERD = False
needs_urdf = pytest.mark.skipif(not HAVE_ERD, reason="example-robot-data not installed")


@pytest.fixture(scope="module")
def model():
    return load_model()


@pytest.fixture(scope="module")
def consts():
    return solo12_constants()


def _standing(model):
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("standing").id)
    mujoco.mj_forward(model, data)
    return data


def _robot_geoms(model):
    return [g for g in range(model.ngeom) if model.geom_bodyid[g] != 0]


# --- the committed file ------------------------------------------------------------------

@needs_urdf
def test_regenerated_mjcf_matches_committed(model):
    from vnqp.robot.build import build_mjcf, build_spec

    assert build_mjcf() == MJCF_PATH.read_text()
    fresh = build_spec().compile()
    for field in ("body_mass", "body_inertia", "body_ipos", "body_iquat", "body_pos",
                  "jnt_type", "jnt_range", "jnt_limited", "dof_armature", "dof_damping",
                  "geom_type", "geom_size", "geom_pos", "geom_contype", "geom_conaffinity",
                  "geom_friction", "actuator_ctrlrange", "site_pos", "key_qpos"):
        np.testing.assert_allclose(getattr(fresh, field), getattr(model, field), rtol=1e-12,
                                   atol=1e-15, err_msg=field)


def test_mjcf_is_self_contained(model):
    """No meshes or files: loads where example-robot-data is absent."""
    text = MJCF_PATH.read_text()
    assert "mesh" not in text and "file=" not in text
    assert model.nmesh == 0 and model.nq == 19 and model.nv == 18 and model.nu == 12
    assert model.jnt_type[0] == mujoco.mjtJoint.mjJNT_FREE
    assert tuple(model.joint(j + 1).name for j in range(12)) == JOINT_NAMES
    assert tuple(model.actuator(a).name for a in range(12)) == JOINT_NAMES
    assert JOINT_NAMES[:3] == ("FL_HAA", "FL_HFE", "FL_KFE") and JOINT_NAMES[-1] == "HR_KFE"
    np.testing.assert_allclose(model.actuator_ctrlrange, [[-2.7, 2.7]] * 12)
    np.testing.assert_allclose(model.dof_armature[6:], 4.5e-6 * 81)
    assert model.opt.timestep == 0.001


def test_only_robot_floor_contacts(model):
    """contype/conaffinity allow no robot-robot pair; every robot geom touches the floor."""
    floor = model.geom("floor").id
    robot = _robot_geoms(model)
    assert len(robot) == 13  # base box, 4 × (upper capsule, lower capsule, foot sphere)
    assert all(model.geom_type[g] != mujoco.mjtGeom.mjGEOM_MESH for g in range(model.ngeom))
    ct, ca = model.geom_contype, model.geom_conaffinity
    for i in robot:
        assert (ct[i] & ca[floor]) | (ct[floor] & ca[i])
        for j in robot:
            assert not ((ct[i] & ca[j]) | (ct[j] & ca[i]))
    np.testing.assert_allclose(model.geom_friction[:, 0], 0.6)
    assert (model.geom_condim == 3).all()


@needs_urdf
def test_obstacles():
    from vnqp.robot.build import build_spec

    m = build_spec(obstacles=[(0.3, 0.0, 0.2, 0.4, 0.025)]).compile()
    box = m.geom("obstacle0").id
    np.testing.assert_allclose(m.geom_pos[box], [0.3, 0.0, 0.0125])
    np.testing.assert_allclose(m.geom_size[box], [0.1, 0.2, 0.0125])


# --- constants ---------------------------------------------------------------------------

def _urdf_link_masses(robot="solo12"):
    from vnqp.robot.build import urdf_path

    root = ElementTree.parse(urdf_path(robot)).getroot()
    return [float(m.get("value")) for m in root.iter("mass")]


def test_mass(model, consts):
    assert abs(consts.mass - 2.5) < 0.025
    assert consts.mass == pytest.approx(model.body_mass.sum(), rel=1e-15)


@needs_urdf
def test_mass_equals_urdf_sum(consts):
    masses = _urdf_link_masses()
    assert len(masses) == 17  # base + 4 × (shoulder, upper, lower, foot)
    assert consts.mass == pytest.approx(sum(masses), rel=1e-12)


def test_composite_inertia_from_mass_matrix(model, consts):
    """Rotational block of the free joint in M (base frame = world at the keyframe: about
    the base origin) shifted to the CoM by the parallel-axis theorem."""
    data = _standing(model)
    np.testing.assert_allclose(data.qpos[3:7], [1, 0, 0, 0])
    full = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, full)
    np.testing.assert_allclose(full[:3, :3], consts.mass * np.eye(3), rtol=1e-12)
    d = data.subtree_com[0] - data.qpos[:3]
    reference = full[3:6, 3:6] - consts.mass * (d @ d * np.eye(3) - np.outer(d, d))
    np.testing.assert_allclose(consts.inertia, reference, rtol=1e-10, atol=1e-12)
    assert consts.inertia.shape == (3, 3)
    np.testing.assert_array_equal(consts.inertia, consts.inertia.T)
    assert np.linalg.eigvalsh(consts.inertia).min() > 1e-3


def test_geometry_and_order(model, consts):
    assert FOOT_NAMES == ("FL", "FR", "HL", "HR")
    assert FOOT_SITES == tuple(f"{leg}_FOOT" for leg in FOOT_NAMES)
    signs = np.array([[1, 1], [1, -1], [-1, 1], [-1, -1]])
    for points in (consts.shoulders, consts.nominal_feet):
        assert points.shape == (4, 3)
        np.testing.assert_array_equal(np.sign(points[:, :2]), signs)
    # URDF numbers: hips at (±0.1946, ±0.0875), feet 0.0875 + 0.014 + 0.03745 + 0.008 out.
    np.testing.assert_allclose(np.abs(consts.shoulders[:, :2]), [[0.1946, 0.0875]] * 4,
                               atol=1e-6)
    np.testing.assert_allclose(np.abs(consts.nominal_feet[:, :2]), [[0.1946, 0.14695]] * 4,
                               atol=1e-6)
    np.testing.assert_allclose(consts.nominal_feet[:, 2], consts.foot_radius - 0.21, atol=1e-9)
    assert consts.com_height == pytest.approx(0.21, abs=1e-9)
    np.testing.assert_array_equal(consts.torque_limit, [2.7] * 12)
    assert isinstance(consts, RobotConstants) and solo12_constants() is consts


def test_standing_feet_on_ground(model, consts):
    data = _standing(model)
    np.testing.assert_allclose(data.subtree_com[0, 2], consts.com_height, atol=1e-12)
    np.testing.assert_allclose(model.key("standing").qpos, consts.qpos_standing)
    legs = consts.qpos_standing[7:].reshape(4, 3)
    np.testing.assert_allclose(legs[:, 0], 0.0)
    np.testing.assert_allclose(legs[:, 2], -2 * legs[:, 1])
    assert 0.7 < legs[0, 1] < 0.95 and legs[2, 1] == -legs[0, 1]
    for leg in FOOT_NAMES:
        foot = model.geom(f"{leg}_foot").id
        bottom = data.geom_xpos[foot, 2] - model.geom_size[foot, 0]
        assert abs(bottom) < 1e-3
        site = model.site(f"{leg}_FOOT").id
        np.testing.assert_allclose(data.geom_xpos[foot], data.site_xpos[site])
    for g in _robot_geoms(model):
        if model.geom_type[g] != mujoco.mjtGeom.mjGEOM_SPHERE:
            assert data.geom_xpos[g, 2] > 0.05  # only the feet are near the floor


# --- simulation --------------------------------------------------------------------------

@pytest.mark.parametrize("robot,kp,kd", [("solo12", 30.0, 0.3), ("go2", 200.0, 4.0)])
def test_pd_standing_holds(robot, kp, kd):
    """0.5 s of joint PD on the keyframe angles, torques clipped to the robot's limits: CoM
    within 2 cm, upright, at rest."""
    model, consts = load_model(robot), robot_constants(robot)
    data = _standing(model)
    q0 = consts.qpos_standing[7:]
    for _ in range(500):
        tau = kp * (q0 - data.qpos[7:]) - kd * data.qvel[6:]
        data.ctrl[:] = np.clip(tau, -consts.torque_limit, consts.torque_limit)
        mujoco.mj_step(model, data)
    assert abs(data.subtree_com[0, 2] - consts.com_height) < 0.02
    assert data.xmat[model.body(robot_spec(robot).base_body).id].reshape(3, 3)[2, 2] > 0.99
    assert np.abs(data.qvel).max() < 0.05


def test_fallen_robot_rests_on_floor(model):
    """Dropped upside down from 0.3 m with no torque: comes to rest above the floor."""
    data = _standing(model)
    data.qpos[2], data.qpos[3:7] = 0.3, [0, 1, 0, 0]
    for _ in range(1500):
        mujoco.mj_step(model, data)
    base = model.geom("base").id
    assert data.xmat[model.body("base_link").id].reshape(3, 3)[2, 2] < -0.9  # still upside down
    assert data.geom_xpos[base, 2] > model.geom_size[base, 2] - 2e-3  # box rests, ≤ 2 mm deep
    assert data.geom_xpos[_robot_geoms(model), 2].min() > 0.0
    assert np.abs(data.qvel).max() < 1e-2
    floor = model.geom("floor").id
    assert data.ncon > 0 and all(floor in (c.geom1, c.geom2) for c in data.contact)


# Go2: 60 steps, before a foot lifts off (at about step 62, where a 1e-7 difference moves
# the lift-off by a step and qpos then differ by 1e-3).
@pytest.mark.parametrize("robot,steps", [("solo12", 100), ("go2", 60)])
def test_mjx_matches_mujoco_c(robot, steps):
    """``steps`` mjx.step (float32) under the same joint PD from a perturbed keyframe vs
    mj_step (float64): qpos within 1e-4 (measured 3.7e-7 for Solo12, 2.5e-7 for Go2 on
    CPU). The PD's gains scale with the robot's mass (Go2: its URDF's joint ranges)."""
    import jax
    from mujoco import mjx

    model = load_model(robot)
    lim = robot_constants(robot).torque_limit
    kp = 30.0 * robot_constants(robot).mass / 2.5
    data = _standing(model)
    data.qpos[2] -= 0.002  # feet 2 mm in the floor: contact forces act from step one
    data.qvel[:6] = [0.1, 0.0, 0.0, 0.0, 0.2, 0.0]
    q0 = data.qpos[7:] + 0.1 * np.sin(np.arange(12))  # legs move towards other angles
    pd = lambda qpos, qvel, xp: xp.clip(kp * (q0 - qpos[7:]) - 0.01 * kp * qvel[6:], -lim, lim)
    mx, dx = mjx.put_model(model), mjx.put_data(model, data)

    def rollout(dx):
        def step(dx, _):
            dx = mjx.step(mx, dx.replace(ctrl=pd(dx.qpos, dx.qvel, jax.numpy)))
            return dx, dx.qpos

        return jax.lax.scan(step, dx, None, length=steps)[1]

    qpos_mjx = np.asarray(jax.jit(rollout)(dx))
    qpos_c = []
    for _ in range(steps):
        data.ctrl[:] = pd(data.qpos, data.qvel, np)
        mujoco.mj_step(model, data)
        qpos_c.append(data.qpos.copy())
    assert data.ncon > 0
    np.testing.assert_allclose(qpos_mjx, np.array(qpos_c), atol=1e-4)


# --- Go2: the same builder on another URDF ------------------------------------------------

@pytest.fixture(scope="module")
def go2():
    return load_model("go2"), robot_constants("go2")


@needs_urdf
def test_go2_regenerated_mjcf_matches_committed():
    from vnqp.robot.build import build_mjcf

    assert build_mjcf("go2") == ROBOTS["go2"].mjcf.read_text()


@needs_urdf
def test_go2_mass_and_limits_from_urdf(go2):
    """Total mass = the URDF's link masses (within 1 %: here to round-off); torque limits
    and joint ranges are the URDF's efforts and limits, joint by joint."""
    model, consts = go2
    masses = _urdf_link_masses("go2")
    assert consts.mass == pytest.approx(sum(masses), rel=1e-2)
    assert consts.mass == pytest.approx(sum(masses), rel=1e-12)
    from vnqp.robot.build import urdf_path

    joints = {j.get("name"): j.find("limit") for j in
              ElementTree.parse(urdf_path("go2")).getroot().iter("joint")}
    for i, name in enumerate(robot_spec("go2").joint_names):
        lim = joints[name]
        assert consts.torque_limit[i] == float(lim.get("effort"))
        np.testing.assert_allclose(model.jnt_range[model.joint(name).id],
                                   [float(lim.get("lower")), float(lim.get("upper"))])


def test_go2_names_and_geometry(go2):
    model, consts = go2
    spec = robot_spec("go2")
    assert spec.joint_names[:3] == ("FL_hip_joint", "FL_thigh_joint", "FL_calf_joint")
    assert spec.joint_names[6] == "RL_hip_joint"  # hind left is vnqp's HL
    assert model.nq == 19 and model.nu == 12 and model.nmesh == 0
    assert tuple(model.actuator(a).name for a in range(12)) == spec.joint_names
    assert len(_robot_geoms(model)) == 13
    assert 15.5 < consts.mass < 16.5 and consts.foot_radius == 0.022
    assert consts.com_height == pytest.approx(0.27, abs=1e-9)
    signs = np.array([[1, 1], [1, -1], [-1, 1], [-1, -1]])
    np.testing.assert_array_equal(np.sign(consts.nominal_feet[:, :2]), signs)
    # URDF: hips at x = ±0.1934 from the base, feet 0.0465 + 0.0955 out (shifted by the CoM)
    np.testing.assert_allclose(np.abs(consts.nominal_feet[:, 1]), 0.142, atol=1e-9)
    np.testing.assert_allclose(consts.shoulders[0, 0] - consts.shoulders[2, 0], 2 * 0.1934,
                               atol=1e-9)
    eig = np.linalg.eigvalsh(consts.inertia)
    assert eig.min() > 0.1 and np.allclose(consts.inertia, consts.inertia.T)


def test_go2_standing(go2):
    """Feet on the floor under the hips, knees within the URDF's range, CoM at 0.27 m (the
    joint PD holding it: test_pd_standing_holds)."""
    model, consts = go2
    data = _standing(model)
    np.testing.assert_allclose(data.subtree_com[1, 2], consts.com_height, atol=1e-12)
    legs = consts.qpos_standing[7:].reshape(4, 3)
    np.testing.assert_allclose(legs[:, 2], -2 * legs[:, 1])
    for j in range(12):
        lo, hi = model.jnt_range[j + 1]
        assert lo < consts.qpos_standing[7 + j] < hi
    for leg in FOOT_NAMES:
        foot = model.geom(f"{leg}_foot").id
        assert abs(data.geom_xpos[foot, 2] - model.geom_size[foot, 0]) < 1e-3
