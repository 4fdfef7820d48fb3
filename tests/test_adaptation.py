"""The controller's robustness settings (issue 34, :class:`vnqp.sim.ControllerConfig`)
against independent references: the online carried-mass estimate against Newton's law on
a synthetic vertical motion and against the true mass of a heavier plant in the closed
loop; the friction pyramid's faces reach the QP."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vnqp.gait import trot
from vnqp.ocp import OCPConfig
from vnqp.robot import GRAVITY, solo12_constants
from vnqp.sim import ControllerConfig, controller_params
from vnqp.sim import controller as ctl

ROBOT = solo12_constants()


def _params(**kw):
    return controller_params(ControllerConfig(**kw), trot(), OCPConfig(), ROBOT)


def test_mass_estimate_follows_newtons_law():
    """A body of mass M = 1.28 m moving vertically (v_z = A sin ωt) under the force
    f = M (a + g) that moves it (a the discrete acceleration the estimate measures): the
    estimate starts at the robot's mass and converges to M (1e-4 relative after 10 time
    constants); a body past the bound is held at it."""
    p = _params(mass_adapt=0.2)
    m = float(p.qp.mass)
    dt, steps = p.control_dt, 1000  # 2 s = 10 time constants
    t = dt * np.arange(steps + 1)
    vz = 0.05 * np.sin(2 * np.pi * 2.5 * t)

    def run(M):
        a = np.diff(vz) / dt
        f = M * (a + GRAVITY)  # f[k] acts over step k → k+1

        def body(load, inp):
            v_next, f_k = inp
            load = ctl.adapt_mass(p, load._replace(last_force=f_k), v_next)
            return load, load.mass

        load0 = ctl.initial_load(p, jnp.zeros(12).at[8].set(vz[0]))
        _, mass = jax.lax.scan(body, load0, (jnp.asarray(vz[1:]), jnp.asarray(f)))
        return np.asarray(mass)

    with jax.enable_x64(True):
        mass = run(1.28 * m)
        assert mass[0] == pytest.approx(m, rel=0.01)  # starts at the robot's
        assert mass[-1] == pytest.approx(1.28 * m, rel=1e-4)
        assert run(3.0 * m)[-1] == pytest.approx(1.8 * m, rel=1e-9)  # mass_max


def test_friction_faces_reach_the_qp():
    assert _params().qp.faces == 4
    assert _params(friction_faces=8).qp.faces == 8
    with pytest.raises(ValueError, match="friction_faces"):
        _params(friction_faces=6 + 1)


@pytest.mark.slow  # ~40 s on 2 busy cores (a 3 s closed loop compiled with the ValueNet)
def test_mass_estimate_finds_the_plants_mass_in_the_closed_loop():
    """The committed trot net on the centroidal model of a robot 30 % heavier than the
    controller's (mass and inertia), trotting in place for 3 s at 500 Hz with the mass
    estimate (τ = 0.3 s): the estimate, averaged over the last gait cycle, is the plant's
    true mass within 3 %."""
    from vnqp.sim import CentroidalPlant, valuenet_source
    from vnqp.valuenet import load_checkpoint
    from vnqp.valuenet.committed import committed_checkpoint

    ck = load_checkpoint(committed_checkpoint("trot"))
    heavy = dataclasses.replace(ROBOT, mass=1.3 * ROBOT.mass,
                                inertia=1.3 * np.asarray(ROBOT.inertia))
    plant = CentroidalPlant(heavy)
    src = valuenet_source(ck.params)
    params = _params(command_accel=0.0, mass_adapt=0.3)
    v = jnp.zeros(2)

    def loop():
        s = plant.init(plant.standing(1)[0])
        s, est = plant.observe(s)
        cs = ctl.init(params, src, est, v, jax.random.PRNGKey(0))

        def body(carry, k):
            s, cs = carry
            s, est = plant.observe(s)
            cs, out = ctl.step(params, src, cs, est, v, k)
            return (plant.step(s, out, jnp.zeros(3), params.control_dt), cs), out.mass

        return jax.lax.scan(body, (s, cs), jnp.arange(1500))[1]

    mass = np.asarray(jax.jit(loop)())
    assert mass[0] == pytest.approx(ROBOT.mass, rel=0.02)
    assert np.mean(mass[-200:]) == pytest.approx(heavy.mass, rel=0.03)


def test_latency_compensation_predicts_the_current_velocity():
    """A body under constant forces (the centroidal model's own dynamics, integrated finely
    over 10 ms): the estimate delayed by 10 ms and predicted 10 ms ahead with those forces
    has the current CoM velocity (1e-9) and position (to ½ a T², the explicit step's error),
    and most of the angular velocity's change."""
    from vnqp.dynamics import CentroidalParams, centroidal_dynamics

    p = _params(latency_compensation=0.01)
    with jax.enable_x64(True):
        x0 = jnp.zeros(12).at[2].set(0.21).at[6].set(0.3).at[10].set(0.2)
        feet = jnp.asarray(ROBOT.nominal_feet).at[:, 2].set(0.0)
        forces = jnp.zeros((4, 3)).at[:, 2].set([8.0, 5.0, 5.0, 8.0]).at[:, 0].set(1.0)
        fine = CentroidalParams(jnp.asarray(float(p.qp.mass)),
                                jnp.linalg.inv(jnp.asarray(p.qp.inertia, jnp.float64)), feet,
                                1e-5)
        # The feet stay put while the CoM moves: integrate the moment arms too.
        x = jax.lax.fori_loop(0, 1000, lambda i, x: centroidal_dynamics(
            x, forces.reshape(12), fine), x0)
        pred = ctl.predict_estimate(p, p.qp, x0, forces, feet)
        acc = jnp.sum(forces, 0) / p.qp.mass - jnp.array([0.0, 0.0, GRAVITY])
        np.testing.assert_allclose(pred[6:9], x[6:9], atol=1e-9)
        assert float(jnp.max(jnp.abs(x0[6:9] - x[6:9]))) > 0.009  # the delay's error
        np.testing.assert_allclose(pred[:3], x[:3] - 0.5 * 0.01 ** 2 * acc, atol=1e-7)
        # ω: the moment arms move with the CoM over T (second order): within 20 % of the
        # delay's error.
        err = lambda a: float(jnp.max(jnp.abs(a[9:12] - x[9:12])))  # noqa: E731
        assert err(pred) < 0.2 * err(x0), (err(pred), err(x0))


def test_plan_feedback_moves_the_swing_footholds_with_the_measured_velocity():
    """One control step from a state whose measured velocity is 0.5 m/s off the plan's:
    with ``plan_feedback`` r the planned velocity moves by min(1, r dt) of the difference
    and a swing foot's next foothold with it as Raibert's heuristic places it (DESIGN §2,
    a closed form of the plan's relaxation, 2 %); the stance feet stay where they stand."""
    from vnqp.gait.pattern import K_RAIBERT, V_ALPHA
    from vnqp.sim import ValueSource

    src = ValueSource(lambda x, phi, ctx: (jnp.zeros(6), jnp.eye(6), ctx.aux),
                      lambda aux, dtype: jnp.zeros(()))
    x = jnp.zeros(12).at[2].set(0.21)
    est = ctl.Estimate(x, jnp.asarray(ROBOT.nominal_feet).at[:, 2].set(ROBOT.foot_radius),
                       jnp.zeros((4, 3)), jnp.zeros((4, 3)))
    pushed = est._replace(x=x.at[6].set(0.5))

    def one(p):
        cs = ctl.init(p, src, est, jnp.zeros(2), jax.random.PRNGKey(0))
        return ctl.step(p, src, cs, pushed, jnp.zeros(2), jnp.zeros((), jnp.int32))[1]

    off, on = (one(_params(command_accel=0.0, plan_feedback=r)) for r in (0.0, 100.0))
    a = min(1.0, 100.0 * 0.002)
    np.testing.assert_allclose(on.vel_plan - off.vel_plan, [0.5 * a, 0, 0], atol=1e-7)
    gait = trot()
    swing = ~np.asarray(on.contact)
    assert swing.any() and not swing.all()
    # The pattern generator carries the planned velocity to the touchdown (t_swing away),
    # relaxing it towards the command (0) by (1 − v_α) a knot: the CoM there moves by the
    # sum of the relaxed velocity, and the heuristic adds (t_stance / 2 − k) v_touchdown.
    n = round((1 - gait.stance_fraction) * gait.cycle / 0.004)
    decay = (1 - V_ALPHA) ** np.arange(n + 1)
    dv = 0.5 * a
    shift = dv * (0.004 * decay[:n].sum()
                  + (0.5 * gait.stance_fraction * gait.cycle - K_RAIBERT) * decay[n])
    d = np.asarray(on.plan_feet - off.plan_feet)
    np.testing.assert_allclose(d[swing, 0], shift, rtol=0.02)  # knot rounding
    np.testing.assert_allclose(d[~swing], 0.0, atol=1e-7)
