"""Projection of a square matrix onto the positive-definite cone (paper §"Learning the value
function gradient and Hessian", DESIGN §6).

``project_psd(H, floor) = U diag(max(λ, floor)) Uᵀ`` where ``U diag(λ) Uᵀ = ½(H + Hᵀ)``
(returned as ``½(H + Hᵀ)`` exactly when no eigenvalue is below the floor).

Autodiff through ``eigh`` divides by ``λ_i − λ_j`` and is NaN at repeated eigenvalues. The
custom JVP below uses the Daleckii–Krein formula instead,

    d f(A) = U (K ∘ (Uᵀ dA U)) Uᵀ,   K_ij = (f(λ_i) − f(λ_j)) / (λ_i − λ_j),

with ``K_ij = ½(f'(λ_i) + f'(λ_j))`` where ``λ_i ≈ λ_j``. ``f = max(·, floor)`` is monotone and
1-Lipschitz, so every ``K_ij`` lies in [0, 1] and the derivative is finite for any symmetric
input, repeated eigenvalues included.
"""

import jax
import jax.numpy as jnp
from jax import lax

from vnqp.qp.linalg import vdot, vsum


def _sym(a: jax.Array) -> jax.Array:
    return 0.5 * (a + jnp.swapaxes(a, -1, -2))


def project_psd(H: jax.Array, floor) -> jax.Array:
    """Symmetrise ``H`` [n, n] and clamp its eigenvalues from below at ``floor`` (scalar > 0).

    Returns the projected matrix [n, n]. Differentiable in ``H`` and ``floor`` with a
    derivative that stays finite at repeated eigenvalues.
    """
    return project_psd_min(H, floor)[0]


@jax.custom_jvp
def project_psd_min(H: jax.Array, floor) -> tuple[jax.Array, jax.Array]:
    """(``project_psd(H, floor)``, smallest eigenvalue of ½(H + Hᵀ)) from one ``eigh``.

    The eigenvalue carries no derivative (its tangent is zero).
    """
    A = _sym(H)
    lam, u = jnp.linalg.eigh(A)
    # Already PD: return ½(H + Hᵀ) itself (a reconstruction would add round-off).
    return jnp.where(lam[0] >= floor, A, (u * jnp.maximum(lam, floor)) @ u.T), lam[0]


@project_psd_min.defjvp
def _project_psd_jvp(primals, tangents):
    H, floor = primals
    dH, dfloor = tangents
    floor = jnp.asarray(floor, H.dtype)
    dfloor = jnp.asarray(dfloor, H.dtype)
    A = _sym(H)
    lam, u = jnp.linalg.eigh(A)
    f = jnp.maximum(lam, floor)
    fp = (lam > floor).astype(H.dtype)
    diff = lam[:, None] - lam[None, :]
    scale = jnp.maximum(jnp.max(jnp.abs(lam)), jnp.abs(floor)) + jnp.finfo(H.dtype).tiny
    close = jnp.abs(diff) <= 16 * jnp.finfo(H.dtype).eps * scale
    k = jnp.where(
        close,
        0.5 * (fp[:, None] + fp[None, :]),
        (f[:, None] - f[None, :]) / jnp.where(close, 1.0, diff),
    )
    da = u.T @ _sym(dH) @ u
    dout = u @ (k * da + jnp.diag((1.0 - fp) * dfloor)) @ u.T
    out = jnp.where(lam[0] >= floor, A, (u * f) @ u.T)
    return (out, lam[0]), (dout, jnp.zeros_like(lam[0]))


def project_psd_jacobi(A: jax.Array, floor, skip=False, max_sweeps: int = 12) -> jax.Array:
    """``project_psd`` of a symmetric A [n, n] by cyclic Jacobi rotations (Golub & Van Loan,
    §8.5) from elementwise ops, matrix–vector products and loops: no LAPACK custom call, so it
    can sit inside a fused XLA:CPU kernel (:func:`vnqp.qp.linalg.as_one_loop`). ``skip``
    (bool): return A unchanged without a sweep (the caller's PD test passed). Sweeps until the
    off-diagonal part is below round-off relative to ‖A‖ or ``max_sweeps``. Not for
    differentiation (the callers' JVP uses :func:`project_psd_min`)."""
    n = A.shape[-1]
    dtype = A.dtype
    skip = jnp.asarray(skip, bool)
    eps = jnp.finfo(dtype).eps
    idx = jnp.arange(n)
    pairs = jnp.array([(p, q) for p in range(n - 1) for q in range(p + 1, n)], jnp.int32)
    off_mask = idx[:, None] != idx[None, :]
    scale = jnp.sqrt(vsum(A * A)) + jnp.finfo(dtype).tiny

    def off(a):
        return jnp.sqrt(vsum(jnp.where(off_mask, a * a, 0.0)))

    def rotate(i, c):
        """Zero a[p, q] for the i-th pair by a rotation on rows/columns p, q."""
        a, v = c
        p, q = pairs[i, 0], pairs[i, 1]
        ip, iq = idx == p, idx == q
        ep, eq = ip.astype(dtype), iq.astype(dtype)
        ap, aq = a @ ep, a @ eq  # columns p, q (a symmetric)
        app, aqq, apq = vdot(ep, ap), vdot(eq, aq), vdot(ep, aq)
        nz = apq != 0
        tau = (aqq - app) / (2.0 * jnp.where(nz, apq, 1.0))
        t = jnp.where(tau >= 0, 1.0, -1.0) / (jnp.abs(tau) + jnp.sqrt(1.0 + tau * tau))
        t = jnp.where(nz, t, 0.0)
        cs = 1.0 / jnp.sqrt(1.0 + t * t)
        sn = t * cs

        def right(m, mp, mq):  # m J: columns p, q
            return jnp.where(ip[None, :], (cs * mp - sn * mq)[:, None],
                             jnp.where(iq[None, :], (sn * mp + cs * mq)[:, None], m))

        a = right(a, ap, aq)
        rp, rq = ep @ a, eq @ a  # rows p, q of a J
        a = jnp.where(ip[:, None], (cs * rp - sn * rq)[None, :],
                      jnp.where(iq[:, None], (sn * rp + cs * rq)[None, :], a))
        return a, right(v, v @ ep, v @ eq)

    def sweep(c):
        a, v, k = c
        a, v = lax.fori_loop(0, pairs.shape[0], rotate, (a, v))
        return 0.5 * (a + a.T), v, k + 1

    def more(c):
        a, _, k = c
        return (~skip) & (k < max_sweeps) & (off(a) > 4 * eps * scale)

    a, v, _ = lax.while_loop(more, sweep, (A, jnp.eye(n, dtype=dtype), jnp.zeros((), jnp.int32)))
    lam = jnp.maximum(jnp.diagonal(a), floor)
    out = sum(lam[k] * v[:, k, None] * v[None, :, k] for k in range(n))  # no matmul call
    return jnp.where(skip, A, 0.5 * (out + out.T))
