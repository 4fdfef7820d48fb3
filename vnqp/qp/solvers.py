"""Dense solvers for the 12-variable foot-force QP (DESIGN §6).

Problem (one robot, fixed shapes so it vmaps)::

    min_x ½ xᵀ P x + qᵀ x    s.t.  G x ≤ h  on the rows where ``row_mask`` holds

``x = [F_FL, F_FR, F_HL, F_HR]`` [12]; ``P`` [12, 12] positive definite; rows come in six per
foot (:func:`constraint_rows`), in this order::

    0: Fx − μFz ≤ 0   1: −Fx − μFz ≤ 0   2: Fy − μFz ≤ 0   3: −Fy − μFz ≤ 0
    4: −Fz ≤ 0        5: Fz ≤ fz_max

Row 4 is implied by rows 0–3; it is kept so that a foot whose force is zero ("apex") has a
simple description. Swing feet have all rows masked and their variables pinned by the caller
(identity block in ``P``, zero in ``q``).

Default solver (``"ipm"``): a Mehrotra predictor–corrector primal–dual interior-point method
on the dense 12×12 normal equations (Cholesky), run for at most ``max_iter`` iterations in a
``lax.while_loop``, then *polished*: the active set is read off the iterate (``s < λ``),
a foot with two opposite friction faces (or ``Fz ≥ 0``) active is put at the apex, and the
equality-constrained QP on that active set is solved exactly (Schur complement on the
Cholesky factor of ``P``). The polished point is accepted only if it is primal feasible and
its multipliers have the right signs (for an apex foot: the objective gradient lies in the
dual cone of the pyramid, ``w_z ≥ μ(|w_x| + |w_y|)``); otherwise the interior-point iterate is
returned and the status says so. Apex feet make the friction rows linearly dependent, which
is why they are pinned as a whole (three independent rows 0, 2, 4) rather than kept row by row.

Derivatives (``jax.custom_vjp``): implicit differentiation of the equality KKT system of the
final active set, ``P x + q + G_Aᵀ λ = 0, G_A x = h_A``, reusing the forward factorisation
pattern; exact wherever the active set does not change.

``"jaxopt"``: :class:`jaxopt.BoxOSQP` (ADMM) on the same problem, with jaxopt's own implicit
differentiation; kept selectable for comparison.
"""

from enum import IntFlag
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from vnqp.qp import linalg

NV = 12
ROWS_PER_FOOT = 6
NC = 4 * ROWS_PER_FOOT
# Rows that pin an apex foot to F = 0: Fx = μFz, Fy = μFz, Fz = 0.
_APEX_ROWS = jnp.array([True, False, True, False, True, False])


class QPStatus(IntFlag):
    """Status of a force-QP solve, a bit set (``int32`` in results).

    ``SOLVED`` (0) alone means a KKT-certified solution; ``H_PROJECTED`` alone also gives one,
    of the problem with ``H`` replaced by its PD projection. Any of ``MAX_ITER``,
    ``POLISH_FAILED`` means the forces are the best iterate (feasible up to clipping, less
    accurate). ``NONFINITE_INPUT`` means NaN/inf in the inputs: forces are zero (finite)
    and the caller picks the fallback. ``NO_CONTACT``: all feet in swing, forces exactly zero.
    """

    SOLVED = 0
    H_PROJECTED = 1  # H had eigenvalues below the floor (non-PD) and was clamped
    MAX_ITER = 2  # interior point stopped at max_iter before its tolerance
    POLISH_FAILED = 4  # active-set refinement not certified; iterate returned
    NO_CONTACT = 8  # no foot in contact: F = 0
    NONFINITE_INPUT = 16  # NaN or inf in g, H, v, com, foot_pos or r: F = 0

    @staticmethod
    def accurate(status) -> jax.Array:
        """True where ``status`` certifies the forces (SOLVED, H_PROJECTED, NO_CONTACT)."""
        bad = QPStatus.MAX_ITER | QPStatus.POLISH_FAILED | QPStatus.NONFINITE_INPUT
        return (jnp.asarray(status) & int(bad)) == 0


class QPSolution(NamedTuple):
    """Solver output. x [12]; lam [24] multipliers; active [24] rows held as equalities
    (apex feet as rows 0, 2, 4); status int32 (:class:`QPStatus`); iterations int32."""

    x: jax.Array
    lam: jax.Array
    active: jax.Array
    status: jax.Array
    iterations: jax.Array


def constraint_rows(mu, fz_max, dtype) -> tuple[jax.Array, jax.Array]:
    """Friction-pyramid and Fz rows for all four feet: G [24, 12], h [24]."""
    mu = jnp.asarray(mu, dtype)
    z = jnp.zeros((), dtype)
    one = jnp.ones((), dtype)
    foot = jnp.stack(
        [
            jnp.stack([one, z, -mu]),
            jnp.stack([-one, z, -mu]),
            jnp.stack([z, one, -mu]),
            jnp.stack([z, -one, -mu]),
            jnp.stack([z, z, -one]),
            jnp.stack([z, z, one]),
        ]
    )
    G = jnp.kron(jnp.eye(4, dtype=dtype), foot)
    h_foot = jnp.concatenate([jnp.zeros(5, dtype), jnp.asarray(fz_max, dtype)[None]])
    return G, jnp.tile(h_foot, 4)


def default_tol(dtype) -> float:
    """Interior-point stopping tolerance for ``dtype``: 1e-8 (float64), 1e-5 (float32).

    The interior point only has to find the active set; the polish gives the accuracy.
    """
    return 1e-8 if jnp.dtype(dtype) == jnp.float64 else 1e-5


# ------------------------------------------------------------------------ linear algebra
class LinAlg(NamedTuple):
    """The dense routines a solve uses: ``cholesky(A)``, ``cho_solve(L, B)``,
    ``solve_lower(L, B)`` (B [n] or [n, m])."""

    cholesky: object
    cho_solve: object
    solve_lower: object


def _lapack_cho_solve(L, B):
    return jax.scipy.linalg.cho_solve((L, True), B)


def _lapack_solve_lower(L, B):
    return jax.scipy.linalg.solve_triangular(L, B, lower=True)


#: Loops of slices (:mod:`vnqp.qp.linalg`): no custom calls, so XLA:CPU fuses whole solves.
LOOPS = LinAlg(linalg.cholesky, linalg.cho_solve, linalg.solve_lower)
#: ``jnp.linalg`` / LAPACK custom calls (the previous implementation; kept as a baseline).
LAPACK = LinAlg(jnp.linalg.cholesky, _lapack_cho_solve, _lapack_solve_lower)


class RowOps(NamedTuple):
    """Products with the constraint matrix G [24, 12]: ``apply(x) = G x`` [24],
    ``apply_t(y) = Gᵀ y`` [12], ``gram(w) = Gᵀ diag(w) G`` [12, 12]."""

    apply: object
    apply_t: object
    gram: object


def dense_rows(G) -> RowOps:
    """Products with an explicit G (matmuls)."""
    return RowOps(lambda x: G @ x, lambda y: G.T @ y, lambda w: G.T @ (w[:, None] * G))


def pyramid_rows(mu) -> RowOps:
    """Products with the G of :func:`constraint_rows` from its structure (elementwise: each
    foot's six rows touch only its own three forces)."""

    def apply(x):
        fx, fy, fz = x.reshape(4, 3).T
        return jnp.stack([fx - mu * fz, -fx - mu * fz, fy - mu * fz, -fy - mu * fz, -fz, fz],
                         axis=1).ravel()

    def apply_t(y):
        y = y.reshape(4, ROWS_PER_FOOT).T
        fz = -mu * (y[0] + y[1] + y[2] + y[3]) - y[4] + y[5]
        return jnp.stack([y[0] - y[1], y[2] - y[3], fz], axis=1).ravel()

    def gram(w):
        w = w.reshape(4, ROWS_PER_FOOT).T
        z = jnp.zeros_like(w[0])
        xz, yz = -mu * (w[0] - w[1]), -mu * (w[2] - w[3])
        zz = mu * mu * (w[0] + w[1] + w[2] + w[3]) + w[4] + w[5]
        blocks = jnp.stack([jnp.stack([w[0] + w[1], z, xz], -1),
                            jnp.stack([z, w[2] + w[3], yz], -1),
                            jnp.stack([xz, yz, zz], -1)], 1)  # [4, 3, 3]
        eye = jnp.eye(4, dtype=blocks.dtype)
        return (blocks[:, :, None, :] * eye[:, None, :, None]).reshape(NV, NV)

    return RowOps(apply, apply_t, gram)


# ----------------------------------------------------------------------------- interior point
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


def interior_point(P, q, G, h, row_mask, max_iter: int, tol: float,
                   la: LinAlg = LOOPS, rows: RowOps | None = None) -> _IPMState:
    """Mehrotra predictor–corrector IPM. P [12, 12], q [12], G [24, 12], h [24], row_mask [24].

    Masked rows are frozen at s = 1, λ = 0. Stops when the scaled dual and primal residuals and
    the mean complementarity are below ``tol`` or after ``max_iter`` iterations. ``rows``:
    how to multiply by G (default: the explicit ``G``).
    """
    dtype = P.dtype
    mf = row_mask.astype(dtype)
    m = jnp.maximum(jnp.sum(mf), 1.0)
    rows = dense_rows(G) if rows is None else rows
    gx = lambda x: mf * rows.apply(x)  # noqa: E731  (G_m x, masked rows zero)
    gty = lambda y: rows.apply_t(mf * y)  # noqa: E731
    hm = jnp.where(row_mask, h, 1.0)
    fz_max = h[5]
    foot_on = row_mask.reshape(4, ROWS_PER_FOOT)[:, 0]
    x0 = jnp.zeros((4, 3), dtype).at[:, 2].set(jnp.where(foot_on, 0.25 * fz_max, 0.0)).ravel()
    s0 = jnp.where(row_mask, hm - gx(x0), 1.0)
    qscale = 1.0 + jnp.max(jnp.abs(q))
    lam0 = mf * jnp.sqrt(qscale)
    hscale = 1.0 + jnp.max(jnp.abs(h))

    def residuals(st):
        rd = P @ st.x + q + gty(st.lam)
        rp = mf * (gx(st.x) + st.s - hm)
        mu = jnp.dot(st.s, st.lam) / m
        return rd, rp, mu

    def converged(rd, rp, mu):
        return (
            (jnp.max(jnp.abs(rd)) <= tol * qscale)
            & (jnp.max(jnp.abs(rp)) <= tol * hscale)
            & (mu <= tol * tol * qscale * hscale)
        )

    def cond(st):
        return (~st.done) & (~st.stalled) & (st.it < max_iter)

    def body(st):
        rd, rp, mu = residuals(st)
        w = mf * st.lam / st.s
        L = la.cholesky(P + rows.gram(w))

        def direction(rc):
            rhs = -rd - gty(w * rp - mf * rc / st.s)
            dx = la.cho_solve(L, rhs)
            gdx = gx(dx)
            dlam = mf * (w * (gdx + rp) - rc / st.s)
            ds = mf * (-rp - gdx)
            return dx, ds, dlam

        rc_aff = st.s * st.lam
        dx_a, ds_a, dl_a = direction(rc_aff)
        a_aff = jnp.minimum(_max_step(st.s, ds_a), _max_step(st.lam + (1 - mf), dl_a))
        mu_aff = jnp.dot(st.s + a_aff * ds_a, st.lam + a_aff * dl_a) / m
        sigma = jnp.clip(mu_aff / jnp.maximum(mu, jnp.finfo(dtype).tiny), 0.0, 1.0) ** 3
        rc = mf * (st.s * st.lam + ds_a * dl_a - sigma * mu)
        dx, ds, dl = direction(rc)
        alpha = 0.99 * jnp.minimum(_max_step(st.s, ds), _max_step(st.lam + (1 - mf), dl))
        alpha = jnp.minimum(alpha, 1.0)
        new = _IPMState(
            st.x + alpha * dx,
            jnp.where(row_mask, st.s + alpha * ds, 1.0),
            mf * (st.lam + alpha * dl),
            st.it + 1,
            st.done,
            st.stalled,
        )
        # A non-finite step (Cholesky breakdown when λ/s overflows near the end) keeps the
        # previous iterate and stops; the polish then decides.
        finite = jnp.all(jnp.isfinite(new.x)) & jnp.all(jnp.isfinite(new.lam))
        finite &= jnp.all(new.s > 0)
        new = jax.tree.map(lambda a, b: jnp.where(finite, a, b), new, st._replace(it=st.it + 1))
        return new._replace(done=converged(*residuals(new)), stalled=~finite)

    st = _IPMState(x0, s0, lam0, jnp.zeros((), jnp.int32), jnp.zeros((), bool), jnp.zeros((), bool))
    st = st._replace(done=converged(*residuals(st)))
    return lax.while_loop(cond, body, st)


# ------------------------------------------------------------------ equality KKT (active set)
class _EqKKT(NamedTuple):
    """Factorisation of the equality KKT system on an active set: P = L Lᵀ, Schur Ls."""

    L: jax.Array
    Ga: jax.Array
    af: jax.Array
    Ls: jax.Array


def _eq_factor(L, G, active, la: LinAlg) -> _EqKKT:
    af = active.astype(L.dtype)
    Ga = G * af[:, None]
    Y = la.solve_lower(L, Ga.T)  # L⁻¹ G_Aᵀ  [12, 24]
    Ls = la.cholesky(linalg.matmul(Y.T, Y) + jnp.diag(1.0 - af))
    return _EqKKT(L, Ga, af, Ls)


def _eq_solve(f: _EqKKT, q, h, la: LinAlg):
    """x [12], λ [24] with P x + q + G_Aᵀλ = 0, G_A x = h_A (λ = 0 off the active set)."""
    xu = la.cho_solve(f.L, -q)
    lam = f.af * la.cho_solve(f.Ls, f.Ga @ xu - f.af * h)
    x = xu - la.cho_solve(f.L, f.Ga.T @ lam)
    return x, lam


def _eq_qp_refined(f: _EqKKT, pmv, q, h, n_refine: int, la: LinAlg):
    """Equality-QP solve plus ``n_refine`` steps of iterative refinement whose residuals use
    the matvec ``pmv`` (the factored ``B_Fᵀ H B_F x + r x``: accurate in the directions that
    only ``r`` weights, where an explicitly formed float32 ``P`` is not)."""
    x, lam = _eq_solve(f, q, h, la)
    for _ in range(n_refine):
        rd = pmv(x) + q + f.Ga.T @ lam
        rp = f.af * (f.Ga @ x - h)
        dx, dlam = _eq_solve(f, rd, -rp, la)
        x, lam = x + dx, lam + dlam
    return x, lam


def _normalise(act, row_mask):
    """Apex rule on an active set [24]: two opposite friction faces or Fz ≥ 0 => rows 0, 2, 4."""
    act = act.reshape(4, ROWS_PER_FOOT)
    apex = (act[:, 0] & act[:, 1]) | (act[:, 2] & act[:, 3]) | act[:, 4]
    act = jnp.where(apex[:, None], _APEX_ROWS[None, :], act)
    return (act & row_mask.reshape(4, ROWS_PER_FOOT)).ravel(), apex


def _offences(P, q, G, h, row_mask, mu, x, lam, active, apex, pmv):
    """Scaled KKT offences of (x, λ) on an active set: per row [24] (violation of an inactive
    row, or −λ of an active face) and per foot [4] (apex dual-cone defect)."""
    pscale = 1.0 + jnp.max(jnp.abs(h))
    dscale = 1.0 + jnp.max(jnp.abs(q))
    viol = jnp.where(row_mask & ~active, (G @ x - h) / pscale, -jnp.inf)
    apex_rows = jnp.repeat(apex, ROWS_PER_FOOT)
    neg = jnp.where(active & ~apex_rows, -lam / dscale, -jnp.inf)
    grad = (pmv(x) + q).reshape(4, 3)
    cone = grad[:, 2] - mu * (jnp.abs(grad[:, 0]) + jnp.abs(grad[:, 1]))
    on = row_mask.reshape(4, ROWS_PER_FOOT)[:, 0]
    cone_off = jnp.where(apex & on, -cone / dscale, -jnp.inf)
    return jnp.maximum(viol, neg), cone_off


class _PolishState(NamedTuple):
    active: jax.Array
    nxt: jax.Array
    x: jax.Array
    lam: jax.Array
    fac: "_EqKKT"
    ok: jax.Array
    k: jax.Array


def _slot_rows(active, mu, fz_max):
    """A normalised active set [24] as three *slots* per foot (x face: row 0 or 1; y face: row
    2 or 3; z: row 4 or 5; at most one row each after :func:`_normalise`). Returns the slot
    matrix Gs [12, 12] (zero rows for empty slots), its right-hand side hs [12], the slot mask
    [12] and ``to_rows``, which maps slot multipliers [12] to row multipliers [24]. The
    equality KKT system then has a 12×12 Schur complement instead of 24×24."""
    dtype = jnp.result_type(mu)
    a = active.reshape(4, ROWS_PER_FOOT).T.astype(dtype)  # [6, 4]
    z = jnp.zeros_like(a[0])
    blocks = jnp.stack([
        jnp.stack([a[0] - a[1], z, -mu * (a[0] + a[1])], -1),
        jnp.stack([z, a[2] - a[3], -mu * (a[2] + a[3])], -1),
        jnp.stack([z, z, a[5] - a[4]], -1),
    ], 1)  # [4 feet, 3 slots, 3 forces]
    eye = jnp.eye(4, dtype=dtype)
    Gs = (blocks[:, :, None, :] * eye[:, None, :, None]).reshape(NV, NV)
    hs = jnp.stack([z, z, fz_max * a[5]], 1).ravel()
    on = jnp.stack([a[0] + a[1], a[2] + a[3], a[4] + a[5]], 1).ravel() > 0

    def to_rows(lam_s):
        ls = lam_s.reshape(4, 3).T
        return jnp.stack([a[0] * ls[0], a[1] * ls[0], a[2] * ls[1], a[3] * ls[1],
                          a[4] * ls[2], a[5] * ls[2]], 1).ravel()

    return Gs, hs, on, to_rows


def _polish(P, q, G, h, row_mask, mu, L, pmv, active0, n_refine, n_repair, tol, la,
            slots=False):
    """Equality-KKT solves on a repaired active set. Each pass solves on the current set and,
    if the worst scaled offence exceeds ``tol``, fixes it (add the most violated row, drop
    the most negative multiplier, or release an apex foot); at most ``n_repair`` repairs.
    ``slots``: solve in the 12-slot form of :func:`_slot_rows` (else on all 24 rows)."""
    rix = jnp.arange(NC)
    fix = jnp.arange(4)

    def solve(active):
        active, apex = _normalise(active, row_mask)
        if slots:
            Gs, hs, on, to_rows = _slot_rows(active, mu, h[5])
            fac = _eq_factor(L, Gs, on, la)
            x, lam_s = _eq_qp_refined(fac, pmv, q, hs, n_refine, la)
            lam = to_rows(lam_s)
        else:
            fac = _eq_factor(L, G, active, la)
            x, lam = _eq_qp_refined(fac, pmv, q, h, n_refine, la)
        rows, feet = _offences(P, q, G, h, row_mask, mu, x, lam, active, apex, pmv)
        worst = jnp.maximum(jnp.max(rows), jnp.max(feet))
        ok = (worst <= tol) & jnp.all(jnp.isfinite(x))
        # the repair, applied on the next pass if not ok
        flip = active ^ (rix == jnp.argmax(rows))
        release = active & jnp.repeat(fix != jnp.argmax(feet), ROWS_PER_FOOT)
        nxt = jnp.where(jnp.max(feet) > jnp.max(rows), release, flip)
        return active, nxt, x, lam, fac, ok

    def body(st):
        return _PolishState(*solve(st.nxt), st.k + 1)

    st = _PolishState(*solve(active0), jnp.zeros((), jnp.int32))
    st = lax.while_loop(lambda st: (~st.ok) & (st.k < n_repair), body, st)
    return st


def _clip_to_pyramid(x, row_mask, mu, fz_max):
    """Round-off clean-up: clip each contact foot into its pyramid (moves x by ≤ violation)."""
    f = x.reshape(4, 3)
    on = row_mask.reshape(4, ROWS_PER_FOOT)[:, 0]
    fz = jnp.clip(f[:, 2], 0.0, fz_max)
    fx = jnp.clip(f[:, 0], -mu * fz, mu * fz)
    fy = jnp.clip(f[:, 1], -mu * fz, mu * fz)
    out = jnp.stack([fx, fy, fz], axis=1)
    return jnp.where(on[:, None], out, 0.0).ravel()


def _ipm_forward(P, q, G, h, row_mask, mu, factors, max_iter, tol, la):
    if la == LOOPS:  # one CPU kernel for the whole solve
        return linalg.as_one_loop(partial(_ipm_forward_ops, max_iter=max_iter, tol=tol, la=la),
                                  P, q, G, h, row_mask, mu, factors)
    return _ipm_forward_ops(P, q, G, h, row_mask, mu, factors, max_iter, tol, la)


def _ipm_forward_ops(P, q, G, h, row_mask, mu, factors, max_iter, tol, la):
    fz_max = h[5]
    rows = dense_rows(G) if la == LAPACK else pyramid_rows(mu)
    st = interior_point(P, q, G, h, row_mask, max_iter, tol, la, rows)
    L = la.cholesky(P)
    f32 = P.dtype == jnp.float32
    if factors is None:
        pmv, n_refine = (lambda x: P @ x), 0
    else:
        b_f, hp, d = factors
        pmv, n_refine = (lambda x: b_f.T @ (hp @ (b_f @ x)) + d * x), (2 if f32 else 1)
    active0 = (st.s < st.lam) & row_mask
    cert_tol = 1e-5 if f32 else 1e-10
    pol = _polish(P, q, G, h, row_mask, mu, L, pmv, active0, n_refine, 4, cert_tol, la,
                  slots=la == LOOPS)
    x = jnp.where(pol.ok, pol.x, st.x)
    lam = jnp.where(pol.ok, pol.lam, st.lam)
    x = _clip_to_pyramid(x, row_mask, mu, fz_max)
    # A certified polish is exact whatever the IPM's own stopping test said.
    failed = int(QPStatus.POLISH_FAILED) | jnp.where(st.done, 0, int(QPStatus.MAX_ITER))
    status = jnp.where(pol.ok, 0, failed)
    sol = QPSolution(x, lam, pol.active, status.astype(jnp.int32), st.it + pol.k)
    return sol, pol.fac


@partial(jax.custom_vjp, nondiff_argnums=(7, 8, 9))
def solve_ipm(
    P, q, G, h, row_mask, mu, factors=None, max_iter: int = 30, tol: float = 1e-8,
    la: LinAlg = LOOPS,
) -> QPSolution:
    """Interior point + active-set polish (module docstring). Differentiable in P and q.

    P [12, 12] PD, q [12], G [24, 12], h [24], row_mask [24] bool, mu scalar;
    factors: optional ``(B [6, 12], H [6, 6], d [12])`` with ``P = Bᵀ H B + diag(d)``, used
    for iterative refinement of the polish (needed for 1e-3 N accuracy in float32); treated
    as constants by the derivative (P carries it); la: :data:`LOOPS` (default) or
    :data:`LAPACK`, the dense routines (static).
    """
    return _ipm_forward(P, q, G, h, row_mask, mu, factors, max_iter, tol, la)[0]


def _solve_ipm_fwd(P, q, G, h, row_mask, mu, factors, max_iter, tol, la):
    sol, fac = _ipm_forward(P, q, G, h, row_mask, mu, factors, max_iter, tol, la)
    return sol, (fac, sol.x)


def _solve_ipm_bwd(max_iter, tol, la, res, ct):
    fac, x = res
    # u = Z x̄ with Z the reduced inverse on the active set: the eq-QP with linear term −x̄.
    u, _ = _eq_solve(fac, -ct.x, jnp.zeros(fac.Ga.shape[0], fac.L.dtype), la)
    qbar = -u
    Pbar = -jnp.outer(u, x)
    return (Pbar, qbar, None, None, None, None, None)


solve_ipm.defvjp(_solve_ipm_fwd, _solve_ipm_bwd)


# ---------------------------------------------------------------------------------- jaxopt
def solve_jaxopt(P, q, G, h, row_mask, mu, max_iter: int = 4000, tol: float = 1e-6):
    """jaxopt.BoxOSQP on the same problem (raw ADMM output, swing variables zeroed).

    Same arguments as :func:`solve_ipm`; jaxopt's implicit differentiation gives gradients.
    """
    from jaxopt import BoxOSQP

    dtype = P.dtype
    upper = jnp.where(row_mask, h, jnp.inf)
    lower = jnp.full_like(upper, -jnp.inf)
    solver = BoxOSQP(tol=tol, maxiter=max_iter, check_primal_dual_infeasability=False)
    out = solver.run(params_obj=(P, q), params_eq=G, params_ineq=(lower, upper))
    x = out.params.primal[0]
    on = jnp.repeat(row_mask.reshape(4, ROWS_PER_FOOT)[:, 0], 3)
    x = jnp.where(on, x, 0.0)
    lam = out.params.dual_eq  # multiplier of z = G x, i.e. of the bounds on z
    status = jnp.where(out.state.status == 1, 0, int(QPStatus.MAX_ITER)).astype(jnp.int32)
    active = (lam > 0) & row_mask
    return QPSolution(x.astype(dtype), lam, active, status, out.state.iter_num.astype(jnp.int32))


def solve_unconstrained(P, q, la: LinAlg = LOOPS) -> jax.Array:
    """Ablation without friction/unilateral/fz bounds: x = −P⁻¹q [12]."""
    return la.cho_solve(la.cholesky(P), -q)
