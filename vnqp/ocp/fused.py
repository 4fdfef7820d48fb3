"""BoxDDP's passes as fused kernels: ``BoxDDPOptions(kernel="fused")``.

Under ``jax.vmap`` (the batched solver) each pass over the horizon is one Pallas kernel:
a program owns ``options.lanes`` problems, one per GPU thread, and runs the whole time loop
with the value expansion (or the state) in registers; the arrays are stored batch-minor
(``[element, problem]``), so a thread's loads and stores of one knot are coalesced across
its warp. The knot code is the solver's own, :func:`vnqp.ocp.ddp.backward_knot` and
:func:`vnqp.ocp.ddp.forward_knot` with the problem's derivatives, dynamics and cost,
interpreted element by element by :mod:`vnqp.ocp.lanes` (structural zeros fold away). The
XLA path, ``kernel="xla"``, is a ``lax.scan`` of several kernels per knot step instead.

Outside ``vmap`` (one problem) the functions fall back to the XLA passes. On a backend
without Pallas' GPU compiler (a CPU) the kernels run in Pallas' interpreter: slow, for
tests of the same code.
"""

import sys

import jax
import jax.numpy as jnp
import numpy as np
from jax import custom_batching
from jax.experimental import pallas as pl

from vnqp.ocp import ddp, lanes


def _interpret() -> bool:
    return jax.default_backend() != "gpu"


def _call(name, kernel, inputs, outputs, grid, in_blocks, out_blocks, n_lanes):
    kwargs = {"interpret": True} if _interpret() else {}
    if not _interpret():
        from jax.experimental.pallas import triton as plt

        kwargs["compiler_params"] = plt.CompilerParams(num_warps=max(1, n_lanes // 32),
                                                       num_stages=1)
    return pl.pallas_call(kernel, out_shape=outputs, grid=grid, in_specs=in_blocks,
                          out_specs=out_blocks, name=name, **kwargs)(*inputs)


def _rows(a, n_pad):
    """[B, *s] -> [prod(s), B + n_pad] (bool as int32; padded with the last problem)."""
    f = a.reshape(a.shape[0], -1)
    if f.dtype == jnp.bool_:
        f = f.astype(jnp.int32)
    if n_pad:
        f = jnp.concatenate([f, jnp.broadcast_to(f[-1:], (n_pad, f.shape[1]))])
    return f.T


def _unrows(r, B, shape, dtype):
    return r[..., :B].swapaxes(-1, -2).reshape(r.shape[:-2] + (B,) + tuple(shape)).astype(dtype)


def _lane(e, dtype, n):
    return jnp.broadcast_to(jnp.asarray(e, dtype), (n,))


def _store(ref, base, arr, n):
    for j, e in enumerate(arr.ravel()):
        ref[base + j, :] = _lane(e, ref.dtype, n)


def _reader(ref):
    return lambda i: ref[i, :]


def _aval(a):
    return jax.ShapeDtypeStruct(np.shape(a), jnp.result_type(a))


def _batched(fn, reference):
    """``fn(*leaves)`` as a custom_vmap: ``reference`` unbatched, ``fn`` on the batch."""

    @custom_batching.custom_vmap
    def f(*leaves):
        return reference(*leaves)

    @f.def_vmap
    def rule(axis_size, in_batched, *leaves):
        leaves = [a if b else jnp.broadcast_to(a, (axis_size,) + jnp.shape(a))
                  for a, b in zip(leaves, in_batched, strict=True)]
        out = fn(axis_size, *leaves)
        return out, jax.tree.map(lambda _: True, out)

    return f


# --- backward pass ------------------------------------------------------------------------


def backward_pass(derivatives: ddp.Derivatives, xs, us, u_lb, u_ub, k_warm, mu, params,
                  options: ddp.BoxDDPOptions, *, second_order: bool,
                  value: bool = True) -> ddp.BackwardPass:
    """:func:`vnqp.ocp.ddp.backward_pass` as one kernel under ``vmap``."""
    args = (xs, us, u_lb, u_ub, k_warm, jnp.asarray(mu, us.dtype), params)
    leaves, treedef = jax.tree.flatten(args)
    xla = options._replace(kernel="xla")

    def reference(*leaves):
        xs, us, lb, ub, kw, mu, params = jax.tree.unflatten(treedef, leaves)
        bp = ddp.backward_pass(derivatives, xs, us, lb, ub, kw, mu, params, xla,
                               second_order=second_order, value=value)
        return _pack(bp, value)

    def batched(B, *leaves):
        return _backward_batch(derivatives, options, second_order, value, treedef, B, leaves)

    out = _batched(batched, reference)(*leaves)
    k, K, free, dV, ok = out[:5]
    Vx, Vxx = out[5:] if value else (None, None)
    return ddp.BackwardPass(k=k, K=K, free=free, Vx=Vx, Vxx=Vxx, dV=dV, ok=ok)


def _pack(bp: ddp.BackwardPass, value: bool):
    return (bp.k, bp.K, bp.free, bp.dV, bp.ok) + ((bp.Vx, bp.Vxx) if value else ())


def _backward_batch(derivatives, options, second_order, value, treedef, B, leaves):
    n = options.lanes
    xs, us = leaves[0], leaves[1]
    T, nx, nu, dtype = us.shape[1], xs.shape[2], us.shape[2], us.dtype
    n_pad = -B % n
    Bp = B + n_pad
    rows = [_rows(a, n_pad) for a in leaves]
    avals = [_aval(a[0]) for a in leaves]
    knot_opts = options._replace(linalg="unrolled", box_qp_unroll=True)

    def terminal(*lv):
        xs, *_, params = jax.tree.unflatten(treedef, lv)
        return derivatives.terminal(xs[-1], params)

    def knot(Vx, Vxx, ok, dv, t, *lv):
        xs, us, lb, ub, kw, mu, params = jax.tree.unflatten(treedef, lv)
        (Vx, Vxx, ok), (k, K, free, dv_t, _, _) = ddp.backward_knot(
            derivatives, knot_opts, second_order, params, mu, (Vx, Vxx, ok),
            (xs[t], us[t], lb[t], ub[t], kw[t], t))
        return Vx, Vxx, ok, dv + dv_t, k, K, free

    carry_avals = [jax.ShapeDtypeStruct((nx,), dtype), jax.ShapeDtypeStruct((nx, nx), dtype),
                   jax.ShapeDtypeStruct((), jnp.bool_), jax.ShapeDtypeStruct((2,), dtype),
                   jax.ShapeDtypeStruct((), jnp.int32)]
    out_rows = [(T * nu, dtype), (T * nu * nx, dtype), (T * nu, jnp.int32), (2, dtype),
                (1, jnp.int32)]
    if value:
        out_rows += [((T + 1) * nx, dtype), ((T + 1) * nx * nx, dtype)]

    def kernel(*refs):
        ins, outs = refs[:len(rows)], refs[len(rows):]
        args = [lanes.loads(_reader(r), av.shape, av.dtype == jnp.bool_)
                for r, av in zip(ins, avals, strict=True)]
        lx_T, lxx_T = lanes.evaluate(terminal, avals, args, n)
        if value:
            _store(outs[5], T * nx, lx_T, n)
            _store(outs[6], T * nx * nx, lxx_T, n)

        def body(i, carry):
            t = T - 1 - i
            Vx = lanes.objects(carry[:nx], (nx,))
            Vxx = lanes.objects(carry[nx:nx + nx * nx], (nx, nx))
            ok = lanes.objects([carry[nx + nx * nx] != 0], ())
            dv = lanes.objects(carry[-2:], (2,))
            Vx, Vxx, ok, dv, k, K, free = lanes.evaluate(
                knot, carry_avals + avals, [Vx, Vxx, ok, dv, lanes.objects([t], ()), *args], n)
            _store(outs[0], t * nu, k, n)
            _store(outs[1], t * nu * nx, K, n)
            _store(outs[2], t * nu, free, n)
            if value:
                _store(outs[5], t * nx, Vx, n)
                _store(outs[6], t * nx * nx, Vxx, n)
            return tuple([_lane(e, dtype, n) for e in Vx.ravel()]
                         + [_lane(e, dtype, n) for e in Vxx.ravel()]
                         + [_lane(ok[()], jnp.int32, n)]
                         + [_lane(e, dtype, n) for e in dv.ravel()])

        init = tuple([_lane(e, dtype, n) for e in lx_T.ravel()]
                     + [_lane(e, dtype, n) for e in lxx_T.ravel()]
                     + [_lane(1, jnp.int32, n), _lane(0, dtype, n), _lane(0, dtype, n)])
        carry = jax.lax.fori_loop(0, T, body, init)
        outs[3][0, :] = carry[-2]
        outs[3][1, :] = carry[-1]
        outs[4][0, :] = carry[nx + nx * nx]

    grid = (Bp // n,)
    in_blocks = [pl.BlockSpec((r.shape[0], n), lambda p: (0, p)) for r in rows]
    out_blocks = [pl.BlockSpec((m, n), lambda p: (0, p)) for m, _ in out_rows]
    outputs = [jax.ShapeDtypeStruct((m, Bp), dt) for m, dt in out_rows]
    name = "boxddp_backward" + ("_value" if value else "") + ("_full" if second_order else "")
    res = _call(name, kernel, rows, outputs, grid, in_blocks, out_blocks, n)
    k = _unrows(res[0], B, (T, nu), dtype)
    K = _unrows(res[1], B, (T, nu, nx), dtype)
    free = _unrows(res[2], B, (T, nu), jnp.bool_)
    dV = _unrows(res[3], B, (2,), dtype)
    ok = _unrows(res[4], B, (), jnp.bool_)
    out = (k, K, free, dV, ok)
    if value:
        out += (_unrows(res[5], B, (T + 1, nx), dtype),
                _unrows(res[6], B, (T + 1, nx, nx), dtype))
    return out


# --- forward passes -----------------------------------------------------------------------


def rollouts(dynamics, cost, terminal_cost, xs, us, k, K, u_lb, u_ub, alphas, params, x0,
             options: ddp.BoxDDPOptions):
    """The closed-loop rollouts ``u = clip(ū + α k + K (x − x̄))`` from ``x0`` for every
    step length of ``alphas`` [A] and their costs: (xs [A, T+1, nx], us [A, T, nu],
    cost [A]); one kernel under ``vmap`` (programs over problems and step lengths)."""
    args = (xs, us, k, K, u_lb, u_ub, alphas, x0, params)
    leaves, treedef = jax.tree.flatten(args)

    def reference(*lv):
        xs, us, k, K, lb, ub, alphas, x0, params = jax.tree.unflatten(treedef, lv)

        def one(a):
            xs_n, us_n = ddp.forward_pass(dynamics, xs, us, k, K, lb, ub, a, params, x0=x0,
                                          linalg=options.linalg)
            return xs_n, us_n, ddp.trajectory_cost(cost, terminal_cost, xs_n, us_n, params)

        return jax.vmap(one)(alphas)

    def batched(B, *lv):
        return _rollout_batch(dynamics, cost, terminal_cost, options, treedef, B, lv)

    return _batched(batched, reference)(*leaves)


def _rollout_batch(dynamics, cost, terminal_cost, options, treedef, B, leaves):
    n = options.lanes
    xs, us, alphas = leaves[0], leaves[1], leaves[6]
    T, nx, nu, dtype = us.shape[1], xs.shape[2], us.shape[2], us.dtype
    A = alphas.shape[1]
    n_pad = -B % n
    Bp = B + n_pad
    rows = [_rows(a, n_pad) for a in leaves]
    avals = [_aval(a[0]) for a in leaves]
    la = ddp.ALGEBRA["unrolled"]

    def knot(x, c, alpha, t, *lv):
        xs, us, k, K, lb, ub, _, _, params = jax.tree.unflatten(treedef, lv)
        x_next, u = ddp.forward_knot(dynamics, la, alpha, params, x,
                                     (xs[t], us[t], k[t], K[t], lb[t], ub[t], t))
        return x_next, c + cost(x, u, t, params), u

    def final(x, c, *lv):
        *_, params = jax.tree.unflatten(treedef, lv)
        return c + terminal_cost(x, params)

    s_avals = [jax.ShapeDtypeStruct((nx,), dtype), jax.ShapeDtypeStruct((), dtype)]
    knot_avals = s_avals + [jax.ShapeDtypeStruct((), dtype),
                            jax.ShapeDtypeStruct((), jnp.int32)] + avals

    def kernel(*refs):
        ins, (xs_out, us_out, c_out) = refs[:len(rows)], refs[len(rows):]
        args = [lanes.loads(_reader(r), av.shape, av.dtype == jnp.bool_)
                for r, av in zip(ins, avals, strict=True)]
        alpha = ins[6][pl.program_id(1), :]
        x0 = [ins[7][j, :] for j in range(nx)]
        _store(xs_out, 0, lanes.objects(x0, (nx,)), n)

        def body(t, carry):
            x = lanes.objects(carry[:nx], (nx,))
            c = lanes.objects([carry[nx]], ())
            x, c, u = lanes.evaluate(knot, knot_avals,
                                     [x, c, lanes.objects([alpha], ()),
                                      lanes.objects([t], ()), *args], n)
            _store(xs_out, (t + 1) * nx, x, n)
            _store(us_out, t * nu, u, n)
            return tuple([_lane(e, dtype, n) for e in x.ravel()] + [_lane(c[()], dtype, n)])

        carry = jax.lax.fori_loop(0, T, body, tuple(x0) + (_lane(0, dtype, n),))
        c = lanes.evaluate(final, s_avals + avals,
                           [lanes.objects(carry[:nx], (nx,)), lanes.objects([carry[nx]], ()),
                            *args], n)
        c_out[0, :] = _lane(c[()], dtype, n)

    grid = (Bp // n, A)
    in_blocks = [pl.BlockSpec((r.shape[0], n), lambda p, a: (0, p)) for r in rows]
    sq = pl.squeezed
    out_rows = [((T + 1) * nx, dtype), (T * nu, dtype), (1, dtype)]
    out_blocks = [pl.BlockSpec((sq, m, n), lambda p, a: (a, 0, p)) for m, _ in out_rows]
    outputs = [jax.ShapeDtypeStruct((A, m, Bp), dt) for m, dt in out_rows]
    res = _call("boxddp_rollouts", kernel, rows, outputs, grid, in_blocks, out_blocks, n)
    xs_all = jnp.moveaxis(_unrows(res[0], B, (T + 1, nx), dtype), 0, 1)
    us_all = jnp.moveaxis(_unrows(res[1], B, (T, nu), dtype), 0, 1)
    costs = jnp.moveaxis(_unrows(res[2], B, (), dtype), 0, 1)
    return xs_all, us_all, costs




ddp.KERNELS["fused"] = sys.modules[__name__]
