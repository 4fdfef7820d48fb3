"""Small dense linear algebra for the force QP, in the one style every solver uses.

On XLA:CPU each LAPACK routine is a custom call (a separate thunk for a 12×12 matrix), an
XLA ``reduce`` keeps its reducer's scalars as buffers that are wrapped anew on every call,
and a custom call inside a ``while_loop`` stops the small-while-loop pass from compiling the
loop into one kernel. The routines here use only slices, elementwise ops, matrix–vector
products and loops, so a solver built from them compiles into one kernel
(:func:`as_one_loop`); on a GPU they are ordinary fused loops.

Block-row products: the force QP's constraint matrix is block diagonal, one block ``Gf``
[R, 3] per foot (:mod:`vnqp.qp.problem`); :func:`rows_apply` and friends multiply by it
without forming the [4R, 12] matrix.

All functions work on one matrix (``vmap`` for batches) and keep LAPACK's failure mode: a
non-positive pivot gives NaN (callers test ``isfinite``).
"""

from functools import partial

import jax
import jax.numpy as jnp
from jax import lax


def cholesky(A: jax.Array) -> jax.Array:
    """Lower Cholesky factor L of a symmetric positive-definite A [n, n] (right-looking).

    Only the lower triangle of A is read. NaN where A is not numerically PD.
    """
    n = A.shape[-1]
    idx = jnp.arange(n)

    def step(k, carry):
        S, L = carry
        col = lax.dynamic_slice_in_dim(S, k, 1, axis=1)[:, 0]  # S[:, k]
        piv = jnp.sqrt(lax.dynamic_index_in_dim(col, k, keepdims=False))
        l = jnp.where(idx >= k, col / piv, 0.0)
        L = lax.dynamic_update_slice_in_dim(L, l[:, None], k, axis=1)
        return S - l[:, None] * l[None, :], L

    _, L = lax.fori_loop(0, n, step, (A, jnp.zeros_like(A)))
    return L


def _substitute(L: jax.Array, B: jax.Array, transpose: bool) -> jax.Array:
    """Y with L Y = B (forward substitution) or Lᵀ Y = B (backward); B [n] or [n, m]."""
    vec = B.ndim == 1
    B = B[:, None] if vec else B
    n = L.shape[-1]

    def step(k, Y):
        i = n - 1 - k if transpose else k
        if transpose:  # L[:, i] = row i of Lᵀ
            row = lax.dynamic_slice_in_dim(L, i, 1, axis=1)[:, 0]
        else:
            row = lax.dynamic_index_in_dim(L, i, keepdims=False)  # L[i, :]
        b = lax.dynamic_index_in_dim(B, i, keepdims=False)
        d = lax.dynamic_index_in_dim(row, i, keepdims=False)
        y = (b - jnp.sum(row[:, None] * Y, axis=0)) / d  # rows of Y not yet solved are 0
        return lax.dynamic_update_index_in_dim(Y, y, i, axis=0)

    Y = lax.fori_loop(0, n, step, jnp.zeros_like(B))
    return Y[:, 0] if vec else Y


def solve_lower(L: jax.Array, B: jax.Array) -> jax.Array:
    """Y with L Y = B; L [n, n] lower triangular, B [n] or [n, m]."""
    return _substitute(L, B, transpose=False)


def cho_solve(L: jax.Array, B: jax.Array) -> jax.Array:
    """X with (L Lᵀ) X = B; B [n] or [n, m]."""
    return _substitute(L, solve_lower(L, B), transpose=True)


def matmul(A: jax.Array, B: jax.Array, unroll: bool = False) -> jax.Array:
    """A [n, k] @ B [k, m] as a multiply-reduce: XLA:CPU's small-loop kernels take
    matrix-vector ``dot``s but not matrix-matrix ones (those become library calls).
    ``unroll``: as a sum of k outer products instead (elementwise ops only, which XLA fuses
    with their neighbours; faster for small k, different round-off)."""
    if unroll:
        return sum(A[:, k, None] * B[None, k, :] for k in range(A.shape[1]))
    return jnp.sum(A[:, :, None] * B[None, :, :], axis=1)


def _halving(x: jax.Array, axis: int | None = None, *, op) -> jax.Array:
    """``op``-reduction of x along ``axis`` (None: all entries) by halving: op(first half,
    second half) until one entry is left (an odd entry carried along), slices and
    elementwise ops only. Pairwise summation: round-off no worse than a sequential sum's."""
    if axis is None:
        x, axis = jnp.ravel(x), 0
    axis = axis % x.ndim
    while x.shape[axis] > 1:
        n = x.shape[axis]
        h = n // 2
        y = op(lax.slice_in_dim(x, 0, h, axis=axis), lax.slice_in_dim(x, h, 2 * h, axis=axis))
        if n % 2:
            y = jnp.concatenate([y, lax.slice_in_dim(x, 2 * h, n, axis=axis)], axis=axis)
        x = y
    return jnp.squeeze(x, axis)


# ``jnp.sum``, ``jnp.any``, ``jnp.all``, ``jnp.max`` of ``(x, axis=None)`` by halving: short
# reductions without an XLA ``reduce`` (module docstring).
vsum = partial(_halving, op=jnp.add)
vany = partial(_halving, op=jnp.logical_or)
vall = partial(_halving, op=jnp.logical_and)
vmax = partial(_halving, op=jnp.maximum)


def vdot(a: jax.Array, b: jax.Array) -> jax.Array:
    """aᵀb of two vectors [n] by halving (XLA:CPU turns a vector ``dot`` into a ``reduce``)."""
    return _halving(a * b, 0, op=jnp.add)


def inv3(A: jax.Array) -> jax.Array:
    """Inverse of a 3×3 matrix by cofactors (no LAPACK call)."""
    c00 = A[1, 1] * A[2, 2] - A[1, 2] * A[2, 1]
    c01 = A[1, 2] * A[2, 0] - A[1, 0] * A[2, 2]
    c02 = A[1, 0] * A[2, 1] - A[1, 1] * A[2, 0]
    c10 = A[0, 2] * A[2, 1] - A[0, 1] * A[2, 2]
    c11 = A[0, 0] * A[2, 2] - A[0, 2] * A[2, 0]
    c12 = A[0, 1] * A[2, 0] - A[0, 0] * A[2, 1]
    c20 = A[0, 1] * A[1, 2] - A[0, 2] * A[1, 1]
    c21 = A[0, 2] * A[1, 0] - A[0, 0] * A[1, 2]
    c22 = A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
    det = A[0, 0] * c00 + A[0, 1] * c01 + A[0, 2] * c02
    adj = jnp.stack([jnp.stack([c00, c10, c20]), jnp.stack([c01, c11, c21]),
                     jnp.stack([c02, c12, c22])])
    return adj / det


def as_one_loop(fn, *args):
    """``fn(*args)`` evaluated as the body of a one-trip ``while_loop``.

    XLA:CPU compiles a small while loop without custom calls into a single kernel (its
    small-while-loop pass), where the same ops at the top level run as one thunk each. The
    loop stops on a flag that the body sets; its initial value is a test that is always
    false but that XLA cannot fold (``x ≠ x and x = 0``), so the loop is neither removed nor
    peeled. The arguments pass an ``optimization_barrier`` first: parameters bound at trace
    time (μ, the inertia, ...) would otherwise be folded into the kernel as constants, whose
    buffers XLA:CPU wraps anew on each call. Not reverse-differentiable (use it inside a
    custom derivative rule); results equal ``fn(*args)``.
    """
    fn = jax.jit(fn)  # one trace: eval_shape's and the loop body's (XLA inlines the call)
    out = jax.eval_shape(fn, *args)
    zeros = jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), out)
    leaf = next(x for x in jax.tree.leaves(args) if jnp.issubdtype(x.dtype, jnp.floating))
    first = jnp.ravel(leaf)[0]
    never = (first != first) & (first == 0)

    def body(carry):
        _, a, _ = carry
        return jnp.ones((), bool), a, fn(*a)

    args = lax.optimization_barrier(args)
    return lax.while_loop(lambda c: ~c[0], body, (never, args, zeros))[2]


def argmax(v: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(first index of the maximum, maximum) of v [n] as an unrolled chain of selects
    (``jnp.argmax`` is a variadic reduction, slow on XLA:CPU inside a loop body)."""
    best, idx = v[0], jnp.zeros((), jnp.int32)
    for j in range(1, v.shape[0]):
        better = v[j] > best
        best = jnp.where(better, v[j], best)
        idx = jnp.where(better, j, idx)
    return idx, best


def sweep_inverse(A: jax.Array) -> jax.Array:
    """A⁻¹ of a symmetric positive-definite A [n, n] by the symmetric sweep operator (Gauss–
    Jordan with diagonal pivots) in a ``fori_loop`` of rank-one updates. NaN/inf where a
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


def positive_definite(A: jax.Array, floor) -> jax.Array:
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


# ------------------------------------------------------------- block-diagonal row products
def rows_apply(Gf: jax.Array, x: jax.Array) -> jax.Array:
    """G x [F·R] for G = blockdiag(Gf, …) (Gf [R, 3]) and x [3F] (unrolled over 3)."""
    x3 = x.reshape(-1, 3)
    return sum(x3[:, c, None] * Gf[None, :, c] for c in range(3)).ravel()


def rows_apply_t(Gf: jax.Array, lam: jax.Array) -> jax.Array:
    """Gᵀ λ [3F] for λ [F·R] (unrolled over R)."""
    n_rows = Gf.shape[0]
    lr = lam.reshape(-1, n_rows)
    return sum(lr[:, j, None] * Gf[None, j, :] for j in range(n_rows)).ravel()


def rows_pi_gt(Gf: jax.Array, Pi: jax.Array) -> jax.Array:
    """Π Gᵀ [3F, F·R] for Π [3F, 3F]."""
    n, n_rows = Pi.shape[0], Gf.shape[0]
    return sum(Pi.reshape(n, n // 3, 1, 3)[..., c] * Gf[None, None, :, c]
               for c in range(3)).reshape(n, n // 3 * n_rows)


def rows_g_pi_gt(Gf: jax.Array, Pi: jax.Array) -> jax.Array:
    """G Π Gᵀ [F·R, F·R] (symmetrised)."""
    Y = rows_pi_gt(Gf, Pi)
    feet, m = Pi.shape[0] // 3, Y.shape[1]
    Q = sum(Gf[None, :, c, None] * Y.reshape(feet, 1, 3, m)[:, :, c]
            for c in range(3)).reshape(m, m)
    return 0.5 * (Q + Q.T)


def rows_gram(Gf: jax.Array, w: jax.Array) -> jax.Array:
    """Gᵀ diag(w) G [3F, 3F] for w [F·R] (block diagonal, elementwise)."""
    n_rows = Gf.shape[0]
    w = w.reshape(-1, n_rows)
    blocks = sum(w[:, j, None, None] * Gf[None, j, :, None] * Gf[None, j, None, :]
                 for j in range(n_rows))  # [F, 3, 3]
    eye = jnp.eye(w.shape[0], dtype=blocks.dtype)
    return (blocks[:, :, None, :] * eye[:, None, :, None]).reshape(3 * w.shape[0], -1)
