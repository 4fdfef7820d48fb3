"""The whole-body controller on Solo12 in MJX against independent references: closed-form
polynomials, MuJoCo C kinematics, MuJoCo's contact forces, and a short closed loop of the one
rollout."""

from functools import partial

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from vnqp.gait import trot
from vnqp.ocp import OCPConfig
from vnqp.robot import FOOT_SITES, load_model, solo12_constants
from vnqp.sim import controller as ctl
from vnqp.sim.controller import ControllerConfig, controller_params
from vnqp.sim.impedance import leg_torques, swing_trajectory
from vnqp.sim.metrics import finalize
from vnqp.sim.mjx_plant import estimate, load_mjx_model, measured_foot_forces, refresh
from vnqp.sim.rollout import LOG_GROUPS, RolloutConfig, make_rollout
from vnqp.sim.scenario import make_scenario
from vnqp.sim.sources import ValueSource, tracking_source

ROBOT = solo12_constants()
GRAVITY = 9.81


def params_of(**kw):
    """The controller at 500 Hz on trot; no command ramp unless ``command_accel`` is given;
    the paper's 4-face pyramid unless ``friction_faces`` is (its QP compiles in about two
    thirds of the default 8-face one's time; the defaults' closed loop: tests/test_controller.py,
    tests/test_sim.py)."""
    kw.setdefault("command_accel", 0.0)
    kw.setdefault("friction_faces", 4)
    return controller_params(ControllerConfig(**kw), trot(), OCPConfig(), ROBOT)


@pytest.fixture(scope="module")
def sim():
    return load_mjx_model()


# --- swing trajectory ----------------------------------------------------------------------

def _poly_coeffs(n, conditions):
    """Coefficients a_0..a_n of Σ a_k s^k from [(s, derivative order, value)] (linear solve)."""
    A, b = [], []
    for s, order, value in conditions:
        row = [0.0] * (n + 1)
        for k in range(order, n + 1):
            row[k] = np.prod(np.arange(k, k - order, -1)) * s ** (k - order)
        A.append(row)
        b.append(value)
    return np.linalg.solve(np.array(A), np.array(b))


def test_swing_trajectory_matches_boundary_value_polynomials():
    """x/y: the quintic with p, ṗ, p̈ given at both ends; z: two cubics with z, ż given at
    liftoff, apex and touchdown; both solved here as linear systems. Velocities are d/dt."""
    with jax.enable_x64(True):
        p0, pf = np.array([0.10, -0.05, 0.016]), np.array([0.16, -0.02, 0.030])
        T, h = 0.2, 0.05
        apex = max(p0[2], pf[2]) + h
        s = np.linspace(0.0, 1.0, 41)
        pos, vel = jax.vmap(lambda si: swing_trajectory(jnp.asarray(p0), jnp.asarray(pf), si,
                                                        T, h))(jnp.asarray(s))
        pos, vel = np.asarray(pos), np.asarray(vel)
        for ax in (0, 1):
            a = _poly_coeffs(5, [(0, 0, p0[ax]), (0, 1, 0), (0, 2, 0),
                                 (1, 0, pf[ax]), (1, 1, 0), (1, 2, 0)])
            np.testing.assert_allclose(pos[:, ax], np.polyval(a[::-1], s), atol=1e-12)
            np.testing.assert_allclose(vel[:, ax], np.polyval(np.polyder(a[::-1]), s) / T,
                                       atol=1e-12)
        up = _poly_coeffs(3, [(0, 0, p0[2]), (0, 1, 0), (0.5, 0, apex), (0.5, 1, 0)])
        down = _poly_coeffs(3, [(0.5, 0, apex), (0.5, 1, 0), (1, 0, pf[2]), (1, 1, 0)])
        first = s < 0.5
        z_ref = np.where(first, np.polyval(up[::-1], s), np.polyval(down[::-1], s))
        vz_ref = np.where(first, np.polyval(np.polyder(up[::-1]), s),
                          np.polyval(np.polyder(down[::-1]), s)) / T
        np.testing.assert_allclose(pos[:, 2], z_ref, atol=1e-12)
        np.testing.assert_allclose(vel[:, 2], vz_ref, atol=1e-12)
        # End points and apex, stated directly.
        np.testing.assert_allclose(pos[0], p0, atol=1e-15)
        np.testing.assert_allclose(pos[-1], pf, atol=1e-15)
        np.testing.assert_allclose(pos[20, 2], apex, atol=1e-15)
        np.testing.assert_allclose(vel[[0, -1]], 0.0, atol=1e-12)
        assert abs(vel[20, 2]) < 1e-12
        # s outside [0, 1] holds the end points.
        np.testing.assert_allclose(swing_trajectory(jnp.asarray(p0), jnp.asarray(pf), 1.3, T,
                                                    h)[0], pf, atol=1e-15)


# --- state estimate vs MuJoCo C --------------------------------------------------------------

def _rpy_matrix(r, p, y):
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    return rz @ ry @ rx


def test_state_estimate_matches_mujoco_c():
    """Whole-body CoM (subtree_com), its velocity (mj_subtreeVel), base rpy (rebuilt
    rotation = xmat), world angular velocity and foot velocities (mj_objectVelocity), foot
    positions (site_xpos) and leg Jacobians (mj_jacSite), float64, to 1e-6."""
    mj = load_model()
    rng = np.random.default_rng(0)
    with jax.enable_x64(True):
        sim64 = load_mjx_model(mj)
        fn = jax.jit(lambda q, v: estimate(sim64, refresh(sim64, mjx_data(sim64, q, v))))
        data = mujoco.MjData(mj)
        base = mj.body("base_link").id
        for _ in range(3):
            qpos = np.array(mj.key("standing").qpos)
            qpos[:3] += rng.normal(0, 0.05, 3)
            quat = rng.normal(size=4)
            qpos[3:7] = quat / np.linalg.norm(quat)
            qpos[7:] += rng.normal(0, 0.3, 12)
            qvel = rng.normal(0, 1.0, 18)
            kin = jax.tree.map(np.asarray, fn(jnp.asarray(qpos), jnp.asarray(qvel)))
            data.qpos[:], data.qvel[:] = qpos, qvel
            mujoco.mj_forward(mj, data)
            mujoco.mj_subtreeVel(mj, data)
            np.testing.assert_allclose(kin.x[0:3], data.subtree_com[base], atol=1e-6)
            np.testing.assert_allclose(kin.x[6:9], data.subtree_linvel[base], atol=1e-6)
            np.testing.assert_allclose(_rpy_matrix(*kin.x[3:6]), data.xmat[base].reshape(3, 3),
                                       atol=1e-6)
            assert abs(kin.x[4]) <= np.pi / 2 and abs(kin.x[5]) <= np.pi
            vel6 = np.zeros(6)
            mujoco.mj_objectVelocity(mj, data, mujoco.mjtObj.mjOBJ_BODY, base, vel6, 0)
            np.testing.assert_allclose(kin.x[9:12], vel6[:3], atol=1e-6)
            for i, name in enumerate(FOOT_SITES):
                sid = mj.site(name).id
                np.testing.assert_allclose(kin.foot_pos[i], data.site_xpos[sid], atol=1e-6)
                mujoco.mj_objectVelocity(mj, data, mujoco.mjtObj.mjOBJ_SITE, sid, vel6, 0)
                np.testing.assert_allclose(kin.foot_vel[i], vel6[3:], atol=1e-6)
                # Sole point (sphere bottom) of the body the site rides on: v + ω × (−r ẑ).
                sole = vel6[3:] + np.cross(vel6[:3], [0.0, 0.0, -ROBOT.foot_radius])
                np.testing.assert_allclose(kin.sole_vel[i], sole, atol=1e-6)
                jacp = np.zeros((3, mj.nv))
                mujoco.mj_jacSite(mj, data, jacp, None, sid)
                np.testing.assert_allclose(kin.leg_jac[i], jacp[:, 6 + 3 * i: 9 + 3 * i],
                                           atol=1e-6)


def mjx_data(sim, qpos, qvel):
    from mujoco import mjx

    return mjx.make_data(sim.mx).replace(qpos=qpos, qvel=qvel)


# --- impedance law sign: commanded stance forces are MuJoCo's contact forces ----------------

@pytest.fixture(scope="module")
def standing(sim):
    """0.4 s standing at the keyframe with F commanded on each foot (held 2 physics steps);
    the mean MuJoCo contact force on each foot over the last 0.1 s, with and without the
    bias (gravity) compensation."""
    from mujoco import mjx

    w = ROBOT.mass * GRAVITY / 4
    # Weight shared equally, plus an inward ±1 N lateral pair (net force and moment zero).
    cmd = jnp.array([[0, -1, w], [0, 1, w], [0, -1, w], [0, 1, w]], jnp.float32)
    q0 = jnp.asarray(ROBOT.qpos_standing, jnp.float32)
    steps, last = 200, 50

    @jax.jit
    def run(use_bias):
        d = refresh(sim, mjx_data(sim, q0, jnp.zeros(18)))
        anchor = estimate(sim, d).foot_pos

        def step(d, _):
            d = refresh(sim, d)
            kin = estimate(sim, d)
            lt = leg_torques(kin.leg_jac, kin.foot_pos, kin.foot_vel, anchor, 0.0, cmd, 50.0,
                             2.0, ROBOT.torque_limit, use_bias * kin.leg_bias)
            d = d.replace(ctrl=lt.tau)
            d = mjx.step(sim.mx, mjx.step(sim.mx, d))
            return d, measured_foot_forces(sim, d)

        _, f = jax.lax.scan(step, d, None, length=steps)
        return jnp.mean(f[-last:], axis=0)

    return np.asarray(cmd), {b: np.asarray(run(jnp.float32(b))) for b in (1.0, 0.0)}


@pytest.mark.parametrize("use_bias", [1.0, 0.0], ids=["bias_comp", "paper_law"])
def test_standing_contact_forces_equal_commanded(standing, use_bias):
    cmd, meas = standing
    f = meas[use_bias]
    err = np.linalg.norm(f - cmd, axis=-1) / np.linalg.norm(cmd, axis=-1)
    assert np.all(err < 0.10), (f, cmd)
    if use_bias:  # settled (without it the leg weight lifts the base, lightly damped)
        # Independent of the controller: the floor carries the weight.
        np.testing.assert_allclose(f[:, 2].sum(), ROBOT.mass * GRAVITY, rtol=0.02)


def test_bias_compensation_tightens_the_force_match(standing):
    cmd, meas = standing
    err = {b: np.abs(meas[b] - cmd).max() for b in meas}
    assert err[1.0] < 0.05 * cmd[:, 2].max() and err[1.0] < err[0.0]


# --- closed loop --------------------------------------------------------------------------

PUSH = (0.5, 0.05, (0.0, 30.0, 0.0))  # start [s], duration [s], world force on the base [N]
NAN_AT = 0.3


def _nan_guard(src: ValueSource) -> ValueSource:
    """The tracking source, but NaN when the command exceeds 5 m/s (a broken source)."""
    def evaluate(x, phi, ctx):
        g, Vvv, aux = src.evaluate(x, phi, ctx)
        return jnp.where(ctx.v_cmd[0] > 5.0, jnp.nan, g), Vvv, aux

    return ValueSource(evaluate, src.init)


@pytest.fixture(scope="module")
def closed_loop(sim):
    """1 s of trot at 500 Hz, 5 robots: standing command, 0.3 m/s forward, a NaN initial
    state, a source that turns NaN at 0.3 s, a lateral push at 0.5 s."""
    cfg = RolloutConfig(steps=500, log_every=5, settle=0.5, log=LOG_GROUPS)
    fn = make_rollout(sim, params_of(), _nan_guard(tracking_source(ROBOT)), cfg)
    n = 5
    cmd_t = np.zeros((n, 2))
    cmd_t[:, 1] = 10.0
    cmd_v = np.zeros((n, 2, 2))
    cmd_v[1, :, 0] = 0.3
    cmd_t[3, 1], cmd_v[3, 1, 0] = NAN_AT, 9.0
    qpos0 = np.tile(ROBOT.qpos_standing, (n, 1))
    qpos0[2, 7] = np.nan
    sc = make_scenario(sim, n, cmd_time=cmd_t, cmd=cmd_v, pushes=[PUSH],
                       start=(jnp.asarray(qpos0, jnp.float32), jnp.zeros((n, 18))))
    on = jnp.arange(n)[:, None] == 4  # only robot 4 is pushed
    sc = sc._replace(push_force=jnp.where(on[..., None], sc.push_force, 0.0))
    res = fn(sc)
    fn(sc)
    assert fn._cache_size() == 1  # the second call does not retrace
    return jax.tree.map(np.asarray, res.log), finalize(res.acc), sc


def test_closed_loop_trots_without_falling(closed_loop):
    log, m, _ = closed_loop
    ok = [0, 1, 4]
    assert not m["fell"][ok].any() and not m["failed"][ok].any()
    assert np.all(np.abs(log.x[ok, :, 2] - 0.21) < 0.02)  # CoM height
    assert np.all(np.abs(log.x[:2, :, 3:5]) < 0.1)  # roll, pitch
    assert np.all(np.abs(log.x[4, :, 3:5]) < 0.3)  # pushed sideways by 30 N for 50 ms
    assert m["velocity_rmse"][0] < 0.05 and m["velocity_rmse"][1] < 0.15
    assert m["qp_failures"][ok].sum() == 0
    assert np.all(m["min_fz"][ok] >= 0.0)
    assert m["slip"][0] < 0.02  # trotting in place, 4 feet, 1 s (measured 7 mm)
    # The gait clock's contacts are followed: swing feet off the ground (after the first
    # touchdowns; measured 8 % of swing samples touch, at liftoff or an early touchdown),
    # stance feet carry the weight.
    late = log.t > 0.2
    c, cm = log.contact[ok][:, late], log.contact_meas[ok][:, late]
    assert np.mean(cm[~c]) < 0.15 and np.mean(cm[c]) > 0.9
    # Commanded forces are zero in swing and met by the floor in stance (±20 %, mean).
    fc, fm = log.forces[ok][:, late], log.forces_meas[ok][:, late]
    assert np.all(fc[~c] == 0.0)
    np.testing.assert_allclose(fm[c][:, 2].mean(), fc[c][:, 2].mean(), rtol=0.2)


def test_push_changes_velocity_by_the_impulse(closed_loop):
    """Over the first 18 ms of a 30 N push the CoM y-velocity grows by ≈ F Δt / m (the
    controller's reaction is slow by comparison)."""
    log, _, _ = closed_loop
    t0 = np.argmin(np.abs(log.t - 0.498))
    t1 = np.argmin(np.abs(log.t - 0.518))
    dv = log.x[4, t1, 7] - log.x[4, t0, 7]
    expected = PUSH[2][1] * (log.t[t1] - PUSH[0]) / ROBOT.mass
    assert dv == pytest.approx(expected, rel=0.25)
    assert abs(log.x[0, t1, 7] - log.x[0, t0, 7]) < 0.1 * expected


def test_nan_robots_are_flagged_and_logs_stay_finite(closed_loop):
    log, m, _ = closed_loop
    for field in log._fields:
        v = getattr(log, field)
        if v is not None and v.dtype.kind == "f":
            assert np.all(np.isfinite(v)), field
    assert m["failed"][2] and log.failed[2].all()  # NaN initial state: failed from the start
    assert m["failed"][3] and m["fell"][3]  # a failed robot counts as fallen
    assert not log.failed[3, log.t < NAN_AT].any() and log.failed[3, log.t > NAN_AT].all()
    assert np.all(log.tau[3, log.t > NAN_AT] == 0.0)  # frozen with zero torque
    np.testing.assert_array_equal(log.qpos[3, -1], log.qpos[3, -2])
    assert not m["failed"][[0, 1, 4]].any()


def test_accumulated_metrics_match_the_log(closed_loop):
    """With a fine log (every 5 control steps), the log-based RMSE after settling agrees with
    the full-rate accumulator."""
    log, m, _ = closed_loop
    after = log.t >= 0.5
    err = log.x[1, after, 6:8] - log.v_cmd[1, after]
    rmse_log = np.sqrt(np.mean(np.sum(err**2, axis=-1)))
    assert m["velocity_rmse"][1] == pytest.approx(rmse_log, rel=0.15)


def test_cycle_averaged_tracking_matches_the_log(closed_loop):
    """velocity_rmse_cycle: RMS over windows of one gait cycle (from the settling time) of
    the window-mean velocity error; with 1 s, settle 0.5 s and a 0.4 s cycle there is one
    window, [0.5, 0.9) s. Reference: the same mean from the log (every 5th step)."""
    log, m, _ = closed_loop
    win = (log.t >= 0.5 - 1e-9) & (log.t < 0.9 - 1e-9)
    for i in (0, 1):
        e = (log.x[i, win, 6:8] - log.v_cmd[i, win]).mean(axis=0)
        assert m["velocity_rmse_cycle"][i] == pytest.approx(np.linalg.norm(e), rel=0.1,
                                                            abs=2e-3)
    assert m["velocity_rmse_cycle"][1] <= m["velocity_rmse"][1] + 1e-6  # a mean's error


@pytest.mark.slow
def test_closed_loop_with_boxddp_source_trots(sim):
    """The receding-horizon BoxDDP value (no net) at 50 Hz, held between solves, drives 1 s of
    trot on MJX without a fall and tracks the command."""
    from vnqp.gait import contact_schedule
    from vnqp.ocp import gravity_compensation
    from vnqp.sim.sources import ddp_source, held

    gait, every = trot(), 10
    ocp = OCPConfig(horizon_cycles=1.0)
    horizon = ocp.horizon(gait)
    params = params_of()
    src = held(ddp_source(gait, ocp, params.shoulders, max_iterations=10,
                          shift=int(round(every * params.control_dt / ocp.dt))), every)
    fn = make_rollout(sim, params, src, RolloutConfig(steps=500, log_every=10))
    sc = make_scenario(sim, 2, v_cmd=[[0.0, 0.0], [0.3, 0.0]])
    us0 = gravity_compensation(contact_schedule(gait, 0.0, horizon, ocp.dt).contact,
                               ROBOT.mass)
    res = fn(sc, jnp.broadcast_to(us0.astype(jnp.float32), (2, horizon, 12)))
    m = finalize(res.acc)
    x = np.asarray(res.log.x)
    assert not m["fell"].any() and not m["failed"].any()
    assert np.all(np.abs(x[:, :, 2] - 0.21) < 0.03)
    assert m["velocity_rmse"][0] < 0.05 and m["velocity_rmse"][1] < 0.1


# --- the controller step on synthetic estimates -----------------------------------------------

def _standing_estimate(sim):
    d = refresh(sim, mjx_data(sim, jnp.asarray(ROBOT.qpos_standing, jnp.float32),
                              jnp.zeros(18)))
    return estimate(sim, d)


def _run_steps(params, est_of, steps, v_cmd, sensor=None, key=1):
    """The controller's outputs over ``steps`` steps on the estimates ``est_of(k)``."""
    src = tracking_source(ROBOT)
    cs = ctl.init(params, src, est_of(0), v_cmd, jax.random.PRNGKey(key), sensor=sensor)

    def one(cs, k):
        cs, out = ctl.step(params, src, cs, est_of(k), v_cmd, k)
        return cs, (out, cs.v_cmd)

    return jax.lax.scan(one, cs, jnp.arange(steps))[1]


@pytest.mark.slow  # ~30 s CPU: its own controller-step compile under a delay line
def test_estimate_latency_and_noise(sim):
    """With latency L the controller sees the estimate of L control steps ago (the first one
    until then); with noise σ the seen estimate differs from the delayed true one by N(0, σ²)
    per component (sample std within 10 % over 3000 samples)."""
    steps, lat, sigma = 250, 3, 0.01
    kin0 = _standing_estimate(sim)
    drift = jnp.arange(steps, dtype=jnp.float32)[:, None] * 1e-3 * jnp.arange(1, 13)

    def seen(params, sensor):
        out, _ = _run_steps(params, lambda k: kin0._replace(x=kin0.x + drift[k]), steps,
                            jnp.zeros(2), sensor)
        return out.x

    true = np.asarray(kin0.x + drift)
    run = jax.jit(partial(seen, params_of(latency_buffer=lat)))  # one compile for both
    delayed = np.asarray(run(ctl.SensorModel(jnp.zeros(12), jnp.asarray(lat, jnp.int32))))
    np.testing.assert_allclose(delayed[lat:], true[:-lat], atol=1e-6)
    np.testing.assert_allclose(delayed[:lat], np.broadcast_to(true[0], (lat, 12)), atol=1e-6)
    noisy = np.asarray(run(ctl.SensorModel(jnp.full(12, sigma), jnp.zeros((), jnp.int32))))
    err = noisy - true
    assert abs(err.mean()) < 3 * sigma / np.sqrt(err.size)
    assert err.std() == pytest.approx(sigma, rel=0.1)


def test_stance_anchor_follows_rolling_not_slip(sim):
    """A stance foot whose centre moves at v while its sole is still (rolling) keeps a
    zero impedance force: the target moves with it (anchor + k dt v, target velocity v).
    A sliding foot (sole moving with the centre) keeps its touchdown target; so does every
    foot with ``rolling_anchor=False``."""
    steps, dt = 40, 0.002  # within the first stance (0.2 s)
    kin0 = _standing_estimate(sim)
    v = jnp.asarray([0.1, -0.05, 0.0], jnp.float32)

    @jax.jit  # params a pytree, ``slide`` traced: cases 1 and 2 share one compile
    def run(params, slide):
        def est(k):
            feet_vel = jnp.broadcast_to(v, (4, 3))
            return kin0._replace(foot_pos=kin0.foot_pos + k * dt * v, foot_vel=feet_vel,
                                 sole_vel=jnp.where(slide, feet_vel, 0.0))

        out, _ = _run_steps(params, est, steps, jnp.zeros(2), key=0)
        return out.foot_des, out.contact

    k = np.arange(steps)[:, None, None]
    rolled = np.asarray(kin0.foot_pos)[None] + k * dt * np.asarray(v)
    for params, slide, expect in ((params_of(), False, rolled), (params_of(), True, None),
                                  (params_of(rolling_anchor=False), False, None)):
        des, contact = jax.tree.map(np.asarray, run(params, jnp.asarray(slide)))
        stance = contact[0]
        assert stance.any() and (contact == stance).all()
        want = np.broadcast_to(np.asarray(kin0.foot_pos), des.shape) if expect is None \
            else expect
        np.testing.assert_allclose(des[:, stance], want[:, stance], atol=1e-6)


def test_command_ramp_closed_form(sim):
    """``command_accel`` a: from rest the followed command is min(|v|, a dt (k+1)) along v
    after step k, then exactly v; with a = 0 it is v from the first step."""
    steps, dt, a = 120, 0.002, 1.5
    kin0 = _standing_estimate(sim)
    cmd = jnp.asarray([0.3, -0.2], jnp.float32)

    def run(params):
        return np.asarray(jax.jit(lambda: _run_steps(params, lambda k: kin0, steps, cmd,
                                                     key=0)[1])())

    ramp = run(params_of(command_accel=a))
    speed = np.minimum(np.linalg.norm(cmd), a * dt * (np.arange(steps) + 1))
    want = speed[:, None] * np.asarray(cmd) / np.linalg.norm(cmd)
    np.testing.assert_allclose(ramp, want, atol=1e-6)
    np.testing.assert_array_equal(run(params_of()), np.broadcast_to(np.asarray(cmd), (steps, 2)))
    # Smooth at the target: a finite gradient once the ramp has arrived.
    grad = jax.grad(lambda t: ctl.ramp_command(t, t, a, dt).sum())(cmd)
    assert np.all(np.isfinite(np.asarray(grad)))


@pytest.mark.slow  # ~2 min: a second model's collision layout and a float64 mjx.forward
def test_feet_on_obstacles_measure_the_terrain_force_like_mujoco_c():
    """With a box under the FL foot (top level with the floor) and one far away, every foot
    keeps all its terrain contacts, and the measured force on each foot (summed over the
    floor and the box, sign by geom order) equals MuJoCo C's contact forces once the robot
    has settled under a joint PD hold (float64, 1e-6 of the weight)."""
    from mujoco import mjx

    from vnqp.robot import MJCF_PATH

    mj0 = load_model()
    d0 = mujoco.MjData(mj0)
    mujoco.mj_resetDataKeyframe(mj0, d0, mj0.key("standing").id)
    mujoco.mj_forward(mj0, d0)
    fl = d0.site_xpos[mj0.site(FOOT_SITES[0]).id].copy()
    spec = mujoco.MjSpec.from_file(str(MJCF_PATH))
    floor = spec.geom("floor")
    for name, pos in (("under_fl", [fl[0], fl[1], -0.01]), ("far", [1.0, 0.0, 0.0125])):
        spec.worldbody.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_BOX, pos=pos,
                                size=[0.03, 0.03, 0.01 if name == "under_fl" else 0.0125],
                                contype=floor.contype, conaffinity=floor.conaffinity,
                                condim=floor.condim, friction=floor.friction)
    mj = spec.compile()
    with jax.enable_x64(True):
        sim_o = load_mjx_model(mj)
        assert all(len(c) == 3 for c in sim_o.foot_contacts)  # floor and both boxes
        d = mujoco.MjData(mj)
        mujoco.mj_resetDataKeyframe(mj, d, mj.key("standing").id)
        q_des = d.qpos[7:].copy()
        for _ in range(300):  # settle onto the terrain under a joint PD hold (0.3 s)
            d.ctrl[:] = 5.0 * (q_des - d.qpos[7:]) - 0.1 * d.qvel[6:]
            mujoco.mj_step(mj, d)
        mujoco.mj_forward(mj, d)
        dx = mjx.forward(sim_o.mx, mjx.put_data(mj, d))
        got = np.asarray(measured_foot_forces(sim_o, dx))
    ref = np.zeros((4, 3))
    for i in range(d.ncon):
        c = d.contact[i]
        f6 = np.zeros(6)
        mujoco.mj_contactForce(mj, d, i, f6)
        world = c.frame.reshape(3, 3).T @ f6[:3]  # on geom2, from geom1
        for k, leg in enumerate(("FL", "FR", "HL", "HR")):
            gid = mj.geom(f"{leg}_foot").id
            if c.geom2 == gid:
                ref[k] += world
            elif c.geom1 == gid:
                ref[k] -= world
    weight = float(mj.body_mass.sum()) * 9.81
    assert ref[0, 2] > 0.01 * weight  # the FL foot does press on the floor and the box
    np.testing.assert_allclose(got, ref, atol=1e-6 * weight)
