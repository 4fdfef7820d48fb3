"""Dual active-set force QP (vnqp.qp.active_set, ``solver="active_set"``): its building blocks
against numpy, warm starts against cold solves, JVP/VJP against finite differences (one-sided
ones at a degenerate point), non-PD H against an independently projected reference, and
infeasible input."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vnqp.dynamics import velocity_input_matrix
from vnqp.qp import ForceQPParams, QPStatus, project_psd, solve_force_qp
from vnqp.qp import active_set as AS
from vnqp.qp import linalg as LA
from vnqp.qp import testing as T
from vnqp.qp.problem import input_matrix as _input_matrix
from vnqp.qp.psd import project_psd_jacobi


def _params(**kw):
    """ForceQPParams of the active-set solver, built at trace time so that its inertia array
    takes the dtype of the enclosing ``jax.enable_x64`` setting."""
    return ForceQPParams(solver="active_set", **kw)


def _args(inst, i=None):
    return [jnp.asarray(a) for a in inst.arrays(i)]


@pytest.fixture(scope="module")
def fns():
    """Jitted solves shared by the tests (compiled once per dtype on first use)."""
    return {
        "cold": jax.jit(jax.vmap(lambda *a: solve_force_qp(*a, _params()))),
        "warm": jax.jit(jax.vmap(lambda *a: solve_force_qp(*a[:-1], _params(), active0=a[-1]))),
        "one": jax.jit(lambda *a: solve_force_qp(*a, _params())),
    }


# ------------------------------------------------------------------------ building blocks
def test_row_patterns_against_rank():
    """The elementwise dependence rule equals a rank computation for every 5-row pattern of
    a foot (any μ > 0), and the cleaned pattern is an independent, maximal subset."""
    for mu in (0.2, 0.6, 1.5):
        g = np.array([[1, 0, -mu], [-1, 0, -mu], [0, 1, -mu], [0, -1, -mu], [0, 0, 1.0]])

        def dependent(bits, g=g):
            rows = [j for j in range(5) if bits >> j & 1]
            return bool(rows) and np.linalg.matrix_rank(g[rows]) < len(rows)

        bits = jnp.arange(32, dtype=jnp.int32)
        dep = np.asarray(AS._dependent_bits(bits))
        clean = np.asarray(AS._clean_bits(bits))
        for b in range(32):
            assert dep[b] == dependent(b), (mu, b)
            c = int(clean[b])
            assert c & ~b == 0 and not dependent(c)
            assert all(dependent(c | 1 << j) for j in range(5) if b >> j & 1 and not c >> j & 1)


def test_row_layouts():
    rng = np.random.default_rng(0)
    for _ in range(20):
        a20 = rng.random(20) < 0.4
        assert (np.asarray(AS.rows_from_24(AS.rows_to_24(jnp.asarray(a20)))) == a20).all()
    # an interior-point apex foot (rows 0, 2, 4 of 6) pins the foot with faces 0, 1, 2
    a24 = np.zeros(24, bool)
    a24[[6, 8, 10]] = True
    np.testing.assert_array_equal(np.flatnonzero(np.asarray(AS.rows_from_24(a24))), [5, 6, 7])


def test_halving_reductions_equal_numpy():
    """vsum/vany/vall/vdot (the kernel's reductions without an XLA reduce) against numpy, on
    odd and even lengths and every axis; float64 sums to round-off (1e-12 relative)."""
    from vnqp.qp import linalg

    vsum, vany, vall = (jax.jit(getattr(linalg, f), static_argnums=1)
                        for f in ("vsum", "vany", "vall"))
    vdot = jax.jit(linalg.vdot)
    rng = np.random.default_rng(3)
    with jax.enable_x64(True):
        for shape in ((1,), (5,), (75,), (4, 5), (3, 7, 2)):
            x = rng.normal(size=shape)
            b = rng.random(shape) < 0.2
            for axis in (None, *range(len(shape))):
                np.testing.assert_allclose(vsum(jnp.asarray(x), axis), x.sum(axis), rtol=1e-12,
                                           atol=1e-12)
                np.testing.assert_array_equal(vany(jnp.asarray(b), axis), b.any(axis))
                np.testing.assert_array_equal(vall(jnp.asarray(~b), axis), (~b).all(axis))
            a, c = rng.normal(size=shape[-1]), rng.normal(size=shape[-1])
            np.testing.assert_allclose(vdot(jnp.asarray(a), jnp.asarray(c)), a @ c, rtol=1e-12,
                                       atol=1e-12)


def test_linear_algebra_blocks():
    rng = np.random.default_rng(1)
    with jax.enable_x64(True):
        for _ in range(5):
            q_, _ = np.linalg.qr(rng.normal(size=(12, 12)))
            a = (q_ * 10.0 ** rng.uniform(-2, 2, 12)) @ q_.T  # cond 1e4
            inv = np.asarray(jax.jit(LA.sweep_inverse)(jnp.asarray(a)))
            np.testing.assert_allclose(inv @ a, np.eye(12), atol=1e-10)
        for _ in range(50):
            q_, _ = np.linalg.qr(rng.normal(size=(6, 6)))
            lam = rng.choice([-1.0, 1.0], 6, p=[0.3, 0.7]) * 10.0 ** rng.uniform(-4, 3, 6)
            a = (q_ * lam) @ q_.T
            for floor in (1e-6, 1e-3):
                pd = bool(LA.positive_definite(jnp.asarray(a), floor))
                assert pd == (np.linalg.eigvalsh(a).min() > floor)
        # Jacobi projection (the kernel's) against the eigh one, repeated eigenvalues included
        for lam in ([-1, -1, 1e-3, 2, 2, 5], [1.0] * 6, [-3, -2, -1, 0, 0, 0],
                    [1e4, 1, 1, 1, -1e-2, 3]):
            q_, _ = np.linalg.qr(rng.normal(size=(6, 6)))
            a = jnp.asarray((q_ * np.array(lam, float)) @ q_.T)
            ref = np.asarray(project_psd(a, 1e-6))
            out = np.asarray(jax.jit(project_psd_jacobi)(a, 1e-6))
            np.testing.assert_allclose(out, ref, atol=1e-12 * np.abs(np.asarray(a)).max())
        # elementwise B_F against the dynamics module's
        com, feet = jnp.asarray(rng.normal(size=3)), jnp.asarray(rng.normal(size=(4, 3)))
        inv_i = jnp.asarray(np.linalg.inv(T.INERTIA))
        for got, want in zip(_input_matrix(com, feet, 2.5, inv_i, 0.004),
                             velocity_input_matrix(com, feet, 2.5, inv_i, 0.004), strict=True):
            np.testing.assert_allclose(np.asarray(got), np.asarray(want), atol=1e-15)


# ---------------------------------------------------------------------------- warm start
def test_warm_start_changes_only_the_iteration_count(fns):
    """Any warm-start set gives the cold answer (float64, 1e-9 N). With the exact active set
    every iteration adds one of its rows (iterations = |A|, never more than cold)."""
    inst = T.random_instances(200, seed=5)
    with jax.enable_x64(True):
        args = _args(inst)
        cold = fns["cold"](*args)
        assert (np.asarray(cold.status) == QPStatus.SOLVED).all()
        exact = fns["warm"](*args, cold.active)
        n_active = np.asarray(cold.active).sum(axis=1)
        np.testing.assert_array_equal(np.asarray(exact.iterations), n_active)
        assert (np.asarray(exact.iterations) <= np.asarray(cold.iterations)).all()
        assert (np.asarray(exact.active) == np.asarray(cold.active)).all()
        rng = np.random.default_rng(2)
        # the interior point's layout: an apex foot as rows 0, 2, 4 (Fz ≥ 0 held)
        ipm_layout = np.asarray(cold.active).reshape(-1, 4, 6).copy()
        apex = ipm_layout[..., :4].sum(-1) >= 3
        ipm_layout[apex] = [True, False, True, False, True, False]
        starts = {"exact": cold.active, "random": rng.random((200, 24)) < 0.3,
                  "all": np.ones((200, 24), bool), "complement": ~np.asarray(cold.active),
                  "ipm_layout": ipm_layout.reshape(-1, 24)}
        for name, a0 in starts.items():
            res = fns["warm"](*args, jnp.asarray(a0))
            assert (np.asarray(res.status) == QPStatus.SOLVED).all(), name
            np.testing.assert_allclose(np.asarray(res.forces), np.asarray(cold.forces),
                                       atol=1e-9, err_msg=name)


@pytest.mark.slow  # ~24 s cold; the solver-object test below carries warm starts along a
# control sequence in the default run
def test_warm_start_along_a_trajectory(fns):
    """A controller's sequence: instances that drift slowly; carrying ``active`` from step to
    step takes fewer iterations than cold starts, with the same forces (float32)."""
    seq = T.control_sequence(60, seed=11, dtype=np.float32)
    one = fns["one"]
    warm = jax.jit(lambda *a: solve_force_qp(*a[:-1], _params(), active0=a[-1]))
    active = jnp.zeros(24, bool)
    it_cold = it_warm = 0
    for i in range(60):
        args = _args(seq, i)
        c = one(*args)
        w = warm(*args, active)
        active = w.active
        it_cold += int(c.iterations)
        it_warm += int(w.iterations)
        np.testing.assert_allclose(np.asarray(w.forces), np.asarray(c.forces), atol=2e-4)
        assert int(w.status) == int(c.status) == QPStatus.SOLVED
    assert it_warm < it_cold, (it_warm, it_cold)


# --------------------------------------------------------------------------- derivatives
def test_jvp_vjp_match_finite_differences():
    """Forward (JVP) and reverse (VJP) derivatives of wᵀF + 1e-3·objective w.r.t. g, H, v,
    com, foot_pos and r against central differences (float64), on instances whose active
    set is the same at ±eps."""
    rng = np.random.default_rng(3)
    inst = T.random_instances(10, seed=21)
    checked = 0

    def all_of(prim, tang, contact, w):
        """(loss, its JVP along tang, its gradient, active set): one compiled function, one
        solve (the VJP is the transpose of the linearisation the JVP evaluates)."""
        def loss(*p):
            res = solve_force_qp(*p[:5], contact, _params(r=p[5]))
            return jnp.dot(w, res.forces) + 1e-3 * res.objective, res.active

        val, lin, act = jax.linearize(loss, *prim, has_aux=True)
        return val, lin(*tang), jax.linear_transpose(lin, *prim)(jnp.ones_like(val)), act

    with jax.enable_x64(True):
        f = jax.jit(all_of)
        for i in range(10):
            g, H, v, com, feet, contact = _args(inst, i)
            r = jnp.full(12, 1e-3, jnp.float64)  # not weak-typed: one compile
            w = jnp.asarray(rng.normal(size=12))
            prim = (g, H, v, com, feet, r)
            zeros = tuple(jnp.zeros_like(x) for x in prim)
            _, _, grads, base = f(prim, zeros, contact, w)
            for k, a in enumerate(prim):
                d = jnp.asarray(rng.normal(size=a.shape))
                eps = 1e-6 * (1 + float(jnp.max(jnp.abs(a))))
                if k == 5:
                    d, eps = jnp.abs(d), 1e-8  # keep r > 0
                tang = tuple(d if j == k else z for j, z in enumerate(zeros))
                plus, minus = list(prim), list(prim)
                plus[k], minus[k] = a + eps * d, a - eps * d
                (lp, _, _, ap), (lm, _, _, am) = (f(tuple(x), zeros, contact, w)
                                                  for x in (plus, minus))
                if not ((np.asarray(ap) == np.asarray(base)).all()
                        and (np.asarray(am) == np.asarray(base)).all()):
                    continue
                fd = float(lp - lm) / (2 * eps)
                fwd = float(f(prim, tang, contact, w)[1])
                rev = float(jnp.sum(grads[k] * d))
                tol = 1e-5 * (1 + abs(fd))
                assert abs(fwd - fd) <= tol and abs(rev - fd) <= tol, (i, k, fd, fwd, rev)
                checked += 1
    assert checked >= 45, checked


def test_one_sided_derivative_at_a_degenerate_point():
    """Make an active row's multiplier exactly 0 (q ← q + λ_j g_j keeps x* and its active
    set): the derivative is finite and equals one of the one-sided difference quotients in
    every direction tried (the working set the solver ends with is held)."""
    inst = T.random_instances(40, seed=9)
    with jax.enable_x64(True):
        for i in range(40):
            P, q, G, h, rm, b_f, b_0 = T.qp_data_np(inst, i)
            x, ok, active = T.kkt_reference(P, q, G, h, rm)
            a = np.flatnonzero(active)
            if not ok or a.size == 0:
                continue
            K = np.block([[P, G[a].T], [G[a], np.zeros((a.size, a.size))]])
            lam = np.linalg.solve(K, np.concatenate([-q, h[a]]))[12:]
            apex = np.repeat(active.reshape(4, 6)[:, 4], 6)[a]  # apex feet: rows 0, 2, 4
            lam = np.where(apex, 0.0, lam)  # (their multipliers carry no sign condition)
            if lam.max() <= 1e-3:
                continue
            j = a[np.argmax(lam)]
            # shift g (so that q moves by +λ_j g_j): find dg with B_Fᵀ dg = λ_j g_j
            dq = lam.max() * G[j]
            dg, *_ = np.linalg.lstsq(b_f.T, dq, rcond=None)
            if np.abs(b_f.T @ dg - dq).max() > 1e-9:
                continue
            g, H, v, com, feet, contact = _args(inst, i)
            g = g + jnp.asarray(dg)
            f = jax.jit(lambda g, a=(H, v, com, feet, contact):
                        solve_force_qp(g, *a, _params()).forces)
            np.testing.assert_allclose(np.asarray(f(g)), x, atol=1e-8)  # same x*
            jac = np.asarray(jax.jit(jax.jacfwd(f))(g))
            jac_r = np.asarray(jax.jit(jax.jacrev(f))(g))
            assert np.isfinite(jac).all() and np.isfinite(jac_r).all()
            np.testing.assert_allclose(jac, jac_r, atol=1e-8)
            rng = np.random.default_rng(i)
            eps = 1e-4
            for _ in range(6):
                d = jnp.asarray(rng.normal(size=6))
                fwd = (np.asarray(f(g + eps * d)) - np.asarray(f(g))) / eps
                bwd = (np.asarray(f(g)) - np.asarray(f(g - eps * d))) / eps
                lin = jac @ np.asarray(d)
                close = [np.abs(lin - s).max() <= 1e-5 * (1 + np.abs(s).max())
                         for s in (fwd, bwd)]
                assert any(close), (i, np.abs(lin - fwd).max(), np.abs(lin - bwd).max())
            return
    pytest.fail("no degenerate instance constructed")


# --------------------------------------------------------------------- projected / infeasible
def test_non_pd_hessian_matches_projected_reference(fns):
    """Indefinite H: the kernel's Jacobi projection gives the forces of the KKT-certified
    reference built on numpy's eigh projection (float64, 1e-6 N); status H_PROJECTED."""
    rng = np.random.default_rng(4)
    inst = T.random_instances(60, seed=13)
    H = inst.H.copy()
    for i in range(len(H)):
        lam, u = np.linalg.eigh(H[i])
        lam[rng.choice(6, rng.integers(1, 4), replace=False)] *= -1.0
        H[i] = (u * lam) @ u.T
    bad = inst._replace(H=H)
    lam, u = np.linalg.eigh(0.5 * (H + np.swapaxes(H, 1, 2)))
    proj = inst._replace(H=np.einsum("nij,nj,nkj->nik", u, np.maximum(lam, 1e-6), u))
    x_ref, certified, _ = T.reference_batch(proj)
    assert certified.all()
    with jax.enable_x64(True):
        res = fns["cold"](*_args(bad))
    assert (np.asarray(res.status) == QPStatus.H_PROJECTED).all()
    np.testing.assert_allclose(np.asarray(res.forces), x_ref, atol=1e-6)


def test_infeasible_input_gives_status_and_finite_forces(fns):
    """fz_max < 0 makes every contact foot infeasible: a failure status (not accurate),
    finite forces and violation, no NaN; and NaN inputs under vmap still give zero forces."""
    inst = T.random_instances(8, seed=3, dtype=np.float32)
    res = jax.jit(jax.vmap(lambda *a: solve_force_qp(*a, _params(fz_max=-1.0))))(
        *_args(inst))
    assert not np.asarray(QPStatus.accurate(res.status)).any()
    assert np.isfinite(np.asarray(res.forces)).all()
    assert np.isfinite(np.asarray(res.violation)).all()
    g = inst.g.copy()
    g[::2, 0] = np.nan
    res = fns["cold"](*_args(inst._replace(g=g)))
    st = np.asarray(res.status)
    assert (st[::2] == QPStatus.NONFINITE_INPUT).all() and (st[1::2] == QPStatus.SOLVED).all()
    assert (np.asarray(res.forces)[::2] == 0).all() and np.isfinite(np.asarray(res.forces)).all()


def test_batched_fallback_reruns_only_the_uncertified(fns):
    """Under ``vmap`` the careful re-solve runs for a batch only when some member's fast path
    is not certified, and only those members take its result. Float32 instances with H's
    eigenvalues over 6 decades: the fast path leaves some uncertified; with the fallback
    every one is certified at the float64 certified reference's objective (relative 1e-7;
    the forces of so flat an objective differ by up to ~0.05 N), the others keep the fast
    path's forces and counts bit for bit; a batch of only the certified ones (same shape,
    the same programs) gives the fast path's results exactly."""
    inst = T.random_instances(64, seed=1, dtype=np.float32, h_decades=6.0)
    fast_fn = jax.jit(jax.vmap(lambda *a: solve_force_qp(*a, _params(fallback=False))))
    fast, res = fast_fn(*_args(inst)), fns["cold"](*_args(inst))
    ok = np.asarray(QPStatus.accurate(fast.status))
    assert 0 < (~ok).sum() < ok.size and np.asarray(QPStatus.accurate(res.status)).all()
    for field in ("forces", "iterations", "active"):
        np.testing.assert_array_equal(np.asarray(getattr(res, field))[ok],
                                      np.asarray(getattr(fast, field))[ok])
    redo = np.nonzero(~ok)[0]
    x_ref, certified, _ = T.reference_batch(T.Instances(*(a[redo] for a in inst)))
    assert certified.all()
    for j, i in enumerate(redo):
        want = T.objective_np(inst, i, x_ref[j])
        got = T.objective_np(inst, i, np.asarray(res.forces[i], np.float64))
        assert abs(got - want) <= 1e-7 * abs(want), (i, got, want)
    good = T.Instances(*(a[np.resize(np.nonzero(ok)[0], ok.size)] for a in inst))
    fast, res = fast_fn(*_args(good)), fns["cold"](*_args(good))
    for a, b in zip(jax.tree.leaves(res), jax.tree.leaves(fast), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


@pytest.mark.slow
def test_thousand_instances_every_contact_pattern():
    """1000 fresh instances (seed 99) in float64 (cond H ≤ 1e4) and float32 (≤ 1e3) against
    certified references, plus every one of the 11 contact patterns with ≥ 2 feet."""
    for dtype, dec, tol in ((np.float64, 4.0, 1e-6), (np.float32, 3.0, 1e-3)):
        inst = T.random_instances(1000, seed=99, dtype=dtype, h_decades=dec)
        pats = [c for c in itertools.product([False, True], repeat=4) if sum(c) >= 2]
        inst = inst._replace(contact=np.array([pats[i % len(pats)] for i in range(1000)]))
        x_ref, certified, _ = T.reference_batch(inst)
        assert certified.all()
        with jax.enable_x64(dtype == np.float64):
            res = jax.jit(jax.vmap(lambda *a: solve_force_qp(*a, _params())))(*_args(inst))
        assert (np.asarray(res.status) == QPStatus.SOLVED).all()
        assert np.abs(np.asarray(res.forces, np.float64) - x_ref).max() <= tol


# ----------------------------------------------------------------- re-used solver object
def test_solver_object_matches_the_certified_reference_and_warm_starts():
    """ForceQPSolver (one buffer in, one out, warm start carried) along a control sequence:
    forces within the float32 budget (1e-3 N) of the KKT-certified float64 reference, status
    SOLVED, fewer iterations than cold starts in total; float64 within 1e-9 N of it."""
    from vnqp.qp.single import ForceQPSolver

    n = 25
    seq = T.control_sequence(n, seed=17, dtype=np.float32)
    x_ref, certified, _ = T.reference_batch(seq)
    assert certified.all()
    warm, cold = ForceQPSolver(), ForceQPSolver(warm_start=False)
    it_warm = it_cold = 0
    for i in range(n):
        w, c = warm.solve(*seq.arrays(i)), cold.solve(*seq.arrays(i))
        assert w.status == c.status == QPStatus.SOLVED, i
        np.testing.assert_allclose(w.forces, x_ref[i], atol=1e-3)
        np.testing.assert_allclose(c.forces, x_ref[i], atol=1e-3)
        it_warm, it_cold = it_warm + w.iterations, it_cold + c.iterations
        assert w.active.shape == (24,) and w.active.dtype == bool
    assert it_warm < it_cold, (it_warm, it_cold)
    with jax.enable_x64(True):
        s64 = ForceQPSolver(dtype=np.float64)
        seq64 = T.control_sequence(10, seed=17, dtype=np.float64)
        x64, certified, _ = T.reference_batch(seq64)
        for i in range(10):
            res = s64.solve(*seq64.arrays(i))
            assert res.status == QPStatus.SOLVED and certified[i]
            np.testing.assert_allclose(res.forces, x64[i], atol=1e-9)


def test_solver_object_bad_input():
    """A wrong shape (also one numpy would broadcast) names the argument; lists and float64
    arrays give the float32 arrays' answer; NaN input gives
    zero forces and NONFINITE_INPUT; solvers it does not run and float64 without x64 are
    refused (at construction, and at a solve after x64 was turned off)."""
    from vnqp.qp.single import ForceQPSolver

    s = ForceQPSolver()
    inst = T.random_instances(1, seed=3, dtype=np.float32)
    args = inst.arrays(0)
    with pytest.raises(ValueError, match="foot_pos must have shape"):
        s.solve(*args[:4], np.zeros((3, 3)), args[5])
    with pytest.raises(ValueError, match="g must have shape"):  # would broadcast silently
        s.solve(np.zeros(1), *args[1:])
    with pytest.raises(ValueError, match="active0 must have shape"):
        s.solve(*args, active0=np.zeros(20, bool))
    # array-likes (lists, float64 arrays) take the checked path: the same buffer, same answer
    cold = ForceQPSolver(warm_start=False)
    ref = cold.solve(*args)
    for like in ([a.tolist() for a in args], [np.asarray(a, np.float64) for a in args]):
        res = cold.solve(*like)
        np.testing.assert_array_equal(res.forces, ref.forces)
        assert (res.status, res.iterations) == (ref.status, ref.iterations)
        np.testing.assert_array_equal(res.active, ref.active)
    bad = list(args)
    bad[1] = np.full((6, 6), np.nan, np.float32)
    res = s.solve(*bad)
    assert res.status == QPStatus.NONFINITE_INPUT and np.all(res.forces == 0.0)
    assert s.solve(*args).status == QPStatus.SOLVED
    with pytest.raises(ValueError, match="'ipm'"):
        ForceQPSolver(ForceQPParams(solver="ipm"))
    if not jax.config.jax_enable_x64:
        with pytest.raises(ValueError, match="jax_enable_x64"):
            ForceQPSolver(dtype=np.float64)
        with jax.enable_x64(True):
            s64 = ForceQPSolver(dtype=np.float64)
        with pytest.raises(ValueError, match="jax_enable_x64 on only"):  # not float32 silently
            s64.solve(*args)


def test_the_kernel_is_traced_once_per_setting(monkeypatch):
    """Callers that trace the solve again (a second jit, a vmap, a rollout traced twice)
    reuse the kernel's one trace per static setting and its batched form; the JVP's kernel
    (with the sensitivity) is a second setting. ``max_iter=37``: a setting no other test
    has traced in this process."""
    calls = []
    inner = AS.solve_active_set

    def counting(*a, **kw):
        calls.append(kw["with_sensitivity"])
        return inner(*a, **kw)

    monkeypatch.setattr(AS, "solve_active_set", counting)
    args = _args(T.random_instances(3, seed=8, dtype=np.float32))
    p = _params(max_iter=37)
    jax.jit(lambda *a: solve_force_qp(*a, p)).trace(*(a[0] for a in args))
    jax.jit(lambda *a: solve_force_qp(*a, p)).trace(*(a[1] for a in args))
    jax.jit(jax.vmap(lambda *a: solve_force_qp(*a, p))).trace(*args)
    jax.jit(jax.vmap(lambda *a: solve_force_qp(*a, p).forces)).trace(*args)
    assert calls == [False]
    jax.jit(lambda g, *a: jax.jvp(lambda g: solve_force_qp(g, *a, p).forces, (g,),
                                  (jnp.ones_like(g),))).trace(*(a[0] for a in args))
    assert calls == [False, True]
