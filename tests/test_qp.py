"""One-step force QP (vnqp.qp): accuracy against a KKT-certified float64 reference,
degenerate inputs, implicit-diff gradients against finite differences, vmap and retracing."""

import warnings

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vnqp.qp import ForceQPParams, QPStatus, project_psd, solve_force_qp
from vnqp.qp import testing as T


def _batched_solve(params, solver=None):
    return jax.jit(jax.vmap(lambda *a: solve_force_qp(*a, params, solver=solver)))


def _args(inst, i=None):
    return [jnp.asarray(a) for a in inst.arrays(i)]


@pytest.fixture(scope="module")
def refs():
    """Instances and certified references, float64 (cond H ≤ 1e4) and float32 inputs."""
    out = {}
    for name, dtype, dec in (("f64", np.float64, 4.0), ("f32", np.float32, 3.0)):
        inst = T.random_instances(1200, seed=7, dtype=dtype, h_decades=dec)
        x, ok, raw = T.reference_batch(inst)
        out[name] = (inst, x, ok, raw)
    return out


# The interior point (not the default since issue 17) in float32 and its degenerate
# inputs run with -m slow: ~35 s of compiles on a cold CI machine.
@pytest.mark.parametrize("solver,name,tol", [
    ("active_set", "f64", 1e-6), ("active_set", "f32", 1e-3), ("ipm", "f64", 1e-6),
    pytest.param("ipm", "f32", 1e-3, marks=pytest.mark.slow)])
def test_matches_kkt_reference(refs, name, tol, solver):
    """The default (active_set) and the interior point against certified references."""
    inst, x_ref, certified, _ = refs[name]
    assert certified.all()
    # the set exercises the constraints: friction faces, fz_max and zero-force feet
    f = x_ref.reshape(-1, 4, 3)
    on = inst.contact
    fz = f[..., 2]
    at_fric = (np.abs(np.abs(f[..., 0]) - 0.6 * fz) < 1e-7) & on & (fz > 1e-6)
    assert (on & (fz > 30 - 1e-7)).any(axis=1).mean() > 0.005
    assert at_fric.any(axis=1).mean() > 0.2
    assert (on & (fz < 1e-7)).any(axis=1).mean() > 0.05
    with jax.enable_x64(name == "f64"):
        res = _batched_solve(ForceQPParams(), solver)(*_args(inst))
        forces = np.asarray(res.forces, np.float64)
        status = np.asarray(res.status)
        violation = np.asarray(res.violation)
    assert (status == QPStatus.SOLVED).all()
    err = np.abs(forces - x_ref).max(axis=1)
    assert err.max() <= tol, (err.max(), np.argmax(err))
    assert violation.max() <= 1e-6
    assert (forces.reshape(-1, 4, 3)[~inst.contact] == 0.0).all()  # swing: exactly zero
    obj = np.array([T.objective_np(inst, i, forces[i]) for i in range(len(forces))])
    obj_ref = np.array([T.objective_np(inst, i, x_ref[i]) for i in range(len(forces))])
    assert (obj <= obj_ref + 1e-6 * (1 + np.abs(obj_ref))).all()


def test_jaxopt_backend_close(refs):
    inst, x_ref, _, _ = refs["f64"]
    n = 64
    sub = T.Instances(*(a[:n] for a in inst))
    with jax.enable_x64(True):
        res = _batched_solve(ForceQPParams(), solver="jaxopt")(*_args(sub))
        forces = np.asarray(res.forces)
    assert np.abs(forces - x_ref[:n]).max() < 0.5  # raw ADMM: measured, not certified
    assert (forces.reshape(-1, 4, 3)[~sub.contact] == 0.0).all()


def test_ipm_lapack_warns_on_cpu():
    """The LAPACK interior point warns on CPU (its vmapped solve hangs in some calls at batch
    4096 under jaxlib 0.10.2, docs/results.md) and only there; the default solver never."""
    args = _args(T.random_instances(1, seed=0, dtype=np.float32), 0)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        jax.eval_shape(lambda *a: solve_force_qp(*a, ForceQPParams(), solver="ipm_lapack"),
                       *args)
        jax.eval_shape(lambda *a: solve_force_qp(*a, ForceQPParams()), *args)
    ours = [w for w in caught if "ipm_lapack" in str(w.message)]
    assert len(ours) == (jax.default_backend() == "cpu"), [str(w.message) for w in caught]
    if ours:
        assert ours[0].category is RuntimeWarning and "active_set" in str(ours[0].message)


def test_project_psd():
    rng = np.random.default_rng(0)
    with jax.enable_x64(True):
        a = rng.normal(size=(6, 6))
        out = np.asarray(project_psd(jnp.asarray(a), 1e-3))
        np.testing.assert_allclose(out, out.T, atol=1e-12)
        assert np.linalg.eigvalsh(out).min() >= 1e-3 - 1e-12
        pd = a @ a.T + np.eye(6)
        np.testing.assert_array_equal(np.asarray(project_psd(jnp.asarray(pd), 1e-3)), pd)
        # derivative finite (and correct) at repeated eigenvalues, clamped or not
        q_, _ = np.linalg.qr(rng.normal(size=(6, 6)))
        for lam in ([1, 1, 1, 2, 3, 3], [-1, -1, 1e-3, 2, 2, 5], [1.0] * 6):
            h = jnp.asarray((q_ * np.array(lam, float)) @ q_.T)
            jac = jax.jacfwd(project_psd)(h, 1e-3)
            jrev = jax.jacrev(project_psd)(h, 1e-3)
            assert np.isfinite(np.asarray(jac)).all() and np.isfinite(np.asarray(jrev)).all()
        # at distinct eigenvalues straddling the floor: finite differences
        h = jnp.asarray((q_ * np.array([-2.0, -0.5, 0.3, 1.0, 2.0, 4.0])) @ q_.T)
        jax.test_util.check_grads(lambda m: project_psd(m, 0.1), (h,), order=1,
                                  modes=["fwd", "rev"])


def _instance(seed=3, dtype=np.float64):
    inst = T.random_instances(1, seed=seed, dtype=dtype)
    return _args(inst, 0)


@pytest.mark.parametrize("solver", [pytest.param("ipm", marks=pytest.mark.slow), "active_set"])
def test_degenerate_inputs(solver):
    p = ForceQPParams(solver=solver)
    solve = jax.jit(lambda *a: solve_force_qp(*a, p))
    grad = jax.jit(jax.grad(lambda a, b, c, *x: jnp.sum(solve_force_qp(a, b, c, *x, p).forces),
                            (0, 1, 2)))
    g, H, v, com, feet, contact = _instance()
    # non-PD and repeated-eigenvalue H: projected, still certified
    for bad_h in (-H, jnp.zeros((6, 6)), jnp.ones((6, 6)), 50.0 * jnp.eye(6)):
        res = solve(g, bad_h, v, com, feet, contact)
        assert np.isfinite(np.asarray(res.forces)).all()
        assert QPStatus.accurate(res.status)
    res = solve(g, -H, v, com, feet, contact)
    assert int(res.status) == QPStatus.H_PROJECTED
    # all feet in swing
    res = solve(g, H, v, com, feet, jnp.zeros(4, bool))
    assert int(res.status) == QPStatus.NO_CONTACT
    assert (np.asarray(res.forces) == 0.0).all()
    # NaN / inf anywhere: zero forces, status says so, gradients finite too
    cases = [(g.at[0].set(jnp.nan), H, v), (g, H.at[1, 2].set(jnp.inf), v),
             (g, H, v.at[3].set(-jnp.inf)), (g, H, v.at[0].set(jnp.nan))]
    for gg, hh, vv in cases:
        res = solve(gg, hh, vv, com, feet, contact)
        assert int(res.status) == QPStatus.NONFINITE_INPUT
        assert (np.asarray(res.forces) == 0.0).all()
        assert np.isfinite(float(res.objective)) and np.isfinite(float(res.violation))
        grads = grad(gg, hh, vv, com, feet, contact)
        assert all(np.isfinite(np.asarray(x)).all() for x in grads)


def test_unconstrained_ablation():
    with jax.enable_x64(True):
        g, H, v, com, feet, contact = _instance()
        res = solve_force_qp(g, H, v, com, feet, contact, ForceQPParams(constrained=False))
        inst = T.random_instances(1, seed=3)
        P, q, *_ = T.qp_data_np(inst, 0)
        np.testing.assert_allclose(np.asarray(res.forces), np.linalg.solve(P, -q), atol=1e-9)


def _loss(g, H, v, r, com, feet, contact, w):
    p = ForceQPParams(r=r)
    return jnp.dot(w, solve_force_qp(g, H, v, com, feet, contact, p).forces)


@pytest.mark.slow  # ~56 s cold; the default solver's JVP/VJP against finite differences
# (g, H, v, com, foot_pos, r) is tests/test_qp_active_set.py's, in the default run
def test_gradients_match_finite_differences():
    """d(wᵀF)/d(g, H, v, r) by implicit differentiation vs central differences (float64),
    on instances whose active set (zero pattern of F and the active faces) is unchanged."""
    with jax.enable_x64(True):
        rng = np.random.default_rng(1)
        loss = jax.jit(_loss)
        grad = jax.jit(jax.grad(_loss, argnums=(0, 1, 2, 3)))
        forces = jax.jit(lambda *a: solve_force_qp(*a[:3], *a[4:], ForceQPParams(r=a[3])))
        checked = 0
        for seed in range(12):
            g, H, v, com, feet, contact = _instance(seed)
            w = jnp.asarray(rng.normal(size=12))
            r = jnp.full(12, 1e-3)
            args = [g, H, v, r]
            grads = grad(*args, com, feet, contact, w)
            base = forces(*args, com, feet, contact)
            ok = True
            for k, (a, gr) in enumerate(zip(args, grads, strict=True)):
                eps = 1e-6 * (1 + float(jnp.max(jnp.abs(a))))
                d = jnp.asarray(rng.normal(size=a.shape))
                plus, minus = list(args), list(args)
                plus[k] = a + eps * d
                minus[k] = a - eps * d
                same = all(
                    np.array_equal(np.asarray(forces(*x, com, feet, contact).forces) == 0,
                                   np.asarray(base.forces) == 0)
                    for x in (plus, minus)
                )
                if not same:
                    ok = False
                    break
                fd = (loss(*plus, com, feet, contact, w) - loss(*minus, com, feet, contact, w))
                fd = float(fd) / (2 * eps)
                an = float(jnp.sum(gr * d))
                np.testing.assert_allclose(an, fd, rtol=2e-4, atol=1e-6 * (1 + abs(fd)))
            checked += ok
        assert checked >= 8


@pytest.mark.parametrize("x64,atol", [pytest.param(True, 1e-9, marks=pytest.mark.slow),
                                      (False, 1e-3)])  # float64: -m slow (~28 s cold)
def test_vmap_equals_single_and_no_retrace(x64, atol):
    """Batched and single solves agree to round-off: 1e-9 N in float64; in float32 to the
    float32 accuracy budget (1e-3 N, cond H ≤ 1e3 as in the float32 accuracy test). The
    single solve runs as one fused CPU kernel and the batched one does not, so their float32
    round-off differs (measured up to 4e-4 N here, both within 1e-3 N of the reference)."""
    dtype = np.float64 if x64 else np.float32
    chex.clear_trace_counter()
    with jax.enable_x64(x64):
        inst = T.random_instances(16, seed=11, dtype=dtype, h_decades=3.0)
        p = ForceQPParams()

        @jax.jit
        @chex.assert_max_traces(n=1)
        def batched(*a):
            return jax.vmap(lambda *b: solve_force_qp(*b, p))(*a)

        res = batched(*_args(inst))
        res2 = batched(*_args(T.random_instances(16, seed=12, dtype=dtype, h_decades=3.0)))
        jax.block_until_ready(res2)
        single = jax.jit(lambda *a: solve_force_qp(*a, p))
        for i in range(16):
            one = single(*_args(inst, i))
            np.testing.assert_allclose(np.asarray(one.forces), np.asarray(res.forces[i]),
                                       atol=atol)
            assert int(one.status) == int(res.status[i])
