"""Randomised plants (vnqp.sim.scenario.ScenarioConfig, issue 34) against independent
references: the draw against its ranges; each model field against a closed form or a
physical effect in MJX (a robot on friction 0.2 slides under a side force that one on 1.0
holds; a payload adds its weight to the measured foot forces; a soft contact sinks; the
actuators, damping and armature scale as drawn); MJX under vmap against MuJoCo C for the
same drawn fields."""

from types import SimpleNamespace

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from vnqp.robot import load_model, solo12_constants
from vnqp.sim.mjx_plant import load_mjx_model, randomized_model
from vnqp.sim.scenario import FACTORS, ScenarioConfig

ROBOT = solo12_constants()
G = 9.81
FULL = dict(friction=[0.3, 1.2], payload=[-0.1, 0.4], payload_offset=0.02, strength=[0.7, 1.1],
            contact_softness=[0.0, 1.0], contact_timeconst=[0.02, 0.05], damping=[0.0, 0.2],
            armature=[0.5, 2.0], latency=[0.0, 0.01], push_impulse=[0.0, 3.0],
            push_time=[1.0, 8.0], command_speed=[0.0, 1.0])


# --- the draw ----------------------------------------------------------------------------

def test_draw_is_seeded_within_its_ranges_and_one_range_leaves_the_others():
    sc = ScenarioConfig(robots=500, seed=3, **FULL)
    d = sc.draw(max_speed=0.6)
    assert set(d) == set(FACTORS)
    for name in ("friction", "payload", "strength", "contact_softness", "contact_timeconst",
                 "damping", "armature", "latency", "push_impulse", "push_time"):
        lo, hi = FULL[name]
        assert lo <= d[name].min() and d[name].max() <= hi, name
        # uniform: 500 draws cover the range to within 2 % at both ends
        assert d[name].min() < lo + 0.02 * (hi - lo) and d[name].max() > hi - 0.02 * (hi - lo)
    assert np.abs(d["payload_x"]).max() <= 0.02 and np.abs(d["payload_y"]).max() <= 0.02
    assert d["command_speed"].max() <= 0.6
    again = ScenarioConfig(robots=500, seed=3, **FULL).draw(0.6)
    assert all(np.array_equal(d[k], again[k]) for k in d)
    # without a friction range the other factors' draws are the same numbers
    fewer = ScenarioConfig(robots=500, seed=3, **{**FULL, "friction": []}).draw(0.6)
    assert "friction" not in fewer
    assert all(np.array_equal(d[k], fewer[k]) for k in fewer)


@pytest.mark.parametrize("field,value,needle", [
    ("friction", [0.0, 1.0], "eval.scenario.friction"),
    ("contact_softness", [0.0, 1.5], "eval.scenario.contact_softness"),
    ("payload", [0.4, 0.1], "eval.scenario.payload"),
    ("latency", [0.01], "eval.scenario.latency"),
    ("push_duration", 0.0, "eval.scenario.push_duration"),
    ("robots", -1, "eval.scenario.robots")])
def test_validate_names_the_bad_field(field, value, needle):
    with pytest.raises(ValueError, match=needle.replace(".", r"\.")):
        ScenarioConfig(**{field: value}).validate()


def test_payload_fields_move_the_robots_mass_and_com_as_a_point_mass():
    """MuJoCo C's whole-robot mass and CoM (subtree_com of the world) of the randomised
    model equal the nominal robot plus a point mass m_p at the base's CoM + offset."""
    model = load_model("solo12")
    plant = load_mjx_model(model)
    draw = {"payload": np.array([0.4, -0.1]), "payload_x": np.array([0.02, -0.015]),
            "payload_y": np.array([-0.01, 0.02])}
    fields = plant.randomized(draw)
    assert set(fields) == {"body_mass", "body_ipos", "body_inertia", "body_subtreemass"}
    data = mujoco.MjData(model)
    data.qpos[:] = model.key("standing").qpos
    mujoco.mj_forward(model, data)
    M, c0 = ROBOT.mass, data.subtree_com[0].copy()
    base_com = data.xipos[plant.base_body].copy()
    R = data.xmat[plant.base_body].reshape(3, 3)
    for i in range(2):
        m = randomized_model(model, fields, i)
        d = mujoco.MjData(m)
        d.qpos[:] = data.qpos
        mujoco.mj_forward(m, d)
        mp = draw["payload"][i] * M
        off = R @ np.array([draw["payload_x"][i], draw["payload_y"][i], 0.0])
        np.testing.assert_allclose(np.sum(m.body_mass), M + mp, rtol=1e-12)
        np.testing.assert_allclose(d.subtree_com[0], (M * c0 + mp * (base_com + off)) / (M + mp),
                                   atol=1e-12)


def test_unstable_damping_is_refused_naming_the_field():
    """Solo12's knee (~6e-4 kg m²) at 1 ms: damping 2 N m s/rad (the issue's Go2-sized
    range) is beyond MuJoCo's explicit-damping limit; Go2 takes it."""
    with pytest.raises(ValueError, match="eval.scenario.damping"):
        load_mjx_model().randomized({"damping": np.array([0.1, 2.0])})
    go2 = load_mjx_model(robot="go2").randomized({"damping": np.array([2.0])})
    assert go2["dof_damping"][0, 6:].tolist() == [2.0] * 12


# --- each field in MJX -------------------------------------------------------------------

# Robots of one batch: (draw overrides, side force on the base [N] as a fraction of the
# robot's weight). Every factor is given for every robot (nominal where not varied).
NOMINAL = dict(friction=0.6, payload=0.0, payload_x=0.0, payload_y=0.0, strength=1.0,
               contact_softness=0.0, contact_timeconst=0.02, damping=0.0, armature=1.0)
CASES = [({}, 0.0),
         ({"friction": 0.2}, 0.35),
         ({"friction": 1.0}, 0.35),
         ({"payload": 0.4, "payload_x": 0.02, "payload_y": -0.02}, 0.0),
         ({"contact_softness": 1.0, "contact_timeconst": 0.05}, 0.0),
         ({"strength": 0.7, "damping": 0.2, "armature": 2.0}, 0.0)]
STEPS = 300  # 0.3 s at 1 kHz
KP, KD = 20.0, 0.5  # joint PD holding the standing pose [N m/rad], [N m s/rad]


def _pd(q0, qpos, qvel, xp):
    return xp.clip(KP * (q0 - qpos[7:]) - KD * qvel[6:], -ROBOT.torque_limit, ROBOT.torque_limit)


DRAWN = 3  # robots drawn from the full distribution, after the CASES (the MuJoCo C check)


@pytest.fixture(scope="module")
def batch():
    """The CASES and DRAWN robots drawn from FULL on the MJX plant under the rollout's
    per-robot fields (``with_fields``), the joints held by a PD, for STEPS physics steps: foot
    positions, measured foot forces, actuator forces and controls, passive forces and joint
    velocities, the mass matrix, every step's qpos. One compiled batch for all the tests."""
    plant = load_mjx_model()
    draw = {k: np.array([{**NOMINAL, **c}[k] for c, _ in CASES]) for k in NOMINAL}
    drawn = ScenarioConfig(robots=DRAWN, seed=1, **FULL).draw(0.6)
    draw = {k: np.concatenate([v, drawn[k]]) for k, v in draw.items()}
    fields = {k: jnp.asarray(v, jnp.float32) for k, v in plant.randomized(draw).items()}
    side = jnp.asarray([[0.0, f * ROBOT.mass * G, 0.0] for _, f in CASES] + [[0.0] * 3] * DRAWN,
                       jnp.float32)
    q0 = jnp.asarray(plant.mj.key("standing").qpos[7:], jnp.float32)

    def one(f, push):
        p = plant.with_fields(f)
        d = p.init(tuple(a[0] for a in plant.standing(1)))
        qM0 = mjx.full_m(p.mx, mjx.forward(p.mx, d))  # at the keyframe

        def step(d, _):
            tau = _pd(q0, d.qpos, d.qvel, jnp)
            d = p.step(d, SimpleNamespace(tau=tau), push, p.timestep)
            return d, d.qpos

        d, qpos = jax.lax.scan(step, d, None, length=STEPS)
        d = mjx.forward(p.mx, d)
        return dict(feet=d.site_xpos[jnp.asarray(p.foot_sites)],
                    forces=p.contact_forces(d), act=d.actuator_force, ctrl=d.ctrl,
                    passive=d.qfrc_passive, qvel=d.qvel, qM0=qM0,
                    mass=jnp.sum(p.mx.body_mass), qpos=qpos)

    out = jax.jit(jax.vmap(one))(fields, side)
    start = plant.mj.key("standing").qpos
    m = mujoco.MjData(plant.mj)
    m.qpos[:] = start
    mujoco.mj_forward(plant.mj, m)
    feet0 = np.array([m.site_xpos[s] for s in plant.foot_sites])
    return jax.tree.map(np.asarray, out), feet0, draw, fields, plant


def test_low_friction_slides_where_high_friction_holds(batch):
    """A side force of 0.35 m g on the base: on friction 0.2 the feet must slide (the floor
    holds at most 0.2 m g), on 1.0 they hold (the base comes to rest as the legs' PD takes
    the load). Measured after 0.3 s: base velocity 0.14 against 0.022 m/s, mean foot travel
    44 against 10 mm (the nominal robot, no side force: 0.00 m/s, 4 mm of settling)."""
    out, feet0, *_ = batch
    vy = out["qvel"][:, 1]
    travel = np.linalg.norm(out["feet"][:, :, :2] - feet0[None, :, :2], axis=-1).mean(-1)
    assert vy[1] > 0.1, vy
    assert abs(vy[2]) < 0.05 and abs(vy[0]) < 0.01, vy
    assert travel[1] > 0.03 and travel[2] < 0.015, travel


def test_payload_adds_its_weight_to_the_measured_foot_forces(batch):
    """Standing still after 0.3 s, the feet carry the robot's weight: (M + m_p) g within 2 %
    (the nominal robot: M g)."""
    out, _, draw, *_ = batch
    weight = out["forces"][:, :, 2].sum(-1)
    np.testing.assert_allclose(weight[0], ROBOT.mass * G, rtol=0.02)
    np.testing.assert_allclose(weight[3], ROBOT.mass * (1 + draw["payload"][3]) * G, rtol=0.02)
    np.testing.assert_allclose(out["mass"][3], ROBOT.mass * 1.4, rtol=1e-5)


def test_soft_contact_sinks_the_feet(batch):
    """Foot sphere centres under the robot's weight: the model's contact sinks them < 1 mm
    below their radius, the softest drawn contact (SOFT_SOLIMP, solref 0.05 s) > 8 mm."""
    out, *_ = batch
    sink = ROBOT.foot_radius - out["feet"][:, :, 2].mean(-1)
    assert sink[0] < 1e-3, sink
    assert sink[4] > 8e-3, sink


def test_strength_damping_and_armature_are_the_drawn_ones(batch):
    """Actuator force = strength × ctrl (exact up to float32); passive joint force = −damping ×
    joint velocity; the mass matrix's leg diagonal = the nominal's + (factor − 1) × armature."""
    out, _, draw, _, plant = batch
    np.testing.assert_allclose(out["act"][5], 0.7 * out["ctrl"][5], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(out["act"][0], out["ctrl"][0], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(out["passive"][5, 6:], -0.2 * out["qvel"][5, 6:], rtol=1e-4,
                               atol=1e-7)
    assert np.abs(out["passive"][5, 6:]).max() > 1e-5  # the joints moved
    arm = plant.mj.dof_armature[6:]
    assert arm.min() > 0
    # the same pose (the keyframe): the diagonals differ by (2 − 1) × armature, nothing else
    d5 = np.diag(out["qM0"][5]) - np.diag(out["qM0"][0])
    np.testing.assert_allclose(d5[6:], arm, rtol=1e-3, atol=1e-7)
    np.testing.assert_allclose(d5[:6], 0.0, atol=1e-6)


def test_mjx_matches_mujoco_c_for_the_same_drawn_fields(batch):
    """Every factor drawn for 3 robots (ScenarioConfig, the issue's ranges): their first 100
    MJX steps in the batch (float32, the per-robot fields under vmap) vs mj_step (float64) on
    the C model with the same fields (``randomized_model``), the joints under the same PD:
    qpos within 1e-5 (measured ≤ 1e-6), where the drawn models move the robot 1.7-1.9 cm
    from the nominal's."""
    out, _, _, fields, plant = batch
    model = plant.mj
    q0 = model.key("standing").qpos[7:].copy()
    steps = 100
    fields = jax.tree.map(np.asarray, fields)

    def c_run(m):
        d = mujoco.MjData(m)
        d.qpos[:] = model.key("standing").qpos
        qs = []
        for _ in range(steps):
            d.ctrl[:] = _pd(q0, d.qpos, d.qvel, np)
            mujoco.mj_step(m, d)
            qs.append(d.qpos.copy())
        assert d.ncon > 0
        return np.array(qs)

    nominal = c_run(model)
    for i in range(len(CASES), len(CASES) + DRAWN):
        qs = c_run(randomized_model(model, fields, i))
        qpos_mjx = out["qpos"][i, :steps]
        err = np.abs(qpos_mjx - qs).max()
        np.testing.assert_allclose(qpos_mjx, qs, atol=1e-5, err_msg=f"robot {i}")
        # the drawn model moves the robot far more than MJX and C differ
        assert np.abs(qs - nominal).max() > 10 * err


# --- the public controller's plant check ---------------------------------------------------

def _lighter(scale: float, robot: str = "solo12"):
    """vnqp's model of ``robot`` with every body's mass (and inertia) times ``scale``."""
    m = load_model(robot)
    m.body_mass[:] *= scale
    m.body_inertia[:] *= scale
    return m


def test_plant_check_names_a_5_percent_lighter_plant_and_nothing_on_vnqps_own():
    from vnqp.sim.public import plant_differences, plant_layout

    for robot in ("solo12", "go2"):
        own = load_model(robot)
        assert plant_differences(own, plant_layout(own, robot), robot) == []
        light = _lighter(0.95, robot)
        found = plant_differences(light, plant_layout(light, robot), robot)
        assert len(found) == 1 and found[0].startswith("total mass") and "-5.0 %" in found[0]
    # another foot, other torque limits, another time step: one sentence each
    m = load_model("solo12")
    for g in range(m.ngeom):
        if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_SPHERE and m.geom_size[g, 0] < 0.02:
            m.geom_size[g, 0] += 0.004
    m.actuator_ctrlrange[:] *= 0.8
    m.opt.timestep = 0.002
    found = plant_differences(m, plant_layout(m, "solo12"), "solo12")
    assert [f.split(" ")[0] for f in found] == ["foot", "actuator", "time"], found


def test_controller_warns_once_per_quantity_and_stands_the_plants_feet_on_the_floor():
    """Controller.load on a 5 % lighter Solo12: one PlantWarning naming the mass; on vnqp's
    own model none, and standing_qpos is the keyframe. On a plant with 4 mm larger feet,
    standing_qpos raises the base 4 mm (its feet on the floor, MuJoCo C)."""
    import warnings

    from vnqp.sim.public import Controller, PlantWarning

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        c = Controller.load("trot", plant=load_model("solo12"))
    assert not [w for w in caught if issubclass(w.category, PlantWarning)]
    np.testing.assert_array_equal(c.standing_qpos, load_model("solo12").key("standing").qpos)
    with pytest.warns(PlantWarning, match="total mass") as caught:
        Controller.load("trot", plant=_lighter(0.95))
    assert len([w for w in caught if issubclass(w.category, PlantWarning)]) == 1
    big = load_model("solo12")
    feet = [big.geom(f"{leg}_foot").id for leg in ("FL", "FR", "HL", "HR")]
    big.geom_size[feet, 0] += 0.004
    with pytest.warns(PlantWarning, match="foot radius"):
        c = Controller.load("trot", plant=big)
    np.testing.assert_allclose(c.standing_qpos[2] - ROBOT.qpos_standing[2], 0.004, atol=1e-9)
    d = mujoco.MjData(big)
    d.qpos[:] = c.standing_qpos
    mujoco.mj_kinematics(big, d)
    np.testing.assert_allclose(d.geom_xpos[feet, 2] - big.geom_size[feet, 0], 0.0, atol=1e-6)


def test_settle_phase_holds_the_standing_pose_on_a_soft_floor():
    """ctrl.stand for 0.5 s in MuJoCo C on Solo12 with the softest drawn contact
    (contact_softness 1, solref 0.05 s): the joints stay within 0.05 rad of the standing
    angles, the base within 2.5 cm of its start (the soft floor sinks it ~1-2 cm) and at
    rest (|v| < 0.05 m/s)."""
    from vnqp.sim.public import Controller

    model = load_model("solo12")
    plant = load_mjx_model(model)
    fields = plant.randomized({"contact_softness": np.array([1.0]),
                               "contact_timeconst": np.array([0.05])})
    soft = randomized_model(model, fields, 0)
    ctrl = Controller.load("trot", plant=soft)
    d = mujoco.MjData(soft)
    d.qpos[:] = ctrl.standing_qpos
    for _ in range(round(0.5 / ctrl.dt)):
        d.ctrl[:] = np.asarray(ctrl.stand(d.qpos, d.qvel))
        for _ in range(round(ctrl.dt / soft.opt.timestep)):
            mujoco.mj_step(soft, d)
    np.testing.assert_allclose(d.qpos[7:], ROBOT.qpos_standing[7:], atol=0.05)
    assert abs(d.qpos[2] - ctrl.standing_qpos[2]) < 0.025
    assert np.abs(d.qvel[:3]).max() < 0.05
