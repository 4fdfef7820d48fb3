"""Dual active-set solver for the 12-variable foot-force QP (DESIGN §6).

Problem (one robot, fixed shapes so it vmaps)::

    min_x ½ xᵀ P x + qᵀ x    s.t.  G x ≤ h   on the rows of feet in contact

with ``P`` [12, 12] positive definite. The solver keeps five rows per foot (``Fz ≥ 0`` is
implied by the four friction faces and is left out), ``NR = 20`` rows in this order::

    0: Fx − μFz ≤ 0   1: −Fx − μFz ≤ 0   2: Fy − μFz ≤ 0   3: −Fy − μFz ≤ 0   4: Fz ≤ fz_max

Method: the dual active-set method of Goldfarb and Idnani (1983), in the explicit-inverse form
that suits 12 variables: ``Π = P⁻¹`` once (symmetric sweep), ``Y = Π Gᵀ`` [12, 20] and
``Q = G Π Gᵀ`` [20, 20]; the working set ``A`` is held as the inverse ``S = (Q_AA)⁻¹``
(zero outside ``A``), updated by bordering when a row is added and by the principal-submatrix
formula when one is dropped, so one iteration is a few matrix–vector products and outer
products and never a factorisation. Starting from the unconstrained minimiser ``x = −Π q``
(or from a warm-start set, below), each iteration takes the most violated row ``p`` and moves
along

    r = S Q_{·p},   z = Y_{·p} − Y r,   x ← x − t z,   λ_A ← λ_A − t r,   λ_p ← λ_p + t,

with ``t`` the smaller of the full step (row ``p`` becomes tight: it joins ``A``) and the
partial step (a multiplier of ``A`` reaches 0: that row leaves ``A``). Every iterate is the
minimiser on its working set with ``λ ≥ 0``; the loop ends when no row is violated by more
than the tolerance, i.e. at the KKT point. Linear dependence of ``A ∪ {p}`` is decided from
the pattern of the foot's rows (at most three per foot; ``{0, 1, 4}`` and ``{2, 3, 4}`` are
dependent), never from a round-off-sized pivot; for a dependent ``p`` only the dual step is
taken. A foot at the apex (F_i = 0) holds three of its faces.

The iterates are cheap but accumulate round-off, so the final working set is *polished*:
the equality KKT system ``P x + q + G_Aᵀ λ = 0, G_A x = h_A`` is solved again with
iterative refinement whose residuals use the factored matrix-vector product
(``Bᵀ H B x + d x``, accurate where an explicitly formed float32 ``P`` is not) and ``Π``,
``S`` as the approximate inverse, then certified (violations and multipliers within the
tolerance); an uncertified result resumes the iterations once.

Warm start: a set ``active0`` (e.g. the previous control step's ``active``) is made
independent (:data:`_CLEAN`), factored row by row (bordering), rows with negative
multipliers are dropped, and the iterations continue from there. The answer is the same
unique minimiser whatever the start: only the iteration count changes. With the exact
active set the loop does no iteration: one equality solve, the polish, the certificate.

Derivatives: the solution is ``x = x(P, q)`` with the reduced inverse on the final set,
``Z = Π − Y_A S Y_Aᵀ``, and ``dx = −Z (dP x + dq)``; the caller asks for ``Z``
(``with_sensitivity=True``) and writes the JVP with it (:mod:`vnqp.qp.force_qp`).

Everything is elementwise ops, short reductions and unrolled sweeps (no LAPACK custom call),
so a whole solve compiles into one XLA:CPU kernel inside :func:`vnqp.qp.linalg.as_one_loop`.
"""

from itertools import combinations
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

NV = 12
NFEET = 4
RPF = 5  # rows per foot in this solver
NR = NFEET * RPF
#: Position of this solver's five rows among the six of :func:`vnqp.qp.solvers.constraint_rows`.
ROWS_24 = np.array([0, 1, 2, 3, 5])


def _dependent_pattern(bits: int) -> bool:
    """True when the rows of one foot in ``bits`` (5-bit mask) are linearly dependent."""
    rows = [j for j in range(RPF) if bits >> j & 1]
    g = np.array([[1, 0, -0.6], [-1, 0, -0.6], [0, 1, -0.6], [0, -1, -0.6], [0, 0, 1.0]])
    return len(rows) > 0 and np.linalg.matrix_rank(g[rows]) < len(rows)


def _clean_table() -> np.ndarray:
    """For each 5-bit row pattern of a foot, an independent sub-pattern (rows taken in order,
    a row skipped when it makes the set dependent). The rank pattern is the same for any
    μ > 0 (checked at μ = 0.6)."""
    out = np.zeros(1 << RPF, np.int32)
    for bits in range(1 << RPF):
        keep = 0
        for j in range(RPF):
            if bits >> j & 1 and not _dependent_pattern(keep | 1 << j):
                keep |= 1 << j
        out[bits] = keep
    return out


_CLEAN = _clean_table()
_DEPENDENT = np.array([_dependent_pattern(b) for b in range(1 << RPF)])
assert not any(_DEPENDENT[_CLEAN])
assert {b for b in range(1 << RPF) if _DEPENDENT[b] and bin(b).count("1") == 3} == {
    sum(1 << j for j in c) for c in ((0, 1, 4), (2, 3, 4))}
assert not any(_DEPENDENT[sum(1 << j for j in c)] for c in combinations(range(RPF), 2))
_BITS = 1 << np.arange(RPF)


def rows_from_24(active24):
    """A set [24] over :func:`vnqp.qp.solvers.constraint_rows` (e.g. an interior-point
    polish's, apex feet as rows 0, 2, 4) as this solver's [20]: row 4 (Fz ≥ 0 held, i.e. the
    apex) becomes faces 0, 1, 2, which pin F_i = 0."""
    a = jnp.asarray(active24, bool).reshape(NFEET, 6)
    apex = a[:, 4:5]
    faces = jnp.where(apex, jnp.array([True, True, True, False]), a[:, :4])
    return jnp.concatenate([faces, a[:, 5:6] & ~apex], axis=1).ravel()


def rows_to_24(active20):
    """This solver's set [20] in the 24-row layout (row 4, Fz ≥ 0, never held)."""
    a = active20.reshape(NFEET, RPF)
    return jnp.concatenate([a[:, :4], jnp.zeros_like(a[:, :1]), a[:, 4:]], axis=1).ravel()


def foot_rows(mu, fz_max, dtype):
    """One foot's rows: Gf [5, 3], hf [5]."""
    mu = jnp.asarray(mu, dtype)
    one, z = jnp.ones((), dtype), jnp.zeros((), dtype)
    Gf = jnp.stack([jnp.stack([one, z, -mu]), jnp.stack([-one, z, -mu]),
                    jnp.stack([z, one, -mu]), jnp.stack([z, -one, -mu]),
                    jnp.stack([z, z, one])])
    hf = jnp.stack([z, z, z, z, jnp.asarray(fz_max, dtype)])
    return Gf, hf


def _g_apply(Gf, x):
    """G x [20] for x [12] (each foot's rows touch its own three forces; unrolled)."""
    x3 = x.reshape(NFEET, 3)
    return sum(x3[:, c, None] * Gf[None, :, c] for c in range(3)).ravel()


def _g_apply_t(Gf, lam):
    """Gᵀ λ [12] for λ [20] (unrolled)."""
    l5 = lam.reshape(NFEET, RPF)
    return sum(l5[:, j, None] * Gf[None, j, :] for j in range(RPF)).ravel()


def max_violation(x, foot_on, mu, fz_max):
    """Largest violation of the contact feet's rows (the four faces, Fz ≥ 0, Fz ≤ fz_max) at
    x [12], at least 0 (unrolled)."""
    f = x.reshape(NFEET, 3)
    fx, fy, fz = f[:, 0], f[:, 1], f[:, 2]
    worst = jnp.maximum(jnp.maximum(jnp.abs(fx), jnp.abs(fy)) - mu * fz,
                        jnp.maximum(-fz, fz - fz_max))
    worst = jnp.where(foot_on, worst, 0.0)
    return jnp.maximum(jnp.maximum(jnp.maximum(worst[0], worst[1]),
                                   jnp.maximum(worst[2], worst[3])), 0.0)


def _argmax(v):
    """(first index of the maximum, maximum) of v [n] as an unrolled chain of selects: one
    elementwise fusion, where ``jnp.argmax`` is a variadic reduction (several times slower
    on XLA:CPU at this size). NaN entries are never selected."""
    best, idx = v[0], jnp.zeros((), jnp.int32)
    for j in range(1, v.shape[0]):
        better = v[j] > best
        best = jnp.where(better, v[j], best)
        idx = jnp.where(better, j, idx)
    return idx, best


def sweep_inverse(A):
    """A⁻¹ of a symmetric positive-definite A [n, n] by the symmetric sweep operator (Gauss–
    Jordan with diagonal pivots, unrolled into n rank-one updates of selects and products;
    no custom call, no scatter). NaN/inf where a pivot vanishes."""
    n = A.shape[-1]
    idx = jnp.arange(n)
    for k in range(n):
        c = A[:, k]
        d = c[k]
        cd = c / d
        on = idx == k
        A = jnp.where(on[:, None] | on[None, :],
                      jnp.where(on[:, None] & on[None, :], -1.0 / d,
                                jnp.where(on[:, None], cd[None, :], cd[:, None])),
                      A - c[:, None] * cd[None, :])
    return -A


def positive_definite(A, floor):
    """True when the symmetric A [n, n] − floor·I is positive definite: every pivot of its
    symmetric Gaussian elimination is positive (unrolled; equivalent to λ_min(A) > floor)."""
    n = A.shape[-1]
    A = A - floor * jnp.eye(n, dtype=A.dtype)
    ok = jnp.ones((), bool)
    for k in range(n):
        c = A[:, k]
        d = c[k]
        ok &= d > 0
        A = A - c[:, None] * (c / jnp.where(d > 0, d, 1.0))[None, :]
    return ok


# ------------------------------------------------- compensated (double-float32) residual
# In float32 the polish's accuracy is that of its KKT residual: terms of size |q| ~ 20 cancel,
# and their round-off (~1e-6) is amplified by the reduced inverse (up to 1/r = 1e3) into
# ~1e-3 N. Ogita–Rump–Oishi's Dot2 (error-free TwoSum/TwoProduct, "Accurate sum and dot
# product", SIAM J. Sci. Comput. 2005) evaluates the residual as if in twice the precision.
# The split uses `reduce_precision` (12 significant bits), so no FMA or reassociation by the
# compiler can change it; every product of halves is exact in float32.


def _two_sum(a, b):
    s = a + b
    bb = s - a
    return s, (a - (s - bb)) + (b - bb)


def _two_prod(a, b):
    p = a * b
    ah = lax.reduce_precision(a, exponent_bits=8, mantissa_bits=11)
    bh = lax.reduce_precision(b, exponent_bits=8, mantissa_bits=11)
    al, bl = a - ah, b - bh
    return p, ((ah * bh - p) + ah * bl + al * bh) + al * bl


def _dot2(A, X):
    """Σ_k A[..., k] X[..., k] as (hi, lo) with hi + lo accurate to float32² (float32 only)."""
    p, s = _two_prod(A[..., 0], X[..., 0])
    for k in range(1, A.shape[-1]):
        h, r = _two_prod(A[..., k], X[..., k])
        p, e = _two_sum(p, h)
        s = s + (e + r)
    return p, s


def kkt_residual(factors, Gf, x, lam, compensated: bool):
    """``P x + q + Gᵀλ`` [12] from the factored data ``factors = (B [6, 12], H [6, 6],
    d [12], g [6], w0 [6])`` with ``P = Bᵀ H B + diag(d)``, ``q = Bᵀ (g + H w0)``, i.e.
    ``Bᵀ (g + H (w0 + B x)) + d x + Gᵀλ``; ``compensated``: in Dot2 arithmetic."""
    B, H, d, g, w0 = factors
    gt = jnp.tile(Gf.T, (NFEET, 1))  # [12, 5]: coefficient of λ[foot, j] in row (foot, c)
    lam_rows = jnp.repeat(lam.reshape(NFEET, RPF), 3, axis=0)  # [12, 5]
    if not compensated:
        s = g + H @ (w0 + B @ x)
        return B.T @ s + d * x + _g_apply_t(Gf, lam)
    n = B.shape[0]
    u_hi, u_lo = _dot2(jnp.concatenate([B, jnp.ones((n, 1), B.dtype)], 1),
                       jnp.concatenate([jnp.broadcast_to(x, B.shape), w0[:, None]], 1))
    s_hi, s_lo = _dot2(jnp.concatenate([H, H, jnp.ones((n, 1), H.dtype)], 1),
                       jnp.concatenate([jnp.broadcast_to(u_hi, H.shape),
                                        jnp.broadcast_to(u_lo, H.shape), g[:, None]], 1))
    bt = B.T
    r_hi, r_lo = _dot2(
        jnp.concatenate([bt, bt, d[:, None], gt], 1),
        jnp.concatenate([jnp.broadcast_to(s_hi, bt.shape), jnp.broadcast_to(s_lo, bt.shape),
                         x[:, None], lam_rows], 1))
    return r_hi + r_lo


def default_tol(dtype) -> float:
    """Scaled KKT tolerance of the active-set solver: 1e-10 (float64), 1e-5 (float32)."""
    return 1e-10 if jnp.dtype(dtype) == jnp.float64 else 1e-5


class ActiveSetSolution(NamedTuple):
    """x [12]; lam [20] multipliers of this solver's rows; active [20] final working set;
    certified bool (KKT within tolerance); iterations int32 (adds + drops); Z [12, 12]
    reduced inverse on the final set (None unless asked for)."""

    x: jax.Array
    lam: jax.Array
    active: jax.Array
    certified: jax.Array
    iterations: jax.Array
    Z: jax.Array | None


class _State(NamedTuple):
    x: jax.Array  # [12] minimiser on the working set
    lam: jax.Array  # [20] (λ_p of the row being added included)
    act: jax.Array  # [20] working set
    S: jax.Array  # [20, 20] (Q_AA)⁻¹, zero outside A
    p: jax.Array  # row being added
    it: jax.Array
    done: jax.Array
    fail: jax.Array  # no step possible (infeasible up to round-off)


def solve_active_set(P, q, foot_on, mu, fz_max, factors=None, active0=None,
                     max_iter: int = 40, tol: float = 1e-10, n_refine: int = 1,
                     with_sensitivity: bool = False) -> ActiveSetSolution:
    """Dual active-set solve (module docstring).

    Args:
      P: [12, 12] positive definite (swing feet: identity block, zero coupling); q: [12];
      foot_on: [4] bool, feet in contact; mu, fz_max: scalars;
      factors: optional ``(B [6, 12], H [6, 6], d [12], g [6], w0 [6])`` with
        ``P = Bᵀ H B + diag(d)`` and ``q = Bᵀ (g + H w0)``: the polish then evaluates its
        residual from them (:func:`kkt_residual`, compensated in float32) instead of from
        the rounded P and q;
      active0: optional [20] bool warm-start set (any pattern: it is cleaned);
      max_iter: bound on adds + drops (static); tol: scaled KKT tolerance (static);
      n_refine: refinement steps of the polish (static); with_sensitivity: also return Z.
    """
    dtype = P.dtype
    Gf, hf = foot_rows(mu, fz_max, dtype)
    h = jnp.tile(hf, NFEET)
    rmask = jnp.repeat(foot_on, RPF)
    pscale = 1.0 + jnp.abs(jnp.asarray(fz_max, dtype))
    dscale = 1.0 + _argmax(jnp.abs(q))[1]
    ptol, dtol = tol * pscale, tol * dscale
    ridx = jnp.arange(NR)

    if factors is None:
        def residual(x, lam):
            return P @ x + q + _g_apply_t(Gf, lam)
    else:
        def residual(x, lam):
            return kkt_residual(factors, Gf, x, lam, compensated=dtype == jnp.float32)

    Pi = sweep_inverse(P)
    Pi = 0.5 * (Pi + Pi.T)
    Y = sum(Pi.reshape(NV, NFEET, 1, 3)[..., c] * Gf[None, None, :, c]
            for c in range(3)).reshape(NV, NR)  # Π Gᵀ
    Q = sum(Gf[None, :, c, None] * Y.reshape(NFEET, 1, 3, NR)[:, :, c]
            for c in range(3)).reshape(NR, NR)  # G Π Gᵀ
    Q = 0.5 * (Q + Q.T)
    xu = -(Pi @ q)
    gxu = _g_apply(Gf, xu)

    def eq_solution(S, act):
        lam = jnp.where(act, S @ (gxu - h), 0.0)
        return xu - Y @ lam, lam

    def most_violated(x, act):
        p, worst = _argmax(jnp.where(rmask & ~act, _g_apply(Gf, x) - h, -jnp.inf))
        return p, worst <= ptol

    def add(S, j):
        """Bordering: (S, A) -> (S', A ∪ {j}); r = S Q_j, σ = Q_jj − Q_jᵀ r."""
        qj = Q[:, j]
        r = S @ qj
        u = r - (ridx == j)
        return S + u[:, None] * (u / (qj[j] - qj @ r))[None, :]

    def drop(S, k):
        sk = S[:, k]
        keep = ridx != k
        return jnp.where(keep[:, None] & keep[None, :],
                         S - sk[:, None] * (sk / sk[k])[None, :], 0.0)

    # ---------------------------------------------------------------- warm start
    zero_i = jnp.zeros((), jnp.int32)
    S0 = jnp.zeros((NR, NR), dtype)
    act = jnp.zeros(NR, bool)
    it = zero_i
    if active0 is not None:
        f5 = (active0 & rmask).reshape(NFEET, RPF).astype(jnp.int32)
        bits = sum(f5[:, j] << j for j in range(RPF))
        clean = jnp.asarray(_CLEAN)[bits]
        want = ((clean[:, None] >> jnp.arange(RPF)) & 1).astype(bool).ravel()

        def add_body(c):
            S, act, it = c
            j = _argmax(want & ~act)[0]
            return add(S, j), act | (ridx == j), it + 1

        S0, act, it = lax.while_loop(lambda c: jnp.any(want & ~c[1]) & (c[2] < max_iter),
                                     add_body, (S0, act, it))
        x, lam = eq_solution(S0, act)

        def fix_body(c):  # drop the most negative multiplier until λ_A ≥ 0
            S, act, x, lam, it = c
            k = _argmax(jnp.where(act, -lam, -jnp.inf))[0]
            S = drop(S, k)
            act = act & (ridx != k)
            return (S, act, *eq_solution(S, act), it + 1)

        S0, act, x, lam, it = lax.while_loop(
            lambda c: jnp.any(c[1] & (c[3] < -dtol)) & (c[4] < max_iter), fix_body,
            (S0, act, x, lam, it))
        lam = jnp.maximum(lam, 0.0)
    else:
        x, lam = xu, jnp.zeros(NR, dtype)

    # ------------------------------------------------------------ Goldfarb–Idnani
    def cond(st):
        return (~st.done) & (~st.fail) & (st.it < max_iter)

    def body(st):
        p = st.p
        qp_ = Q[:, p]
        r = st.S @ qp_  # zero outside A
        zn = qp_[p] - qp_ @ r
        z = Y[:, p] - Y @ r
        foot, j = p // RPF, p % RPF
        fa = st.act.reshape(NFEET, RPF)[foot].astype(jnp.int32)
        bits = sum(fa[i] << i for i in range(RPF)) | (1 << j)
        dep = jnp.asarray(_DEPENDENT)[bits]
        viol = Gf[j] @ st.x.reshape(NFEET, 3)[foot] - h[p]
        cand = st.act & (r > 0)
        k, neg_t1 = _argmax(jnp.where(cand, -st.lam / jnp.where(cand, r, 1.0), -jnp.inf))
        t1 = -neg_t1
        ok_full = (~dep) & (zn > 0)
        t2 = jnp.where(ok_full, jnp.maximum(viol, 0.0) / jnp.where(ok_full, zn, 1.0), jnp.inf)
        full = t2 <= t1
        t = jnp.minimum(t1, t2)
        fail = ~jnp.isfinite(t)
        t = jnp.where(fail, 0.0, t)
        x = jnp.where(ok_full, st.x - t * z, st.x)
        ep, ek = ridx == p, ridx == k
        lam = jnp.where(st.act, st.lam - t * r, st.lam) + t * ep
        lam = jnp.where(~full & ek, 0.0, lam)
        S = jnp.where(full, add(st.S, p), drop(st.S, k))
        act = jnp.where(full, st.act | ep, st.act & ~ek)
        p_new, done = most_violated(x, act)
        return _State(x, lam, act, S, jnp.where(full, p_new, p), st.it + 1, full & done, fail)

    def polish(st):
        """Re-solve on st.act with iterative refinement; certificate of the result."""
        x, lam = eq_solution(st.S, st.act)
        for _ in range(n_refine):
            rd = residual(x, lam)
            rp = jnp.where(st.act, _g_apply(Gf, x) - h, 0.0)
            w = Pi @ rd
            dlam = jnp.where(st.act, st.S @ (rp - _g_apply(Gf, w)), 0.0)
            x = x - w - Y @ dlam
            lam = lam + dlam
        p, feasible = most_violated(x, st.act)
        dual_ok = _argmax(jnp.where(st.act, -lam, -jnp.inf))[1] <= dtol
        good = feasible & dual_ok & jnp.all(jnp.isfinite(x))
        return st._replace(x=x, lam=jnp.where(st.act, lam, 0.0), p=p, done=good), good

    p, done = most_violated(x, act)
    st = _State(x, lam, act, S0, p, it, done, jnp.zeros((), bool))
    st = lax.while_loop(cond, body, st)
    st, good = polish(st)

    def resume(st):  # round-off moved a row across the tolerance: iterate and polish again
        return polish(lax.while_loop(cond, body, st._replace(fail=jnp.zeros((), bool))))

    st, good = lax.cond(good, lambda s: (s, good), resume, st)
    Z = None
    if with_sensitivity:
        Z = Pi - (Y @ st.S) @ Y.T
        Z = 0.5 * (Z + Z.T)
    return ActiveSetSolution(st.x, st.lam, st.act, good, st.it, Z)
