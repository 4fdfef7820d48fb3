"""Dual active-set solver for the 12-variable foot-force QP (DESIGN §6).

Problem (one robot, fixed shapes so it vmaps)::

    min_x ½ xᵀ P x + qᵀ x    s.t.  G x ≤ h   on the rows of feet in contact

with ``P`` [12, 12] positive definite. The solver keeps five rows per foot (``Fz ≥ 0`` is
implied by the four friction faces and is left out), ``NR = 20`` rows in this order::

    0: Fx − μFz ≤ 0   1: −Fx − μFz ≤ 0   2: Fy − μFz ≤ 0   3: −Fy − μFz ≤ 0   4: Fz ≤ fz_max

Method: the dual active-set method of Goldfarb and Idnani (1983) in the explicit-inverse form
that suits 12 variables. ``Π = P⁻¹`` is formed once (symmetric sweep); the working set ``A``
is held as ``S = (Q_AA)⁻¹`` with ``Q = G Π Gᵀ`` (``S`` is zero outside ``A``), updated by
bordering when a row joins and by the principal-submatrix formula when one leaves, so an
iteration is a few matrix–vector products and one outer-product update, never a
factorisation. Columns ``Y_p = Π g_p``, ``Q_p = G Y_p`` are formed when needed. From the
unconstrained minimiser ``x = −Π q`` each iteration takes the most violated row ``p`` and
moves along

    r = S Q_p,   z = Y_p − Π G_Aᵀ r,   x ← x − t z,   λ_A ← λ_A − t r,   λ_p ← λ_p + t,

with ``t`` the smaller of the full step (row ``p`` becomes tight and joins ``A``) and the
partial step (a multiplier of ``A`` reaches 0 and that row leaves). Every iterate is the
minimiser on its working set with ``λ ≥ 0``; the loop ends when no row is violated by more
than the tolerance, i.e. at the KKT point, after at most ``max_iter`` adds and drops.
Linear dependence of ``A ∪ {p}`` is decided from the pattern of the foot's rows (at most
three rows per foot; ``{0, 1, 4}`` and ``{2, 3, 4}`` are dependent), never from a
round-off-sized pivot; for a dependent ``p`` only the dual step is taken. A foot at the apex
(F_i = 0) holds three of its faces.

Polish: the iterates accumulate round-off, so the final working set's equality KKT system
``P x + q + G_Aᵀλ = 0, G_A x = h_A`` is solved again (with ``Π`` and ``S``) and refined with
residuals from the factored data (:func:`kkt_residual`), then certified from the accurate
residual alone (stationarity, tight held rows, no row violated, no negative multiplier, to
the tolerance), so that a drifted ``S`` cannot certify a wrong point. Where the fast path is
not certified (in float32 when cond(P) ≳ 1e5, e.g. |V^vv| ~ 1e6 from an untrained network:
the bordering updates of ``S`` drift and GI can end on a wrong set) GI runs again from the
start in a careful mode, ``S`` recomputed by a sweep of the masked ``Q`` and the iterate
refined after every step (behind a ``lax.cond``: ~5 µs a single solve when not taken, on
the 2-core CPU of the benchmark; under ``vmap`` the cond becomes a select and the fallback
runs for the whole batch, so batched callers may turn it off, ``careful_fallback=False``).
float32 then reaches ~1e-4–1e-3 N on such problems (the interior point: similar, 0.2 vs
0.8 N worst case at cond(H) = 1e6 in float32), and a solve that is still not certified
says so in its status.

Warm start: rows of ``active0`` (e.g. the previous control step's ``active``, made
independent by :func:`_clean_bits`) are preferred when the next row is chosen. With the exact
active set every iteration is a full step, i.e. the iterations are the bordering updates that
factor that set's KKT system, and no row is added and dropped again. The answer is the unique
minimiser whatever the start; only the iteration count changes.

Derivatives: with the reduced inverse on the final set, ``Z = Π − Π G_Aᵀ S G_A Π``,
``dx = −Z (dP x + dq)`` (``with_sensitivity=True`` returns ``Z``; the JVP is written in
:mod:`vnqp.qp.force_qp`). At a degenerate point (a held row with a zero multiplier, an apex
foot whose force gradient lies on the boundary of the pyramid's dual cone) this is the
derivative of the solution with that working set held: one of the one-sided derivatives.

Everything is elementwise ops, matrix–vector products and loops (no LAPACK custom call, no
gather), so a whole solve compiles into one XLA:CPU kernel inside
:func:`vnqp.qp.linalg.as_one_loop` and vmaps as is.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from vnqp.qp.linalg import vall, vany, vdot

NV = 12
NFEET = 4
RPF = 5  # rows per foot in this solver
NR = NFEET * RPF


def _dependent_bits(bits):
    """True where a foot's row pattern (int32, bit j = row j) is linearly dependent: more
    than three rows, or rows {0, 1, 4} / {2, 3, 4} (0b10011, 0b11100). Holds for any μ > 0
    (tests/test_qp_active_set.py checks all 32 patterns against a rank computation)."""
    count = sum((bits >> j) & 1 for j in range(RPF))
    return (count > 3) | (bits == 0b10011) | (bits == 0b11100)


def _clean_bits(bits):
    """An independent sub-pattern of each pattern in ``bits``: rows taken in order, a row
    skipped when it would make the set dependent."""
    keep = jnp.zeros_like(bits)
    for j in range(RPF):
        cand = keep | (1 << j)
        keep = jnp.where((((bits >> j) & 1) == 1) & ~_dependent_bits(cand), cand, keep)
    return keep


def _pattern(mask20):
    """[20] bool -> [4] int32 row patterns (bit j = row j of the foot)."""
    m = mask20.reshape(NFEET, RPF).astype(jnp.int32)
    return sum(m[:, j] << j for j in range(RPF))


def rows_from_24(active24):
    """A set [24] over :func:`vnqp.qp.solvers.constraint_rows` (e.g. an interior-point
    polish's, apex feet as rows 0, 2, 4) as this solver's [20]: row 4 (``Fz ≥ 0`` held, i.e.
    the apex) becomes faces 0, 1, 2, which pin F_i = 0."""
    a = jnp.asarray(active24, bool).reshape(NFEET, 6)
    apex = a[:, 4:5]
    faces = jnp.where(apex, jnp.array([True, True, True, False]), a[:, :4])
    return jnp.concatenate([faces, a[:, 5:6] & ~apex], axis=1).ravel()


def rows_to_24(active20):
    """This solver's set [20] in the 24-row layout (row 4, ``Fz ≥ 0``, never held)."""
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


def _pi_gt(Gf, Pi):
    """Π Gᵀ [12, 20] for Π [12, 12] (structured: each row of G touches one foot)."""
    return sum(Pi.reshape(NV, NFEET, 1, 3)[..., c] * Gf[None, None, :, c]
               for c in range(3)).reshape(NV, NR)


def _g_pi_gt(Gf, Pi):
    """G Π Gᵀ [20, 20] (symmetrised)."""
    Y = _pi_gt(Gf, Pi)
    Q = sum(Gf[None, :, c, None] * Y.reshape(NFEET, 1, 3, NR)[:, :, c]
            for c in range(3)).reshape(NR, NR)
    return 0.5 * (Q + Q.T)


def max_violation(x, foot_on, mu, fz_max):
    """Largest violation of the contact feet's rows (the four faces, Fz ≥ 0, Fz ≤ fz_max) at
    x [12], at least 0."""
    f = x.reshape(NFEET, 3)
    fx, fy, fz = f[:, 0], f[:, 1], f[:, 2]
    worst = jnp.maximum(jnp.maximum(jnp.abs(fx), jnp.abs(fy)) - mu * fz,
                        jnp.maximum(-fz, fz - fz_max))
    worst = jnp.where(foot_on, worst, 0.0)
    return jnp.maximum(jnp.maximum(jnp.maximum(worst[0], worst[1]),
                                   jnp.maximum(worst[2], worst[3])), 0.0)


def _argmax(v):
    """(first index of the maximum, maximum) of v [n] as an unrolled chain of selects.
    ``jnp.argmax`` is a variadic reduction: slower on XLA:CPU at this size, and inside a
    ``while_loop`` body it costs ~1.5 µs per solve even when the loop makes no trip."""
    best, idx = v[0], jnp.zeros((), jnp.int32)
    for j in range(1, v.shape[0]):
        better = v[j] > best
        best = jnp.where(better, v[j], best)
        idx = jnp.where(better, j, idx)
    return idx, best


def sweep_inverse(A):
    """A⁻¹ of a symmetric positive-definite A [n, n] by the symmetric sweep operator (Gauss–
    Jordan with diagonal pivots) in a ``fori_loop`` of rank-one updates: no custom call, and
    one step's code (unrolled, the larger code ran slower on a busy CPU). NaN/inf where a
    pivot vanishes."""
    n = A.shape[-1]
    idx = jnp.arange(n)

    def step(k, A):
        on = idx == k
        c = A @ on.astype(A.dtype)
        d = vdot(on.astype(A.dtype), c)
        cd = c / d
        return jnp.where(on[:, None] | on[None, :],
                         jnp.where(on[:, None] & on[None, :], -1.0 / d,
                                   jnp.where(on[:, None], cd[None, :], cd[:, None])),
                         A - c[:, None] * cd[None, :])

    return -lax.fori_loop(0, n, step, A)


def positive_definite(A, floor):
    """True when the symmetric A [n, n] − floor·I is positive definite: every pivot of its
    symmetric Gaussian elimination is positive (unrolled; the same as λ_min(A) > floor)."""
    n = A.shape[-1]
    A = A - floor * jnp.eye(n, dtype=A.dtype)
    ok = jnp.ones((), bool)
    for k in range(n):
        c = A[:, k]
        d = c[k]
        ok &= d > 0
        A = A - c[:, None] * (c / jnp.where(d > 0, d, 1.0))[None, :]
    return ok


def kkt_residual(factors, Gf, x, lam):
    """``P x + q + Gᵀλ`` [12] from the factored data ``factors = (B [6, 12], H [6, 6],
    d [12], g [6], w0 [6])`` with ``P = Bᵀ H B + diag(d)``, ``q = Bᵀ (g + H w0)``, evaluated
    as ``Bᵀ (g + H (w0 + B x)) + d x + Gᵀλ``.

    The grouping is what keeps float32 accurate: ``g`` and ``H (w0 + B x)`` (|g| up to ~1e3)
    cancel inside the 6-vector ``g + H v'`` before ``Bᵀ`` maps it to forces, whereas
    ``P x + q`` adds two force vectors of size ~|q| ≈ 20 whose round-off the reduced inverse
    (up to 1/r = 1e3 where only ``r`` weighs) turns into ~1e-3 N."""
    B, H, d, g, w0 = factors
    s = g + H @ (w0 + B @ x)
    return B.T @ s + d * x + _g_apply_t(Gf, lam)


def default_tol(dtype) -> float:
    """Scaled KKT tolerance of the active-set solver: 1e-10 (float64), 3e-5 (float32: a
    violation below 1e-3 N certified, the float32 accuracy budget of tests/test_qp.py)."""
    return 1e-10 if jnp.dtype(dtype) == jnp.float64 else 3e-5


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
                     careful_fallback: bool = True, with_sensitivity: bool = False
                     ) -> ActiveSetSolution:
    """Dual active-set solve (module docstring).

    Args:
      P: [12, 12] positive definite (swing feet: identity block, zero coupling); q: [12];
      foot_on: [4] bool, feet in contact; mu (> 0), fz_max: scalars;
      factors: optional ``(B [6, 12], H [6, 6], d [12], g [6], w0 [6])`` with
        ``P = Bᵀ H B + diag(d)`` and ``q = Bᵀ (g + H w0)``: the polish's residual is then
        :func:`kkt_residual` instead of ``P x + q + Gᵀλ`` with the rounded ``P``, ``q``;
      active0: optional [20] bool warm-start rows (any pattern; made independent);
      max_iter: bound on adds + drops (static); tol: scaled KKT tolerance (static; primal
        relative to 1 + fz_max, dual to 1 + max|q|); n_refine: refinement steps of the
        polish (static); careful_fallback: run the careful GI where the fast path is not
        certified (static); with_sensitivity: also return Z.
    """
    dtype = P.dtype
    Gf, hf = foot_rows(mu, fz_max, dtype)
    h = jnp.tile(hf, NFEET)
    rmask = jnp.repeat(foot_on, RPF)
    ptol = tol * (1.0 + jnp.abs(jnp.asarray(fz_max, dtype)))
    dtol = tol * (1.0 + _argmax(jnp.abs(q))[1])
    ridx = jnp.arange(NR)

    if factors is None:
        def residual(x, lam):
            return P @ x + q + _g_apply_t(Gf, lam)
    else:
        def residual(x, lam):
            return kkt_residual(factors, Gf, x, lam)

    # optimization_barrier: materialise P, q and Π once; XLA would otherwise fuse their
    # elementwise producers into each consumer and recompute them there.
    P, q = lax.optimization_barrier((P, q))
    Pi = sweep_inverse(P)
    Pi = lax.optimization_barrier(0.5 * (Pi + Pi.T))
    xu = -(Pi @ q)
    gxu = _g_apply(Gf, xu)

    def col(j):
        """(Y_j = Π g_j [12], Q_j = G Π g_j [20]) for row j."""
        yj = Pi @ _g_apply_t(Gf, (ridx == j).astype(dtype))
        return yj, _g_apply(Gf, yj)

    def pi_gt(lam):
        """Π Gᵀ λ [12]."""
        return Pi @ _g_apply_t(Gf, lam)

    def eq_solution(S, act):
        """Minimiser and multipliers with the rows of ``act`` held as equalities."""
        lam = jnp.where(act, S @ (gxu - h), 0.0)
        return xu - pi_gt(lam), lam

    def add(S, ej, r, sigma):
        """Bordering: (Q_AA)⁻¹ -> (Q_{A+j,A+j})⁻¹ with r = S Q_j and the Schur complement
        σ = Q_jj − Q_jᵀ r (> 0 for an independent row j; e_j one-hot)."""
        u = r - ej
        return S + u[:, None] * (u / sigma)[None, :]

    def drop(S, k):
        """(Q_AA)⁻¹ -> (Q_{A-k,A-k})⁻¹ (principal-submatrix formula)."""
        ek = (ridx == k).astype(dtype)
        sk = S @ ek
        keep = ridx != k
        return jnp.where(keep[:, None] & keep[None, :],
                         S - sk[:, None] * (sk / vdot(ek, sk))[None, :], 0.0)

    if active0 is not None:
        clean = _clean_bits(_pattern(active0 & rmask))
        prefer = ((clean[:, None] >> jnp.arange(RPF)) & 1).astype(bool).ravel()

    def most_violated(x, act):
        """(row to add next, no row violated beyond the tolerance)."""
        v = jnp.where(rmask & ~act, _g_apply(Gf, x) - h, -jnp.inf)
        p, worst = _argmax(v)
        if active0 is not None:  # warm start: a violated preferred row first
            p_pref, worst_pref = _argmax(jnp.where(prefer, v, -jnp.inf))
            p = jnp.where(worst_pref > ptol, p_pref, p)
        return p, worst <= ptol

    def refine(x, lam, S, act):
        """One refinement step of (x, λ_A) on the working set ``act`` (other λ fixed)."""
        rd = residual(x, lam)
        rp = jnp.where(act, _g_apply(Gf, x) - h, 0.0)
        w = Pi @ rd
        dlam = jnp.where(act, S @ (rp - _g_apply(Gf, w)), 0.0)
        return x - w - pi_gt(dlam), lam + dlam

    def certify(x, lam, act):
        """KKT certificate of (x, λ) on ``act`` from the accurate residual, so that it does not
        rely on S: stationarity, primal feasibility of every row, λ_A ≥ 0 (to tolerance)."""
        stat = _argmax(jnp.abs(residual(x, lam)))[1] <= dtol
        tight = _argmax(jnp.abs(jnp.where(act, _g_apply(Gf, x) - h, 0.0)))[1] <= ptol
        dual = _argmax(jnp.where(act, -lam, -jnp.inf))[1] <= dtol
        return stat & tight & dual & most_violated(x, act)[1] & vall(jnp.isfinite(x))

    def cond(st):
        return (~st.done) & (~st.fail) & (st.it < max_iter)

    def body(st):
        ep = ridx == st.p
        epf = ep.astype(dtype)
        qp = col(st.p)[1]
        r = st.S @ qp  # zero outside A
        # primal direction z = Π (g_p − G_Aᵀ r) and its curvature z_n = Q_pp − Q_pᵀ r,
        # formed as uᵀ Π u from u = Gᵀ(e_p − r): no cancellation between entries of Q
        # (which, near dependence, left z_n with the wrong sign in float32)
        u = _g_apply_t(Gf, epf - r)
        z = Pi @ u
        zn = vdot(u, z)
        dep = vany(_dependent_bits(_pattern(st.act | ep))
                   & vany(ep.reshape(NFEET, RPF), axis=1))
        viol = vdot(_g_apply(Gf, st.x) - h, epf)
        cand = st.act & (r > 0)
        k, neg_t1 = _argmax(jnp.where(cand, -st.lam / jnp.where(cand, r, 1.0), -jnp.inf))
        t1 = -neg_t1  # partial step: λ_k reaches 0
        primal = (~dep) & (zn > 0)
        t2 = jnp.where(primal, jnp.maximum(viol, 0.0) / jnp.where(primal, zn, 1.0), jnp.inf)
        full = t2 <= t1
        t = jnp.minimum(t1, t2)
        fail = ~jnp.isfinite(t)
        t = jnp.where(fail, 0.0, t)
        x = jnp.where(primal, st.x - t * z, st.x)
        ek = ridx == k
        lam = jnp.where(st.act, st.lam - t * r, st.lam) + t * epf
        lam = jnp.where(~full & ek, 0.0, lam)
        S = jnp.where(full, add(st.S, epf, r, jnp.where(primal, zn, 1.0)), drop(st.S, k))
        act = jnp.where(full, st.act | ep, st.act & ~ek)
        p_next, done = most_violated(x, act)
        return _State(x, lam, act, S, jnp.where(full, p_next, st.p), st.it + 1,
                      full & done, fail)

    act = jnp.zeros(NR, bool)
    p0, done0 = most_violated(xu, act)
    zero = jnp.zeros((), jnp.int32)
    st = _State(xu, jnp.zeros(NR, dtype), act, jnp.zeros((NR, NR), dtype), p0, zero, done0,
                jnp.zeros((), bool))
    st = lax.while_loop(cond, body, st)

    # polish: re-solve on the final set, refine, certify
    x, lam = eq_solution(st.S, st.act)
    for _ in range(n_refine):
        x, lam = refine(x, lam, st.S, st.act)
    certified = certify(x, lam, st.act)

    # Fallback (rare: in float32 when cond(P) ≳ 1e5, where the incremental S drifts and GI
    # can end on a wrong set): GI again from the start in a careful mode, S recomputed by a
    # sweep of the masked Q and (x, λ) refined after every step, so that each decision is
    # taken on accurate numbers; then the certificate again.
    def fresh_S(act):
        m = act[:, None] & act[None, :]
        Qm = _g_pi_gt(Gf, Pi)  # [20, 20], formed only here
        return jnp.where(m, sweep_inverse(jnp.where(m, Qm, jnp.eye(NR, dtype=dtype))), 0.0)

    def careful(st):
        S = fresh_S(st.act)
        x, lam = st.x, st.lam
        for _ in range(n_refine + 2):
            x, lam = refine(x, lam, S, st.act)
        pending = vdot(lam, ((ridx == st.p) & ~st.act).astype(dtype)) > 0
        p, done = most_violated(x, st.act)
        return st._replace(S=S, x=x, lam=lam, p=jnp.where(pending, st.p, p),
                           done=done & ~pending)

    def fallback(c):
        st0 = careful(_State(xu, jnp.zeros(NR, dtype), jnp.zeros(NR, bool),
                             jnp.zeros((NR, NR), dtype), p0, zero, done0,
                             jnp.zeros((), bool)))
        st = lax.while_loop(cond, lambda s: careful(body(s)), st0)
        lam = jnp.where(st.act, st.lam, 0.0)
        return st.act, st.x, lam, certify(st.x, lam, st.act), st.S, c[5] + st.it

    act, lam, S, it = st.act, jnp.where(st.act, lam, 0.0), st.S, st.it
    if careful_fallback:
        # behind a cond, which XLA:CPU skips when the fast path is certified
        act, x, lam, certified, S, it = lax.cond(certified, lambda c: c, fallback,
                                                 (act, x, lam, certified, S, it))

    Z = None
    if with_sensitivity:
        Y = _pi_gt(Gf, Pi)
        Z = Pi - (Y @ S) @ Y.T
        Z = 0.5 * (Z + Z.T)
    return ActiveSetSolution(x, lam, act, certified, it, Z)


def reduced_inverse(P, active, mu):
    """Z = Π − Π G_Aᵀ (G_A Π G_Aᵀ)⁻¹ G_A Π [12, 12] for a working set ``active`` [20] (an
    independent one: at most three rows a foot, as :func:`_clean_bits` leaves them), from
    scratch (the derivative of a solution found by another solver)."""
    dtype = P.dtype
    Gf, _ = foot_rows(mu, 0.0, dtype)
    Pi = sweep_inverse(P)
    Pi = 0.5 * (Pi + Pi.T)
    m = active[:, None] & active[None, :]
    S = jnp.where(m, sweep_inverse(jnp.where(m, _g_pi_gt(Gf, Pi), jnp.eye(NR, dtype=dtype))),
                  0.0)
    Y = _pi_gt(Gf, Pi)
    Z = Pi - (Y @ S) @ Y.T
    return 0.5 * (Z + Z.T)
