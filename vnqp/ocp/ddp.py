"""Box-constrained DDP (iLQR with the control step of Tassa, Mansard & Todorov 2014).

Problem, for a horizon of T knots::

    min_{u_0..u_{T-1}}  Σ_t cost(x_t, u_t, t, params) + terminal_cost(x_T, params)
    s.t.  x_{t+1} = dynamics(x_t, u_t, t, params),   u_lb_t ≤ u_t ≤ u_ub_t,   x_0 given.

Backward pass (Gauss-Newton, i.e. without the dynamics' second derivatives)::

    Q^x  = l^x  + f^xᵀ V^x'            Q^u  = l^u  + f^uᵀ V^x'
    Q^xx = l^xx + f^xᵀ V^xx' f^x       Q^ux = l^ux + f^uᵀ V^xx' f^x
    Q^uu = l^uu + f^uᵀ V^xx' f^u (+ μ I while iterating)

The control step ``k`` solves the box QP ``min ½ δuᵀ Q^uu δu + Q^uᵀ δu`` over
``u_lb − u ≤ δu ≤ u_ub − u`` by projected Newton; the feedback ``K = −(Q^uu_ff)⁻¹ Q^ux_f``
acts on the free controls only (clamped rows are zero). The value expansion is then::

    V^x  = Q^x  + Kᵀ Q^uu k + Kᵀ Q^u + Q^uxᵀ k
    V^xx = Q^xx + Kᵀ Q^uu K + Kᵀ Q^ux + Q^uxᵀ K

Forward pass: ``u = clip(ū + α k + K (x − x̄))`` with backtracking on ``α``; the
Levenberg-Marquardt ``μ`` grows on a failed step and shrinks on a good one. The stop test
is Crocoddyl's ``th_stop``: the expected improvement of a full step,
``|Σ_t k_tᵀ Q^u_t + ½ k_tᵀ Q^uu_t k_t|``, below ``tolerance``.

At the returned solution one more backward pass (μ = 0) gives ``V^x_t, V^xx_t`` at every
knot: Gauss-Newton (what Crocoddyl reports) or, with ``hessian="full"``, with the terms
``V^x' · f^xx``, ``V^x' · f^ux``, ``V^x' · f^uu`` added — only this one is the Hessian of
the optimal cost-to-go. At knot T they are the terminal cost's derivatives.

Iterations run in a ``lax.while_loop``; time in ``lax.scan``. Everything is a pure
function of arrays, so ``jax.vmap`` over problems is the batched solver; under ``vmap`` each
problem keeps its own convergence flag and the loop ends when all are done.
"""

from collections.abc import Callable
from enum import IntEnum
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

Dynamics = Callable[[jax.Array, jax.Array, jax.Array, Any], jax.Array]
Cost = Callable[[jax.Array, jax.Array, jax.Array, Any], jax.Array]
TerminalCost = Callable[[jax.Array, Any], jax.Array]


class Status(IntEnum):
    """Why the solver stopped."""

    CONVERGED = 0  # expected improvement below tolerance
    MAX_ITERATIONS = 1  # iteration budget spent
    REGULARIZATION_LIMIT = 2  # no acceptable step even with the largest μ
    NONFINITE = 3  # NaN/inf in the input, the rollout or the value expansion
    INVALID_BOUNDS = 4  # u_lb > u_ub somewhere


class BoxDDPOptions(NamedTuple):
    """Hyperparameters, static under jit except ``max_iterations`` and ``tolerance``: they
    may be traced scalars (:func:`vnqp.ocp.solve` passes them so)."""

    max_iterations: int = 100
    tolerance: float | None = None  # None: 1e-4 (float32) / 1e-9 (float64)
    mu_init: float = 0.0  # Levenberg-Marquardt μ on Q^uu; 0: exact Newton steps
    mu_min: float = 1e-9  # smallest non-zero μ (below it, μ drops back to 0)
    mu_max: float = 1e10
    mu_factor: float = 10.0
    line_search_steps: int = 12  # α = 1, 1/2, ..., 2^-(steps-1)
    accept_ratio: float = 1e-4  # actual ≥ accept_ratio × expected reduction
    # None: 20 (while loop, stops at convergence) / 2 (unrolled: from the previous
    # iteration's step, or from 0 at the solution, one iteration finds the free set)
    box_qp_iterations: int | None = None
    hessian: str = "gauss_newton"  # expansion at the solution: "gauss_newton" | "full"
    # Loop structure: None picks per backend. "parallel" tries every α in one vmapped
    # rollout, "sequential" backtracks in a while loop; unrolled box-QP iterations avoid
    # an inner while loop. GPUs prefer parallel + unrolled (no host round trips inside the
    # time scan), CPUs sequential + while (no wasted work).
    line_search: str | None = None
    box_qp_unroll: bool | None = None
    # The passes' small dense algebra: "library" (XLA's products and factorisations) or
    # "unrolled" (scalar arithmetic XLA fuses: ~3x faster for one problem at a time on a
    # CPU, slower under vmap, longer to compile; docs/results.md).
    linalg: str = "library"
    # "xla": the passes are lax.scans of XLA kernels (several per knot step); "fused": each
    # pass is one kernel over a batch of problems, one problem per GPU thread
    # (vnqp.ocp.fused; under vmap only; on a CPU it runs in Pallas' interpreter, for tests).
    kernel: str = "xla"
    lanes: int = 64  # kernel="fused": problems per kernel program (a multiple of 32)

    def resolved(self) -> "BoxDDPOptions":
        """Fill the per-backend defaults (call at trace time)."""
        gpu = jax.default_backend() != "cpu" or self.kernel == "fused"
        unroll = gpu if self.box_qp_unroll is None else self.box_qp_unroll
        return self._replace(
            line_search=self.line_search or ("parallel" if gpu else "sequential"),
            box_qp_unroll=unroll,
            box_qp_iterations=self.box_qp_iterations or (2 if unroll else 20))


class BoxDDPSolution(NamedTuple):
    """Solver output. Shapes for one problem of horizon T, nx states, nu controls.

    xs [T+1, nx]; us [T, nu]; cost []; Vx [T+1, nx]; Vxx [T+1, nx, nx];
    K [T, nu, nx] feedback; free [T, nu] bool (controls not clamped by the box at the
    solution); iterations []; converged [] bool; status [] (a :class:`Status`);
    expected_improvement [] (the last stop-test value).
    """

    xs: jax.Array
    us: jax.Array
    cost: jax.Array
    Vx: jax.Array
    Vxx: jax.Array
    K: jax.Array
    free: jax.Array
    iterations: jax.Array
    converged: jax.Array
    status: jax.Array
    expected_improvement: jax.Array


def default_tolerance(dtype) -> float:
    """Stop tolerance on the expected improvement for a dtype."""
    return 1e-9 if jnp.finfo(dtype).bits == 64 else 1e-4


# Pass implementations besides the XLA scans, by ``BoxDDPOptions.kernel``: a module with
# ``backward_pass`` (this module's signature) and ``rollouts``; :mod:`vnqp.ocp.fused`
# registers "fused" when imported (``vnqp.ocp`` imports it), so this module imports none.
KERNELS: dict = {}


# --- linear algebra -----------------------------------------------------------------------


class Algebra:
    """The passes' small dense algebra (``BoxDDPOptions.linalg``): XLA's products, Cholesky
    and triangular solves (``unrolled=False``: library calls on a CPU, each with a fixed cost
    that dominates at 12 x 12), or the same unrolled into scalar arithmetic that XLA fuses
    into a few loops (fast for one problem at a time; under vmap it vectorises poorly).

    :meth:`sparse_mm` multiplies by a matrix whose structural zeros are known at trace time
    (a problem's ``Derivatives.fx_pattern``): only the stored entries are multiplied, in
    ELLPACK form (each row's non-zeros, padded to the longest row).
    """

    def __init__(self, unrolled: bool):
        self.unrolled = unrolled

    def mm(self, A, B):
        """``A @ B`` for a vector or matrix A and B."""
        if not self.unrolled:
            return A @ B
        if B.ndim == 1:
            return jnp.sum(A * B[None, :], axis=-1)
        if A.ndim == 1:
            return jnp.sum(A[:, None] * B, axis=0)
        return jnp.sum(A[:, :, None] * B[None, :, :], axis=1)

    def sparse_mm(self, A, B, pattern_a=None, pattern_b=None):
        """``A @ B`` where A's (or B's) non-zeros lie in the static bool ``pattern_a``
        (``pattern_b``); dense :meth:`mm` when neither is given, and for the unrolled
        algebra (there the gathers cost more than the products they save). B may be a
        vector."""
        if self.unrolled or (pattern_a is None and pattern_b is None):
            return self.mm(A, B)
        if pattern_a is None:  # A @ B = (Bᵀ Aᵀ)ᵀ
            return self.sparse_mm(B.T, A.T, pattern_b.T).T
        idx, valid = _ellpack(pattern_a)
        a = jnp.where(valid, A[np.arange(A.shape[0])[:, None], idx], 0.0)  # [n, w]
        if B.ndim == 1:
            return jnp.sum(a * B[idx], axis=1)
        return jnp.sum(a[:, :, None] * B[idx], axis=1)  # B[idx]: [n, w, m]

    def chol(self, H):
        """Lower Cholesky factor of H (NaN where H is not positive definite). Unrolled, H
        may carry trailing batch axes ([n, n, ...]: problems on the last axis)."""
        if not self.unrolled:
            return jnp.linalg.cholesky(H)
        n = H.shape[0]
        L = [[None] * n for _ in range(n)]
        for j in range(n):
            d = jnp.sqrt(H[j, j] - sum(L[j][k] * L[j][k] for k in range(j)))
            L[j][j] = d
            for i in range(j + 1, n):
                L[i][j] = (H[i, j] - sum(L[i][k] * L[j][k] for k in range(j))) / d
        z = jnp.zeros_like(H[0, 0])
        return jnp.stack([jnp.stack([L[i][j] if j <= i else z for j in range(n)])
                          for i in range(n)])

    def cho_solve(self, L, B):
        """``H⁻¹ B`` from the lower Cholesky factor L of H; B a vector or matrix (unrolled,
        with L's trailing batch axes: B [n, m, ...])."""
        if not self.unrolled:
            return jax.scipy.linalg.cho_solve((L, True), B)
        n = L.shape[0]
        vec = B.ndim == 1
        R = B[:, None] if vec else B
        y = []
        for i in range(n):
            y.append((R[i] - sum(L[i, k] * y[k] for k in range(i))) / L[i, i])
        x = [None] * n
        for i in reversed(range(n)):
            x[i] = (y[i] - sum(L[k, i] * x[k] for k in range(i + 1, n))) / L[i, i]
        X = jnp.stack(x)
        return X[:, 0] if vec else X


def _ellpack(pattern) -> tuple[np.ndarray, np.ndarray]:
    """Each row's non-zero columns of a static bool pattern [n, m], padded to the longest
    row with column 0: (idx [n, w] int, valid [n, w] bool)."""
    pattern = np.asarray(pattern, bool)
    rows = [np.flatnonzero(r) for r in pattern]
    w = max(1, max(len(r) for r in rows))
    idx = np.zeros((len(rows), w), np.int32)
    valid = np.zeros((len(rows), w), bool)
    for i, r in enumerate(rows):
        idx[i, :len(r)], valid[i, :len(r)] = r, True
    return idx, valid


ALGEBRA = {"library": Algebra(unrolled=False), "unrolled": Algebra(unrolled=True)}


# --- box QP -------------------------------------------------------------------------------


def _masked_solve(H, b, free, la: Algebra):
    """Solve H_ff y_f = b_f (y = 0 on clamped rows) with a Cholesky factor of the masked
    matrix (H on the free block, identity on the clamped rows and columns).

    Returns (y, ok, L): ``ok`` is False when H_ff is not positive definite (L is then the
    identity).
    """
    both = free[:, None] & free[None, :]
    Hm = jnp.where(both, H, 0.0) + jnp.diag(jnp.where(free, 0.0, 1.0).astype(H.dtype))
    L = la.chol(Hm)
    ok = jnp.all(jnp.isfinite(L))
    L = jnp.where(ok, L, jnp.eye(H.shape[0], dtype=H.dtype))
    y = la.cho_solve(L, jnp.where(free, b, 0.0))
    return jnp.where(free, y, 0.0), ok, L


class BoxQPResult(NamedTuple):
    x: jax.Array  # [n] minimiser
    free: jax.Array  # [n] bool, not clamped at the solution
    chol: jax.Array  # [n, n] Cholesky factor of the free block (identity on clamped)
    ok: jax.Array  # [] bool, the free block was positive definite


def box_qp(H, q, lower, upper, x0, iterations: int = 20, unroll: bool = False,
           linalg: str = "library", counted: bool = False) -> BoxQPResult:
    """``min ½ xᵀHx + qᵀx`` s.t. ``lower ≤ x ≤ upper`` by projected Newton (Tassa 2014).

    H [n, n] (positive definite on the free subspace), q, lower, upper, x0 [n].
    Each iteration factors ``H`` on the free set (not at a bound with the gradient pointing
    out), steps to the minimiser on that face and, where that leaves the box, takes a
    projected Armijo search along the step instead. It has converged when the face
    minimiser is inside the box and the free set there is the one it was computed on; the
    factor of that set is returned with it. From a warm start ``x0`` on the right face this
    is one factorisation.

    ``unroll``: exactly ``iterations`` iterations, unrolled (no data-dependent loop: on a
    GPU a ``while_loop`` inside the time scan costs a device-host round trip per trip), and
    one more factorisation at the end; ``counted``: the same iterations and step lengths as
    counted loops (``fori_loop``) instead of unrolled copies and vectorised candidates: the
    form a fused kernel compiles quickly (:mod:`vnqp.ocp.fused`). Otherwise a
    ``while_loop`` runs until convergence
    (under ``vmap``: until every member's); a final factorisation runs only where an
    iteration stopped without converging (also a loop, empty when none did).
    ``linalg``: ``BoxDDPOptions.linalg``.
    """
    la = ALGEBRA[linalg]
    dtype = H.dtype
    alphas = 0.5 ** jnp.arange(10, dtype=dtype)
    pinned = upper <= lower

    def free_set(x, blocked):
        grad = q + la.mm(H, x)
        out = ((x <= lower) & (grad > 0)) | ((x >= upper) & (grad < 0))
        return ~(out | pinned | blocked)

    def body(state):
        return trip(state)[0]

    def trip(state):  # (the next state, and the factor of this state's free set)
        x, free, _, _, it, done, ok = state
        grad = q + la.mm(H, x)
        step, ok_i, L = _masked_solve(H, -grad, free, la)
        full = x + step  # the minimiser on the face of ``free``
        inside = jnp.all((full >= lower) & (full <= upper))
        # Projected Armijo search over a fixed set of step lengths (α = 1 first).
        f0 = 0.5 * jnp.sum(x * la.mm(H, x)) + jnp.sum(q * x)
        if counted:  # the first acceptable step length, one candidate per loop trip
            def candidate(_, c):
                found, best, a = c
                cand = jnp.clip(x + a * step, lower, upper)
                f = 0.5 * jnp.sum(cand * la.mm(H, cand)) + jnp.sum(cand * q)
                ok = f0 - f >= 0.1 * jnp.sum(grad * (x - cand))
                return found | ok, jnp.where(ok & ~found, cand, best), 0.5 * a

            found, best, _ = jax.lax.fori_loop(0, alphas.shape[0], candidate,
                                               (jnp.array(False), x, jnp.asarray(1.0, dtype)))
        else:
            cands = jnp.clip(x[None] + alphas[:, None] * step[None], lower, upper)
            f = 0.5 * jnp.sum(cands * la.mm(cands, H), axis=-1) + jnp.sum(cands * q, axis=-1)
            armijo = f0 - f >= 0.1 * jnp.sum(grad * (x[None] - cands), axis=-1)
            found = jnp.any(armijo)
            best = cands[jnp.argmax(armijo)]
        # Where no projected step decreases enough (the projection bent the Newton step
        # uphill), step along it to the first bound it meets instead: a descent on the face;
        # a free entry that blocks at once is held at its bound in the next iteration.
        room = jnp.where(step > 0, upper - x, jnp.where(step < 0, lower - x, jnp.inf))
        ratio = jnp.where(free & (step != 0), room / jnp.where(step != 0, step, 1.0), jnp.inf)
        a_max = jnp.clip(jnp.min(ratio), 0.0, 1.0)
        blocked = free & (ratio <= a_max)
        x_block = jnp.clip(x + a_max * step, lower, upper)
        x_new = jnp.where(inside, full, jnp.where(found, best, x_block))
        x_new = jnp.where(done, x, x_new)
        free_new = free_set(x_new, ~inside & ~found & blocked)
        same = jnp.all(free_new == free)
        converged = inside & same
        stuck = ~inside & ~found & ~jnp.any(blocked)
        stop = done | converged | stuck | ~ok_i
        keep = done  # a finished member keeps its state
        return (x_new, jnp.where(keep, free, free_new), jnp.where(keep, state[2], L),
                jnp.where(keep, state[3], converged & ok_i), it + 1, stop,
                jnp.where(keep, ok, ok & ok_i)), L, ok_i

    x0 = jnp.clip(x0, lower, upper)
    eye = jnp.eye(H.shape[0], dtype=dtype)
    init = (x0, free_set(x0, jnp.zeros_like(pinned)), eye, jnp.array(False), jnp.array(0),
            jnp.array(False), jnp.array(True))
    if unroll:
        if counted:  # one trip more, which only factors the final free set
            def counted_trip(i, c):
                new, L, ok_i = trip(c[0])
                new = jax.tree.map(lambda a, b: jnp.where(i == iterations, a, b), c[0], new)
                return new, L, ok_i

            state, chol, ok_f = jax.lax.fori_loop(0, iterations + 1, counted_trip,
                                                  (init, eye, jnp.array(True)))
            x, free, _, _, _, _, ok = state
            return BoxQPResult(x=x, free=free, chol=chol, ok=ok & ok_f)
        state = init
        for _ in range(iterations):
            state = body(state)
        x, free, _, _, _, _, ok = state
        _, ok_f, chol = _masked_solve(H, q, free, la)
        return BoxQPResult(x=x, free=free, chol=chol, ok=ok & ok_f)
    state = jax.lax.while_loop(lambda s: (s[4] < iterations) & ~s[5], body, init)
    x, free, chol, valid, _, _, ok = state

    def refactor(s):
        free, _, _, ok = s
        _, ok_f, chol = _masked_solve(H, q, free, la)
        return free, chol, jnp.array(True), ok & ok_f

    free, chol, _, ok = jax.lax.while_loop(lambda s: ~s[2], refactor, (free, chol, valid, ok))
    return BoxQPResult(x=x, free=free, chol=chol, ok=ok)


# --- derivatives --------------------------------------------------------------------------


class Quadratization(NamedTuple):
    """Derivatives along a trajectory (one knot: drop the leading axis)."""

    fx: jax.Array  # [T, nx, nx]
    fu: jax.Array  # [T, nx, nu]
    lx: jax.Array  # [T+1, nx] (terminal gradient last)
    lu: jax.Array  # [T, nu]
    lxx: jax.Array  # [T+1, nx, nx]
    luu: jax.Array  # [T, nu, nu]
    lux: jax.Array  # [T, nu, nx]


class Derivatives(NamedTuple):
    """A problem's derivatives at one knot, inside the backward pass's time scan (nothing of
    the trajectory's derivatives is stored). :func:`auto_derivatives` builds them by
    automatic differentiation; a problem may bring its own (hand-written sparse formulas,
    for speed), which must equal those.

    knot: ``(x, u, t, params) -> Quadratization`` of one knot (fx [nx, nx], fu [nx, nu],
    lx [nx], lu [nu], lxx [nx, nx], luu [nu, nu], lux [nu, nx]).
    terminal: ``(x, params) -> (lx [nx], lxx [nx, nx])``.
    contract: ``(vx_next [nx], x, u, t, params) -> (hxx [nx, nx], hux [nu, nx],
    huu [nu, nu])``, the Hessians of ``vx_next · dynamics(x, u, t)`` (the full value
    Hessian's terms).
    fx_pattern, fu_pattern: None (dense), or static bool arrays [nx, nx], [nx, nu] that hold
    every entry of ``fx``, ``fu`` that can be non-zero: the backward pass then multiplies
    by those entries only (an entry outside the pattern must be exactly zero).
    """

    knot: Callable
    terminal: Callable
    contract: Callable
    fx_pattern: Any = None
    fu_pattern: Any = None


def auto_derivatives(dynamics, cost, terminal_cost) -> Derivatives:
    """:class:`Derivatives` by ``jax.jacfwd`` / ``jax.grad`` / ``jax.hessian``."""

    def knot(x, u, t, params):
        fx, fu = jax.jacfwd(dynamics, argnums=(0, 1))(x, u, t, params)
        lx, lu = jax.grad(cost, argnums=(0, 1))(x, u, t, params)
        (lxx, lxu), (_, luu) = jax.hessian(cost, argnums=(0, 1))(x, u, t, params)
        return Quadratization(fx=fx, fu=fu, lx=lx, lu=lu, lxx=lxx, luu=luu, lux=lxu.T)

    def terminal(x, params):
        return jax.grad(terminal_cost)(x, params), jax.hessian(terminal_cost)(x, params)

    def contract(vx_next, x, u, t, params):
        (hxx, hxu), (_, huu) = jax.hessian(
            lambda x_, u_: vx_next @ dynamics(x_, u_, t, params), argnums=(0, 1))(x, u)
        return hxx, hxu.T, huu

    return Derivatives(knot=knot, terminal=terminal, contract=contract)


def quadratize(derivatives: Derivatives, xs, us, params) -> Quadratization:
    """The derivatives along (xs [T+1], us [T]): ``derivatives.knot`` vmapped over t, the
    terminal ones last (inspection and tests; the solver evaluates them knot by knot)."""
    T = us.shape[0]
    q = jax.vmap(derivatives.knot, (0, 0, 0, None))(xs[:-1], us, jnp.arange(T), params)
    lx_T, lxx_T = derivatives.terminal(xs[-1], params)
    return q._replace(lx=jnp.concatenate([q.lx, lx_T[None]]),
                      lxx=jnp.concatenate([q.lxx, lxx_T[None]]))


def rollout(dynamics, x0, us, params):
    """States [T+1, nx] from x0 [nx] under open-loop controls us [T, nu]."""

    def step(x, inp):
        u, t = inp
        x_next = dynamics(x, u, t, params)
        return x_next, x_next

    _, xs = jax.lax.scan(step, x0, (us, jnp.arange(us.shape[0])))
    return jnp.concatenate([x0[None], xs])


def trajectory_cost(cost, terminal_cost, xs, us, params):
    """Total cost [] of a trajectory."""
    ts = jnp.arange(us.shape[0])
    running = jax.vmap(cost, (0, 0, 0, None))(xs[:-1], us, ts, params)
    return jnp.sum(running) + terminal_cost(xs[-1], params)


# --- backward pass ------------------------------------------------------------------------


class BackwardPass(NamedTuple):
    k: jax.Array  # [T, nu]
    K: jax.Array  # [T, nu, nx]
    free: jax.Array  # [T, nu]
    Vx: jax.Array  # [T+1, nx]
    Vxx: jax.Array  # [T+1, nx, nx]
    dV: jax.Array  # [2]: Σ kᵀQu, Σ ½ kᵀQuu k
    ok: jax.Array  # [] bool


def _by_columns(f, A):
    """``stack([f(A[:, j]) for j], axis=1)`` in a counted loop (one copy of ``f``)."""
    out = jax.eval_shape(f, A[:, 0])

    def column(j, res):
        a = jax.lax.dynamic_index_in_dim(A, j, axis=1, keepdims=False)
        return jax.lax.dynamic_update_index_in_dim(res, f(a), j, axis=1)

    return jax.lax.fori_loop(0, A.shape[1], column,
                             jnp.zeros(out.shape + (A.shape[1],), out.dtype))


def backward_knot(derivatives: Derivatives, options: BoxDDPOptions, second_order: bool,
                  params, mu, carry, inp):
    """One knot of :func:`backward_pass`: ``carry = (V^x', V^xx', ok)`` of knot t+1 and
    ``inp = (x, u, u_lb, u_ub, k_warm, t)`` of knot t -> the carry of knot t and
    ``(k, K, free, dV, V^x, V^xx)`` (the one home of the recursion: the scan and the fused
    kernels, :mod:`vnqp.ocp.fused`, both run it)."""
    la = ALGEBRA[options.linalg]
    px, pu = derivatives.fx_pattern, derivatives.fu_pattern
    pxT, puT = (None if p is None else np.asarray(p).T for p in (px, pu))
    Vx, Vxx, ok = carry
    x, u, lb, ub, kw, t = inp
    eye_u = jnp.eye(u.shape[-1], dtype=u.dtype)
    fx, fu, lx, lu, lxx, luu, lux = derivatives.knot(x, u, t, params)
    fxT_V, fuT_V = la.sparse_mm(fx.T, Vxx, pxT), la.sparse_mm(fu.T, Vxx, puT)
    Qx, Qu = lx + la.sparse_mm(fx.T, Vx, pxT), lu + la.sparse_mm(fu.T, Vx, puT)
    Qxx = lxx + la.sparse_mm(fxT_V, fx, None, px)
    Qux = lux + la.sparse_mm(fuT_V, fx, None, px)
    Quu = luu + la.sparse_mm(fuT_V, fu, None, pu)
    if second_order:
        hxx, hux, huu = derivatives.contract(Vx, x, u, t, params)
        Qxx, Qux, Quu = Qxx + hxx, Qux + hux, Quu + huu
    Quu = 0.5 * (Quu + Quu.T)
    qp = box_qp(Quu + mu * eye_u, Qu, lb - u, ub - u, kw, options.box_qp_iterations,
                options.box_qp_unroll, options.linalg, counted=options.kernel == "fused")
    k = qp.x
    # (fused kernels: the gains' solves and the value update column by column, in counted
    # loops, so their code is compiled once, not twelve times)
    counted = options.kernel != "xla"
    Qux_f = jnp.where(qp.free[:, None], Qux, 0.0)
    K = -(_by_columns(lambda b: la.cho_solve(qp.chol, b), Qux_f) if counted
          else la.cho_solve(qp.chol, Qux_f))
    K = jnp.where(qp.free[:, None], K, 0.0)
    # V = Q + Kᵀ Quu K + Kᵀ Qux + Quxᵀ K (and its gradient). On the free rows
    # (Quu + μI) K = −Qux, and K = 0 on the clamped ones, so Kᵀ (Quu K + Qux) = −μ Kᵀ K
    # and V^xx = Q^xx + (Q^ux − μ K)ᵀ K: one product.
    Vx_new = Qx + la.mm(K.T, la.mm(Quu, k) + Qu) + la.mm(Qux.T, k)
    M = Qux - mu * K
    Vxx_new = Qxx + (_by_columns(lambda m: la.mm(m, K), M).T if counted else la.mm(M.T, K))
    Vxx_new = 0.5 * (Vxx_new + Vxx_new.T)
    ok = ok & qp.ok & jnp.all(jnp.isfinite(Vxx_new)) & jnp.all(jnp.isfinite(Vx_new))
    dv = jnp.stack([jnp.sum(k * Qu), 0.5 * jnp.sum(k * la.mm(Quu, k))])
    return (Vx_new, Vxx_new, ok), (k, K, qp.free, dv, Vx_new, Vxx_new)


def backward_pass(derivatives: Derivatives, xs, us, u_lb, u_ub, k_warm, mu, params,
                  options: BoxDDPOptions, *, second_order: bool,
                  value: bool = True) -> BackwardPass:
    """Riccati recursion with the box-QP control step; see the module docstring. The
    derivatives of each knot are evaluated in the scan step. ``options``: resolved
    :class:`BoxDDPOptions` (the box QP's iterations and loop, the algebra). ``value``: also
    return the value expansion at every knot (``Vx``, ``Vxx``; else they are None: an
    iteration needs only the gains, and storing ``Vxx`` would be the pass's largest array)."""
    if options.kernel != "xla":
        return KERNELS[options.kernel].backward_pass(
            derivatives, xs, us, u_lb, u_ub, k_warm, mu, params, options,
            second_order=second_order, value=value)

    def step(carry, inp):
        carry, out = backward_knot(derivatives, options, second_order, params, mu, carry, inp)
        return carry, out[:4] + (out[4:] if value else ())

    lx_T, lxx_T = derivatives.terminal(xs[-1], params)
    inputs = (xs[:-1], us, u_lb, u_ub, k_warm, jnp.arange(us.shape[0]))
    (_, _, ok), out = jax.lax.scan(step, (lx_T, lxx_T, jnp.array(True)), inputs, reverse=True)
    k, K, free, dv = out[:4]
    Vx = Vxx = None
    if value:
        Vx = jnp.concatenate([out[4], lx_T[None]])
        Vxx = jnp.concatenate([out[5], lxx_T[None]])
    return BackwardPass(k=k, K=K, free=free, Vx=Vx, Vxx=Vxx, dV=jnp.sum(dv, axis=0), ok=ok)


# --- forward pass -------------------------------------------------------------------------


def forward_knot(dynamics, la: Algebra, alpha, params, x, inp):
    """One knot of :func:`forward_pass`: state ``x`` and ``inp = (x̄, ū, k, K, u_lb, u_ub,
    t)`` -> (the next state, the control)."""
    x_bar, u_bar, k_t, K_t, lb, ub, t = inp
    u = jnp.clip(u_bar + alpha * k_t + la.mm(K_t, x - x_bar), lb, ub)
    return dynamics(x, u, t, params), u


def forward_pass(dynamics, xs, us, k, K, u_lb, u_ub, alpha, params, x0=None,
                 linalg: str = "library"):
    """Closed-loop rollout ``u = clip(ū + α k + K (x − x̄))`` from ``x0`` (None: ``xs[0]``)
    along the reference ``x̄ = xs``, ``ū = us``; returns (xs, us)."""
    def step(x, inp):
        x_next, u = forward_knot(dynamics, ALGEBRA[linalg], alpha, params, x, inp)
        return x_next, (x_next, u)

    T = us.shape[0]
    x0 = xs[0] if x0 is None else x0
    _, (xs_new, us_new) = jax.lax.scan(
        step, x0, (xs[:-1], us, k, K, u_lb, u_ub, jnp.arange(T)))
    return jnp.concatenate([x0[None], xs_new]), us_new


# --- the solver ---------------------------------------------------------------------------


def _start_from_guess(dynamics, cost, terminal_cost, derivatives: Derivatives, x0, xs_guess,
                      us, u_lb, u_ub, params, options: BoxDDPOptions, open_loop):
    """The first rollout of :func:`boxddp` from a state guess: one LQR step along
    ``(xs_guess, us)`` applied with its feedback from ``x0``; the open-loop rollout
    ``open_loop = (xs, us, cost)`` where that fails or costs more."""
    bp = backward_pass(derivatives, xs_guess, us, u_lb, u_ub, jnp.zeros_like(us),
                       jnp.asarray(0.0, us.dtype), params, options, second_order=False,
                       value=False)
    xs_g, us_g = forward_pass(dynamics, xs_guess, us, bp.k, bp.K, u_lb, u_ub, 1.0, params,
                              x0=x0, linalg=options.linalg)
    cost_g = trajectory_cost(cost, terminal_cost, xs_g, us_g, params)
    better = bp.ok & jnp.isfinite(cost_g) & ~(cost_g > open_loop[2])
    return jax.tree.map(lambda a, b: jnp.where(better, a, b), (xs_g, us_g, cost_g), open_loop)


def _first_rollout(dynamics, cost, terminal_cost, derivatives, x0, us0, u_lb, u_ub, params,
                   options, feedback, xs_guess, rollouts):
    """The first iterate of :func:`boxddp` (xs, us, cost): tracking ``feedback``, or the
    open-loop rollout of ``us0`` improved by the start from ``xs_guess``; ``rollouts``: a
    kernel's rollouts (None: the XLA scans)."""
    dtype = jnp.result_type(x0)
    if rollouts is None:
        if feedback is not None:
            xs_ref, K_ref = feedback
            xs0, us0 = forward_pass(dynamics, xs_ref, us0, jnp.zeros_like(us0), K_ref, u_lb,
                                    u_ub, 0.0, params, x0=x0, linalg=options.linalg)
            return xs0, us0, trajectory_cost(cost, terminal_cost, xs0, us0, params)
        xs0 = rollout(dynamics, x0, us0, params)
        first = (xs0, us0, trajectory_cost(cost, terminal_cost, xs0, us0, params))
        if xs_guess is None:
            return first
        return _start_from_guess(dynamics, cost, terminal_cost, derivatives, x0, xs_guess,
                                 us0, u_lb, u_ub, params, options, first)
    if feedback is not None:
        xs_ref, K_ref = feedback
    else:  # open loop: no feedback on a zero reference
        xs_ref = jnp.zeros((us0.shape[0] + 1,) + x0.shape, dtype)
        K_ref = jnp.zeros(us0.shape + x0.shape, dtype)
    xs_a, us_a, c_a = rollouts(xs_ref, us0, jnp.zeros_like(us0), K_ref, [0.0], x0)
    first = (xs_a[0], us_a[0], c_a[0])
    if feedback is not None or xs_guess is None:
        return first
    bp = backward_pass(derivatives, xs_guess, us0, u_lb, u_ub, jnp.zeros_like(us0),
                       jnp.asarray(0.0, dtype), params, options, second_order=False,
                       value=False)
    xs_a, us_a, c_a = rollouts(xs_guess, us0, bp.k, bp.K, [1.0], x0)
    better = bp.ok & jnp.isfinite(c_a[0]) & ~(c_a[0] > first[2])
    return jax.tree.map(lambda a, b: jnp.where(better, a, b), (xs_a[0], us_a[0], c_a[0]),
                        first)


class _LoopState(NamedTuple):
    xs: jax.Array
    us: jax.Array
    cost: jax.Array
    k: jax.Array  # last control steps (box-QP warm start)
    mu: jax.Array
    iteration: jax.Array
    status: jax.Array  # -1 while running
    expected: jax.Array


def boxddp(dynamics: Dynamics, cost: Cost, terminal_cost: TerminalCost, x0, us_init, params,
           u_lb, u_ub, options: BoxDDPOptions | None = None,
           feedback=None, xs_guess=None,
           derivatives: Derivatives | None = None) -> BoxDDPSolution:
    """Solve the box-constrained optimal control problem of the module docstring.

    Args:
      dynamics, cost: ``f(x, u, t, params)``; terminal_cost: ``l_T(x, params)``.
      x0 [nx]; us_init [T, nu] (clipped into the box); params: any pytree;
      u_lb, u_ub [T, nu]; options: :class:`BoxDDPOptions` (static).
      feedback: None, or ``(xs_ref [T+1, nx], K [T, nu, nx])``: the first rollout tracks
        ``xs_ref`` with ``u = clip(us_init + K (x − xs_ref))`` instead of playing
        ``us_init`` open loop (the warm start from a nearby solution, e.g. its ``xs`` and
        ``K``, for a start state ``x0`` off it; ``K = 0`` is the open-loop start).
      xs_guess: None, or a state trajectory [T+1, nx] near the expected solution that need
        not satisfy the dynamics (e.g. the planned motion). The problem is linearised along
        ``(xs_guess, us_init)``, and the first rollout applies that LQR step with its
        feedback from ``x0``: ``u = clip(us_init + k + K (x − xs_guess))``, kept where it
        costs less than the open-loop rollout of ``us_init``. Far from the optimum an
        open-loop start of a long horizon drifts off and the iterations take small steps;
        this start needs a few full steps instead. Ignored when ``feedback`` is given.
      derivatives: the problem's :class:`Derivatives` (None: :func:`auto_derivatives`).
    Returns:
      A :class:`BoxDDPSolution`. Never raises on numerical trouble: a NaN input or a failed
      solve is reported through ``converged``/``status``.
    """
    options = (options or BoxDDPOptions()).resolved()
    if options.linalg not in ALGEBRA:
        raise ValueError(f"linalg must be 'library' or 'unrolled', got {options.linalg!r}")
    derivatives = derivatives or auto_derivatives(dynamics, cost, terminal_cost)
    if options.line_search not in ("parallel", "sequential"):
        raise ValueError(f"line_search must be 'parallel' or 'sequential', got "
                         f"{options.line_search!r}")
    if options.hessian not in ("gauss_newton", "full"):
        raise ValueError(f"hessian must be 'gauss_newton' or 'full', got {options.hessian!r}")
    if options.kernel not in ("xla", *KERNELS):
        raise ValueError(f"kernel must be one of {['xla', *KERNELS]}, got {options.kernel!r}")
    if options.kernel != "xla" and (options.line_search != "parallel"
                                    or not options.box_qp_unroll):
        raise ValueError(f"kernel={options.kernel!r} needs line_search='parallel' and "
                         "box_qp_unroll=True")
    dtype = jnp.result_type(x0)
    tol = options.tolerance if options.tolerance is not None else default_tolerance(dtype)
    bad_bounds = jnp.any(u_lb > u_ub)
    us0 = jnp.clip(us_init, u_lb, u_ub)
    rollouts = None
    if options.kernel != "xla":
        def rollouts(xs_ref, us_ref, k, K, alphas, x_start):
            return KERNELS[options.kernel].rollouts(
                dynamics, cost, terminal_cost, xs_ref, us_ref, k, K, u_lb, u_ub,
                jnp.asarray(alphas, dtype), params, x_start, options)
    xs0, us0, cost0 = _first_rollout(dynamics, cost, terminal_cost, derivatives, x0, us0,
                                     u_lb, u_ub, params, options, feedback, xs_guess,
                                     rollouts)
    finite0 = jnp.all(jnp.isfinite(xs0)) & jnp.isfinite(cost0)
    status0 = jnp.where(bad_bounds, Status.INVALID_BOUNDS,
                        jnp.where(finite0, -1, Status.NONFINITE))
    alphas = 0.5 ** jnp.arange(options.line_search_steps, dtype=dtype)

    def iterate(s: _LoopState) -> _LoopState:
        bp = backward_pass(derivatives, s.xs, s.us, u_lb, u_ub, s.k, s.mu, params, options,
                           second_order=False, value=False)
        expected = -(bp.dV[0] + bp.dV[1])  # predicted reduction of a full step
        converged = bp.ok & (jnp.abs(bp.dV[0] + bp.dV[1]) < tol)

        run_ls = bp.ok & ~converged

        def try_step(a):
            xs_n, us_n = forward_pass(dynamics, s.xs, s.us, bp.k, bp.K, u_lb, u_ub, a, params,
                                      linalg=options.linalg)
            cost_n = trajectory_cost(cost, terminal_cost, xs_n, us_n, params)
            exp_a = -(a * bp.dV[0] + a * a * bp.dV[1])
            ok = jnp.isfinite(cost_n) & (s.cost - cost_n >= options.accept_ratio * exp_a) \
                & (cost_n <= s.cost)
            return ok, xs_n, us_n, cost_n

        if rollouts is not None:
            xs_all, us_all, costs = rollouts(s.xs, s.us, bp.k, bp.K, alphas[:8], s.xs[0])
            exp_a = -(alphas[:8] * bp.dV[0] + alphas[:8] ** 2 * bp.dV[1])
            oks = jnp.isfinite(costs) & (s.cost - costs >= options.accept_ratio * exp_a) \
                & (costs <= s.cost)
            best = jnp.argmax(oks)
            accepted, xs_n, us_n, cost_n = oks[best], xs_all[best], us_all[best], costs[best]
        elif options.line_search == "parallel":
            oks, xs_all, us_all, costs = jax.vmap(try_step)(alphas[:8])  # α ≥ 1/128
            best = jnp.argmax(oks)  # the largest acceptable step
            accepted, xs_n, us_n, cost_n = oks[best], xs_all[best], us_all[best], costs[best]
        else:
            def ls_cond(c):
                i, accepted, _, _, _ = c
                return (i < options.line_search_steps) & ~accepted

            def ls_body(c):
                i = c[0]
                return (i + 1, *try_step(alphas[i]))

            ls0 = (jnp.where(run_ls, 0, options.line_search_steps), jnp.array(False), s.xs,
                   s.us, s.cost)
            _, accepted, xs_n, us_n, cost_n = jax.lax.while_loop(ls_cond, ls_body, ls0)
        accepted = accepted & run_ls
        mu_down = s.mu / options.mu_factor
        mu = jnp.where(accepted, jnp.where(mu_down < options.mu_min, 0.0, mu_down),
                       jnp.maximum(s.mu * options.mu_factor, options.mu_min))
        mu = jnp.where(converged, s.mu, mu)
        status = jnp.where(converged, Status.CONVERGED,
                           jnp.where(mu > options.mu_max, Status.REGULARIZATION_LIMIT, -1))
        it = s.iteration + jnp.where(converged, 0, 1)
        status = jnp.where((status < 0) & (it >= options.max_iterations),
                           Status.MAX_ITERATIONS, status)
        return _LoopState(
            xs=jnp.where(accepted, xs_n, s.xs), us=jnp.where(accepted, us_n, s.us),
            cost=jnp.where(accepted, cost_n, s.cost),
            k=jnp.where(bp.ok, bp.k, jnp.zeros_like(bp.k)), mu=mu, iteration=it,
            status=status, expected=jnp.where(bp.ok, expected, s.expected))

    init = _LoopState(xs=xs0, us=us0, cost=cost0, k=jnp.zeros_like(us0),
                      mu=jnp.asarray(options.mu_init, dtype), iteration=jnp.array(0),
                      status=jnp.asarray(status0), expected=jnp.asarray(jnp.inf, dtype))
    s = jax.lax.while_loop(lambda s: s.status < 0, iterate, init)

    # The value expansion at the solution: one more backward pass, μ = 0.
    bp = backward_pass(derivatives, s.xs, s.us, u_lb, u_ub, jnp.zeros_like(s.us),
                       jnp.asarray(0.0, dtype), params, options,
                       second_order=options.hessian == "full")
    finite = (bp.ok & jnp.all(jnp.isfinite(s.xs)) & jnp.all(jnp.isfinite(s.us))
              & jnp.isfinite(s.cost))
    status = jnp.where((s.status == Status.CONVERGED) & ~finite, Status.NONFINITE, s.status)
    return BoxDDPSolution(
        xs=s.xs, us=s.us, cost=s.cost, Vx=bp.Vx, Vxx=bp.Vxx, K=bp.K, free=bp.free,
        iterations=s.iteration, converged=status == Status.CONVERGED, status=status,
        expected_improvement=s.expected)
