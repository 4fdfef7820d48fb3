"""Batched BoxDDP solves of dataset generation (DESIGN §4).

1. Sample ``num_long`` initial states (uniform within ±init ranges of standing) and
   commands (uniform direction, |v_cmd| uniform in [0, v_max] or uniform over that disc);
   plan the gait's schedule and Raibert footholds and solve the long problems
   (``long_cycles``) as vmapped batches.
2. From every ``knot_stride``-th knot ``t`` of a long solution's first ``sample_cycles``
   (``knot_stagger``: from knot ``j mod knot_stride`` on for long trajectory j), solve the
   short problem (``short_cycles``) from ``x_long[t]`` over the same footholds,
   warm-started from the long controls ``u_long[t:]``.
3. Keep per converged short solve the features φ(x0), the targets (g, Vvv) at knot 1, and
   what re-poses its QP (x0, foot_pos, contact at knot 0, v_cmd), plus traj_id, knot,
   iterations and cost. Unconverged or non-finite solves are counted, never stored.

Every problem, long or short, is built by :func:`vnqp.ocp.problem_from_config` from the
dataset's :func:`vnqp.ocp.problem_record`, so what the manifest records is what was solved.
Each function here depends only on the config and its range of long trajectories, not on
the order it runs in (the driver, :mod:`vnqp.data.generate`, resumes shard by shard).
Every batch axis is split over all local devices (``jax.shard_map`` over a 1-D mesh).
"""

import dataclasses
import enum
import functools
import time
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from vnqp.data.config import DataConfig, config_hash
from vnqp.data.features import features, value_targets
from vnqp.gait import FootPlan, GaitConfig, plan_footholds
from vnqp.ocp import (
    BoxDDPOptions,
    OCPConfig,
    Status,
    configs_from_record,
    gravity_compensation,
    problem_from_config,
    problem_record,
    solve,
    state_guess,
)
from vnqp.robot import robot_constants

# --- sampling -----------------------------------------------------------------------------


def sample_long(data: DataConfig, ocp: OCPConfig):
    """Initial states [N, 12] (about standing at ``ocp.com_height``) and commands [N, 2] of
    all long problems (NumPy, float64)."""
    rng = np.random.default_rng(data.seed)
    n = data.num_long
    lim = np.array([data.init_pos] * 3 + [data.init_angle] * 3 + [data.init_vel] * 3
                   + [data.init_omega] * 3)
    x0 = rng.uniform(-1.0, 1.0, (n, 12)) * lim
    x0[:, 2] += ocp.com_height
    ang = rng.uniform(0.0, 2 * np.pi, n)
    u = rng.uniform(0.0, 1.0, n)
    speed = data.v_max * (np.sqrt(u) if data.command_sampling == "disc" else u)
    v_cmd = np.stack([speed * np.cos(ang), speed * np.sin(ang)], axis=-1)
    return x0, v_cmd


# --- device-parallel batched map ----------------------------------------------------------


def device_map(fn: Callable, batched, replicated=(), pad_to: int = 0, idle=None):
    """``jax.vmap(fn)`` over the leading axis of the pytree ``batched``, split across all
    local devices; ``fn(batched_item, replicated)``. Returns NumPy arrays (on the host).

    ``replicated`` are passed to every call unbatched. The batch is padded (repeating the
    last element, passed through ``idle`` if given) to at least ``pad_to`` and to a
    multiple of the device count, and the padding cut off afterwards: fixed shapes mean
    one compilation for many calls.
    """
    n = jax.tree.leaves(batched)[0].shape[0]
    ndev = jax.local_device_count()
    size = max(n, pad_to)
    pad = size - n + (-size) % ndev
    if pad:
        extra = jax.tree.map(lambda a: jnp.repeat(a[-1:], pad, axis=0), batched)
        extra = extra if idle is None else idle(extra)
        batched = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), batched, extra)
    call, mesh = _device_map_jit(fn, ndev)
    if mesh is not None:
        batched = jax.device_put(batched, NamedSharding(mesh, P("batch")))
        replicated = jax.device_put(replicated, NamedSharding(mesh, P()))
    out = call(batched, replicated)
    return jax.tree.map(lambda a: np.asarray(a)[:n], out)


def _sequential() -> bool:
    """On a CPU the batch's problems run one after another (``lax.map``), each with the
    passes' algebra unrolled (``BoxDDPOptions.linalg``): about 3x the vmapped library calls
    per problem, and no member waits for another (docs/results.md)."""
    return jax.default_backend() == "cpu"


def _solver_options(data: DataConfig) -> BoxDDPOptions:
    """``data.linalg`` and ``data.kernel``, "auto" resolved: unrolled algebra where a batch
    runs one problem after another (a CPU), library calls under ``vmap`` (a GPU); the XLA
    passes unless ``data.kernel`` asks for the fused ones (only under ``vmap``)."""
    auto = "unrolled" if _sequential() else "library"
    kernel = "fused" if data.kernel == "fused" and not _sequential() else "xla"
    return BoxDDPOptions(linalg=auto if data.linalg == "auto" else data.linalg, kernel=kernel)


@functools.cache
def _device_map_jit(fn, ndev):
    if _sequential():
        def inner(batched, replicated):
            return jax.lax.map(lambda b: fn(b, replicated), batched)
    else:
        inner = jax.vmap(fn, in_axes=(0, None))

    def call(batched, replicated):
        return inner(batched, replicated)

    if ndev == 1:
        return jax.jit(call), None
    mesh = Mesh(np.array(jax.local_devices()), ("batch",))
    return jax.jit(jax.shard_map(call, mesh=mesh, in_specs=(P("batch"), P()),
                                 out_specs=P("batch"), check_vma=False)), mesh


def bucket(n: int, cap: int) -> int:
    """A padded batch size for n problems: the next power of two (at least 16), at most cap."""
    return int(min(cap, max(16, 1 << max(0, int(n - 1).bit_length()))))


def _map_chunked(fn, inputs, replicated, chunk: int, progress=None, idle=None) -> dict:
    """device_map over ``inputs`` in chunks of ``chunk`` (all padded to that size, the
    padding through ``idle``); ``progress(done, n)`` after each chunk."""
    n = jax.tree.leaves(inputs)[0].shape[0]
    outs = []
    for a in range(0, n, chunk):
        outs.append(device_map(fn, jax.tree.map(lambda x, a=a: x[a:a + chunk], inputs),
                               replicated, pad_to=chunk, idle=idle))
        if progress is not None:
            progress(min(a + chunk, n), n)
    return jax.tree.map(lambda *xs: np.concatenate(xs), *outs)


def _progress_line(log, what: str):
    """A ``progress(done, n)`` that logs ``what done/n (rate/s, ETA)`` per chunk, silent
    where the whole job is one chunk (None without a log)."""
    if log is None:
        return None
    t0, calls = time.perf_counter(), [0]

    def progress(done, n):
        calls[0] += 1
        if done == n and calls[0] == 1:
            return
        dt = max(time.perf_counter() - t0, 1e-9)
        log(f"[datagen] {what} {done}/{n} ({done / dt:.1f}/s, ETA {dt / done * (n - done):.0f} s)")

    return progress


def auto_batch(bytes_per_problem: float, fallback: int) -> int:
    """Problems per call that fit in ~40% of the first local device's memory (GPU), else
    fallback."""
    stats = jax.local_devices()[0].memory_stats() or {}
    limit = stats.get("bytes_limit")
    if not limit:
        return fallback
    per_dev = max(1, int(0.4 * limit / bytes_per_problem))
    return per_dev * jax.local_device_count()


def _bytes_per_problem(T: int, itemsize: int) -> float:
    # Gains, the final value expansion, the line search's rollouts and scan buffers: about
    # 6 [T, 12, 12] arrays (the derivatives are evaluated knot by knot, never stored).
    return 6 * T * 144 * itemsize * 1.5


# --- the solves ---------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True, eq=False)
class Setup:
    """The settings a jitted per-problem function closes over, frozen: the data settings
    and the gait and OCP rebuilt from the dataset's problem record (so what is solved is
    what the manifest records, and later changes to the caller's configs reach nothing).

    Its identity, and so the compile key of the functions cached on it, is the dataset's
    :func:`vnqp.data.config_hash` with the batch sizes (shapes), ``data.linalg`` and
    ``data.kernel``; ``long_knots``,
    ``short_knots``, ``sample_knots`` are the horizons in knots.
    """

    data: DataConfig
    gait: GaitConfig
    ocp: OCPConfig
    key: tuple
    long_knots: int
    short_knots: int
    sample_knots: int

    @classmethod
    def of(cls, data: DataConfig, gait: GaitConfig, ocp: OCPConfig) -> "Setup":
        g, o = configs_from_record(problem_record(gait, ocp))
        return cls(data=dataclasses.replace(data), gait=g, ocp=o,
                   key=(config_hash(data, gait, ocp), data.batch_long, data.batch_short,
                        data.linalg, data.kernel),
                   long_knots=o.knots(data.long_cycles, g),
                   short_knots=o.knots(data.short_cycles, g),
                   sample_knots=o.knots(data.sample_cycles, g))

    def __hash__(self):
        return hash(self.key)

    def __eq__(self, other):
        return isinstance(other, Setup) and self.key == other.key


class Start(enum.IntEnum):
    """Where a short solve's controls start."""

    WARM = 0  # the long solution's controls from the start knot (and its gains, if off it)
    COLD = 1  # gravity compensation (the warm-start probe's baseline)
    GIVEN = 2  # the controls passed in (a straggler continuing where its first pass stopped)


class LongInput(NamedTuple):
    """One long problem: start state [12], command [2], controls to continue from
    ([T, 12], used where ``given``) and its iteration budget in this pass. Both passes of
    compaction have the same shapes and differ only in these arrays: one compile."""

    x0: jax.Array
    v_cmd: jax.Array
    us_init: jax.Array
    given: jax.Array
    budget: jax.Array


class ShortInput(NamedTuple):
    """One short problem: long trajectory ``j``, start knot ``t``, controls to continue from
    ([Ts, 12], used for ``Start.GIVEN``), :class:`Start` and its iteration budget in this
    pass (as :class:`LongInput`: one compile for both passes)."""

    j: jax.Array
    t: jax.Array
    us_init: jax.Array
    start: jax.Array
    budget: jax.Array


def _idle(inp):
    """Padding problems of a batch: one iteration each."""
    return inp._replace(budget=jnp.ones_like(inp.budget))


class ShortResult(NamedTuple):
    """One short solve: the sample (dict of its fields), whether it is kept (converged and
    finite), the solver's status and its controls (to continue from)."""

    sample: dict
    ok: jax.Array
    status: jax.Array
    us: jax.Array


def _long_problem(st: Setup, x0, v_cmd):
    """(plan, problem) of the long problem from x0 [12] under v_cmd [2]."""
    shoulders = jnp.asarray(robot_constants(st.ocp.robot).nominal_feet, x0.dtype)
    plan = plan_footholds(st.gait.gait(), 0.0, x0[0:3], x0[6:9], v_cmd, shoulders,
                          st.long_knots, st.ocp.dt)
    return plan, problem_from_config(plan, v_cmd, st.ocp, dtype=x0.dtype)


@functools.cache
def _long_fn(st: Setup):
    """Per long problem: (:class:`LongInput`, _) -> solution dict (with the feedback gains
    ``K`` where the short problems start off the optimum and track it). The first rollout
    plays ``us_init`` (gravity compensation, or where a first pass stopped: ``given``)
    open loop; with ``data.long_start=plan`` the LQR step along the planned motion is
    offered too and taken where it costs less (a continuation near its optimum keeps its
    own rollout)."""
    d = st.data
    from_plan, gains = d.long_start == "plan", _perturbed(d)

    def one(args: LongInput, _):
        x0, v_cmd, us_init, given, budget = args
        plan, problem = _long_problem(st, x0, v_cmd)
        us0 = jnp.where(given, us_init,
                        gravity_compensation(problem.contact, problem.mass).astype(x0.dtype))
        guess = state_guess(plan, x0, st.ocp.com_height) if from_plan else None
        sol = solve(problem, x0, us0, max_iterations=budget, tolerance=d.tolerance,
                    xs_guess=guess, options=_solver_options(d))
        out = {"xs": sol.xs, "us": sol.us, "converged": sol.converged,
               "iterations": sol.iterations, "status": sol.status, "foot_pos": plan.foot_pos,
               "contact": plan.contact, "time_to_switch": plan.time_to_switch}
        return {**out, "K": sol.K} if gains else out

    return one


def perturbation(data: DataConfig, j, t, dtype):
    """The offset [12] added to the start state of short problem (j, t); zeros when off."""
    lim = np.repeat([data.perturb_pos, data.perturb_angle, data.perturb_vel,
                     data.perturb_omega], 3)
    if not lim.any():
        return jnp.zeros(12, dtype)
    key = jax.random.fold_in(jax.random.fold_in(jax.random.key(data.seed + 7919), j), t)
    return jax.random.uniform(key, (12,), dtype, -1.0, 1.0) * jnp.asarray(lim, dtype)


def _perturbed(data: DataConfig) -> bool:
    return any(getattr(data, k) > 0 for k in ("perturb_pos", "perturb_angle", "perturb_vel",
                                               "perturb_omega"))


@functools.cache
def _gains_fn(st: Setup):
    """Per long trajectory: ((x0, v_cmd, xs, us), _) -> K [T, 12, 12], the feedback gains
    of its solution (one stop test and the final backward pass of a solve started at it:
    for long solutions read back from disk, which keeps no gains)."""
    d = st.data

    def one(args, _):
        x0, v_cmd, xs, us = args
        _, problem = _long_problem(st, x0, v_cmd)
        return solve(problem, xs[0], us, max_iterations=1, tolerance=d.tolerance).K

    return one


def _short_problem(ocp: OCPConfig, long, j, t, Ts):
    """The short OCP from knot t of long trajectory j: the long plan's footholds and
    contacts from knot t (its CoM plan is not needed), problem built from ``ocp``."""
    dtype = long["xs"].dtype
    plan = FootPlan(
        foot_pos=jax.lax.dynamic_slice_in_dim(long["foot_pos"][j], t, Ts),
        contact=jax.lax.dynamic_slice_in_dim(long["contact"][j], t, Ts),
        time_to_switch=jax.lax.dynamic_slice_in_dim(long["time_to_switch"][j], t, Ts),
        com_plan=None, vel_plan=None)
    us_warm = jax.lax.dynamic_slice_in_dim(long["us"][j], t, Ts)
    problem = problem_from_config(plan, long["v_cmd"][j], ocp, dtype=dtype)
    return problem, long["xs"][j, t], us_warm


def generation_problems(data: DataConfig, gait: GaitConfig, ocp: OCPConfig, j: int = 0,
                        t: int = 0):
    """(long, short): the OCPs generation poses for long trajectory ``j`` and its short
    problem from knot ``t``, built by the functions the batched solves use, without solving
    (inspection and tests: every setting of ``ocp`` reaches them). Under the dataset's
    dtype (``jax.enable_x64(data.x64)`` is the caller's)."""
    st = Setup.of(data, gait, ocp)
    dtype = jnp.float64 if data.x64 else jnp.float32
    x0, v_cmd = (jnp.asarray(a[j], dtype) for a in sample_long(data, st.ocp))
    plan, long_problem = _long_problem(st, x0, v_cmd)
    T = long_problem.horizon
    long = {"xs": jnp.zeros((1, T + 1, 12), dtype), "us": jnp.zeros((1, T, 12), dtype),
            "foot_pos": plan.foot_pos[None], "contact": plan.contact[None],
            "time_to_switch": plan.time_to_switch[None], "v_cmd": v_cmd[None]}
    short, _, _ = _short_problem(st.ocp, long, 0, t, st.short_knots)
    return long_problem, short


@functools.cache
def _short_fn(st: Setup):
    """Per short problem: (:class:`ShortInput`, long solutions) -> :class:`ShortResult`."""
    d = st.data
    Ts = st.short_knots

    def one(inp: ShortInput, long) -> ShortResult:
        j, t, us_given, start, budget = inp
        problem, x0, us_warm = _short_problem(st.ocp, long, j, t, Ts)
        feedback = None
        if "K" in long:  # off the optimum: the warm start tracks the long solution
            xs_ref = jax.lax.dynamic_slice_in_dim(long["xs"][j], t, Ts + 1)
            K = jax.lax.dynamic_slice_in_dim(long["K"][j - long["K_lo"]], t, Ts)
            feedback = (xs_ref, jnp.where(start == Start.WARM, K, 0.0))
        x0 = x0 + perturbation(d, j, t, x0.dtype)
        cold = gravity_compensation(problem.contact, problem.mass).astype(x0.dtype)
        us_init = jnp.where(start == Start.WARM, us_warm,
                            jnp.where(start == Start.COLD, cold, us_given))
        sol = solve(problem, x0, us_init, max_iterations=budget, tolerance=d.tolerance,
                    hessian=d.hessian, feedback=feedback, options=_solver_options(d))
        g, Vvv = value_targets(sol.Vx[1], sol.Vxx[1], sol.xs[1])
        v_cmd = long["v_cmd"][j]
        phi = features(x0, problem.foot_pos[0], problem.contact[0], v_cmd,
                       long["time_to_switch"][j, t])
        sample = {"features": phi, "g": g, "Vvv": Vvv, "x0": x0,
                  "foot_pos": problem.foot_pos[0], "contact": problem.contact[0],
                  "v_cmd": v_cmd, "iterations": sol.iterations, "cost": sol.cost}
        if d.store_expansion:
            sample.update(Vx1=sol.Vx[1], Vxx1=sol.Vxx[1], x1=sol.xs[1])
        finite = jnp.all(jnp.array([jnp.all(jnp.isfinite(v)) for k, v in sample.items()
                                    if k not in ("contact", "iterations")]))
        return ShortResult(sample=sample, ok=sol.converged & finite, status=sol.status,
                           us=sol.us)

    return one


def _rest_chunk(batch: int, chunk: int) -> int:
    """The batch of a continuation pass, whose first pass ran in chunks of ``chunk`` of at
    most ``batch``. On a CPU, where a problem in a batch costs what it costs alone, the
    first pass's: both passes share one compile. Elsewhere one fixed size per run (a
    quarter of ``batch``, at least 16): a large batch would run its few stragglers at
    the cost of all its members, and every shard's stragglers share one compile."""
    return chunk if jax.default_backend() == "cpu" else max(16, batch // 4)


def _cpu_batch() -> int:
    """Problems per solve call on a CPU (no device memory to size it by): small, so that
    a continuation pass of the same shape (:func:`_rest_chunk`) wastes little on padding."""
    return 16


def _first_pass(max_iterations: int, compaction: int) -> int:
    return max_iterations if compaction <= 0 else min(compaction, max_iterations)


def _merge(first: dict, second: dict, redo: np.ndarray) -> dict:
    """Write the second pass's results into the first's at ``redo``; iterations add up."""
    def put(a, b, path):
        a = a.copy()
        if path and path[-1] == "iterations":
            a[redo] = a[redo] + b
        else:
            a[redo] = b
        return a

    flat_a = jax.tree_util.tree_flatten_with_path(first)
    flat_b = jax.tree.leaves(second)
    leaves = [put(a, b, tuple(getattr(k, "key", k) for k in path))
              for (path, a), b in zip(flat_a[0], flat_b, strict=True)]
    return jax.tree.unflatten(flat_a[1], leaves)


def solve_long(data: DataConfig, gait: GaitConfig, ocp: OCPConfig, log=print, lo: int = 0,
               hi: int | None = None) -> dict:
    """Long problems [lo, hi) (default all), in batches: dict of NumPy arrays [hi - lo, ...].

    Straggler compaction: a first pass of ``compaction_iterations_long``; problems still at
    their iteration limit continue (warm-started from where they stopped) in a second,
    smaller batch, so one slow problem does not hold up a whole batch.
    """
    dtype = jnp.float64 if data.x64 else jnp.float32
    hi = data.num_long if hi is None else hi
    st = Setup.of(data, gait, ocp)
    x0, v_cmd = (a[lo:hi] for a in sample_long(data, st.ocp))
    batch = data.batch_long or auto_batch(
        _bytes_per_problem(st.long_knots, 8 if data.x64 else 4), _cpu_batch())
    first = _first_pass(data.max_iterations_long, data.compaction_iterations_long)
    batch = min(batch, bucket(data.num_long, batch))
    fn = _long_fn(st)
    parts = []
    t0 = time.perf_counter()
    for a in range(0, hi - lo, batch):  # batch shapes as for all N: one compilation
        b = min(a + batch, hi - lo)
        n = b - a
        inp = LongInput(jnp.asarray(x0[a:b], dtype), jnp.asarray(v_cmd[a:b], dtype),
                        jnp.zeros((n, st.long_knots, 12), dtype), jnp.zeros(n, bool),
                        jnp.full(n, first, jnp.int32))
        out = device_map(fn, inp, pad_to=batch, idle=_idle)
        redo = np.flatnonzero(out["status"] == Status.MAX_ITERATIONS)
        if redo.size and first < data.max_iterations_long:
            inp2 = LongInput(inp.x0[redo], inp.v_cmd[redo], out["us"][redo],
                             np.ones(redo.size, bool),
                             np.full(redo.size, data.max_iterations_long - first, np.int32))
            out = _merge(out, _map_chunked(fn, inp2, (), _rest_chunk(batch, batch),
                                           idle=_idle), redo)
        parts.append(out)
        rate = b / (time.perf_counter() - t0)
        log(f"[datagen] long problems {b}/{hi - lo} ({rate:.1f}/s), converged "
            f"{np.mean(np.concatenate([p['converged'] for p in parts])):.1%}, "
            f"{redo.size} continued past {first} iterations")
    long = {k: np.concatenate([p[k] for p in parts]) for k in parts[0] if k != "status"}
    long["x0"], long["v_cmd"] = x0.astype(long["xs"].dtype), v_cmd.astype(long["xs"].dtype)
    return long


def short_starts(data: DataConfig, knots: int, traj: np.ndarray):
    """The short problems of long trajectories ``traj``: (trajectory ids, start knots, how
    many per trajectory), among each one's first ``knots``. Every ``knot_stride``-th knot
    from 0; staggered (``knot_stagger``), trajectory j adds ``j mod knot_stride`` and each
    takes ``knots // knot_stride``, so that every start stays among the first ``knots``."""
    s = data.knot_stride
    n = knots // s if data.knot_stagger else -(-knots // s)
    js = np.repeat(traj, n)
    ts = np.tile(np.arange(n) * s, traj.size)
    return js, (ts + js % s if data.knot_stagger else ts), n


def solve_shard(data: DataConfig, gait: GaitConfig, ocp: OCPConfig, long: dict, lo: int,
                hi: int, log=None, cold_probe: int = 0):
    """Short solves from long trajectories [lo, hi): (samples dict, counts dict).

    Long trajectories that did not converge start no short problems; their knots count as
    failures. Stragglers are compacted as in :func:`solve_long`. ``log``: a line per batch
    of the first pass (rate, ETA) where the shard takes more than one.

    ``cold_probe``: the first ``cold_probe`` problems are also solved from a cold start
    (gravity compensation), in the same batches (no compile of their own), to measure what
    the warm start saves; the counts then hold ``warm_start``: ``n`` (problems converged both
    ways) and the mean iterations of either start over them. The cold solves store nothing.
    """
    st = Setup.of(data, gait, ocp)
    Ts = st.short_knots
    ok_long = np.asarray(long["converged"][lo:hi])
    js, ts, K = short_starts(data, st.sample_knots, np.arange(lo, hi)[ok_long])
    n, m = js.size, min(cold_probe, js.size)
    attempted = (hi - lo) * K
    counts = {"attempted": attempted, "failed": attempted, "samples": 0,
              "failed_long": int((~ok_long).sum())}
    if cold_probe:
        counts["warm_start"] = {"n": 0}
    if n == 0:
        return {}, counts
    js_all, ts_all = np.concatenate([js, js[:m]]), np.concatenate([ts, ts[:m]])
    starts = np.concatenate([np.full(n, Start.WARM), np.full(m, Start.COLD)])
    batch = data.batch_short or auto_batch(_bytes_per_problem(Ts, 8 if data.x64 else 4),
                                           _cpu_batch())
    dev_long = {k: jnp.asarray(long[k]) for k in ("xs", "us", "foot_pos", "contact",
                                                   "time_to_switch", "v_cmd")}
    if _perturbed(data):
        # The gains of this shard's long solutions (in memory only, [n, T, 12, 12]): a
        # perturbed start rolls out along the long solution instead of drifting off it
        # open loop (a few iterations instead of about as many as a cold start).
        sl = slice(int(js.min()), int(js.max()) + 1)  # the long trajectories used
        K = long["K"][sl] if "K" in long else _map_chunked(_gains_fn(st), (
            long["x0"][sl], long["v_cmd"][sl], long["xs"][sl], long["us"][sl]), (),
            min(sl.stop - sl.start, 64))
        dev_long["K"], dev_long["K_lo"] = jnp.asarray(K), jnp.asarray(sl.start)
    first = _first_pass(data.max_iterations_short, data.compaction_iterations)
    dtype = dev_long["xs"].dtype
    chunk = min(batch, bucket(js_all.size, batch))
    # First pass from the long solution (or gravity compensation: the probe's cold starts).
    fn = _short_fn(st)
    inp = ShortInput(js_all, ts_all, np.zeros((js_all.size, Ts, 12), dtype), starts,
                     np.full(js_all.size, first, np.int32))
    out = _map_chunked(fn, inp, dev_long, chunk,
                       _progress_line(log, f"short problems of shard [{lo}, {hi})"), _idle)
    # Stragglers of the whole shard continue together, warm-started where they stopped.
    redo = np.flatnonzero(out.status == Status.MAX_ITERATIONS)
    if redo.size and first < data.max_iterations_short:
        inp2 = ShortInput(inp.j[redo], inp.t[redo], out.us[redo],
                          np.full(redo.size, Start.GIVEN),
                          np.full(redo.size, data.max_iterations_short - first, np.int32))
        more = _map_chunked(fn, inp2, dev_long, _rest_chunk(batch, chunk), idle=_idle)
        out = _merge(out, more, redo)
    iterations, ok = out.sample["iterations"], out.ok
    if cold_probe:
        both = ok[:m] & ok[n:]
        counts["warm_start"] = {"n": int(both.sum())}
        if both.any():
            counts["warm_start"].update(
                warm_mean_iterations=float(iterations[:m][both].mean()),
                cold_mean_iterations=float(iterations[n:][both].mean()))
    s = {k: v[:n] for k, v in out.sample.items()}
    ok = ok[:n]
    s["traj_id"], s["knot"] = js.astype(np.int32), ts.astype(np.int32)
    s = {k: v[ok] for k, v in s.items()}
    s["contact"] = s["contact"].astype(bool)
    s["iterations"] = s["iterations"].astype(np.int32)
    n_ok = int(ok.sum())
    counts.update(failed=attempted - n_ok, samples=n_ok,
                  mean_iterations=float(s["iterations"].mean()) if n_ok else float("nan"))
    return s, counts
