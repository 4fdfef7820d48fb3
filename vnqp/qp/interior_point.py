"""Interior point + active-set polish for the force QP (:mod:`vnqp.qp.problem`; the paper's
4-face pyramid only).

Problem: ``min ½ xᵀ P x + qᵀ x  s.t.  G x ≤ h`` on the rows of feet in contact (all six rows
of the layout; ``fz_min`` is kept so that a foot whose force is zero, the "apex", has a
simple description).

Method: a Mehrotra predictor–corrector primal–dual interior point on the dense 12×12 normal
equations (Cholesky), at most ``max_iter`` iterations in a ``lax.while_loop``, then
*polished*: the active set is read off the iterate (``s < λ``), a foot with two opposite
faces (or ``fz_min``) active is put at the apex (rows face 0, face 2, ``fz_min``: three
independent rows), and the equality-constrained QP on that set is solved exactly (Schur
complement on the Cholesky factor of ``P``, three slots per foot), refined with the factored
``P``. The polished point is accepted only if it is primal feasible and its multipliers have
the right signs (for an apex foot: the objective gradient lies in the pyramid's dual cone,
``w_z ≥ μ(|w_x| + |w_y|)``); at most four repairs of the set (add the most violated row,
drop the most negative multiplier, release an apex foot); otherwise the interior-point
iterate is returned and the status says so.

The dense routines are :mod:`vnqp.qp.linalg`'s loops (:data:`LOOPS`, fused into one CPU
kernel) or LAPACK (:data:`LAPACK`, ``"ipm_lapack"``: the GPU path, on CPU for benchmarks).
"""

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from vnqp.qp import linalg
from vnqp.qp.problem import NFEET, ForceQP, QPSolution, QPStatus, SolverOptions


class LinAlg(NamedTuple):
    """The dense routines a solve uses: ``cholesky(A)``, ``cho_solve(L, B)``,
    ``solve_lower(L, B)`` (B [n] or [n, m])."""

    cholesky: object
    cho_solve: object
    solve_lower: object


LOOPS = LinAlg(linalg.cholesky, linalg.cho_solve, linalg.solve_lower)
LAPACK = LinAlg(jnp.linalg.cholesky, lambda L, B: jax.scipy.linalg.cho_solve((L, True), B),
                lambda L, B: jax.scipy.linalg.solve_triangular(L, B, lower=True))


def default_tol(dtype) -> float:
    """Stopping tolerance: 1e-8 (float64), 1e-5 (float32); the polish gives the accuracy."""
    return 1e-8 if jnp.dtype(dtype) == jnp.float64 else 1e-5


class _IPMState(NamedTuple):
    x: jax.Array
    s: jax.Array
    lam: jax.Array
    it: jax.Array
    done: jax.Array  # converged to tol
    stalled: jax.Array  # stopped on a non-finite step


def _max_step(z, dz):
    """Largest α ∈ (0, 1] with z + α dz ≥ 0 (z > 0)."""
    ratio = jnp.where(dz < 0, -z / jnp.where(dz < 0, dz, -1.0), jnp.inf)
    return jnp.minimum(1.0, jnp.min(ratio))


def interior_point(qp: ForceQP, max_iter: int, tol: float, la: LinAlg) -> _IPMState:
    """Mehrotra predictor–corrector IPM; masked rows frozen at s = 1, λ = 0. Stops when the
    scaled dual and primal residuals and the mean complementarity are below ``tol``."""
    P, q, row_mask, Gf = qp.P, qp.q, qp.row_mask, qp.Gf
    dtype = P.dtype
    mf = row_mask.astype(dtype)
    m = jnp.maximum(jnp.sum(mf), 1.0)
    gx = lambda x: mf * linalg.rows_apply(Gf, x)  # noqa: E731  (masked rows zero)
    gty = lambda y: linalg.rows_apply_t(Gf, mf * y)  # noqa: E731
    h = jnp.tile(qp.hf, NFEET)
    hm = jnp.where(row_mask, h, 1.0)
    x0 = jnp.zeros((NFEET, 3), dtype).at[:, 2].set(jnp.where(qp.on, 0.25 * qp.fz_max, 0.0))
    x0 = x0.ravel()
    qscale = 1.0 + jnp.max(jnp.abs(q))
    hscale = 1.0 + jnp.max(jnp.abs(h))

    def residuals(st):
        return (P @ st.x + q + gty(st.lam), mf * (gx(st.x) + st.s - hm),
                jnp.dot(st.s, st.lam) / m)

    def converged(rd, rp, mu):
        return ((jnp.max(jnp.abs(rd)) <= tol * qscale) & (jnp.max(jnp.abs(rp)) <= tol * hscale)
                & (mu <= tol * tol * qscale * hscale))

    def body(st):
        rd, rp, mu = residuals(st)
        w = mf * st.lam / st.s
        L = la.cholesky(P + linalg.rows_gram(Gf, w))

        def direction(rc):
            dx = la.cho_solve(L, -rd - gty(w * rp - mf * rc / st.s))
            gdx = gx(dx)
            return dx, mf * (-rp - gdx), mf * (w * (gdx + rp) - rc / st.s)

        dx_a, ds_a, dl_a = direction(st.s * st.lam)
        a_aff = jnp.minimum(_max_step(st.s, ds_a), _max_step(st.lam + (1 - mf), dl_a))
        mu_aff = jnp.dot(st.s + a_aff * ds_a, st.lam + a_aff * dl_a) / m
        sigma = jnp.clip(mu_aff / jnp.maximum(mu, jnp.finfo(dtype).tiny), 0.0, 1.0) ** 3
        dx, ds, dl = direction(mf * (st.s * st.lam + ds_a * dl_a - sigma * mu))
        alpha = 0.99 * jnp.minimum(_max_step(st.s, ds), _max_step(st.lam + (1 - mf), dl))
        new = _IPMState(st.x + alpha * dx, jnp.where(row_mask, st.s + alpha * ds, 1.0),
                        mf * (st.lam + alpha * dl), st.it + 1, st.done, st.stalled)
        # A non-finite step (Cholesky breakdown when λ/s overflows near the end) keeps the
        # previous iterate and stops; the polish then decides.
        finite = jnp.all(jnp.isfinite(new.x)) & jnp.all(jnp.isfinite(new.lam))
        finite &= jnp.all(new.s > 0)
        new = jax.tree.map(lambda a, b: jnp.where(finite, a, b), new, st._replace(it=st.it + 1))
        return new._replace(done=converged(*residuals(new)), stalled=~finite)

    zero = jnp.zeros((), bool)
    st = _IPMState(x0, jnp.where(row_mask, hm - gx(x0), 1.0), mf * jnp.sqrt(qscale),
                   jnp.zeros((), jnp.int32), zero, zero)
    st = st._replace(done=converged(*residuals(st)))
    return lax.while_loop(lambda st: (~st.done) & (~st.stalled) & (st.it < max_iter), body, st)


# ------------------------------------------------------------------ equality KKT (polish)
class _EqKKT(NamedTuple):
    """Factorisation of the equality KKT system on an active set: P = L Lᵀ, Schur Ls."""

    L: jax.Array
    Ga: jax.Array
    af: jax.Array
    Ls: jax.Array


def _eq_factor(L, G, active, la: LinAlg) -> _EqKKT:
    af = active.astype(L.dtype)
    Ga = G * af[:, None]
    Y = la.solve_lower(L, Ga.T)  # L⁻¹ G_Aᵀ  [12, 4R]
    return _EqKKT(L, Ga, af, la.cholesky(linalg.matmul(Y.T, Y) + jnp.diag(1.0 - af)))


def _eq_solve(f: _EqKKT, q, h, la: LinAlg):
    """x [12], λ [4R] with P x + q + G_Aᵀλ = 0, G_A x = h_A (λ = 0 off the active set)."""
    xu = la.cho_solve(f.L, -q)
    lam = f.af * la.cho_solve(f.Ls, f.Ga @ xu - f.af * h)
    return xu - la.cho_solve(f.L, f.Ga.T @ lam), lam


def _eq_qp_refined(f: _EqKKT, pmv, q, h, n_refine: int, la: LinAlg):
    """Equality-QP solve plus ``n_refine`` refinement steps with residuals from the matvec
    ``pmv`` (the factored ``Bᵀ H B x + d x``: accurate where a float32 ``P`` is not)."""
    x, lam = _eq_solve(f, q, h, la)
    for _ in range(n_refine):
        rd = pmv(x) + q + f.Ga.T @ lam
        dx, dlam = _eq_solve(f, rd, -f.af * (f.Ga @ x - h), la)
        x, lam = x + dx, lam + dlam
    return x, lam


_APEX_ROWS = jnp.array([True, False, True, False, True, False])  # face 0, face 2, fz_min


def _normalise(act, row_mask):
    """Apex rule: two opposite faces or fz_min held => the apex rows (face 0, 2, fz_min)."""
    act = act.reshape(NFEET, 6)
    apex = (act[:, 0] & act[:, 1]) | (act[:, 2] & act[:, 3]) | act[:, 4]
    act = jnp.where(apex[:, None], _APEX_ROWS[None, :], act)
    return (act & row_mask.reshape(NFEET, 6)).ravel(), apex


def _offences(qp: ForceQP, G, h, x, lam, active, apex, pmv):
    """Scaled KKT offences of (x, λ) on an active set: per row [24] (violation of an inactive
    row, or −λ of a held face) and per foot [4] (apex dual-cone defect)."""
    dscale = 1.0 + jnp.max(jnp.abs(qp.q))
    viol = jnp.where(qp.row_mask & ~active, (G @ x - h) / (1.0 + jnp.max(jnp.abs(h))), -jnp.inf)
    neg = jnp.where(active & ~jnp.repeat(apex, 6), -lam / dscale, -jnp.inf)
    grad = (pmv(x) + qp.q).reshape(NFEET, 3)
    cone = grad[:, 2] - qp.mu * (jnp.abs(grad[:, 0]) + jnp.abs(grad[:, 1]))
    return jnp.maximum(viol, neg), jnp.where(apex & qp.on, -cone / dscale, -jnp.inf)


class _PolishState(NamedTuple):
    active: jax.Array
    nxt: jax.Array
    x: jax.Array
    lam: jax.Array
    ok: jax.Array
    k: jax.Array


def _slot_rows(active, mu, fz_max):
    """A normalised active set [24] as three *slots* per foot (x face: row 0 or 1; y face: row
    2 or 3; z: fz_min or fz_max; at most one row each after :func:`_normalise`): the slot
    matrix Gs [12, 12] (zero rows for empty slots), its right-hand side hs [12], the slot mask
    [12] and ``to_rows`` (slot multipliers [12] -> row multipliers [24]). The equality KKT
    system then has a 12×12 Schur complement instead of 24×24."""
    a = active.reshape(NFEET, 6).T.astype(jnp.result_type(mu))  # [6, 4]
    z = jnp.zeros_like(a[0])
    blocks = jnp.stack([jnp.stack([a[0] - a[1], z, -mu * (a[0] + a[1])], -1),
                        jnp.stack([z, a[2] - a[3], -mu * (a[2] + a[3])], -1),
                        jnp.stack([z, z, a[5] - a[4]], -1)], 1)  # [4 feet, 3 slots, 3]
    eye = jnp.eye(NFEET, dtype=a.dtype)
    Gs = (blocks[:, :, None, :] * eye[:, None, :, None]).reshape(3 * NFEET, 3 * NFEET)
    on = jnp.stack([a[0] + a[1], a[2] + a[3], a[4] + a[5]], 1).ravel() > 0

    def to_rows(lam_s):
        ls = lam_s.reshape(NFEET, 3).T
        return jnp.stack([a[0] * ls[0], a[1] * ls[0], a[2] * ls[1], a[3] * ls[1],
                          a[4] * ls[2], a[5] * ls[2]], 1).ravel()

    return Gs, jnp.stack([z, z, fz_max * a[5]], 1).ravel(), on, to_rows


def _polish(qp: ForceQP, L, pmv, active0, n_refine, n_repair, tol, la) -> _PolishState:
    """Equality-KKT solves (in the slot form) on a repaired active set (module docstring)."""
    G, h = qp.dense_rows()

    def solve(active):
        active, apex = _normalise(active, qp.row_mask)
        Gs, hs, on, to_rows = _slot_rows(active, qp.mu, qp.fz_max)
        x, lam_s = _eq_qp_refined(_eq_factor(L, Gs, on, la), pmv, qp.q, hs, n_refine, la)
        lam = to_rows(lam_s)
        rows, feet = _offences(qp, G, h, x, lam, active, apex, pmv)
        ok = (jnp.maximum(jnp.max(rows), jnp.max(feet)) <= tol) & jnp.all(jnp.isfinite(x))
        flip = active ^ (jnp.arange(G.shape[0]) == jnp.argmax(rows))
        release = active & jnp.repeat(jnp.arange(NFEET) != jnp.argmax(feet), 6)
        return active, jnp.where(jnp.max(feet) > jnp.max(rows), release, flip), x, lam, ok

    st = _PolishState(*solve(active0), jnp.zeros((), jnp.int32))
    return lax.while_loop(lambda st: (~st.ok) & (st.k < n_repair),
                          lambda st: _PolishState(*solve(st.nxt), st.k + 1), st)


def solve(qp: ForceQP, warm, opts: SolverOptions, la: LinAlg = LOOPS) -> QPSolution:
    """The force QP by the interior point and its polish (``warm`` is not used). Defaults:
    30 iterations, :func:`default_tol`."""
    # (the 4-face pyramid only: vnqp.qp.force_qp.check_solver refuses others at the entry)
    f32 = qp.P.dtype == jnp.float32
    tol = default_tol(qp.P.dtype) if opts.tol is None else opts.tol
    st = interior_point(qp, 30 if opts.max_iter is None else opts.max_iter, tol, la)
    B, H, d = qp.B, qp.H, qp.d
    pmv = lambda x: B.T @ (H @ (B @ x)) + d * x  # noqa: E731
    pol = _polish(qp, la.cholesky(qp.P), pmv, (st.s < st.lam) & qp.row_mask,
                  2 if f32 else 1, 4, 1e-5 if f32 else 1e-10, la)
    # A certified polish is exact whatever the IPM's own stopping test said.
    failed = int(QPStatus.POLISH_FAILED) | jnp.where(st.done, 0, int(QPStatus.MAX_ITER))
    status = jnp.where(pol.ok, 0, failed).astype(jnp.int32)
    return QPSolution(jnp.where(pol.ok, pol.x, st.x), pol.active, status, st.it + pol.k)


solve_lapack = partial(solve, la=LAPACK)
