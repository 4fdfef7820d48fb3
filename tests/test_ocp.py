"""BoxDDP and the centroidal OCP against independent references.

References: central finite differences (float64) for the model's and cost's derivatives and
for the value function (re-solved optimal cost); a NumPy Riccati recursion on a linear-
quadratic problem; the gradient of the total cost through the rollout (jax.grad, no DDP
code) for the box-QP optimality conditions.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vnqp.dynamics import CentroidalParams, centroidal_dynamics, linearize
from vnqp.gait import bound, trot
from vnqp.ocp import (
    BoxDDPOptions,
    OCPConfig,
    Status,
    boxddp,
    force_bounds,
    make_problem,
    solve,
    trajectory_cost,
)
from vnqp.robot import solo12_constants

ROBOT = solo12_constants()
OCP = OCPConfig()


@pytest.fixture(scope="module")
def x64():
    with jax.enable_x64(True):
        yield


def _x0(dtype, seed=0, scale=1.0):
    """Standing at 0.21 m plus a small deterministic perturbation (DESIGN §2 ranges)."""
    rng = np.random.default_rng(seed)
    lim = np.array([0.02, 0.02, 0.02, 0.1, 0.1, 0.1, 0.3, 0.3, 0.3, 0.5, 0.5, 0.5])
    x = np.zeros(12)
    x[2] = 0.21
    x += scale * rng.uniform(-1, 1, 12) * lim
    return jnp.asarray(x, dtype)


def _central_jacobian(f, x, eps):
    cols = []
    for i in range(x.size):
        e = np.zeros_like(x)
        e[i] = eps
        cols.append((np.asarray(f(x + e)) - np.asarray(f(x - e))) / (2 * eps))
    return np.stack(cols, axis=-1)


# --- model and cost derivatives -----------------------------------------------------------


def test_dynamics_jacobians_match_finite_differences(x64):
    rng = np.random.default_rng(1)
    x = np.asarray(_x0(jnp.float64, 1))
    u = rng.uniform(-5, 15, 12)
    feet = ROBOT.nominal_feet + np.array([0.0, 0.0, 0.21]) + rng.normal(0, 0.02, (4, 3))
    p = CentroidalParams(ROBOT.mass, jnp.linalg.inv(ROBOT.inertia), jnp.asarray(feet), OCP.dt)
    fx, fu = linearize(jnp.asarray(x), jnp.asarray(u), p)
    fx_fd = _central_jacobian(lambda x_: centroidal_dynamics(jnp.asarray(x_), u, p), x, 1e-6)
    fu_fd = _central_jacobian(lambda u_: centroidal_dynamics(x, jnp.asarray(u_), p), u, 1e-6)
    np.testing.assert_allclose(fx, fx_fd, atol=1e-8)
    np.testing.assert_allclose(fu, fu_fd, atol=1e-8)
    # The physically right moment sign: a foot ahead of the CoM pushing up pitches nose-up
    # (negative rotation about +y).
    up = np.zeros(12)
    up[2] = 10.0
    p1 = p._replace(foot_pos=jnp.asarray(np.tile([0.2, 0.0, 0.0], (4, 1))))
    x1 = np.zeros(12)
    x1[2] = 0.21
    omega_y = centroidal_dynamics(jnp.asarray(x1), jnp.asarray(up), p1)[10]
    assert omega_y < 0


def test_cost_derivatives_match_finite_differences(x64):
    ocp = make_problem(trot(), _x0(jnp.float64), jnp.array([0.3, 0.1]), OCP, horizon=20)
    rng = np.random.default_rng(2)
    us = rng.uniform(0, 10, (20, 12))
    xs = np.asarray(ocp.x_ref) + rng.normal(0, 0.05, (21, 12))

    def total(z):
        return trajectory_cost(ocp, jnp.asarray(z[: 21 * 12].reshape(21, 12)),
                               jnp.asarray(z[21 * 12:].reshape(20, 12)))

    z = np.concatenate([xs.ravel(), us.ravel()])
    grad = np.asarray(jax.grad(total)(jnp.asarray(z)))
    grad_fd = _central_jacobian(lambda z_: total(z_)[None], z, 1e-6)[0]
    np.testing.assert_allclose(grad, grad_fd, rtol=1e-7, atol=1e-6)


# --- linear-quadratic problem: LQR optimum in one iteration -------------------------------


def _riccati(A, B, c, Q, R, Qf, x_ref, x0, T):
    """NumPy finite-horizon LQR for x' = A x + B u + c, cost ½|x − x̂|²_Q + ½|u|²_R."""
    P, p = Qf.copy(), -Qf @ x_ref[T]
    Ps, ps, Ks, ks = [P], [p], [], []
    for t in reversed(range(T)):
        Qxx = Q + A.T @ P @ A
        Quu = R + B.T @ P @ B
        Qux = B.T @ P @ A
        qx = -Q @ x_ref[t] + A.T @ (P @ c + p)
        qu = B.T @ (P @ c + p)
        K = -np.linalg.solve(Quu, Qux)
        k = -np.linalg.solve(Quu, qu)
        P = Qxx + Qux.T @ K
        P = 0.5 * (P + P.T)
        p = qx + Qux.T @ k
        Ps.insert(0, P)
        ps.insert(0, p)
        Ks.insert(0, K)
        ks.insert(0, k)
    xs, us = [x0], []
    for t in range(T):
        u = ks[t] + Ks[t] @ xs[-1]
        us.append(u)
        xs.append(A @ xs[-1] + B @ u + c)
    return np.array(xs), np.array(us), np.array(Ps), np.array(ps)


def test_lq_problem_reaches_lqr_optimum_in_one_iteration(x64):
    T = 40
    x0 = np.asarray(_x0(jnp.float64, 3))
    u_bar = np.tile([0.0, 0.0, ROBOT.mass * 9.81 / 4], 4)
    feet = jnp.asarray(ROBOT.nominal_feet + np.array([0, 0, 0.21]))
    p = CentroidalParams(ROBOT.mass, jnp.linalg.inv(ROBOT.inertia), feet, OCP.dt)
    # The centroidal model linearised at a standing point: a fixed affine map.
    A, B = (np.asarray(m) for m in linearize(jnp.asarray(x0), jnp.asarray(u_bar), p))
    c = np.asarray(centroidal_dynamics(jnp.asarray(x0), jnp.asarray(u_bar), p)) - A @ x0 - B @ u_bar
    q = np.array([1.0, 1.0, 1e4, 1e2, 1e2, 1e2, 1e1, 1e1, 1e2, 1.0, 1.0, 1.0])
    Q, Qf, R = np.diag(q), np.diag(10 * q), 1e-3 * np.eye(12)
    x_ref = np.tile(np.r_[0, 0, 0.21, np.zeros(3), 0.3, 0, np.zeros(4)], (T + 1, 1))

    def dyn(x, u, t, _):
        return jnp.asarray(A) @ x + jnp.asarray(B) @ u + jnp.asarray(c)

    def cost(x, u, t, _):
        dx = x - jnp.asarray(x_ref)[t]
        return 0.5 * dx @ jnp.asarray(Q) @ dx + 0.5 * u @ jnp.asarray(R) @ u

    def final(x, _):
        dx = x - jnp.asarray(x_ref)[T]
        return 0.5 * dx @ jnp.asarray(Qf) @ dx

    big = jnp.full((T, 12), 1e6)
    sol = boxddp(dyn, cost, final, jnp.asarray(x0), jnp.zeros((T, 12)), None, -big, big,
                 BoxDDPOptions(max_iterations=1))
    xs, us, Ps, ps = _riccati(A, B, c, Q, R, Qf, x_ref, x0, T)
    np.testing.assert_allclose(sol.us, us, rtol=1e-7, atol=1e-7 * np.abs(us).max())
    np.testing.assert_allclose(sol.xs, xs, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(sol.Vxx, Ps, rtol=1e-8, atol=1e-8 * np.abs(Ps).max())
    Vx_ref = np.einsum("tij,tj->ti", Ps, xs) + ps
    np.testing.assert_allclose(sol.Vx, Vx_ref, rtol=1e-7, atol=1e-7 * np.abs(Vx_ref).max())
    # The next iteration finds nothing left to improve: one step was the optimum.
    sol2 = boxddp(dyn, cost, final, jnp.asarray(x0), jnp.zeros((T, 12)), None, -big, big,
                  BoxDDPOptions(max_iterations=5, tolerance=1e-12))
    assert bool(sol2.converged) and int(sol2.iterations) == 1


# --- bounds and box-QP optimality ---------------------------------------------------------


def test_bounds_hold_and_kkt_conditions_with_active_bounds(x64):
    x0 = _x0(jnp.float64, 4)
    # A tight fz_max and horizontal bound make bounds active along the trajectory.
    ocp = make_problem(trot(), x0, jnp.array([0.6, 0.0]),
                       OCPConfig(fz_max=16.0, f_xy_max=1.0), horizon=100)
    sol = solve(ocp, x0, tolerance=1e-12, max_iterations=200)
    assert bool(sol.converged), int(sol.status)
    us, lb, ub = np.asarray(sol.us), np.asarray(ocp.u_lb), np.asarray(ocp.u_ub)
    assert np.all(us >= lb) and np.all(us <= ub)  # exactly, no tolerance
    at_lb, at_ub = (us == lb) & (lb < ub), (us == ub) & (lb < ub)
    free = (us > lb) & (us < ub)
    assert at_lb.sum() > 10 and at_ub.sum() > 10, "the problem must have active bounds"

    def total(u):  # the rollout written out independently of BoxDDP's (a scan, quick to compile)
        def step(x, inp):
            feet, ut = inp
            p = CentroidalParams(ocp.mass, jnp.linalg.inv(ocp.inertia), feet, ocp.dt)
            x = centroidal_dynamics(x, ut, p)
            return x, x

        _, xs = jax.lax.scan(step, x0, (ocp.foot_pos, u))
        return trajectory_cost(ocp, jnp.concatenate([x0[None], xs]), u)

    grad = np.asarray(jax.jit(jax.grad(total))(sol.us))
    scale = np.abs(grad).max()
    assert np.abs(grad[free]).max() <= 1e-5 * scale
    assert grad[at_lb].min() >= -1e-5 * scale  # at a lower bound, pushing down helps nothing
    assert grad[at_ub].max() <= 1e-5 * scale


# --- the value function -------------------------------------------------------------------


@pytest.fixture(scope="module")
def value_cases(x64):
    """Per gait: the solve at x0 and re-solves at x0 ± δ e_i, all float64, tol 1e-12."""
    out = {}
    T = 100  # a whole trot cycle / two bound cycles: contacts switch inside the horizon
    for name, gait in (("trot", trot()), ("bound", bound())):
        x0 = _x0(jnp.float64, 5, scale=0.3)
        ocp = make_problem(gait, x0, jnp.array([0.3, -0.2]), OCP, horizon=T, phase=0.3)
        full = solve(ocp, x0, tolerance=1e-12, max_iterations=200, hessian="full")
        gn = solve(ocp, x0, tolerance=1e-12, max_iterations=200)
        assert bool(full.converged) and bool(gn.converged)
        eye = np.eye(12)
        pert = {}
        for delta in (1e-5, 1e-3):
            x_pm = jnp.asarray(np.concatenate([np.asarray(x0) + delta * eye,
                                               np.asarray(x0) - delta * eye]))
            batch = jax.vmap(lambda x, o=ocp, w=full.us: solve(o, x, w, tolerance=1e-12,
                                             max_iterations=200, hessian="full"))(x_pm)
            assert bool(jnp.all(batch.converged))
            pert[delta] = batch
        out[name] = (x0, ocp, full, gn, pert)
    return out


@pytest.mark.parametrize("gait", ["trot", "bound"])
def test_vx_is_gradient_of_optimal_cost(value_cases, gait):
    x0, ocp, full, gn, pert = value_cases[gait]
    d = 1e-5
    b = pert[d]
    grad_fd = (np.asarray(b.cost[:12]) - np.asarray(b.cost[12:])) / (2 * d)
    np.testing.assert_allclose(full.Vx[0], grad_fd, rtol=1e-6,
                               atol=1e-6 * np.abs(grad_fd).max())
    # Gauss-Newton and full expansions share the gradient.
    np.testing.assert_allclose(gn.Vx[0], full.Vx[0], rtol=1e-6, atol=1e-7 * np.abs(grad_fd).max())


@pytest.mark.parametrize("gait", ["trot", "bound"])
def test_full_vxx_is_hessian_of_optimal_cost(value_cases, gait):
    x0, ocp, full, gn, pert = value_cases[gait]
    # Hessian as the central difference of the (checked) gradient of the re-solved cost.
    d = 1e-5
    b = pert[d]
    H_fd = (np.asarray(b.Vx[:12, 0]) - np.asarray(b.Vx[12:, 0])).T / (2 * d)
    H_fd = 0.5 * (H_fd + H_fd.T)
    scale = np.abs(H_fd).max()
    np.testing.assert_allclose(full.Vxx[0], H_fd, rtol=1e-4, atol=1e-4 * scale)
    # Diagonal by second differences of the optimal cost itself.
    d2 = 1e-3
    b2 = pert[d2]
    diag_fd = (np.asarray(b2.cost[:12]) - 2 * float(full.cost) + np.asarray(b2.cost[12:])) / d2**2
    np.testing.assert_allclose(np.diag(full.Vxx[0]), diag_fd, rtol=2e-3, atol=1e-3 * scale)
    # The Gauss-Newton expansion is measurably not the Hessian (velocity block).
    vv = slice(6, 12)
    gn_err = np.abs(np.asarray(gn.Vxx[0])[vv, vv] - H_fd[vv, vv]).max() / np.abs(H_fd[vv, vv]).max()
    assert gn_err > 1e-3


# --- batching, retracing, dtypes ----------------------------------------------------------


def test_vmap_equals_single_solves_and_no_retrace():
    n, T = 24, 60
    rng = np.random.default_rng(6)
    x0s = jnp.stack([_x0(jnp.float32, i, scale=0.5) for i in range(n)])
    ang = rng.uniform(0, 2 * np.pi, n)
    speed = rng.uniform(0, 0.6, n)
    v = jnp.asarray(np.stack([speed * np.cos(ang), speed * np.sin(ang)], -1), jnp.float32)
    phase = jnp.asarray(rng.uniform(0, 1, n), jnp.float32)
    build = jax.vmap(lambda x, v_, ph: make_problem(trot(), x, v_, OCP, horizon=T,
                                                           phase=ph))
    ocps = build(x0s, v, phase)
    traces = []

    def counted(ocp, x0):
        traces.append(1)
        return solve(ocp, x0, max_iterations=60)

    batched = jax.jit(jax.vmap(counted))
    sol = batched(ocps, x0s)
    jax.block_until_ready(sol)
    sol_again = batched(ocps, x0s * 1.0)
    jax.block_until_ready(sol_again)
    assert len(traces) == 1, "second call retraced"
    assert sol.xs.dtype == jnp.float32 and sol.Vxx.dtype == jnp.float32
    for i in range(n):
        one = solve(jax.tree.map(lambda a, i=i: a[i], ocps), x0s[i], max_iterations=60)
        assert int(one.iterations) == int(sol.iterations[i])
        np.testing.assert_allclose(one.us, sol.us[i], rtol=1e-4, atol=1e-3)
        np.testing.assert_allclose(one.cost, sol.cost[i], rtol=1e-5)
    assert float(jnp.mean(sol.converged)) > 0.9
    # The stopping rule is traced: other limits reuse the compiled single solve, stop where
    # told (MAX_ITERATIONS after 3 iterations of a problem that needed more) and, given the
    # iterations the 60-limit solve took, end on the same iterate.
    from vnqp.ocp import centroidal

    compiled = centroidal._solve._cache_size()
    i = int(jnp.argmax(sol.iterations))
    ocp_i = jax.tree.map(lambda a: a[i], ocps)
    k = int(sol.iterations[i])
    assert k > 3
    short = solve(ocp_i, x0s[i], max_iterations=3)
    assert int(short.iterations) == 3 and int(short.status) == Status.MAX_ITERATIONS
    exact = solve(ocp_i, x0s[i], max_iterations=k, tolerance=1e-4)
    np.testing.assert_array_equal(np.asarray(exact.us), np.asarray(
        solve(ocp_i, x0s[i], max_iterations=60).us))
    assert centroidal._solve._cache_size() == compiled


def test_float64_reaches_tight_tolerance(x64):
    x0 = _x0(jnp.float64, 7)
    # T = 100: the value cases' Gauss-Newton solve, so this one reuses its compiled program
    ocp = make_problem(trot(), x0, jnp.array([0.4, 0.0]), OCP, horizon=100)
    sol = solve(ocp, x0, tolerance=1e-12, max_iterations=200)
    assert sol.xs.dtype == jnp.float64
    assert bool(sol.converged) and int(sol.status) == Status.CONVERGED
    assert float(sol.expected_improvement) < 1e-12


def test_feedback_warm_start_from_a_perturbed_state(x64):
    """A solve from x0 + δ warm-started with a nearby solution's (xs, K): the same optimum
    as a cold solve (costs within the tolerance's reach), in far fewer iterations than the
    open-loop warm start from the same controls; K = 0 is exactly that open-loop start."""
    x0 = _x0(jnp.float64, 3)
    ocp = make_problem(trot(), x0, jnp.array([0.3, 0.0]), OCP, horizon=100)  # T shared
    near = solve(ocp, x0, max_iterations=200)
    x1 = x0 + jnp.asarray(np.repeat([0.01, 0.05, 0.15, 0.25], 3)
                          * np.random.default_rng(0).uniform(-1, 1, 12))
    cold = solve(ocp, x1, max_iterations=200)
    open_loop = solve(ocp, x1, near.us, max_iterations=200)
    fb = solve(ocp, x1, near.us, max_iterations=200, feedback=(near.xs, near.K))
    zero = solve(ocp, x1, near.us, max_iterations=200,
                 feedback=(near.xs, jnp.zeros_like(near.K)))
    assert all(bool(s.converged) for s in (near, cold, open_loop, fb))
    np.testing.assert_array_equal(zero.us, open_loop.us)
    np.testing.assert_allclose(fb.cost, cold.cost, rtol=1e-7)
    np.testing.assert_allclose(fb.Vx[1], cold.Vx[1], rtol=1e-4, atol=1e-6)
    # measured at T = 100: 2 iterations against 6 open-loop and 7 cold (T = 150: 6, 7, …)
    assert int(fb.iterations) <= 3 and 2 * int(fb.iterations) < int(open_loop.iterations), (
        int(fb.iterations), int(open_loop.iterations), int(cold.iterations))
    with pytest.raises(ValueError, match="feedback must be"):
        solve(ocp, x1, near.us, feedback=(near.xs[1:], near.K))


# --- locomotion problems ------------------------------------------------------------------


@pytest.mark.parametrize("gait_name", ["trot", pytest.param("bound", marks=pytest.mark.slow)])
def test_gaits_converge_hold_height_and_follow_command(gait_name):
    gait = {"trot": trot(), "bound": bound()}[gait_name]
    T = 250
    cmds = jnp.array([[0.6, 0.0], [-0.6, 0.0], [0.0, 0.6], [0.3, -0.3]], jnp.float32)
    x0 = jnp.zeros(12, jnp.float32).at[2].set(0.21)
    ocps = jax.vmap(lambda v: make_problem(gait, x0, v, OCP, horizon=T))(cmds)
    sol = jax.jit(jax.vmap(lambda o: solve(o, x0, max_iterations=150)))(ocps)
    assert bool(jnp.all(sol.converged)), np.asarray(sol.status)
    z = np.asarray(sol.xs[:, :, 2])
    height_tol = 0.03 if gait_name == "trot" else 0.04
    assert np.abs(z - 0.21).max() < height_tol
    # Mean horizontal velocity over the middle of the horizon (whole gait cycles, after the
    # planned velocity has converged) follows the command.
    cycle_knots = int(round(float(gait.cycle) / OCP.dt))
    start = 100
    stop = start + cycle_knots * ((200 - start) // cycle_knots)
    v_mean = np.asarray(sol.xs[:, start:stop, 6:8]).mean(axis=1)
    np.testing.assert_allclose(v_mean, np.asarray(cmds), atol=0.1)


# --- bad input ----------------------------------------------------------------------------


def test_bad_input_is_reported():
    x0 = jnp.zeros(12).at[2].set(0.21)
    # T = 60, float32: the single solve of test_vmap_equals_single_solves_and_no_retrace
    ocp = make_problem(trot(), x0, jnp.array([0.2, 0.0]), OCP, horizon=60)
    with pytest.raises(ValueError, match="x0 must have shape"):
        solve(ocp, jnp.zeros(11))
    with pytest.raises(ValueError, match="foot_pos"):
        solve(ocp._replace(foot_pos=ocp.foot_pos[:, :3]), x0)
    with pytest.raises(ValueError, match="u_lb > u_ub at knot 3, control 5"):
        solve(ocp._replace(u_lb=ocp.u_lb.at[3, 5].set(50.0)), x0)
    with pytest.raises(ValueError, match="mass must be positive"):
        solve(ocp._replace(mass=jnp.asarray(-1.0)), x0)
    sol = solve(ocp, x0.at[4].set(jnp.nan))
    assert not bool(sol.converged) and int(sol.status) == Status.NONFINITE
    # Under vmap the bound check cannot raise: the bad member is flagged, the others solve.
    lbs = jnp.stack([ocp.u_lb, ocp.u_lb.at[3, 5].set(50.0)])
    ocps = jax.tree.map(lambda a: jnp.stack([a, a]), ocp)._replace(u_lb=lbs)
    sols = jax.vmap(lambda o: solve(o, x0))(ocps)
    assert bool(sols.converged[0]) and int(sols.status[1]) == Status.INVALID_BOUNDS
    with pytest.raises(ValueError, match="hessian"):
        solve(ocp, x0, hessian="newton")


def test_force_bounds_from_contacts():
    contact = jnp.array([[True, False, False, True]])
    lb, ub = force_bounds(contact, fz_max=30.0, f_xy_max=18.0)
    np.testing.assert_array_equal(ub[0], [18, 18, 30, 0, 0, 0, 0, 0, 0, 18, 18, 30])
    np.testing.assert_array_equal(lb[0], [-18, -18, 0, 0, 0, 0, 0, 0, 0, -18, -18, 0])


def test_gpu_loop_structure_matches_cpu_loops(x64):
    """Parallel line search + unrolled box QP (the GPU defaults) reach the same optimum."""
    x0 = _x0(jnp.float64, 8)
    ocp = make_problem(bound(), x0, jnp.array([0.4, 0.2]), OCPConfig(fz_max=20.0),
                       horizon=100)
    ref = solve(ocp, x0, tolerance=1e-12, max_iterations=200, hessian="full",
                options=BoxDDPOptions(line_search="sequential", box_qp_unroll=False))
    gpu = solve(ocp, x0, tolerance=1e-12, max_iterations=200, hessian="full",
                options=BoxDDPOptions(line_search="parallel", box_qp_unroll=True))
    assert bool(ref.converged) and bool(gpu.converged)
    np.testing.assert_allclose(gpu.cost, ref.cost, rtol=1e-10)
    np.testing.assert_allclose(gpu.us, ref.us, atol=1e-5)
    np.testing.assert_allclose(gpu.Vxx[1], ref.Vxx[1], rtol=1e-6,
                               atol=1e-6 * np.abs(ref.Vxx[1]).max())


@pytest.mark.slow  # ~12 s: why a preset's weights are what they are, not a solver check
def test_bound_weights_let_it_pitch_instead_of_surging(x64):
    """Why vnqp/conf/gait/bound.yaml has its own weights: on the optimum of an 8-cycle bound
    at 0.6 m/s, the default weights hold the pitch still by swinging vx (RMSE > 0.15 m/s
    against the command in the middle cycles, |fx|/fz beyond the 0.6 friction cone) while
    bound's weights let the base pitch and track within 0.05 m/s."""
    from vnqp.apps.cli import compose_config

    q_default = compose_config([]).ocp.q
    q_bound = compose_config(["gait=bound"]).ocp.q
    x0 = jnp.zeros(12, jnp.float64).at[2].set(0.21)
    v = jnp.array([0.6, 0.0])
    T, mid = 400, slice(100, 300)
    out = {}
    for name, q in (("default", q_default), ("bound", q_bound)):
        ocp = make_problem(bound(), x0, v, OCPConfig(q=list(q)), horizon=T)
        sol = solve(ocp, x0, max_iterations=150)
        assert bool(sol.converged), name
        e = np.asarray(sol.xs)[mid, 6:8] - np.asarray(v)
        us = np.asarray(sol.us)[mid].reshape(-1, 4, 3)
        fz = us[..., 2]
        ratio = np.abs(us[..., 0])[fz > 1.0] / fz[fz > 1.0]
        out[name] = (np.sqrt((e ** 2).sum(-1).mean()), ratio.max(),
                     np.abs(np.asarray(sol.xs)[mid, 4]).max())
    assert out["default"][0] > 0.15 and out["default"][1] > 0.6
    assert out["bound"][0] < 0.05 and out["bound"][1] < 0.6
    assert 0.05 < out["bound"][2] < 0.2  # it pitches, within 0.2 rad


# --- the fast paths: closed-form derivatives, the box QP, the planned start ---------------


def test_closed_form_derivatives_equal_automatic_differentiation(x64):
    """The centroidal model's hand-written derivatives (what the solver uses) against
    jax.jacfwd / jax.hessian of the same dynamics and cost, off the optimum."""
    from vnqp.ocp import centroidal, ddp

    x0 = _x0(jnp.float64, 11)
    ocp = make_problem(trot(), x0, jnp.array([0.3, -0.2]), OCP, horizon=60, phase=0.3)
    p = centroidal._Params(ocp, jnp.linalg.inv(ocp.inertia))
    us = jnp.asarray(np.random.default_rng(1).uniform(0, 8, (60, 12)))
    xs = ddp.rollout(centroidal._dynamics, x0, us, p)
    auto = ddp.quadratize(ddp.auto_derivatives(centroidal._dynamics, centroidal._cost,
                                               centroidal._terminal_cost), xs, us, p)
    mine = ddp.quadratize(centroidal.DERIVATIVES, xs, us, p)
    for name in auto._fields:
        a, b = np.asarray(getattr(auto, name)), np.asarray(getattr(mine, name))
        np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-12 * max(1.0, np.abs(a).max()),
                                   err_msg=name)
    # The declared sparsity (the backward pass multiplies by these entries only) holds every
    # entry automatic differentiation finds non-zero, and no more.
    for name, pattern in (("fx", centroidal.DERIVATIVES.fx_pattern),
                          ("fu", centroidal.DERIVATIVES.fu_pattern)):
        nonzero = np.any(np.asarray(getattr(auto, name)) != 0, axis=0)
        np.testing.assert_array_equal(nonzero, pattern, err_msg=name)
    vx = jnp.asarray(np.random.default_rng(2).normal(size=12) * 100)
    t = 7
    (hxx, hxu), (_, huu) = jax.hessian(
        lambda x, u: vx @ centroidal._dynamics(x, u, t, p), argnums=(0, 1))(xs[t], us[t])
    cxx, cux, cuu = centroidal.DERIVATIVES.contract(vx, xs[t], us[t], t, p)
    np.testing.assert_allclose(cxx, hxx, atol=1e-12)
    np.testing.assert_allclose(cux, np.asarray(hxu).T, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(cuu, huu, atol=1e-12)
    assert np.abs(np.asarray(hxu)).max() > 1.0  # the bilinear term is there to be checked


@pytest.mark.parametrize("unroll", [False, True, "counted"])
def test_box_qp_matches_proxqp(x64, unroll):
    """box_qp against ProxQP on random box QPs with bounds active, pinned (lb = ub) and free
    entries, cold and warm-started; the returned factor is the free block's Cholesky.
    "counted": the unrolled iterations as counted loops (the fused kernels' form)."""
    proxsuite = pytest.importorskip("proxsuite")
    from vnqp.ocp import box_qp

    counted = unroll == "counted"
    unroll = bool(unroll)
    qp = jax.jit(functools.partial(box_qp, counted=counted),
                 static_argnames=("iterations", "unroll"))  # one compile, 40 calls
    rng = np.random.default_rng(4)
    n = 12
    for trial in range(20):
        M = rng.normal(size=(n, n))
        H = M @ M.T + 0.1 * np.eye(n)
        q = rng.normal(size=n) * 10
        lo, hi = -rng.uniform(0.1, 1.0, n), rng.uniform(0.1, 1.0, n)
        pinned = rng.uniform(size=n) < 0.25
        lo[pinned] = hi[pinned] = 0.0
        ref = proxsuite.proxqp.dense.solve(H, q, None, None, np.eye(n), lo, hi,
                                           eps_abs=1e-12)
        x_ref = np.clip(ref.x, lo, hi)
        for x0 in (np.zeros(n), x_ref + 1e-3 * rng.normal(size=n)):
            iters = 20 if not unroll else 12  # unrolled: a fixed count, enough here
            r = qp(jnp.asarray(H), jnp.asarray(q), jnp.asarray(lo), jnp.asarray(hi),
                   jnp.asarray(x0), iterations=iters, unroll=unroll)
            assert bool(r.ok)
            np.testing.assert_allclose(r.x, x_ref, atol=1e-7, err_msg=f"trial {trial}")
            free = np.asarray(r.free)
            assert not free[pinned].any()
            L = np.asarray(r.chol)
            np.testing.assert_allclose((L @ L.T)[np.ix_(free, free)], H[np.ix_(free, free)],
                                       rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("gait_name", [  # bound: its own two compiles, the same mechanism
    "trot", pytest.param("bound", marks=pytest.mark.slow)])
def test_planned_start_reaches_the_same_optimum_in_few_iterations(x64, gait_name):
    """A long problem (4 cycles) from the planned motion (xs_guess) against the open-loop
    gravity-compensation start: the same optimum (cost to 1e-9, value gradient at knot 1 to
    1e-6), in a fraction of the iterations."""
    from vnqp.gait import plan_footholds
    from vnqp.ocp import problem_from_config, state_guess

    gait = {"trot": trot(), "bound": bound()}[gait_name]
    x0 = _x0(jnp.float64, 21)
    v = jnp.array([0.4, -0.2])
    T = OCP.knots(4.0, gait)
    plan = plan_footholds(gait, 0.0, x0[0:3], x0[6:9], v,
                          jnp.asarray(ROBOT.nominal_feet), T, OCP.dt)
    ocp = problem_from_config(plan, v, OCP, robot=ROBOT, dtype=jnp.float64)
    cold = solve(ocp, x0, max_iterations=200)
    warm = solve(ocp, x0, max_iterations=200, xs_guess=state_guess(plan, x0, OCP.com_height))
    assert bool(cold.converged) and bool(warm.converged)
    np.testing.assert_allclose(warm.cost, cold.cost, rtol=1e-9)
    np.testing.assert_allclose(warm.Vx[1], cold.Vx[1], rtol=1e-6,
                               atol=1e-6 * np.abs(cold.Vx[1]).max())
    assert 2 * int(warm.iterations) < int(cold.iterations), (
        int(warm.iterations), int(cold.iterations))
    with pytest.raises(ValueError, match="xs_guess must have shape"):
        solve(ocp, x0, xs_guess=state_guess(plan, x0, OCP.com_height)[1:])


def test_unrolled_linear_algebra_gives_the_library_solution(x64):
    """BoxDDPOptions(linalg="unrolled") (scalar arithmetic instead of XLA's products and
    factorisations) solves a bound problem with clamped controls to the same solution as the
    default: the same iterations, controls, cost and full value expansion to round-off."""
    from vnqp.ocp import BoxDDPOptions

    x0 = _x0(jnp.float64, 5)
    ocp = make_problem(bound(), x0, jnp.array([0.4, 0.2]), OCPConfig(fz_max=20.0),
                       horizon=20)
    ref = solve(ocp, x0, max_iterations=60, hessian="full")
    un = solve(ocp, x0, max_iterations=60, hessian="full",
               options=BoxDDPOptions(linalg="unrolled"))
    assert bool(ref.converged) and bool(un.converged)
    assert int(un.iterations) == int(ref.iterations)
    np.testing.assert_allclose(un.us, ref.us, rtol=0, atol=1e-9 * np.abs(ref.us).max())
    np.testing.assert_allclose(un.cost, ref.cost, rtol=1e-12)
    np.testing.assert_allclose(un.Vxx, ref.Vxx, rtol=0, atol=1e-8 * np.abs(ref.Vxx).max())
    np.testing.assert_array_equal(un.free, ref.free)
    assert not bool(np.all(ref.free)), "the case should clamp some controls"
    with pytest.raises(ValueError, match="linalg must be"):
        solve(ocp, x0, options=BoxDDPOptions(linalg="lapack"))


def test_lanes_interpreter_evaluates_the_knot_code_per_element(x64):
    """vnqp.ocp.lanes (the fused kernels' interpreter) runs the centroidal model's closed-form
    derivatives, dynamics, cost and second-order terms on lanes (each element a vector over
    problems, the parameters read from rows as a kernel reads them) with the results of
    jax.vmap of the same functions, to round-off."""
    from vnqp.ocp import centroidal, lanes

    T, B = 5, 7
    rng = np.random.default_rng(0)
    x0s = jnp.stack([_x0(jnp.float64, i) for i in range(B)])
    v = jnp.asarray(rng.uniform(-0.3, 0.3, (B, 2)))
    ocps = jax.vmap(lambda x, v_: make_problem(bound(), x, v_, OCP, horizon=T))(x0s, v)
    P = centroidal._Params(ocps, jax.vmap(jnp.linalg.inv)(ocps.inertia))
    x, u = x0s, jnp.asarray(rng.normal(size=(B, 12)))

    def f(x, u, t, p):
        d = centroidal.DERIVATIVES
        return (d.knot(x, u, t, p), centroidal._dynamics(x, u, t, p),
                centroidal._cost(x, u, t, p), d.contract(x, x, u, t, p))

    ref = jax.vmap(f, (0, 0, None, 0))(x, u, 3, P)
    leaves, tree = jax.tree.flatten(P)
    flat = [a.reshape(B, -1).astype(x.dtype).T for a in leaves]
    rows = [lanes.loads(lambda i, f=f: f[i], a.shape[1:])
            for f, a in zip(flat, leaves, strict=True)]
    avals = (jax.ShapeDtypeStruct((12,), x.dtype), jax.ShapeDtypeStruct((12,), x.dtype),
             jax.ShapeDtypeStruct((), jnp.int32),
             jax.tree.map(lambda a: jax.ShapeDtypeStruct(a.shape[1:], a.dtype), P))
    out = lanes.evaluate(f, avals, [lanes.objects(list(x.T), (12,)),
                                    lanes.objects(list(u.T), (12,)),
                                    lanes.objects([jnp.int32(3)], ()),
                                    jax.tree.unflatten(tree, rows)], B)
    got_leaves = jax.tree.leaves(out, is_leaf=lambda a: isinstance(a, np.ndarray))
    for r, o in zip(jax.tree.leaves(ref), got_leaves, strict=True):
        got = np.stack([np.broadcast_to(np.asarray(e), (B,)) for e in o.ravel()], -1)
        np.testing.assert_allclose(got.reshape(r.shape), r, rtol=1e-14, atol=1e-14)


@pytest.mark.slow  # ~2-3 min: Pallas' interpreter compiles the kernels' long bodies on XLA:CPU
def test_fused_kernels_give_the_xla_solution(x64):
    """BoxDDPOptions(kernel="fused") under vmap (each pass one Pallas kernel; here in Pallas'
    interpreter) solves bound problems with clamped controls as the XLA passes with the same
    loop structure do: the same iterations and free sets, controls, cost, gains and full
    value expansion to round-off. On a GPU: experiments/check_fused.py."""
    n, T = 3, 3
    x0s = jnp.stack([_x0(jnp.float64, i, scale=0.5) for i in range(n)])
    v = jnp.asarray(np.random.default_rng(0).uniform(-0.3, 0.3, (n, 2)))
    ocps = jax.vmap(lambda x, v_: make_problem(bound(), x, v_, OCPConfig(fz_max=20.0),
                                               horizon=T))(x0s, v)
    base = BoxDDPOptions(line_search="parallel", box_qp_unroll=True)
    sols = [jax.jit(jax.vmap(lambda o, x, opts=opts: solve(
        o, x, max_iterations=60, hessian="full", options=opts)))(ocps, x0s)
        for opts in (base, base._replace(kernel="fused", lanes=32))]
    ref, fused = sols
    assert bool(jnp.all(ref.converged)) and not bool(jnp.all(ref.free))
    np.testing.assert_array_equal(fused.iterations, ref.iterations)
    np.testing.assert_array_equal(fused.free, ref.free)
    for name in ("xs", "us", "cost", "K", "Vx", "Vxx"):
        a, b = np.asarray(getattr(ref, name)), np.asarray(getattr(fused, name))
        np.testing.assert_allclose(b, a, rtol=0, atol=1e-12 * np.abs(a).max(), err_msg=name)
    with pytest.raises(ValueError, match="kernel must be"):
        solve(jax.tree.map(lambda a: a[0], ocps), x0s[0],
              options=BoxDDPOptions(kernel="triton"))
