"""The friction-cone option of the force QP (``ForceQPParams.faces``: a finer pyramid through
the one row layout of vnqp.qp.problem): the default solver against DAQP on rows written out
here in numpy, with a KKT certificate from DAQP's multipliers; its JVP against central
differences; bad settings refused."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vnqp.qp import ForceQPParams, QPStatus, solve_force_qp
from vnqp.qp import testing as T

FACES = 8


def _rows_np(mu, fz_max, faces):
    """G [4R, 12], h [4R] of the pyramid with ``faces`` faces d_kᵀF_xy ≤ μF_z (pair j at the
    angle 2πj/faces), −F_z ≤ 0 and F_z ≤ fz_max, written independently of vnqp."""
    ang = np.repeat(2 * np.pi * np.arange(faces // 2) / faces, 2) + np.tile([0, np.pi],
                                                                            faces // 2)
    foot = np.concatenate([np.stack([np.cos(ang), np.sin(ang), -mu * np.ones(faces)], 1),
                           [[0, 0, -1.0], [0, 0, 1.0]]])
    h = np.concatenate([np.zeros(faces + 1), [fz_max]])
    return np.kron(np.eye(4), foot), np.tile(h, 4)


def _certified_reference(P, q, G, h, row_mask):
    """DAQP's solution with a KKT certificate from its multipliers (float64): stationarity,
    feasibility, λ ≥ 0 and complementarity to 1e-8 (scaled)."""
    import daqp

    x, _, flag, info = daqp.solve(P, q, G, np.where(row_mask, h, 1e30), np.full(len(h), -1e30),
                                  np.zeros(len(h), np.int32), primal_tol=1e-12)
    lam = np.asarray(info["lam"])
    slack = h - G @ x
    scale = 1 + np.abs(q).max()
    ok = (flag == 1 and np.abs(P @ x + q + G.T @ lam).max() <= 1e-8 * scale
          and (slack[row_mask] >= -1e-9).all() and (lam >= -1e-10 * scale).all()
          and np.abs(lam * np.where(row_mask, slack, 0)).max() <= 1e-8 * scale)
    return x, ok


def test_finer_pyramid_matches_a_certified_reference():
    """faces=8 in float64 on 150 random instances: forces within 1e-6 N of DAQP's certified
    solution on independently built rows, status SOLVED, violation below 1e-9 N on those
    rows; and the option matters: on many instances the answer differs from the 4-face
    pyramid's (both from DAQP)."""
    inst = T.random_instances(150, seed=41)
    refs = {}
    for faces in (FACES, 4):
        G, h = _rows_np(T.MU, T.FZ_MAX, faces)
        for i in range(len(inst.g)):
            P, q, *_ = T.qp_data_np(inst, i)
            x, ok = _certified_reference(P, q, G, h, np.repeat(inst.contact[i], faces + 2))
            assert ok, (faces, i)
            refs.setdefault(faces, []).append(x)
    x_ref, x_ref4 = np.stack(refs[FACES]), np.stack(refs[4])
    with jax.enable_x64(True):
        args = [jnp.asarray(a) for a in inst.arrays()]
        p8 = ForceQPParams(faces=FACES)
        res = jax.jit(jax.vmap(lambda *a: solve_force_qp(*a, p8)))(*args)
    forces = np.asarray(res.forces)
    assert (np.asarray(res.status) == QPStatus.SOLVED).all()
    assert np.abs(forces - x_ref).max() <= 1e-6
    G, h = _rows_np(T.MU, T.FZ_MAX, FACES)
    row_mask = np.repeat(inst.contact, FACES + 2, axis=1)
    assert np.where(row_mask, forces @ G.T - h, 0).max() <= 1e-9
    assert np.asarray(res.violation).max() <= 1e-9
    assert np.asarray(res.active).shape == (150, 4 * (FACES + 2))
    differs = np.abs(x_ref - x_ref4).max(axis=1) > 0.1  # the 4-face pyramid's answers
    assert differs.mean() > 0.2, differs.mean()


def test_finer_pyramid_jvp_matches_finite_differences():
    """d(wᵀF)/dg by the implicit layer (forward mode) with faces=8 against central
    differences (float64) where the active set is the same at ±eps."""
    inst = T.random_instances(6, seed=43)
    rng = np.random.default_rng(0)
    p8 = ForceQPParams(faces=FACES)
    with jax.enable_x64(True):
        def solve(g, *a):
            res = solve_force_qp(g, *a, p8)
            return res.forces, res.active

        f = jax.jit(solve)
        jvp = jax.jit(lambda g, d, *a: jax.jvp(lambda g: solve(g, *a)[0], (g,), (d,))[1])
        checked = 0
        for i in range(6):
            g, *rest = (jnp.asarray(a) for a in inst.arrays(i))
            d = jnp.asarray(rng.normal(size=6))
            eps = 1e-6 * (1 + float(jnp.abs(g).max()))
            (fp, ap), (fm, am), (_, a0) = f(g + eps * d, *rest), f(g - eps * d, *rest), f(g, *rest)
            if not (np.array_equal(ap, a0) and np.array_equal(am, a0)):
                continue
            fd = (np.asarray(fp) - np.asarray(fm)) / (2 * eps)
            np.testing.assert_allclose(np.asarray(jvp(g, d, *rest)), fd, rtol=1e-5,
                                       atol=1e-6 * (1 + np.abs(fd).max()))
            checked += 1
    assert checked >= 4, checked


def test_bad_cone_settings_are_refused():
    args = [jnp.asarray(a) for a in T.random_instances(1, seed=1, dtype=np.float32).arrays(0)]
    for faces in (3, 6.0, 2, 7):
        with pytest.raises(ValueError, match="faces must be an even integer"):
            solve_force_qp(*args, ForceQPParams(faces=faces))
    with pytest.raises(ValueError, match="4-face pyramid only"):
        solve_force_qp(*args, ForceQPParams(faces=FACES, solver="ipm"))
