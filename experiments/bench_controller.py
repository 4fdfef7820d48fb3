"""Single-robot control-step latency of the public controller on CPU (``Controller.step``:
qpos / qvel in, actuator commands out, one jitted call), with baselines measured in the same
run: a trivial jitted call, the bare :func:`vnqp.sim.controller.step` (estimate given, no
mapping), and the pieces (estimate from vnqp's MJX model, ValueNet, force QP).

    python experiments/bench_controller.py --calls 2000 --gait trot
    python experiments/bench_controller.py --dispatch sync   # synchronous CPU dispatch

The inputs are a recorded MuJoCo C closed loop (``--record`` s of trotting at ``--vx``), so
contacts and QP work are those of walking; each pass restarts the controller at the first
state and feeds its state back, as in the loop. Variants run round-robin in blocks of
``--block`` calls so that they share the machine's load alike.
"""

import argparse
import importlib.util
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

# vnqp is imported in main(), after the dispatch mode is set: importing it starts JAX's
# backend, after which jax_cpu_enable_async_dispatch no longer takes effect.

HERE = os.path.dirname(os.path.abspath(__file__))


def _record(ctrl, seconds, v_cmd):
    spec = importlib.util.spec_from_file_location("mcl", os.path.join(HERE, "mujoco_c_loop.py"))
    mcl = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mcl)
    import mujoco

    from vnqp.robot import load_model

    model = load_model()
    d = mujoco.MjData(model)
    d.qpos[:] = ctrl.standing_qpos
    mujoco.mj_forward(model, d)
    state = ctrl.init(d.qpos, d.qvel, v_cmd)
    qs, vs = [], []
    for _ in range(int(round(seconds / ctrl.dt))):
        qs.append(d.qpos.copy())
        vs.append(d.qvel.copy())
        state, u, _ = ctrl.step(state, d.qpos, d.qvel, v_cmd)
        d.ctrl[:] = np.asarray(u)
        for _ in range(2):
            mujoco.mj_step(model, d)
    return np.asarray(qs), np.asarray(vs)


def _stats(times):
    t = 1e6 * np.asarray(times)
    return {"median_us": float(np.median(t)), "p99_us": float(np.percentile(t, 99)),
            "p90_us": float(np.percentile(t, 90)), "min_us": float(t.min()), "calls": t.size}


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--gait", default="trot")
    ap.add_argument("--calls", type=int, default=2000, help="timed calls per variant")
    ap.add_argument("--block", type=int, default=100)
    ap.add_argument("--warmup", type=int, default=100)
    ap.add_argument("--record", type=float, default=1.0, help="seconds of recorded walking")
    ap.add_argument("--vx", type=float, default=0.3)
    ap.add_argument("--dispatch", choices=("async", "sync"), default="async",
                    help="JAX's CPU dispatch: async (JAX's default) or sync "
                         "(jax_cpu_enable_async_dispatch=False, for a real-time loop that "
                         "waits for every result anyway; docs/controller.md)")
    ap.add_argument("--out", default=os.path.join(HERE, "results", "bench_controller_cpu.json"))
    a = ap.parse_args(argv)
    jax.config.update("jax_cpu_enable_async_dispatch", a.dispatch == "async")
    from vnqp import Controller
    from vnqp.benchmarking import environment, write_json
    from vnqp.qp import solve_force_qp
    from vnqp.sim import controller as ctl

    load0 = os.getloadavg()
    v_cmd = np.array([a.vx, 0.0])
    ctrl = Controller.load(a.gait)
    qs, vs = _record(ctrl, a.record, v_cmd)
    T = len(qs)
    dtype = ctrl.dtype
    # Device arrays per state (indexing a stacked device array would time a gather too).
    qj = [jnp.asarray(q, dtype) for q in qs]
    vj = [jnp.asarray(v, dtype) for v in vs]
    jax.block_until_ready((qj, vj))
    cmd_j = jnp.asarray(v_cmd, dtype)
    ks = [jnp.int32(k) for k in range(T)]

    # Per-state inputs of the pieces, from one pass of the loop.
    ests = [ctrl.estimate(qj[k], vj[k]) for k in range(T)]
    bare = jax.jit(lambda cs, e, vc, k: ctl.step(ctrl.params, ctrl.source, cs, e, vc, k))
    st = ctrl.init(qs[0], vs[0], v_cmd)
    outs = []
    for k in range(T):
        st, _, _ = ctrl.step(st, qs[k], vs[k], v_cmd)
    cs = ctrl.init(qs[0], vs[0], v_cmd).ctrl
    for k in range(T):
        cs, out = bare(cs, ests[k], cmd_j, ks[k])
        outs.append(out)
    net = ctrl.source  # valuenet_source (value_divisor 1): evaluate(x, phi, ctx)
    predict = jax.jit(lambda phi: net.evaluate(phi[:12] * 0, phi, _Ctx)[:2])
    qp = jax.jit(lambda o: solve_force_qp(o.g, o.Vvv, o.x[6:12], o.x[:3], o.plan_feet,
                                          o.contact, ctrl.params.qp))
    trivial = jax.jit(lambda q, v: q[:12] + v[:12])
    donated = jax.jit(ctrl.step_fn, donate_argnums=0)
    no_info = jax.jit(lambda s, q, v, c: ctrl.step_fn(s, q, v, c)[:2])  # output cost

    class Loop:
        """One variant: a per-call function of the step index k and its carried state."""

        def __init__(self, name, call, reset=None):
            self.name, self.call, self.reset, self.times = name, call, reset, []
            self.s = reset() if reset else None

        def run(self, k, timed=True):
            if k % T == 0 and self.reset:
                self.s = self.reset()
            t0 = time.perf_counter()
            self.s = self.call(self.s, k % T)
            dt = time.perf_counter() - t0
            if timed:
                self.times.append(dt)

    def public_numpy(s, k):  # the MuJoCo loop's path: float64 numpy in, numpy ctrl out
        s, u, _ = ctrl.step(s, qs[k], vs[k], v_cmd)
        np.asarray(u)
        return s

    def public_jax(s, k):
        s, u, _ = ctrl.step(s, qj[k], vj[k], cmd_j)
        u.block_until_ready()
        return s

    def public_donated(s, k):
        s, u, _ = donated(s, qj[k], vj[k], cmd_j)
        u.block_until_ready()
        return s

    def public_no_info(s, k):
        s, u = no_info(s, qj[k], vj[k], cmd_j)
        u.block_until_ready()
        return s

    def bare_step(s, k):
        s, out = bare(s, ests[k], cmd_j, ks[k])
        out.tau.block_until_ready()
        return s

    def init_state():
        return ctrl.init(qs[0], vs[0], v_cmd)

    loops = [
        Loop("trivial_jit_numpy_in", lambda s, k: np.asarray(trivial(qs[k], vs[k]))),
        Loop("public_step_numpy_in", public_numpy, init_state),
        Loop("public_step_jax_in", public_jax, init_state),
        Loop("public_step_jax_in_donated", public_donated, init_state),
        Loop("public_step_jax_in_without_info", public_no_info, init_state),
        Loop("bare_controller_step", bare_step, lambda: init_state().ctrl),
        Loop("estimate_mjx", lambda s, k: ctrl.estimate(qj[k], vj[k]).leg_bias
             .block_until_ready()),
        Loop("valuenet", lambda s, k: predict(outs[k].phi)[0].block_until_ready()),
        Loop("force_qp", lambda s, k: qp(outs[k]).forces.block_until_ready()),
    ]
    for lp in loops:
        for k in range(a.warmup):
            lp.run(k, timed=False)
    k0 = 0
    while k0 < a.calls:
        for lp in loops:
            for k in range(k0, k0 + a.block):
                lp.run(k)
        k0 += a.block
    res = {lp.name: _stats(lp.times) for lp in loops}
    for n, r in res.items():
        print(f"{n:30s} median {r['median_us']:8.1f} µs   p99 {r['p99_us']:8.1f} µs")
    med = {n: r["median_us"] for n, r in res.items()}
    record = {
        **environment(),
        "what": "single-robot Controller.step latency on CPU (one jitted call: plant qpos/qvel "
                "in, actuator ctrl out), committed ValueNet, inputs from a recorded MuJoCo C "
                f"trot at ({a.vx}, 0) m/s; variants round-robin in blocks of {a.block}",
        "gait": a.gait, "dtype": np.dtype(dtype).name, "recorded_states": T,
        "dispatch": a.dispatch,
        "loadavg_start": load0, "loadavg_end": os.getloadavg(),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "results": res,
        "ratios_median": {
            "public_numpy_over_trivial": med["public_step_numpy_in"]
            / med["trivial_jit_numpy_in"],
            "public_numpy_over_bare_step": med["public_step_numpy_in"]
            / med["bare_controller_step"],
            "public_jax_over_bare_step": med["public_step_jax_in"] / med["bare_controller_step"],
            "donated_over_public_jax": med["public_step_jax_in_donated"]
            / med["public_step_jax_in"],
        },
        "aim_median_us": 250.0,
    }
    write_json(a.out, record)
    return record


class _Ctx:
    """The value source's context; the ValueNet source reads only ``aux``."""

    aux = None


if __name__ == "__main__":
    main()
