"""Small dense linear algebra for the force QP, written as ``fori_loop``s of slices.

Why not ``jnp.linalg``: on CPU each LAPACK routine is an XLA custom call, a separate thunk of
a few µs for a 12×12 matrix, and a custom call inside a ``while_loop`` stops XLA:CPU from
compiling that loop into one kernel (its small-while-loop pass, see ``vnqp/__init__.py``).
These loops contain only slices, elementwise ops and short reductions, so a solver built from
them compiles to a handful of kernels. On GPU they are ordinary fused loops.

All functions work on one matrix (``vmap`` for batches) and keep LAPACK's failure mode: a
non-positive pivot gives NaN (callers test ``isfinite``).
"""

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


def solve_lower(L: jax.Array, B: jax.Array) -> jax.Array:
    """Y with L Y = B; L [n, n] lower triangular, B [n] or [n, m]."""
    vec = B.ndim == 1
    B = B[:, None] if vec else B
    n = L.shape[-1]

    def step(i, Y):
        row = lax.dynamic_index_in_dim(L, i, keepdims=False)  # L[i, :]
        b = lax.dynamic_index_in_dim(B, i, keepdims=False)
        d = lax.dynamic_index_in_dim(row, i, keepdims=False)
        y = (b - jnp.sum(row[:, None] * Y, axis=0)) / d  # rows ≥ i of Y are still 0
        return lax.dynamic_update_index_in_dim(Y, y, i, axis=0)

    Y = lax.fori_loop(0, n, step, jnp.zeros_like(B))
    return Y[:, 0] if vec else Y


def solve_lower_t(L: jax.Array, B: jax.Array) -> jax.Array:
    """X with Lᵀ X = B; L [n, n] lower triangular, B [n] or [n, m]."""
    vec = B.ndim == 1
    B = B[:, None] if vec else B
    n = L.shape[-1]

    def step(k, X):
        i = n - 1 - k
        col = lax.dynamic_slice_in_dim(L, i, 1, axis=1)[:, 0]  # L[:, i] = row i of Lᵀ
        b = lax.dynamic_index_in_dim(B, i, keepdims=False)
        d = lax.dynamic_index_in_dim(col, i, keepdims=False)
        x = (b - jnp.sum(col[:, None] * X, axis=0)) / d  # rows ≤ i of X are still 0
        return lax.dynamic_update_index_in_dim(X, x, i, axis=0)

    X = lax.fori_loop(0, n, step, jnp.zeros_like(B))
    return X[:, 0] if vec else X


def cho_solve(L: jax.Array, B: jax.Array) -> jax.Array:
    """X with (L Lᵀ) X = B; B [n] or [n, m]."""
    return solve_lower_t(L, solve_lower(L, B))


def matvec(A: jax.Array, x: jax.Array) -> jax.Array:
    """A x as a fused multiply-reduce (a top-level ``dot`` is its own CPU thunk)."""
    return jnp.sum(A * x[None, :], axis=1)


def matmul(A: jax.Array, B: jax.Array, unroll: bool = False) -> jax.Array:
    """A [n, k] @ B [k, m] as a multiply-reduce: XLA:CPU's small-loop kernels take
    matrix-vector ``dot``s but not matrix-matrix ones (those become library calls).
    ``unroll``: as a sum of k outer products instead (elementwise ops only, which XLA fuses
    with their neighbours; faster for small k, different round-off)."""
    if unroll:
        return sum(A[:, k, None] * B[None, k, :] for k in range(A.shape[1]))
    return jnp.sum(A[:, :, None] * B[None, :, :], axis=1)


def _halving(x: jax.Array, op, axis: int | None) -> jax.Array:
    """``op``-reduction of x along ``axis`` (None: all entries) by halving: op(first half,
    second half) until one entry is left (an odd entry carried along), slices and
    elementwise ops only."""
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


# Short reductions without an XLA ``reduce``: in an XLA:CPU executable each ``reduce`` keeps
# its reducer's scalars as buffer allocations, which PjRt wraps anew (a heap allocation and
# its free) on every call, far more than the arithmetic on 4–24 entries costs. The halving
# forms fuse into their neighbours and allocate nothing (measurements: docs/results.md,
# "Heap allocations per call"). Pairwise summation: round-off no worse than a sequential
# sum's.


def vsum(x: jax.Array, axis: int | None = None) -> jax.Array:
    """``jnp.sum(x, axis)`` by halving."""
    return _halving(x, jnp.add, axis)


def vany(x: jax.Array, axis: int | None = None) -> jax.Array:
    """``jnp.any(x, axis)`` of a bool array by halving."""
    return _halving(x, jnp.logical_or, axis)


def vall(x: jax.Array, axis: int | None = None) -> jax.Array:
    """``jnp.all(x, axis)`` of a bool array by halving."""
    return _halving(x, jnp.logical_and, axis)


def vdot(a: jax.Array, b: jax.Array) -> jax.Array:
    """aᵀb of two vectors [n] by halving (XLA:CPU turns a vector ``dot`` into a ``reduce``)."""
    return _halving(a * b, jnp.add, 0)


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
    small-while-loop pass, see ``vnqp/__init__.py``), where the same ops at the top level run
    as one thunk each. The loop stops on a flag that the body sets; its initial value is a
    test that is always false but that XLA cannot fold (``x ≠ x and x = 0``), so the loop
    is neither removed nor peeled. The arguments pass an ``optimization_barrier`` first:
    parameters bound at trace time (μ, the inertia, ...) would otherwise be folded into the
    kernel as constants, and XLA:CPU wraps every constant buffer of an executable anew on
    each call (23 fewer constant buffers in the force QP). Not reverse-differentiable (use
    it inside a ``custom_vjp``); results equal ``fn(*args)``.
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
