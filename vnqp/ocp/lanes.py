"""Run a per-problem JAX function on *lanes*: each array element a vector over problems.

:func:`vnqp.ocp.fused` writes BoxDDP's knot steps as GPU kernels in which one thread owns
one problem and a batch of problems is the vector axis. Its knot code is the solver's own
per-problem code (:mod:`vnqp.ocp.ddp`, the problem's derivatives): :func:`evaluate` traces
it to a jaxpr at the per-problem shapes and interprets that jaxpr element by element, every
array a NumPy object array whose elements are

- Python/NumPy scalars: values known at trace time, folded (``0 · x = 0``, ``1 · x = x``,
  ``0 + x = x``, a select on a known predicate), so that the structural zeros of a sparse
  ``f_x``, a diagonal cost Hessian or an identity cost no work;
- lane vectors ``[lanes]`` (or scalars shared by all lanes, e.g. the knot index): JAX
  values of the enclosing kernel, combined with the same primitive the jaxpr names;
- :class:`Load`: an element of a kernel input still in memory, read when first used, so a
  per-knot slice ``xs[t]`` of a whole trajectory costs one read per element used.

Data movement (reshape, transpose, slices, gathers and scatters with indices known at
trace time, concatenation, padding) moves elements and emits no code: the primitive is run
on arrays of element ids to find where each element goes. A slice at a traced index is a
shifted :class:`Load` where the operand is in memory, else a select over the candidates.
Primitives outside these kinds raise ``NotImplementedError`` naming them.
"""

import itertools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.extend import core as jcore


class Load:
    """Element ``index + offset`` (``offset``: a traced scalar or 0) of ``rows``, a callable
    reading one row of a kernel input (``rows(i) -> [lanes]``). (Not a tuple: NumPy would
    unpack it into an object array.)"""

    __slots__ = ("rows", "index", "offset", "is_bool")

    def __init__(self, rows, index: int, offset: Any = 0, is_bool: bool = False):
        self.rows, self.index, self.offset, self.is_bool = rows, index, offset, is_bool

    def _replace(self, offset):
        return Load(self.rows, self.index, offset, self.is_bool)


def _is_const(e) -> bool:
    return isinstance(e, (bool, int, float, complex, np.generic, np.ndarray))


class Context:
    """Per-evaluation state: the lane shape and a cache of the loads done so far."""

    def __init__(self, lanes: int):
        self.lanes = lanes
        self.loads: dict = {}

    def value(self, e):
        """A lane vector, a shared scalar or a constant for element ``e``."""
        if isinstance(e, Load):
            key = (id(e.rows), e.index, id(e.offset))
            if key not in self.loads:
                v = e.rows(e.index + e.offset)
                self.loads[key] = (v != 0) if e.is_bool else v
            return self.loads[key]
        return e


def objects(items, shape=None) -> np.ndarray:
    """An object array of ``items`` (a flat sequence) without NumPy looking inside them."""
    items = list(items)
    out = np.empty(len(items), dtype=object)
    for i, e in enumerate(items):
        out[i] = e
    return out.reshape(shape if shape is not None else (len(items),))


def constant(c) -> np.ndarray:
    """An object array of the NumPy scalars of a constant array (dtypes kept)."""
    c = np.asarray(c)
    return objects(c.ravel(), c.shape)


def _const_eval(prim, params, args):
    with jax.ensure_compile_time_eval():
        out = prim.bind(*[jnp.asarray(a) for a in args], **params)
    if prim.multiple_results:
        return [np.asarray(o)[()] for o in out]
    return np.asarray(out)[()]


def _lanes_bind(ctx, prim, params, args, dtypes):
    vals = [ctx.value(a) for a in args]
    shape = ()
    for v in vals:
        if not _is_const(v) and jnp.ndim(v) > 0:
            shape = jnp.shape(v)
    vals = [jnp.broadcast_to(jnp.asarray(v, dt), shape)
            for v, dt in zip(vals, dtypes, strict=True)]
    return prim.bind(*vals, **params)


def _fold(name, args, ctx, out_dtype):
    """A known-operand shortcut of a binary primitive, or None."""
    a, b = args
    ca, cb = _is_const(a), _is_const(b)
    zero = np.zeros((), out_dtype)[()]
    if name == "add":
        if ca and a == 0:
            return b
        if cb and b == 0:
            return a
    elif name == "sub":
        if cb and b == 0:
            return a
    elif name == "mul":
        if (ca and a == 0) or (cb and b == 0):
            return zero
        if ca and a == 1:
            return b
        if cb and b == 1:
            return a
    elif name == "div":
        if cb and b == 1:
            return a
    elif name == "and":
        if (ca and not a) or (cb and not b):
            return zero
        if ca:
            return b
        if cb:
            return a
    elif name == "or":
        if ca and out_dtype == np.bool_:
            return True if a else b
        if cb and out_dtype == np.bool_:
            return True if b else a
    return None


ELEMENTWISE = {
    "add", "sub", "mul", "div", "max", "min", "pow", "rem", "atan2", "and", "or", "xor",
    "not", "eq", "ne", "lt", "le", "gt", "ge", "neg", "sqrt", "rsqrt", "exp", "log", "sin",
    "cos", "tan", "tanh", "logistic", "abs", "sign", "floor", "ceil", "round", "is_finite",
    "integer_pow", "square", "convert_element_type", "copy", "copy_p", "clamp", "exp2",
    "log1p", "expm1", "nextafter", "select_n", "reduce_precision", "shift_left",
    "shift_right_logical", "shift_right_arithmetic",
}
STRUCTURAL = {
    "broadcast_in_dim", "reshape", "transpose", "squeeze", "expand_dims", "slice",
    "concatenate", "pad", "rev", "stack", "tile", "gather", "scatter", "dynamic_slice",
    "dynamic_update_slice", "iota", "split", "unstack",
}
INDEX_OPERANDS = {"gather": (1,), "scatter": (1,), "dynamic_slice": "rest1",
                  "dynamic_update_slice": "rest2"}


def _elementwise(ctx, eqn, args):
    name = eqn.primitive.name
    out_aval = eqn.outvars[0].aval
    shape = out_aval.shape
    dtypes = [v.aval.dtype for v in eqn.invars]
    bargs = np.broadcast_arrays(*args) if args else []
    out = np.empty(shape, dtype=object)
    for idx in np.ndindex(*shape):
        el = [b[idx] for b in bargs]
        if name == "select_n" and _is_const(el[0]):
            out[idx] = el[1 + int(el[0])]
            continue
        if all(_is_const(e) for e in el):
            out[idx] = _const_eval(eqn.primitive, eqn.params, el)
            continue
        if len(el) == 2:
            f = _fold(name, el, ctx, out_aval.dtype)
            if f is not None:
                out[idx] = f
                continue
        out[idx] = _lanes_bind(ctx, eqn.primitive, eqn.params, el, dtypes)
    return [out]


def _structural(eqn, args):
    """Move elements by running the primitive on element ids."""
    name = eqn.primitive.name
    if name == "iota":
        return [constant(_const_eval(eqn.primitive, eqn.params, []))]
    index_ops = INDEX_OPERANDS.get(name, ())
    if index_ops == "rest1":
        index_ops = tuple(range(1, len(args)))
    elif index_ops == "rest2":
        index_ops = tuple(range(2, len(args)))
    pool, ids = [], []
    for i, a in enumerate(args):
        if i in index_ops:
            if not all(_is_const(e) for e in a.ravel()):
                return None
            ids.append(np.asarray([np.asarray(e).item() for e in a.ravel()],
                                  dtype=eqn.invars[i].aval.dtype).reshape(a.shape))
            continue
        ids.append(np.arange(len(pool), len(pool) + a.size, dtype=np.int32).reshape(a.shape))
        pool.extend(a.ravel())
    if name == "scatter" and eqn.params.get("update_jaxpr") is not None:
        # Only an overwriting scatter moves elements; check the combiner returns the update.
        upd = eqn.params["update_jaxpr"]
        jaxpr = getattr(upd, "jaxpr", upd)
        if jaxpr.eqns or jaxpr.outvars[0] is not jaxpr.invars[1]:
            raise NotImplementedError("lanes: a scatter that combines (scatter-add) values")
    params = dict(eqn.params)
    outs = _const_eval(eqn.primitive, params, ids)
    pool = objects(pool + [None])
    outs = outs if eqn.primitive.multiple_results else [outs]
    return [_take(pool, np.asarray(o, dtype=np.int64)) for o in outs]


def _take(pool: np.ndarray, ids: np.ndarray) -> np.ndarray:
    if ids.ndim == 0:  # NumPy would return the element itself
        return objects([pool[int(ids)]], ())
    return pool[ids]


def _dynamic_slice(ctx, eqn, args):
    """dynamic_slice at a traced start: shifted loads, or a select over the candidates."""
    operand, starts = args[0], [a[()] for a in args[1:]]
    sizes = eqn.params["slice_sizes"]
    n = operand.shape
    const = [int(s) if _is_const(s) else None for s in starts]
    dyn_axes = [i for i, c in enumerate(const) if c is None]
    flat = operand.ravel()
    if all(isinstance(e, Load) for e in flat) and len({id(e.rows) for e in flat}) == 1:
        strides = {}
        for ax in dyn_axes:
            if n[ax] - sizes[ax] < 1:
                continue
            a0 = np.take(operand, 0, axis=ax)
            a1 = np.take(operand, 1, axis=ax)
            d = {e1.index - e0.index for e0, e1 in zip(a0.ravel(), a1.ravel(), strict=True)}
            offs = {id(e.offset) for e in flat}
            if len(d) != 1 or len(offs) != 1:
                break
            strides[ax] = d.pop()
        else:
            out = np.empty(sizes, dtype=object)
            base = [0 if c is None else min(max(c, 0), n[i] - sizes[i])
                    for i, c in enumerate(const)]
            shift = flat[0].offset
            for ax in dyn_axes:
                if ax in strides:
                    s = jnp.clip(ctx.value(starts[ax]), 0, n[ax] - sizes[ax])
                    shift = shift + s * strides[ax]
            for idx in np.ndindex(*sizes):
                e = operand[tuple(b + i for b, i in zip(base, idx, strict=True))]
                out[idx] = e._replace(offset=shift)
            return [out]
    # A select over every possible start (small operands: e.g. the chosen line-search step).
    ranges = [range(n[i] - sizes[i] + 1) if c is None else [min(max(c, 0), n[i] - sizes[i])]
              for i, c in enumerate(const)]
    out = np.empty(sizes, dtype=object)
    for idx in np.ndindex(*sizes):
        acc = None
        for combo in np.ndindex(*[len(r) for r in ranges]):
            st = [ranges[i][c] for i, c in enumerate(combo)]
            e = ctx.value(operand[tuple(s + i for s, i in zip(st, idx, strict=True))])
            if acc is None:
                acc = e
                continue
            pred = None
            for i, _c in enumerate(combo):
                if const[i] is None:
                    p = ctx.value(starts[i]) == st[i]
                    pred = p if pred is None else pred & p
            acc = jnp.where(pred, e, acc)
        out[idx] = acc
    return [out]


def _dynamic_update_slice(ctx, eqn, args):
    """dynamic_update_slice at a traced start: each element a select over the starts that
    put an update element on it."""
    operand, update, starts = args[0], args[1], [a[()] for a in args[2:]]
    n, m = operand.shape, update.shape
    const = [min(max(int(s), 0), n[i] - m[i]) if _is_const(s) else None
             for i, s in enumerate(starts)]
    out = np.empty(n, dtype=object)
    for idx in np.ndindex(*n):
        ranges = [[c] if c is not None else range(max(0, i - m[a] + 1), min(i, n[a] - m[a]) + 1)
                  for a, (i, c) in enumerate(zip(idx, const, strict=True))]
        acc = operand[idx]
        for st in itertools.product(*ranges):
            rel = tuple(i - s for i, s in zip(idx, st, strict=True))
            if any(r < 0 or r >= mm for r, mm in zip(rel, m, strict=True)):
                continue
            pred = None
            for a, c in enumerate(const):
                if c is None:
                    p = ctx.value(starts[a]) == st[a]
                    pred = p if pred is None else pred & p
            u = update[rel]
            acc = u if pred is None else jnp.where(pred, ctx.value(u), ctx.value(acc))
        out[idx] = acc
    return [out]


def _reduce(ctx, eqn, args):
    name = eqn.primitive.name
    (x,) = args
    axes = tuple(eqn.params["axes"])
    op = {"reduce_sum": "add", "reduce_max": "max", "reduce_min": "min",
          "reduce_and": "and", "reduce_or": "or", "reduce_prod": "mul"}[name]
    prim = {"add": lax.add_p, "max": lax.max_p, "min": lax.min_p, "and": lax.and_p,
            "or": lax.or_p, "mul": lax.mul_p}[op]
    keep = [i for i in range(x.ndim) if i not in axes]
    xt = np.transpose(x, keep + list(axes)).reshape(
        [x.shape[i] for i in keep] + [-1])
    out = np.empty(xt.shape[:-1], dtype=object)
    dtype = eqn.outvars[0].aval.dtype
    for idx in np.ndindex(*out.shape):
        acc = None
        for e in xt[idx]:
            acc = e if acc is None else _binary(ctx, op, prim, acc, e, dtype)
        out[idx] = acc
    return [out]


def _binary(ctx, name, prim, a, b, dtype):
    if _is_const(a) and _is_const(b):
        return _const_eval(prim, {}, [np.asarray(a, dtype), np.asarray(b, dtype)])
    f = _fold(name, [a, b], ctx, dtype)
    if f is not None:
        return f
    return _lanes_bind(ctx, prim, {}, [a, b], [dtype, dtype])


def _argminmax(ctx, eqn, args):
    (x,) = args
    (axis,) = eqn.params["axes"]
    greater = eqn.primitive.name == "argmax"
    idt = eqn.params["index_dtype"]
    xt = np.moveaxis(x, axis, -1)
    out = np.empty(xt.shape[:-1], dtype=object)
    for idx in np.ndindex(*out.shape):
        best, arg = None, np.zeros((), idt)[()]
        for i, e in enumerate(xt[idx]):
            if best is None:
                best = e
                continue
            v, b = ctx.value(e), ctx.value(best)
            if _is_const(v) and _is_const(b):
                take = (v > b) if greater else (v < b)
                best, arg = (e, np.asarray(i, idt)[()]) if take else (best, arg)
                continue
            take = (v > b) if greater else (v < b)
            best = jnp.where(take, v, b)
            arg = jnp.where(take, jnp.asarray(i, idt), arg)
        out[idx] = arg
    return [out]


def _dot_general(ctx, eqn, args):
    lhs, rhs = args
    (lc, rc), (lb, rb) = eqn.params["dimension_numbers"]
    dtype = eqn.outvars[0].aval.dtype
    lf = [i for i in range(lhs.ndim) if i not in lc and i not in lb]
    rf = [i for i in range(rhs.ndim) if i not in rc and i not in rb]
    L = np.transpose(lhs, list(lb) + lf + list(lc))
    R = np.transpose(rhs, list(rb) + rf + list(rc))
    nb = [lhs.shape[i] for i in lb]
    L = L.reshape(nb + [lhs.shape[i] for i in lf] + [-1])
    R = R.reshape(nb + [rhs.shape[i] for i in rf] + [-1])
    shape = tuple(nb + [lhs.shape[i] for i in lf] + [rhs.shape[i] for i in rf])
    out = np.empty(shape, dtype=object)
    nbd, nlf = len(nb), len(lf)
    for idx in np.ndindex(*shape):
        b, i, j = idx[:nbd], idx[nbd:nbd + nlf], idx[nbd + nlf:]
        acc = np.zeros((), dtype)[()]
        for x, y in zip(L[b + i], R[b + j], strict=True):
            if (_is_const(x) and x == 0) or (_is_const(y) and y == 0):
                continue
            acc = _binary(ctx, "add", lax.add_p, acc,
                          _binary(ctx, "mul", lax.mul_p, x, y, dtype), dtype)
        out[idx] = acc
    return [out]


def _scan(ctx, eqn, args):
    """A counted loop without per-trip inputs or outputs (``fori_loop``): a loop in the
    kernel whose trip is the interpreted body (constants in the carry become lanes)."""
    p = eqn.params
    nk = len(eqn.outvars)  # no per-trip outputs: the outputs are the carry
    nc = p.get("num_consts", len(args) - nk)
    if p.get("num_carry", nk) != nk or len(args) != nc + nk or "length" not in p:
        raise NotImplementedError(f"lanes: a scan with per-trip inputs or outputs "
                                  f"(params {sorted(p)})")
    consts, init = args[:nc], args[nc:]
    body = p["jaxpr"]
    avals = [v.aval for v in eqn.invars[nc:]]

    def flat(arrs):
        out = []
        for a, av in zip(arrs, avals, strict=True):
            out += [jnp.broadcast_to(jnp.asarray(ctx.value(e), av.dtype), (ctx.lanes,))
                    for e in a.ravel()]
        return out

    def unflat(vals):
        arrs, i = [], 0
        for av in avals:
            n = int(np.prod(av.shape, dtype=int))
            arrs.append(objects(vals[i:i + n], av.shape))
            i += n
        return arrs

    def trip(_, vals):
        inner = Context(ctx.lanes)
        inner.loads = dict(ctx.loads)
        outs = run(inner, body.jaxpr, body.consts, list(consts) + unflat(vals))
        return tuple(flat(outs))

    if p.get("reverse"):
        raise NotImplementedError("lanes: a reversed scan")
    return unflat(list(jax.lax.fori_loop(0, p["length"], trip, tuple(flat(init)))))


def _sub_jaxpr(eqn):
    for key in ("jaxpr", "call_jaxpr", "fun_jaxpr"):
        if key in eqn.params:
            j = eqn.params[key]
            if hasattr(j, "jaxpr"):
                return j.jaxpr, j.consts
            return j, []
    return None


def run(ctx: Context, jaxpr, consts, args):
    """Interpret ``jaxpr`` on object-array ``args``; returns the outputs as object arrays."""
    env = {}

    def read(v):
        if isinstance(v, jcore.Literal):
            return constant(np.asarray(v.val, dtype=v.aval.dtype))
        return env[v]

    for v, c in zip(jaxpr.constvars, consts, strict=True):
        env[v] = constant(c)
    for v, a in zip(jaxpr.invars, args, strict=True):
        env[v] = a
    for eqn in jaxpr.eqns:
        ins = [read(v) for v in eqn.invars]
        name = eqn.primitive.name
        outs = None
        if name in ELEMENTWISE:
            outs = _elementwise(ctx, eqn, ins)
        elif name in STRUCTURAL:
            outs = _structural(eqn, ins)
            if outs is None and name == "dynamic_slice":
                outs = _dynamic_slice(ctx, eqn, ins)
            elif outs is None and name == "dynamic_update_slice":
                outs = _dynamic_update_slice(ctx, eqn, ins)
            elif outs is None:
                raise NotImplementedError(f"lanes: {name} at a traced index")
        elif name in ("reduce_sum", "reduce_max", "reduce_min", "reduce_and", "reduce_or",
                      "reduce_prod"):
            outs = _reduce(ctx, eqn, ins)
        elif name in ("argmax", "argmin"):
            outs = _argminmax(ctx, eqn, ins)
        elif name == "dot_general":
            outs = _dot_general(ctx, eqn, ins)
        elif name == "scan":
            outs = _scan(ctx, eqn, ins)
        elif _sub_jaxpr(eqn) is not None:
            sub, sub_consts = _sub_jaxpr(eqn)
            n_in = len(sub.invars)
            outs = run(ctx, sub, sub_consts, ins[len(ins) - n_in:])
        else:
            raise NotImplementedError(f"lanes: primitive {name!r}")
        for v, o in zip(eqn.outvars, outs, strict=True):
            env[v] = o
    return [read(v) for v in jaxpr.outvars]


def evaluate(fn, avals, args, lanes: int):
    """``fn(*args)`` element by element. ``avals``: the per-problem pytree of
    ``jax.ShapeDtypeStruct`` of the arguments; ``args``: the same pytree with object arrays
    (elements: constants, lane vectors or :class:`Load`). Returns fn's output pytree of
    object arrays (constants or lane vectors; loads done)."""
    closed = jax.make_jaxpr(fn)(*avals)
    flat = jax.tree.leaves(args, is_leaf=lambda a: isinstance(a, np.ndarray))
    ctx = Context(lanes)
    outs = run(ctx, closed.jaxpr, closed.consts, flat)
    outs = [objects([ctx.value(e) for e in o.ravel()], o.shape) for o in outs]
    out_tree = jax.tree.structure(jax.eval_shape(fn, *avals))
    return jax.tree.unflatten(out_tree, outs)


def loads(rows, shape, is_bool=False) -> np.ndarray:
    """An object array of :class:`Load` for an input of per-problem ``shape`` stored one
    element per row (row-major)."""
    n = int(np.prod(shape, dtype=int))
    return objects([Load(rows, i, 0, is_bool) for i in range(n)], tuple(shape))


def lanes_of(values, shape) -> np.ndarray:
    """An object array of lane vectors from a flat list/tuple of them."""
    return objects(values, tuple(shape))
