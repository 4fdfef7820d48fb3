"""One robot's force QP on a CPU, call after call: a re-usable solver object.

:class:`ForceQPSolver` is :func:`vnqp.qp.solve_force_qp` (solver ``"active_set"``) for a
control loop that solves one QP per control step and waits for it, as one uses a C solver's
re-used object::

    solver = ForceQPSolver(ForceQPParams())                 # compiles on the first solve
    res = solver.solve(g, H, v, com, foot_pos, contact)     # numpy in, numpy out
    # next control step: warm-started from this solve's active set
    res = solver.solve(g, H, v, com, foot_pos, contact)

The same kernel as :func:`solve_force_qp`; what differs is the call. JAX pays a fixed cost
per argument and result array of a jitted call, so here the inputs, the warm start and the
parameters travel in one buffer and the whole result comes back in another, unpacked with
numpy. No derivatives (use :func:`solve_force_qp` for those) and one robot only (vmap
:func:`solve_force_qp` for batches).

Set ``jax.config.update("jax_cpu_enable_async_dispatch", False)`` before JAX's first
computation for single solves on a CPU; with the default asynchronous dispatch every call
pays a thread hand-off.
"""

import functools
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from vnqp.qp import active_set
from vnqp.qp.implicit import Spec, _core
from vnqp.qp.linalg import as_one_loop
from vnqp.qp.problem import ForceQPParams, ForceQPResult, Inputs, SolverOptions, check_faces

# The input buffer: solve()'s arguments (name, shape) in order, then the parameters,
# written once. The output buffer: forces [12], status, violation, iterations, objective,
# active [24].
_SHAPES = (("g", (6,)), ("H", (6, 6)), ("v", (6,)), ("com", (3,)), ("foot_pos", (4, 3)),
           ("contact", (4,)), ("active0", (24,)))
_INPUTS = tuple((name, int(np.prod(shape))) for name, shape in _SHAPES)
_PROBLEM_SHAPES = tuple(shape for _, shape in _SHAPES[:6])  # solve()'s six problem inputs
_PARAMS = (("r", 12), ("mass", 1), ("inertia", 9), ("dt", 1), ("mu", 1), ("fz_max", 1),
           ("psd_floor", 1))


def _offsets(fields, start=0):
    out, k = {}, start
    for name, n in fields:
        out[name] = slice(k, k + n)
        k += n
    return out, k


_IN, _N_IN = _offsets(_INPUTS)
_PAR, _N_BUF = _offsets(_PARAMS, _N_IN)


def _packed_core(spec: Spec, z):
    """The kernel on one buffer z [_N_BUF] -> one buffer [40]."""
    f = {k: z[s] for k, s in {**_IN, **_PAR}.items()}
    phys = (f["mass"][0], f["inertia"].reshape(3, 3), f["dt"][0], f["mu"][0], f["fz_max"][0])
    x = Inputs(f["g"], f["H"].reshape(6, 6), f["v"], f["com"], f["foot_pos"].reshape(4, 3),
               f["r"])
    res, _ = _core(spec, x, f["contact"] > 0.5, phys, f["active0"] > 0.5, f["psd_floor"][0])
    d = z.dtype
    return jnp.concatenate([res.forces, jnp.stack([res.status.astype(d), res.violation,
                                                   res.iterations.astype(d), res.objective]),
                            res.active.astype(d)])


@functools.cache
def _kernel(spec: Spec):
    """The jitted kernel for these static settings, shared by every solver that has them
    (one compilation per settings and dtype, not per object)."""
    return jax.jit(lambda z: as_one_loop(partial(_packed_core, spec), z))


class ForceQPSolver:
    """A re-usable single-robot force-QP solver (module docstring).

    Args:
      params: :class:`ForceQPParams` (``solver="active_set"``, ``constrained=True``; its
        ``max_iter``, ``tol`` and ``fallback`` apply as in :func:`solve_force_qp`).
      dtype: float32 (default) or float64 (needs ``jax_enable_x64``).
      warm_start: start each solve from the previous solve's active set (:meth:`reset`
        forgets it); it changes the iteration count, never the answer.
    """

    def __init__(self, params: ForceQPParams | None = None, dtype=np.float32,
                 warm_start: bool = True):
        params = ForceQPParams() if params is None else params
        if params.solver != "active_set" or not params.constrained or params.faces != 4:
            raise ValueError("ForceQPSolver runs the constrained 'active_set' solver on the "
                             f"4-face pyramid; got solver={params.solver!r}, constrained="
                             f"{params.constrained}, faces={params.faces}")
        dtype = np.dtype(dtype)
        if dtype not in (np.float32, np.float64):
            raise ValueError(f"dtype must be float32 or float64, got {dtype}")
        if dtype == np.float64 and not jax.config.jax_enable_x64:
            raise ValueError("dtype float64 needs jax.config.update('jax_enable_x64', True)")
        self.params, self.dtype, self.warm_start = params, dtype, warm_start
        self._x64 = dtype == np.float64
        opts = SolverOptions(params.max_iter, params.tol, params.fallback)
        self._fn = _kernel(Spec(active_set.solve, opts, check_faces(params.faces)))
        self._buf = np.zeros(_N_BUF, dtype)
        values = {"r": np.broadcast_to(np.asarray(params.r, dtype), (12,)),
                  "inertia": np.ravel(np.asarray(params.inertia, dtype))}
        for name, s in _PAR.items():
            self._buf[s] = values.get(name, getattr(params, name))
        self._inputs = self._buf[:_IN["active0"].start]  # views of the buffer
        self._active0 = self._buf[_IN["active0"]]
        self.reset()

    def reset(self) -> None:
        """Forget the warm start: the next solve starts cold."""
        self._active0[:] = 0.0

    def solve(self, g, H, v, com, foot_pos, contact, active0=None) -> ForceQPResult:
        """One solve; arguments as :func:`vnqp.qp.solve_force_qp`'s (numpy or anything
        array-like). ``active0`` [24] bool overrides the warm start for this solve.

        Returns:
          :class:`ForceQPResult` of numpy values (``forces`` [12] and ``active`` [24] are
          arrays of this solve's own; ``status`` and ``iterations`` Python ints,
          ``violation`` and ``objective`` floats).
        """
        if self._x64 and not jax.config.jax_enable_x64:  # JAX would compute in float32
            raise ValueError("a float64 ForceQPSolver solves with jax_enable_x64 on only")
        # One copy into the buffer (bool contact as 0/1). numpy arrays of the right shapes
        # take the short path: every Python/numpy step between two calls also slows the
        # next call's dispatch.
        try:
            exact = (g.shape, H.shape, v.shape, com.shape, foot_pos.shape,
                     contact.shape) == _PROBLEM_SHAPES
        except AttributeError:  # lists, scalars: checked and converted below
            exact = False
        if exact:
            np.concatenate((g, H.reshape(-1), v, com, foot_pos.reshape(-1), contact),
                           out=self._inputs, casting="unsafe")
        else:
            _check_shapes(g, H, v, com, foot_pos, contact, None)
            np.concatenate([np.ravel(np.asarray(x, self.dtype)) for x in
                            (g, H, v, com, foot_pos, contact)], out=self._inputs)
        if active0 is not None:
            _check_shapes(None, None, None, None, None, None, active0)
            self._active0[:] = active0
        out = np.asarray(self._fn(self._buf))
        active = out[16:] > 0.5
        self._active0[:] = active if self.warm_start else 0.0
        status, violation, iterations, objective = out[12:16].tolist()
        return ForceQPResult(out[:12].copy(), int(status), violation, int(iterations),
                             objective, active)


def _check_shapes(*args):
    """ValueError naming the first argument of ``ForceQPSolver.solve`` with a wrong shape
    (numpy would broadcast e.g. a [1] ``g`` into the buffer silently)."""
    for (name, shape), x in zip(_SHAPES, args, strict=True):
        if x is not None and getattr(x, "shape", None) != shape and np.shape(x) != shape:
            raise ValueError(f"ForceQPSolver.solve: {name} must have shape {shape}, got "
                             f"{np.shape(x)}")
