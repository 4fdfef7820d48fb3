"""Dual active-set solver of the force QP (:mod:`vnqp.qp.problem`; the default).

Problem: ``min ½ xᵀ P x + qᵀ x  s.t.  G x ≤ h`` on the rows of feet in contact, ``P`` [12, 12]
positive definite. The solver works on the layout's rows without ``fz_min`` (implied by the
faces): ``faces + 1`` rows per foot, ``NR = 4 (faces + 1)`` (20 for the paper's pyramid).

Method: the dual active-set method of Goldfarb and Idnani (1983) in the explicit-inverse form
that suits 12 variables. ``Π = P⁻¹`` is formed once (symmetric sweep); the working set ``A``
is held as ``S = (Q_AA)⁻¹`` with ``Q = G Π Gᵀ`` (``S`` is zero outside ``A``), updated by
bordering when a row joins and by the principal-submatrix formula when one leaves, so an
iteration is a few matrix–vector products and one outer-product update, never a
factorisation. From the unconstrained minimiser ``x = −Π q`` each iteration takes the most
violated row ``p`` and moves along

    r = S Q_p,   z = Y_p − Π G_Aᵀ r,   x ← x − t z,   λ_A ← λ_A − t r,   λ_p ← λ_p + t,

with ``t`` the smaller of the full step (row ``p`` becomes tight and joins ``A``) and the
partial step (a multiplier of ``A`` reaches 0 and that row leaves). Every iterate is the
minimiser on its working set with ``λ ≥ 0``; the loop ends when no row is violated by more
than the tolerance, i.e. at the KKT point, after at most ``max_iter`` adds and drops.
Linear dependence of ``A ∪ {p}`` is decided from the pattern of the foot's rows
(:func:`_dependent_bits`: more than three rows, or two opposite faces with ``fz_max``), never
from a round-off-sized pivot; for a dependent ``p`` only the dual step is taken. A foot at
the apex (F_i = 0) holds three of its faces.

Polish: the final working set's equality KKT system is solved again (with ``Π`` and ``S``),
refined with residuals from the factored data (:func:`kkt_residual`) and certified from the
accurate residual alone (stationarity, tight held rows, no row violated, no negative
multiplier), so that a drifted ``S`` cannot certify a wrong point. Where the fast path is
not certified (ill-conditioned float32 ``P``: the bordering updates of ``S`` drift) GI runs
again from the start in a careful mode, ``S`` recomputed by a sweep of the masked ``Q`` and
the iterate refined after every step, behind a ``lax.cond`` (under ``vmap`` one ``cond`` for
the batch, taken when any member is not certified: :func:`_fallback`). A solve that is still
not certified says so in its status.

Warm start: rows of ``active0`` (the previous control step's ``active``, made independent by
:func:`_clean_bits`) are preferred when the next row is chosen. With the exact active set
every iteration is a full step (the bordering updates that factor that set's KKT system).
The answer is the unique minimiser whatever the start; only the iteration count changes.

Derivatives: :mod:`vnqp.qp.implicit`, with the reduced inverse on the final set
``Z = Π − Π G_Aᵀ S G_A Π`` that this solver returns when asked (``with_sensitivity``).
"""

from functools import cache
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax
from jax.custom_batching import custom_vmap

from vnqp.qp.linalg import (
    argmax,
    rows_apply,
    rows_apply_t,
    rows_g_pi_gt,
    rows_pi_gt,
    sweep_inverse,
    vall,
    vany,
    vdot,
)
from vnqp.qp.problem import NFEET, ForceQP, QPSolution, QPStatus, SolverOptions


# ------------------------------------------------------------- the solver's view of the rows
def _dependent_bits(bits, faces: int = 4):
    """True where a foot's row pattern (int32, bit j = row j of the solver's view) is
    linearly dependent: more than three rows, or two opposite faces (2j, 2j + 1) with the
    ``fz_max`` row (bit ``faces``). Holds for any μ > 0 (tests check it against a rank)."""
    count = sum((bits >> j) & 1 for j in range(faces + 1))
    pair = sum(((bits >> (2 * j)) & (bits >> (2 * j + 1)) & 1) for j in range(faces // 2))
    return (count > 3) | ((((bits >> faces) & 1) == 1) & (pair > 0))


def _clean_bits(bits, faces: int = 4):
    """An independent sub-pattern of each pattern in ``bits``: rows taken in order, a row
    skipped when it would make the set dependent."""
    keep = jnp.zeros_like(bits)
    for j in range(faces + 1):
        cand = keep | (1 << j)
        keep = jnp.where((((bits >> j) & 1) == 1) & ~_dependent_bits(cand, faces), cand, keep)
    return keep


def _pattern(mask, rpf: int):
    """[4·rpf] bool -> [4] int32 row patterns (bit j = row j of the foot)."""
    m = mask.reshape(NFEET, rpf).astype(jnp.int32)
    return sum(m[:, j] << j for j in range(rpf))


def rows_from_24(active, faces: int = 4):
    """A set over the layout's rows [4(faces + 2)] (e.g. the interior point's, an apex foot
    as ``fz_min`` held) in this solver's view [4(faces + 1)]: ``fz_min`` held (the apex)
    becomes faces 0, 1, 2, which pin F_i = 0."""
    a = jnp.asarray(active, bool).reshape(NFEET, faces + 2)
    apex = a[:, faces:faces + 1]
    pin = jnp.arange(faces) < 3
    face_rows = jnp.where(apex, pin, a[:, :faces])
    return jnp.concatenate([face_rows, a[:, faces + 1:] & ~apex], axis=1).ravel()


def rows_to_24(active, faces: int = 4):
    """This solver's set in the layout's rows (``fz_min`` never held)."""
    a = active.reshape(NFEET, faces + 1)
    return jnp.concatenate([a[:, :faces], jnp.zeros_like(a[:, :1]), a[:, faces:]],
                           axis=1).ravel()


def solver_rows(qp: ForceQP):
    """This solver's rows of one foot: Gs [faces + 1, 3], hs [faces + 1]."""
    f = qp.faces
    return (jnp.concatenate([qp.Gf[:f], qp.Gf[f + 1:]]),
            jnp.concatenate([qp.hf[:f], qp.hf[f + 1:]]))


def kkt_residual(factors, Gf, x, lam):
    """``P x + q + Gᵀλ`` [12] from the factored data ``factors = (B [6, 12], H [6, 6],
    d [12], g [6], w0 [6])`` with ``P = Bᵀ H B + diag(d)``, ``q = Bᵀ (g + H w0)``, evaluated
    as ``Bᵀ (g + H (w0 + B x)) + d x + Gᵀλ``: ``g`` and ``H (w0 + B x)`` cancel inside the
    6-vector before ``Bᵀ`` maps it to forces, which keeps float32 accurate where ``P x + q``
    (two force vectors of size ~|q|) would not be."""
    B, H, d, g, w0 = factors
    s = g + H @ (w0 + B @ x)
    return B.T @ s + d * x + rows_apply_t(Gf, lam)


def default_tol(dtype) -> float:
    """Scaled KKT tolerance: 1e-10 (float64), 3e-5 (float32: a violation below 1e-3 N)."""
    return 1e-10 if jnp.dtype(dtype) == jnp.float64 else 3e-5


class _State(NamedTuple):
    x: jax.Array  # [12] minimiser on the working set
    lam: jax.Array  # [NR] (λ_p of the row being added included)
    act: jax.Array  # [NR] working set
    S: jax.Array  # [NR, NR] (Q_AA)⁻¹, zero outside A
    p: jax.Array  # row being added
    it: jax.Array
    done: jax.Array
    fail: jax.Array  # no step possible (infeasible up to round-off)


class _Ctx(NamedTuple):
    """What every step reads: Π, the rows, their mask and bounds, tolerances, ``x_u = −Π q``
    and ``G x_u``, the residual's factored data, the warm start's preferred rows (or None)."""

    Pi: jax.Array
    Gf: jax.Array
    h: jax.Array
    rmask: jax.Array
    ptol: jax.Array
    dtol: jax.Array
    xu: jax.Array
    gxu: jax.Array
    factors: tuple
    prefer: jax.Array | None


def _residual(c: _Ctx, x, lam):
    return kkt_residual(c.factors, c.Gf, x, lam)


def _onehot(c: _Ctx, j):
    return jnp.arange(c.h.shape[0]) == j


def _pi_gt(c: _Ctx, lam):
    """Π Gᵀ λ [12]."""
    return c.Pi @ rows_apply_t(c.Gf, lam)


def _most_violated(c: _Ctx, x, act):
    """(row to add next, no row violated beyond the tolerance)."""
    v = jnp.where(c.rmask & ~act, rows_apply(c.Gf, x) - c.h, -jnp.inf)
    p, worst = argmax(v)
    if c.prefer is not None:  # warm start: a violated preferred row first
        p_pref, worst_pref = argmax(jnp.where(c.prefer, v, -jnp.inf))
        p = jnp.where(worst_pref > c.ptol, p_pref, p)
    return p, worst <= c.ptol


def _refine(c: _Ctx, x, lam, S, act):
    """One refinement step of (x, λ_A) on the working set ``act`` (other λ fixed)."""
    rd = _residual(c, x, lam)
    rp = jnp.where(act, rows_apply(c.Gf, x) - c.h, 0.0)
    w = c.Pi @ rd
    dlam = jnp.where(act, S @ (rp - rows_apply(c.Gf, w)), 0.0)
    return x - w - _pi_gt(c, dlam), lam + dlam


def _certify(c: _Ctx, x, lam, act):
    """KKT certificate of (x, λ) on ``act`` from the accurate residual (not from S):
    stationarity, tight held rows, no row violated, λ_A ≥ 0 (to tolerance)."""
    stat = argmax(jnp.abs(_residual(c, x, lam)))[1] <= c.dtol
    tight = argmax(jnp.abs(jnp.where(act, rows_apply(c.Gf, x) - c.h, 0.0)))[1] <= c.ptol
    dual = argmax(jnp.where(act, -lam, -jnp.inf))[1] <= c.dtol
    return stat & tight & dual & _most_violated(c, x, act)[1] & vall(jnp.isfinite(x))


def _step(c: _Ctx, st: _State) -> _State:
    """One GI iteration: the primal–dual step towards row ``st.p`` (module docstring)."""
    dtype, faces = c.Pi.dtype, c.Gf.shape[0] - 1
    ep = _onehot(c, st.p)
    epf = ep.astype(dtype)
    r = st.S @ rows_apply(c.Gf, c.Pi @ rows_apply_t(c.Gf, epf))  # S Q_p, zero outside A
    # primal direction z = Π (g_p − G_Aᵀ r) and its curvature z_n = Q_pp − Q_pᵀ r, formed
    # as uᵀ Π u from u = Gᵀ(e_p − r): no cancellation between entries of Q
    u = rows_apply_t(c.Gf, epf - r)
    z = c.Pi @ u
    zn = vdot(u, z)
    dep = vany(_dependent_bits(_pattern(st.act | ep, faces + 1), faces)
               & vany(ep.reshape(NFEET, faces + 1), axis=1))
    viol = vdot(rows_apply(c.Gf, st.x) - c.h, epf)
    cand = st.act & (r > 0)
    k, neg_t1 = argmax(jnp.where(cand, -st.lam / jnp.where(cand, r, 1.0), -jnp.inf))
    t1 = -neg_t1  # partial step: λ_k reaches 0
    primal = (~dep) & (zn > 0)
    t2 = jnp.where(primal, jnp.maximum(viol, 0.0) / jnp.where(primal, zn, 1.0), jnp.inf)
    full = t2 <= t1
    t = jnp.minimum(t1, t2)
    fail = ~jnp.isfinite(t)
    t = jnp.where(fail, 0.0, t)
    x = jnp.where(primal, st.x - t * z, st.x)
    ek = _onehot(c, k)
    lam = jnp.where(st.act, st.lam - t * r, st.lam) + t * epf
    lam = jnp.where(~full & ek, 0.0, lam)
    # bordering (row p joins; σ = z_n) or the principal-submatrix formula (row k leaves)
    v = r - epf
    added = st.S + v[:, None] * (v / jnp.where(primal, zn, 1.0))[None, :]
    sk = st.S @ ek.astype(dtype)
    dropped = jnp.where(~ek[:, None] & ~ek[None, :],
                        st.S - sk[:, None] * (sk / vdot(ek.astype(dtype), sk))[None, :], 0.0)
    S = jnp.where(full, added, dropped)
    act = jnp.where(full, st.act | ep, st.act & ~ek)
    p_next, done = _most_violated(c, x, act)
    return _State(x, lam, act, S, jnp.where(full, p_next, st.p), st.it + 1, full & done, fail)


def _gi(c: _Ctx, st: _State, max_iter: int, careful: bool, n_refine: int) -> _State:
    """GI iterations from ``st`` until done, failed or ``max_iter``; ``careful``: S fresh
    and (x, λ) refined after every step."""
    def cond(st):
        return (~st.done) & (~st.fail) & (st.it < max_iter)

    if careful:
        return lax.while_loop(cond, lambda s: _careful(c, _step(c, s), n_refine),
                              _careful(c, st, n_refine))
    return lax.while_loop(cond, lambda s: _step(c, s), st)


def _fresh_S(c: _Ctx, act):
    """(Q_AA)⁻¹ by a sweep of the masked Q (zero outside A)."""
    m = act[:, None] & act[None, :]
    eye = jnp.eye(act.shape[0], dtype=c.Pi.dtype)
    return jnp.where(m, sweep_inverse(jnp.where(m, rows_g_pi_gt(c.Gf, c.Pi), eye)), 0.0)


def _careful(c: _Ctx, st: _State, n_refine: int) -> _State:
    """The careful mode's state: S recomputed, (x, λ) refined, the next row re-chosen."""
    S = _fresh_S(c, st.act)
    x, lam = st.x, st.lam
    for _ in range(n_refine + 2):
        x, lam = _refine(c, x, lam, S, st.act)
    pending = vdot(lam, (_onehot(c, st.p) & ~st.act).astype(c.Pi.dtype)) > 0
    p, done = _most_violated(c, x, st.act)
    return st._replace(S=S, x=x, lam=lam, p=jnp.where(pending, st.p, p), done=done & ~pending)


def _context(P, q, foot_on, Gf, hf, factors, active0, tol) -> _Ctx:
    rpf = Gf.shape[0]
    # optimization_barrier: materialise P, q and Π once; XLA would otherwise fuse their
    # elementwise producers into each consumer and recompute them there.
    P, q = lax.optimization_barrier((P, q))
    Pi = sweep_inverse(P)
    Pi = lax.optimization_barrier(0.5 * (Pi + Pi.T))
    xu = -(Pi @ q)
    prefer = None
    if active0 is not None:
        clean = _clean_bits(_pattern(active0 & jnp.repeat(foot_on, rpf), rpf), rpf - 1)
        prefer = ((clean[:, None] >> jnp.arange(rpf)) & 1).astype(bool).ravel()
    ptol = tol * (1.0 + jnp.abs(hf[-1]))
    dtol = tol * (1.0 + argmax(jnp.abs(q))[1])
    return _Ctx(Pi, Gf, jnp.tile(hf, NFEET), jnp.repeat(foot_on, rpf), ptol, dtol, xu,
                rows_apply(Gf, xu), factors, prefer)


def solve_active_set(P, q, foot_on, Gf, hf, factors, active0=None,
                     max_iter: int = 40, tol: float = 1e-10, n_refine: int = 1,
                     careful_fallback: bool = True, with_sensitivity: bool = False
                     ) -> QPSolution:
    """Dual active-set solve (module docstring); ``active`` of the result in this solver's
    view of the rows [NR].

    Args:
      P: [12, 12] positive definite (swing feet: identity block, zero coupling); q: [12];
      foot_on: [4] bool, feet whose rows hold; Gf [faces + 1, 3], hf [faces + 1]: one foot's
        rows (:func:`solver_rows`);
      factors: ``(B, H, d, g, w0)`` of :func:`kkt_residual` (the polish's residual comes from
        the factored data, not from the rounded ``P``, ``q``);
      active0: optional [NR] bool warm-start rows (any pattern; made independent);
      max_iter: bound on adds + drops; tol: scaled KKT tolerance (primal relative to
        1 + fz_max, dual to 1 + max|q|); n_refine: refinement steps of the polish;
      careful_fallback: run the careful GI where the fast path is not certified;
      with_sensitivity: also return Z (all static).
    """
    dtype = P.dtype
    c = _context(P, q, foot_on, Gf, hf, factors, active0, tol)
    nr = c.h.shape[0]
    act = jnp.zeros(nr, bool)
    p0, done0 = _most_violated(c, c.xu, act)
    zero = jnp.zeros((), jnp.int32)
    st0 = _State(c.xu, jnp.zeros(nr, dtype), act, jnp.zeros((nr, nr), dtype), p0, zero, done0,
                 jnp.zeros((), bool))
    st = _gi(c, st0, max_iter, False, n_refine)

    # polish: re-solve on the final set, refine, certify
    lam = jnp.where(st.act, st.S @ (c.gxu - c.h), 0.0)
    x = c.xu - _pi_gt(c, lam)
    for _ in range(n_refine):
        x, lam = _refine(c, x, lam, st.S, st.act)
    certified = _certify(c, x, lam, st.act)

    out = (st.act, x, jnp.where(st.act, lam, 0.0), certified, st.S, st.it)
    if careful_fallback:
        out = _fallback(max_iter, n_refine)(c, st0, out)
    act, x, _, certified, S, it = out
    Z = _reduced(c.Pi, rows_pi_gt(Gf, c.Pi), S) if with_sensitivity else None
    failed = jnp.where(it >= max_iter, int(QPStatus.MAX_ITER), int(QPStatus.POLISH_FAILED))
    return QPSolution(x, act, jnp.where(certified, 0, failed), it, Z)


@cache
def _fallback(max_iter: int, n_refine: int):
    """``fn(c, st0, out)``: ``out`` (active, x, λ, certified, S, iterations) where the fast
    path certified it, else the careful GI's from the start. One solve: behind a ``cond``.
    Under ``vmap`` (a ``custom_vmap`` rule) the careful GI runs, for the whole batch, only
    when some member is not certified, and each member keeps its own ``out`` when it was:
    the same results as ``vmap`` of the ``cond`` (a select, which would run the careful
    loop on every call)."""
    def careful(c, st0, out):
        s = _gi(c, st0, max_iter, True, n_refine)
        lam = jnp.where(s.act, s.lam, 0.0)
        return s.act, s.x, lam, _certify(c, s.x, lam, s.act), s.S, out[5] + s.it

    @custom_vmap
    def fallback(c, st0, out):
        return lax.cond(out[3], lambda: out, lambda: careful(c, st0, out))

    @fallback.def_vmap
    def batched(size, in_batched, c, st0, out):
        c, st0, out = jax.tree.map(
            lambda a, b: a if b else jnp.broadcast_to(a, (size, *jnp.shape(a))),
            (c, st0, out), tuple(in_batched))
        redo = ~out[3]

        def rerun():
            new = jax.vmap(careful)(c, st0, out)
            return jax.tree.map(
                lambda n, o: jnp.where(redo.reshape(-1, *[1] * (n.ndim - 1)), n, o), new, out)

        res = lax.cond(jnp.any(redo), rerun, lambda: out)
        return res, jax.tree.map(lambda _: True, res)

    return fallback


def _reduced(Pi, Y, S):
    """Z = Π − Y S Yᵀ (symmetrised), Y = Π Gᵀ: the reduced inverse on the set S belongs to."""
    Z = Pi - (Y @ S) @ Y.T
    return 0.5 * (Z + Z.T)


def reduced_inverse(qp: ForceQP, active) -> jax.Array:
    """Z [12, 12] on the layout's rows ``active`` (any set; made independent), from scratch:
    the derivative's KKT factor for a solution another solver found."""
    Gs, _ = solver_rows(qp)
    faces = qp.faces
    a = rows_from_24(active, faces) & jnp.repeat(qp.on, faces + 1)
    bits = _clean_bits(_pattern(a, faces + 1), faces)
    a = ((bits[:, None] >> jnp.arange(faces + 1)) & 1).astype(bool).ravel()
    Pi = sweep_inverse(qp.P)
    Pi = 0.5 * (Pi + Pi.T)
    m = a[:, None] & a[None, :]
    Q = jnp.where(m, rows_g_pi_gt(Gs, Pi), jnp.eye(a.shape[0], dtype=Pi.dtype))
    return _reduced(Pi, rows_pi_gt(Gs, Pi), jnp.where(m, sweep_inverse(Q), 0.0))


def solve(qp: ForceQP, warm, opts: SolverOptions) -> QPSolution:
    """The force QP by the dual active-set method; ``warm``: [4R] rows of the layout (or
    None). Defaults: 40 adds + drops, :func:`default_tol`, one refinement step."""
    tol = default_tol(qp.P.dtype) if opts.tol is None else opts.tol
    max_iter = 40 if opts.max_iter is None else opts.max_iter
    Gs, hs = solver_rows(qp)
    a0 = None if warm is None else rows_from_24(warm, qp.faces)
    sol = solve_active_set(qp.P, qp.q, qp.on, Gs, hs, (qp.B, qp.H, qp.d, qp.g, qp.w0), a0,
                           max_iter=max_iter, tol=tol, n_refine=1,
                           careful_fallback=opts.fallback, with_sensitivity=opts.sensitivity)
    return sol._replace(active=rows_to_24(sol.active, qp.faces))
