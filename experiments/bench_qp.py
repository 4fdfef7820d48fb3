"""Benchmark of the one-step force QP (DESIGN §6): accuracy against a KKT-certified float64
reference; single-solve CPU latency of our solvers (alone and with the committed trot
ValueNet's forward pass in the same jitted call, weights bound as constants as a controller
binds them) beside DAQP, ProxQP and OSQP on the same instances (re-used solver objects), cold
and warm-started, interleaved so that all share the machine's noise; the ValueNet forward on
its own; batched throughput.

    python experiments/bench_qp.py --n 100 --batch 256 4096 --out experiments/results/x.json

Latency runs with JAX's synchronous CPU dispatch (``--dispatch sync``, the setting for a
controller that calls one solve per control step and waits for it, as the C solvers do); a
second process repeats the JAX-vs-ProxQP latencies with JAX's default asynchronous dispatch
(``async_dispatch`` in the JSON). Three interleavings are reported: ``per_call`` (the
solvers take turns call by call: every call starts with caches the other 17 callables
used, which inflates every call, JAX's longer dispatch path most), ``sequences`` (each
solver runs a whole 25-step control sequence, new data every call, as a controller calls
it, then the next solver's turn) and ``blocks`` (each solver solves an instance 5 times in
a row, the first discarded).
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import jax
import jax.numpy as jnp
import numpy as np

# vnqp is imported inside the functions, after main() has set the dispatch mode: importing
# it starts JAX's CPU backend, after which jax_cpu_enable_async_dispatch no longer takes
# effect (docs/results.md, "Force-QP latency on one CPU core").
JAX_SOLVERS = ("active_set", "ipm", "ipm_lapack", "jaxopt")
NET_DIR = os.path.join(os.path.dirname(__file__), "..", "vnqp", "assets", "valuenet", "trot")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=300, help="random instances for accuracy")
    ap.add_argument("--seqs", type=int, default=8, help="control sequences for latency")
    ap.add_argument("--steps", type=int, default=25, help="steps per control sequence")
    ap.add_argument("--rounds", type=int, default=6, help="interleaved passes over them")
    ap.add_argument("--batch", type=int, nargs="*", default=[4096], help="batched sizes")
    ap.add_argument("--jaxopt-batch-max", type=int, default=4096,
                    help="skip jaxopt in batches larger than this")
    ap.add_argument("--x64", action="store_true", help="float64 instead of float32")
    ap.add_argument("--dispatch", choices=("sync", "async"), default="sync",
                    help="JAX CPU dispatch for the latency runs")
    ap.add_argument("--batched-only", action="store_true",
                    help="only the batched throughput (no C solvers needed: GPU machines)")
    ap.add_argument("--latency-only", action="store_true",
                    help="only JAX-vs-ProxQP latency (the async-dispatch subprocess)")
    ap.add_argument("--no-async-run", action="store_true",
                    help="skip the second, async-dispatch process")
    ap.add_argument("--only", default=None,
                    help="with --latency-only: time this one callable alone (a process each)")
    ap.add_argument("--batched-timeout", type=float, default=600,
                    help="seconds for one solver's batched run (its own process)")
    ap.add_argument("--batched-one", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--out", default="experiments/results/bench_qp_cpu.json")
    a = ap.parse_args()
    # The batched runs are child processes (batched()); a parent that preallocated 75 % of
    # a GPU's memory left them out of memory (H100, 2026-12-24). Set before JAX's backend
    # starts; the children inherit it.
    os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
    jax.config.update("jax_enable_x64", a.x64)
    jax.config.update("jax_cpu_enable_async_dispatch", a.dispatch == "async")
    dtype = np.float64 if a.x64 else np.float32
    from vnqp.benchmarking import environment
    from vnqp.qp import ForceQPParams
    from vnqp.qp import testing as T

    inst = T.random_instances(a.n, seed=123, dtype=dtype)
    seqs = [T.control_sequence(a.steps, seed=1000 + k, dtype=dtype) for k in range(a.seqs)]
    seq = T.Instances(*(np.concatenate([getattr(q, f) for q in seqs]) for f in T.Instances._fields))
    params = ForceQPParams(solver="active_set")  # the other solvers by solver=
    if a.batched_one is not None:  # one batched run, in a process of its own (batched())
        print(json.dumps(batched_one(a.batched_one, a.batch[0], inst, params)))
        return
    out = {**environment(), "dtype": np.dtype(dtype).name,
           "accuracy_instances": f"testing.random_instances({a.n}, seed=123): cond(H) ≤ 1e4, "
                                 "2–4 feet in contact",
           "latency_instances": f"{a.seqs} testing.control_sequence({a.steps}, seed=1000+k): "
                                "slowly drifting instances, as successive control steps",
           "jax_cpu_dispatch": a.dispatch, "xla_flags": os.environ.get("XLA_FLAGS", "")}
    out["versions"]["daqp"] = _version("daqp")
    out["load_average_at_start"] = os.getloadavg()
    if a.latency_only:
        out["latency"] = latency(a, seq, params, short=True)
    elif not a.batched_only:
        # Latency first: after a batched (vmapped) solve in the same process single solves
        # measured slower, and a controller's process runs none.
        out["latency"] = latency(a, seq, params)
        out["valuenet_forward"] = valuenet_forward(a, out["latency"])
        out["accuracy"] = accuracy(inst, params)
        out["accuracy_latency_instances"] = accuracy(seq, params, jax_solvers=("active_set",))
        if a.dispatch == "sync" and not a.no_async_run:
            out["async_dispatch"] = async_run(a)
            out["isolated"] = isolated_run(a)
        out["checks"] = checks(out)
    out["load_average_after_latency"] = os.getloadavg()
    if not a.latency_only:
        out["batched"] = batched(a)
    os.makedirs(os.path.dirname(os.path.abspath(a.out)), exist_ok=True)
    with open(a.out, "w") as fh:
        json.dump(out, fh, indent=1)
    print(json.dumps(out, indent=1))


def _version(pkg):
    import importlib.metadata

    try:
        return importlib.metadata.version(pkg)
    except importlib.metadata.PackageNotFoundError:
        return None


# ------------------------------------------------------------------------------ accuracy
def accuracy(inst, params, jax_solvers=JAX_SOLVERS):
    """Max / p99 force error [N] against certified references and iteration counts."""
    from vnqp.qp import solve_force_qp
    from vnqp.qp import testing as T

    x_ref, certified, _ = T.reference_batch(inst)
    res = {"reference_certified": int(certified.sum()), "instances": len(x_ref)}
    args = [jnp.asarray(getattr(inst, k)) for k in inst._fields]
    for s in jax_solvers:
        r = jax.jit(jax.vmap(lambda *x, s=s: solve_force_qp(*x, params, solver=s)))(*args)
        err = np.abs(np.asarray(r.forces, np.float64) - x_ref).max(axis=1)
        res[s] = {"max_force_err_N": float(err.max()), "p99_force_err_N":
                  float(np.quantile(err, 0.99)), "iterations_median":
                  float(np.median(r.iterations)), "iterations_max": int(np.max(r.iterations)),
                  "solved": int(np.sum(np.asarray(r.status) == 0))}
        if s == "active_set":
            w = jax.jit(jax.vmap(lambda *x: solve_force_qp(*x[:-1], params, active0=x[-1])))(
                *args, r.active)
            res[s]["warm_iterations_median"] = float(np.median(w.iterations))
            res[s]["warm_max_force_diff_to_cold_N"] = float(np.abs(w.forces - r.forces).max())
    refs = _references(inst)
    for name in ("daqp", "proxqp", "osqp"):
        err = np.array([np.abs(refs[name](i, "cold") - x_ref[i]).max()
                        for i in range(len(x_ref))])
        res[name] = {"max_force_err_N": float(err.max()),
                     "p99_force_err_N": float(np.quantile(err, 0.99))}
    return res


# ----------------------------------------------------------------------- C-solver calls
WARM = ("cold", "warm", "warm_prev")  # none; the instance's own solution; the previous step's


def _proxqp_solver(P, q, G, h, row_mask, eps=1e-9):
    """A dense ProxQP object, initialised (infeasibility tolerances 1e-12)."""
    from proxsuite import proxqp

    qp = proxqp.dense.QP(12, 0, 24)
    qp.settings.eps_abs = eps
    qp.settings.eps_rel = 0.0
    qp.settings.eps_primal_inf = 1e-12
    qp.settings.eps_dual_inf = 1e-12
    qp.settings.verbose = False
    qp.init(P, q, None, None, G, np.full(24, -1e20), np.where(row_mask, h, 1e20))
    return qp


def _references(inst, prev=None):
    """Re-used DAQP, ProxQP and OSQP objects: ``f(i, warm) -> x`` (P, q, bounds updated per
    call). ``warm``: "cold"; "warm" from instance i's own solution; "warm_prev" from that of
    instance ``prev[i]`` (the previous control step; cold where prev[i] < 0). DAQP warm-starts
    from an active set (its sense flags), ProxQP from a primal–dual point (WARM_START); OSQP
    is only run as configured (it warm-starts from its previous solve, its default)."""
    import daqp
    from proxsuite import proxqp

    from vnqp.qp import testing as T

    n = inst.g.shape[0]
    prev = np.full(n, -1) if prev is None else prev
    data = [T.qp_data_np(inst, i) for i in range(n)]
    P, q, G, h, rm, _, _ = data[0]
    # one object per kind of start, so that no start inherits another's state
    dq, px = {}, {}
    for w in WARM:
        dq[w] = daqp.Model()
        dq[w].setup(P, q, G, np.where(rm, h, 1e30), np.full(24, -1e30))
        px[w] = _proxqp_solver(P, q, G, h, rm, eps=1e-9)
        if w != "cold":
            px[w].settings.initial_guess = proxqp.InitialGuess.WARM_START
    os_ = T.osqp_solver(P, q, G, h, rm, eps=1e-9)
    no_sense = np.zeros(24, np.int32)
    sense, primal, dual = [], [], []
    for P, q, _, h, rm, _, _ in data:
        dq["cold"].update(H=P, f=q, bupper=np.where(rm, h, 1e30), sense=no_sense)
        _, _, _, info = dq["cold"].solve()
        sense.append(np.where(np.abs(info["lam"]) > 0, 1, 0).astype(np.int32))
        px["cold"].update(H=P, g=q, u=np.where(rm, h, 1e20))
        px["cold"].solve()
        primal.append(px["cold"].results.x.copy())
        dual.append(px["cold"].results.z.copy())

    def source(i, warm):
        return {"cold": -1, "warm": i, "warm_prev": prev[i]}[warm]

    def run_daqp(i, warm):
        P, q, _, h, rm, _, _ = data[i]
        j = source(i, warm)
        dq[warm].update(H=P, f=q, bupper=np.where(rm, h, 1e30),
                        sense=sense[j] if j >= 0 else no_sense)
        return dq[warm].solve()[0]

    def run_proxqp(i, warm):
        P, q, _, h, rm, _, _ = data[i]
        j = source(i, warm)
        s = px[warm]
        s.update(H=P, g=q, u=np.where(rm, h, 1e20))
        if j >= 0:
            s.solve(primal[j], None, dual[j])
        else:
            s.solve()
        return s.results.x

    def run_osqp(i, warm):
        P, q, _, h, rm, _, _ = data[i]
        os_.update(Px=T.triu_csc(P).data, q=q, u=np.where(rm, h, np.inf))
        return os_.solve(raise_error=False).x

    return {"daqp": run_daqp, "proxqp": run_proxqp, "osqp": run_osqp}


# ------------------------------------------------------------------------------- latency
def _stats(samples):
    v = 1e6 * np.asarray(samples)
    return {"median_us": float(np.median(v)), "p99_us": float(np.quantile(v, 0.99)),
            "samples": int(v.size)}


def _interleave(calls, n, rounds, block=1, seed=0):
    """Medians/p99s of ``calls[name](i)``, the solvers taking turns in a shuffled order (per
    call, or in blocks of ``block`` solves of one instance whose first is discarded)."""
    samples = {k: [] for k in calls}
    rng = np.random.default_rng(seed)
    names = list(calls)
    for _ in range(rounds):
        for i in range(n):
            for k in rng.permutation(names):
                f = calls[k]
                for r in range(block):
                    t = time.perf_counter()
                    f(i)
                    dt = time.perf_counter() - t
                    if block == 1 or r:
                        samples[k].append(dt)
    return {k: _stats(v) for k, v in samples.items()}


def _interleave_sequences(calls, n, steps, rounds, seed=0):
    """Medians/p99s of ``calls[name](i)`` where each solver runs a whole control sequence
    (``steps`` consecutive instances, as a controller calls it once per control step) before
    the next solver's turn; the solvers take turns per sequence in a shuffled order."""
    samples = {k: [] for k in calls}
    rng = np.random.default_rng(seed)
    names = list(calls)
    for _ in range(rounds):
        for s0 in range(0, n, steps):
            for k in rng.permutation(names):
                f = calls[k]
                for i in range(s0, min(s0 + steps, n)):
                    t = time.perf_counter()
                    f(i)
                    samples[k].append(time.perf_counter() - t)
    return {k: _stats(v) for k, v in samples.items()}


def _lean(res):
    """What a controller keeps from a solve: forces, status, the next warm start."""
    return res.forces, res.status, res.active


def _ratios(m):
    """Median ratios of our calls to ProxQP's and DAQP's with the same kind of warm start."""
    out = {}
    for k in m:
        w = next((w for w in WARM[::-1] if k.endswith("_" + w)), None)
        if w is None or k.startswith(("proxqp", "daqp")):
            continue
        for ref in ("proxqp", "daqp"):
            if f"{ref}_{w}" in m and (ref == "proxqp" or k.startswith("active_set")):
                out[f"{k}/{ref}_{w}"] = m[k]["median_us"] / m[f"{ref}_{w}"]["median_us"]
    return out


def latency(a, inst, params, short=False):
    from vnqp.qp import ForceQPResult, ForceQPSolver, solve_force_qp
    from vnqp.valuenet import load_checkpoint, make_predict, predict

    n = inst.g.shape[0]
    steps = a.steps
    prev = np.where(np.arange(n) % steps == 0, -1, np.arange(n) - 1)
    args = [[jnp.asarray(getattr(inst, k)[i]) for k in inst._fields] for i in range(n)]
    net = load_checkpoint(NET_DIR).params
    phi = [jnp.asarray(p, args[0][0].dtype)
           for p in np.random.default_rng(0).normal(size=(n, net.feature_dim))]

    def qp(*x, s="active_set"):
        return solve_force_qp(*x, params, solver=s)

    def qp_warm(*x):
        return solve_force_qp(*x[:-1], params, active0=x[-1])

    def with_net(phi, g, H, v, com, feet, contact, *active0):
        g_net, vvv = predict(net, phi)  # the same call: ValueNet forward + QP
        g, H = g + 0.0 * g_net, H + 0.0 * vvv  # (the instance's g, H: the same QP as above)
        return _lean(solve_force_qp(g, H, v, com, feet, contact, params,
                                    active0=active0[0] if active0 else None))

    jit = {"full": jax.jit(qp), "full_warm": jax.jit(qp_warm),
           "lean": jax.jit(lambda *x: _lean(qp(*x))),
           "lean_warm": jax.jit(lambda *x: _lean(qp_warm(*x))), "net": jax.jit(with_net),
           "net_alone": make_predict(net),
           "floor": jax.jit(lambda g, H, v, c, f, m: ForceQPResult(
               jnp.concatenate([g, v]), m.sum().astype(jnp.int32), g[0],
               m.sum().astype(jnp.int32), v[0], jnp.repeat(m, 6))),
           "trivial": jax.jit(lambda x: x + 1)}
    own = [jit["full"](*x).active for x in args]
    warm = {"warm": own, "warm_prev": [own[j] if j >= 0 else jnp.zeros(24, bool) for j in prev]}

    def timed(f, *x):
        """call i: f on the i-th entry of each argument list, waited for."""
        return lambda i: jax.block_until_ready(f(*(y[i] for y in x)))

    args_t = _transpose(args)
    calls = {"active_set_cold": timed(jit["full"], *args_t),
             "active_set_lean_cold": timed(jit["lean"], *args_t),
             "valuenet_qp_cold": timed(jit["net"], phi, *args_t)}
    for w, a0 in warm.items():
        calls[f"active_set_{w}"] = timed(jit["full_warm"], *args_t, a0)
        calls[f"active_set_lean_{w}"] = timed(jit["lean_warm"], *args_t, a0)
        calls[f"valuenet_qp_{w}"] = timed(jit["net"], phi, *args_t, a0)
    # the re-used solver object (vnqp.qp.ForceQPSolver): numpy in, numpy out, one buffer each
    # way; warm starts passed explicitly, the same as the rows above
    nargs = _transpose([[np.asarray(getattr(inst, k)[i]) for k in inst._fields]
                        for i in range(n)])
    obj = ForceQPSolver(params, dtype=args[0][0].dtype, warm_start=False)
    calls["active_set_object_cold"] = lambda i: obj.solve(*(y[i] for y in nargs))
    for w, a0 in warm.items():
        a0n = [np.asarray(a) for a in a0]
        calls[f"active_set_object_{w}"] = lambda i, a0n=a0n: obj.solve(
            *(y[i] for y in nargs), active0=a0n[i])
    calls["valuenet_alone"] = timed(jit["net_alone"], phi)
    calls["jax_floor_6in_6out"] = timed(jit["floor"], *args_t)
    calls["trivial_jit"] = timed(jit["trivial"], args_t[0])
    refs = _references(inst, prev)
    for name in ("daqp", "proxqp"):
        for w in WARM:
            calls[f"{name}_{w}"] = lambda i, f=refs[name], w=w: f(i, w)
    # The slower references run in a group of their own: their thread pools (LAPACK/Eigen
    # workers that spin after a call) slow down whatever runs next on a 2-core machine.
    others = {"active_set_cold": calls["active_set_cold"], "proxqp_cold": calls["proxqp_cold"]}
    if not short:
        others["osqp_cold"] = lambda i, f=refs["osqp"]: f(i, "cold")
        for s in JAX_SOLVERS[1:]:
            others[s + "_cold"] = timed(jax.jit(lambda *x, s=s: qp(*x, s=s)), *args_t)
    if a.only is not None:  # one callable alone in this process (isolated_run)
        calls, others = {a.only: calls[a.only]}, {}
    for f in list(calls.values()) + list(others.values()):  # compile and warm up
        f(0)
        f(1 % n)
    res = {"per_call": _interleave(calls, n, a.rounds),
           "sequences": _interleave_sequences(calls, n, steps, max(1, a.rounds // 2))}
    if not short:
        res["blocks"] = _interleave(calls, n, max(1, a.rounds // 3), block=5)
        res["other_solvers_per_call"] = _interleave(others, n, max(1, a.rounds // 3))
    for mode in list(res):
        res[mode + "_ratios"] = _ratios(res[mode])
    res["iterations"] = {
        "active_set_cold_median": float(np.median([int(jit["full"](*x).iterations)
                                                   for x in args])),
        "active_set_warm_prev_median": float(np.median(
            [int(jit["full_warm"](*x, w).iterations) for x, w in zip(args, warm["warm_prev"],
                                                                        strict=True)])),
        "active_set_warm_median": float(np.median(
            [int(jit["full_warm"](*x, w).iterations) for x, w in zip(args, own, strict=True)]))}
    res["notes"] = ("*_cold: no warm start; *_warm: from the instance's own solution (ours: "
                    "its active set; ProxQP: WARM_START with its primal-dual solution; DAQP: "
                    "sense flags from its active set); *_warm_prev: the same from the previous "
                    "step of the control sequence (cold at a sequence's first step), what a "
                    "controller carries. osqp_cold: re-used object, warm-starting from its "
                    "previous solve (its default). *_lean: the jitted call returns (forces, "
                    "status, active), what a controller keeps, instead of the 6-array "
                    "ForceQPResult. *_object_*: vnqp.qp.ForceQPSolver, the re-used solver object "
                    "(numpy inputs packed into one buffer, one result buffer unpacked, the "
                    "whole ForceQPResult). jax_floor_6in_6out: an empty jitted call with "
                    "solve_force_qp's 6 inputs and 6 outputs (JAX's own dispatch cost). "
                    "valuenet_qp_*: ValueNet forward + QP in one jitted call, lean outputs. "
                    "other_solvers_per_call: the interior point, jaxopt and OSQP, interleaved "
                    "with ProxQP and active_set apart from the main group (their worker "
                    "threads would slow the calls after them).")
    return res


def _transpose(args):
    """[instance][field] -> [field][instance]."""
    return [list(col) for col in zip(*args, strict=True)]


def valuenet_forward(a, lat):
    """The committed trot ValueNet's forward pass on its own: weights bound as constants
    (make_predict) vs passed as arguments, and what fusing it with the QP adds."""
    from vnqp.valuenet import load_checkpoint, make_predict, predict

    net = load_checkpoint(NET_DIR).params
    phi = jnp.asarray(np.random.default_rng(0).normal(size=net.feature_dim), jnp.float32)
    as_const = make_predict(net)
    as_args = jax.jit(predict)
    res = {}
    for name, f in (("weights_as_constants", lambda: as_const(phi)),
                    ("weights_as_arguments", lambda: as_args(net, phi))):
        f()
        ts = []
        for _ in range(300):
            t = time.perf_counter()
            jax.block_until_ready(f())
            ts.append(time.perf_counter() - t)
        res[name] = _stats(ts)
    pc = lat["per_call"]
    res["fused_call_minus_qp_alone_us"] = (pc["valuenet_qp_cold"]["median_us"]
                                           - pc["active_set_lean_cold"]["median_us"])
    res["network"] = (f"committed trot ValueNet {net.config.depth}x{net.config.width} "
                      f"{net.config.activation}, φ [{net.feature_dim}], float32")
    return res


def checks(out):
    """The issue's acceptance numbers, from this run."""
    res = {}
    for mode in ("per_call", "sequences", "blocks"):
        m = out["latency"][mode]
        for w in WARM:
            for k in ("active_set", "active_set_lean", "active_set_object"):
                res[f"{k}_{w}_below_proxqp_{w}_{mode}"] = bool(
                    m[f"{k}_{w}"]["median_us"] < m[f"proxqp_{w}"]["median_us"])
    for mode in ("per_call", "sequences"):
        for w in WARM:
            res[f"valuenet_qp_{w}_le_100us_{mode}"] = bool(
                out["latency"][mode][f"valuenet_qp_{w}"]["median_us"] <= 100.0)
    iso = out.get("isolated", {})
    for w in WARM:
        for k in ("active_set_lean", "active_set_object"):
            if f"{k}_{w}" in iso and f"proxqp_{w}" in iso:
                res[f"{k}_{w}_below_proxqp_{w}_isolated"] = bool(
                    iso[f"{k}_{w}"]["median_us"] < iso[f"proxqp_{w}"]["median_us"])
        if f"valuenet_qp_{w}" in iso:
            res[f"valuenet_qp_{w}_le_100us_isolated"] = bool(
                iso[f"valuenet_qp_{w}"]["median_us"] <= 100.0)
    tol = 1e-6 if out["dtype"] == "float64" else 1e-3
    res["active_set_within_tolerance"] = bool(
        out["accuracy"]["active_set"]["max_force_err_N"] <= tol)
    return res


def async_run(a):
    """The JAX-vs-ProxQP latencies again, in a process with JAX's default async dispatch."""
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "async.json")
        cmd = [sys.executable, os.path.abspath(__file__), "--latency-only", "--dispatch",
               "async", "--seqs", str(a.seqs), "--steps", str(a.steps), "--rounds",
               str(max(1, a.rounds // 2)), "--out", path] + (["--x64"] if a.x64 else [])
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
        with open(path) as fh:
            lat = json.load(fh)["latency"]
    return {k: lat[k] for k in ("per_call", "per_call_ratios", "sequences", "sequences_ratios")}


ISOLATED = ("active_set_lean_cold", "active_set_lean_warm_prev", "active_set_object_cold",
            "active_set_object_warm_prev", "active_set_object_warm", "valuenet_qp_warm_prev",
            "valuenet_alone", "trivial_jit", "daqp_cold", "proxqp_cold", "proxqp_warm_prev",
            "proxqp_warm")


def isolated_run(a):
    """Each of ``ISOLATED`` timed alone in a process of its own, over the control sequences
    (as a controller process that runs only that solver), beside the in-process
    interleavings of all 18 callables."""
    res = {}
    with tempfile.TemporaryDirectory() as d:
        for name in ISOLATED:
            path = os.path.join(d, f"{name}.json")
            cmd = [sys.executable, os.path.abspath(__file__), "--latency-only", "--only", name,
                   "--seqs", str(a.seqs), "--steps", str(a.steps), "--rounds", str(a.rounds),
                   "--out", path] + (["--x64"] if a.x64 else [])
            subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL,
                           stderr=subprocess.DEVNULL)
            with open(path) as fh:
                res[name] = json.load(fh)["latency"]["sequences"][name]
    for w in WARM:
        for k in ("active_set_lean", "active_set_object", "valuenet_qp"):
            if f"{k}_{w}" in res and f"proxqp_{w}" in res:
                res[f"{k}_{w}/proxqp_{w}"] = (res[f"{k}_{w}"]["median_us"]
                                             / res[f"proxqp_{w}"]["median_us"])
    return res


# ------------------------------------------------------------------------------- batched
def batched(a):
    """Batched (vmap) solves per second at the ``--batch`` sizes on device 0, each (solver,
    size) in a process of its own with a time limit: on XLA:CPU (jaxlib 0.10.2) the vmapped
    ``ipm_lapack`` hangs in some calls at batch 4096 (docs/results.md, "A hang of the batched
    interior point on CPU"), recorded here as ``hung`` instead of stalling the benchmark."""
    res = {}
    for n in a.batch:
        small = n <= a.jaxopt_batch_max
        names = JAX_SOLVERS if small else ("active_set", "ipm", "ipm_lapack")
        for solver in ("active_set_nofallback",) + names:
            cmd = [sys.executable, os.path.abspath(__file__), "--batched-one", solver,
                   "--batch", str(n), "--n", str(a.n)] + (["--x64"] if a.x64 else [])
            try:
                out = subprocess.run(cmd, capture_output=True, text=True,
                                     timeout=a.batched_timeout)
                line = [x for x in out.stdout.splitlines() if x.startswith("{")]
                res[f"{solver}_{n}"] = (json.loads(line[-1]) if out.returncode == 0 and line
                                        else {"failed": out.stderr[-500:]})
            except subprocess.TimeoutExpired:
                res[f"{solver}_{n}"] = {"hung": True, "timeout_s": a.batched_timeout}
            print(f"batched {solver} {n}: {res[f'{solver}_{n}']}", file=sys.stderr, flush=True)
    return res


def batched_one(solver, n, inst, params):
    """One solver's batched throughput at batch n (first call compiles; mean of the next
    three, one for jaxopt)."""
    from vnqp.qp import solve_force_qp
    from vnqp.qp import testing as T

    big = T.Instances(*(np.resize(arr, (n, *arr.shape[1:])) for arr in inst))
    bargs = [jnp.asarray(getattr(big, k)) for k in big._fields]
    s = solver.replace("_nofallback", "")
    pb = params.replace(fallback=solver == s)
    fb = jax.jit(jax.vmap(lambda *x: solve_force_qp(*x, pb, solver=s)))
    jax.block_until_ready(fb(*bargs))
    t = time.perf_counter()
    reps = 1 if solver == "jaxopt" else 3
    for _ in range(reps):
        jax.block_until_ready(fb(*bargs))
    dt = (time.perf_counter() - t) / reps
    return {"seconds": dt, "solves_per_s": n / dt}


if __name__ == "__main__":
    main()
