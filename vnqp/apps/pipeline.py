"""The main job, as far as the pipeline goes so far, in one process:

1. BoxDDP demo: one locomotion OCP per commanded velocity (one vmapped batch), with plots
   (CoM velocity against the command, CoM height, forces per foot);
2. dataset generation (resumable, into ``<out_dir>/dataset``);
3. ValueNet training on it in memory (checkpoints in ``<out_dir>/checkpoints``, resumable);
4. the controller-level check: on validation samples, the one-step QP's forces with the
   predicted (g, Vvv) against the forces with the true ones;
5. the closed loop on the centroidal model, one robot per command: the QP fed by the
   ValueNet (500 Hz) and, as the reference, by receding-horizon BoxDDP (250 Hz);
6. the closed loop on the robot (Solo12 by default) in MJX, one robot per command: this
   run's ValueNet and, as the reference, the committed paper-scale nets
   (``metrics["closed_loop_mjx"]``).

:func:`run` writes ``metrics.json`` into ``cfg.out_dir`` and returns the metrics.
"""

import dataclasses
import json
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from vnqp.apps.config import Config
from vnqp.apps.plots import plot_solution
from vnqp.ocp import make_problem, solve
from vnqp.robot import robot_constants
from vnqp.valuenet.committed import committed_checkpoint


def solve_commands(cfg: Config):
    """Solve the OCP from standing for each command: returns (ocps, solutions), batched."""
    o = cfg.ocp
    dtype = jnp.float64 if cfg.x64 else jnp.float32
    gait = cfg.gait_model()
    x0 = jnp.zeros(12, dtype).at[2].set(o.com_height)
    cmds = jnp.asarray(cfg.commands, dtype)

    def one(v):
        ocp = make_problem(gait, x0, v, o)
        return ocp, solve(ocp, x0, max_iterations=o.max_iterations, tolerance=o.tolerance,
                          hessian=o.hessian)

    return jax.jit(jax.vmap(one))(cmds)


def run(cfg: Config) -> dict:
    """The whole main job (module docstring); writes into ``cfg.out_dir``."""
    from vnqp.benchmarking import environment
    from vnqp.data import generate

    cfg.validate()
    timings = {}
    t0 = time.perf_counter()
    metrics = {"environment": environment(), "ocp": run_ocp_demo(cfg)}
    timings["ocp_demo_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    dataset = generate(cfg.data, cfg.gait, cfg.ocp,
                       out_dir=os.path.join(cfg.out_dir, "dataset"))
    timings["datagen_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    metrics.update(train_and_evaluate(cfg, dataset))
    timings["train_and_qp_metric_s"] = time.perf_counter() - t0
    params = metrics.pop("_params")
    t0 = time.perf_counter()
    metrics["closed_loop"] = closed_loop_eval(cfg, params)
    timings["closed_loop_s"] = time.perf_counter() - t0
    if cfg.mjx_seconds > 0:
        t0 = time.perf_counter()
        trained = metrics["valuenet"]["epochs"] > 0
        metrics["closed_loop_mjx"] = mjx_eval(
            cfg, metrics["valuenet"]["checkpoints"] if trained else None)
        timings["closed_loop_mjx_s"] = time.perf_counter() - t0
    metrics["timings"] = timings
    metrics["config"] = dataclasses.asdict(cfg)
    stats = jax.local_devices()[0].memory_stats() or {}  # (another process's: no stats)
    metrics["peak_device_bytes"] = stats.get("peak_bytes_in_use")
    with open(os.path.join(cfg.out_dir, "metrics.json"), "w") as f:
        json.dump(metrics, f, indent=2)
    return metrics


def train_and_evaluate(cfg: Config, dataset) -> dict:
    """Train the ValueNet on ``dataset`` and compare QP forces (predicted vs true targets)."""
    from vnqp import valuenet

    tc = dataclasses.replace(
        cfg.valuenet, ckpt_dir=cfg.valuenet.ckpt_dir or os.path.join(cfg.out_dir, "checkpoints"),
        log_dir=cfg.valuenet.log_dir or os.path.join(cfg.out_dir, "valuenet"))
    res = valuenet.train(tc, dataset)
    last = res.metrics[-1] if res.metrics else {}
    qp = qp_force_metric(cfg, res.params, dataset, res.val_index)
    m = {"dataset": {"samples": len(dataset), **dataset.manifest.get("counts", {}),
                     "solve_seconds": dataset.manifest.get("solve_seconds"),
                     "warm_start": dataset.manifest.get("warm_start", {})},
         "valuenet": {"epochs": res.epoch, "resumed_from": res.resumed_from,
                      "train_l1": last.get("train_l1"), "val_l1": last.get("val_l1"),
                      "val_rel_l1_g": last.get("val_rel_l1_g"),
                      "val_rel_l1_Vvv": last.get("val_rel_l1_vvv"),
                      "val_r2_g": last.get("val_r2_g"), "val_r2_Vvv": last.get("val_r2_vvv"),
                      "wall_time_s": res.wall_time_s, "checkpoints": tc.ckpt_dir,
                      "symmetries": list(res.symmetries_used)},
         "qp_force": qp}
    with open(os.path.join(tc.log_dir, "summary.json"), "w") as f:
        json.dump(m, f, indent=2)
    m["_params"] = res.params
    return m


def closed_loop_eval(cfg: Config, params) -> dict:
    """The centroidal closed loop per command from standing (:func:`nominal_loop` on
    :class:`vnqp.sim.plants.CentroidalPlant`): the QP fed by the ValueNet at 500 Hz for
    ``eval_seconds`` and, as the reference, by receding-horizon BoxDDP (the OCP of
    ``cfg.ocp``, every field; one knot per control step, 30 iterations per solve) for
    ``eval_exact_seconds``. Per command: velocity RMSE after ``min(0.5 s, half the run)``,
    height range, fall."""
    from vnqp.sim.plants import CentroidalPlant

    plant = CentroidalPlant(robot_constants(cfg.ocp.robot))
    out = {}

    def table(seconds, control_hz, kind):
        ctrl = dataclasses.replace(cfg.eval.controller, control_hz=control_hz, value_divisor=1)
        m = nominal_loop(cfg, plant, ctrl, cfg.gait, cfg.ocp, kind, params, seconds,
                         settle=min(0.5, seconds / 2))
        return [{"v_cmd": c, "fell": bool(m["fell"][i]),
                 **{k: float(m[k][i]) for k in ("velocity_rmse", "height_min", "height_max")}}
                for i, c in enumerate(cfg.commands)]

    t0 = time.perf_counter()
    if cfg.eval_seconds > 0:
        out["valuenet"] = table(cfg.eval_seconds, 500.0, "valuenet")
    if cfg.eval_exact_seconds > 0:
        out["boxddp"] = table(cfg.eval_exact_seconds, 1.0 / cfg.ocp.dt, "boxddp")
    out["seconds"] = time.perf_counter() - t0
    return out


def nominal_loop(cfg: Config, plant, controller, gait, ocp, kind: str, params,
                 seconds: float, settle: float) -> dict:
    """One robot per command of ``cfg.commands`` on ``plant``, standing at rest at the
    start, no pushes, noise or latency (:func:`vnqp.sim.scenario.make_scenario`), for
    ``seconds`` under the controller ``controller`` (:class:`vnqp.sim.ControllerConfig`)
    with ``gait``/``ocp``'s settings, fed by the value source ``kind`` (``valuenet``:
    ``params``; ``boxddp``: 30 iterations a solve): one jitted :func:`vnqp.sim.evaluate`.
    Returns the per-robot metrics (numpy, :func:`vnqp.sim.metrics.finalize`)."""
    from vnqp.apps.evaluate import value_source
    from vnqp.sim import RolloutConfig, controller_params, evaluate, make_scenario, results

    dtype = jnp.float64 if cfg.x64 else jnp.float32
    with jax.enable_x64(cfg.x64):
        ctrl = controller_params(controller, gait.gait(), ocp, robot_constants(ocp.robot))
        scenario = make_scenario(plant, len(cfg.commands), np.asarray(cfg.commands),
                                 dtype=dtype)
        rc = RolloutConfig(steps=int(round(seconds * controller.control_hz)), settle=settle)

        def run(sc, net):
            source, warm = value_source(kind, net, ctrl, ocp, ddp_iterations=30)
            aux0 = None if warm is None else jax.vmap(warm)(sc.cmd[:, 0])
            return evaluate(plant, ctrl, source, sc, rc, aux0=aux0, log_robots=0)

        return results(jax.block_until_ready(jax.jit(run)(scenario, params)))[0]


def mjx_eval(cfg: Config, own_checkpoint: str | None) -> dict:
    """The closed loop of ``ocp.robot`` (Solo12 by default) in MJX, one robot per command of
    ``cfg.commands``, ``cfg.mjx_seconds`` at ``eval.controller``'s rate (:func:`mjx_table`):
    ``own``, this run's ValueNet (``own_checkpoint``, its latest epoch; None: not
    evaluated) on the run's gait,
    and ``committed``, the robot's committed ValueNets of ``cfg.reference_gaits``
    (:func:`vnqp.valuenet.committed.committed_checkpoint`), each with the gait
    and OCP settings its checkpoint records. Per net: ``falls`` (a count), ``commands``,
    ``velocity_rmse`` and ``fell`` (one value per command), also written into
    ``<out_dir>/mjx_<own|committed>_<gait>/metrics.json``."""
    nets = [] if own_checkpoint is None else [("own", cfg.gait.name, own_checkpoint)]
    nets += [("committed", g, committed_checkpoint(g, cfg.ocp.robot))
             for g in cfg.reference_gaits]
    out = {"own": {}, "committed": {}, "seconds": cfg.mjx_seconds}
    for kind, gait, path in nets:
        out[kind][gait] = mjx_table(cfg, path, os.path.join(cfg.out_dir, f"mjx_{kind}_{gait}"))
    return out


def mjx_table(cfg: Config, checkpoint: str, out_dir: str) -> dict:
    """One ValueNet on MJX for the run's commands (:func:`mjx_eval`, :func:`nominal_loop`
    with ``eval.controller``); returns its row and writes it into ``<out_dir>/metrics.json``
    (with the per-robot table of :func:`vnqp.sim.metrics.tabulate`)."""
    from vnqp.apps.checkpoints import load_checked
    from vnqp.ocp import configs_from_record
    from vnqp.sim.metrics import tabulate
    from vnqp.sim.mjx_plant import load_mjx_model
    from vnqp.valuenet import load_checkpoint

    # The net's own gait and OCP settings (bound's weights come with the bound net).
    gait, ocp = configs_from_record(load_checkpoint(checkpoint).problem, cfg.gait, cfg.ocp)
    ckpt, info = load_checked(checkpoint, None, gait, ocp, require_gait=cfg.eval.require_gait)
    plant = load_mjx_model(None, robot=ocp.robot)
    ctrl = cfg.eval.controller
    m = nominal_loop(cfg, plant, ctrl, gait, ocp, "valuenet", ckpt.params, cfg.mjx_seconds,
                     settle=min(cfg.eval.settle, cfg.mjx_seconds / 2))
    n = len(cfg.commands)
    steps = int(round(cfg.mjx_seconds * ctrl.control_hz))
    rows, agg = tabulate(m, np.zeros((n, 1)), np.asarray(cfg.commands, np.float64)[:, None],
                         steps)
    os.makedirs(out_dir, exist_ok=True)
    with open(os.path.join(out_dir, "metrics.json"), "w") as f:
        json.dump({"gait": gait.name, "robot": ocp.robot, "sim": "mjx",
                   "seconds": cfg.mjx_seconds, "checkpoint": info, "aggregate": agg,
                   "robots": rows}, f, indent=2)
    return {"checkpoint": checkpoint, "robot": ocp.robot, "epoch": info.get("epoch"),
            "out_dir": out_dir, "falls": int(agg["falls"]),
            "commands": [r["v_cmd"] for r in rows],
            "velocity_rmse": [r["velocity_rmse"] for r in rows],
            "velocity_rmse_cycle": [r.get("velocity_rmse_cycle") for r in rows],
            "fell": [bool(r["fell"]) for r in rows],
            "min_fz": [r.get("min_fz") for r in rows],
            "qp_failures": [r.get("qp_failures") for r in rows]}


def qp_force_metric(cfg: Config, params, dataset, index) -> dict:
    """One-step QP forces with predicted vs true (g, Vvv) on the samples ``index``.

    The QP is the controller's: the sample's velocity, CoM, footholds and contacts at knot 0,
    the OCP's force bound, force weight and knot interval, the controller's μ. Reported: the
    mean and 95th percentile of |F_pred − F_true| (norm over the 12 forces, N) and the mean
    relative to |F_true|.
    """
    from vnqp.qp import ForceQPParams, solve_force_qp
    from vnqp.valuenet import predict

    if len(index) == 0:
        return {}
    robot = robot_constants(cfg.ocp.robot)
    qp = ForceQPParams(mass=robot.mass, inertia=jnp.asarray(robot.inertia, jnp.float32),
                       dt=cfg.ocp.dt, mu=cfg.eval.controller.mu, fz_max=cfg.ocp.fz_max,
                       r=cfg.ocp.r)
    f32 = lambda a: jnp.asarray(np.asarray(a)[index], jnp.float32)  # noqa: E731
    x0, feet, contact = f32(dataset.x0), f32(dataset.foot_pos), jnp.asarray(
        dataset.contact[index])
    g_hat, H_hat = predict(params, f32(dataset.features))

    @jax.jit
    def forces(g, H):
        return jax.vmap(lambda g_, H_, x, fp, c: solve_force_qp(
            g_, H_, x[6:12], x[:3], fp, c, qp).forces)(g, H, x0, feet, contact)

    f_true = np.asarray(forces(f32(dataset.g), f32(dataset.Vvv)))
    f_pred = np.asarray(forces(g_hat, H_hat))
    err = np.linalg.norm(f_pred - f_true, axis=-1)
    ref = np.linalg.norm(f_true, axis=-1)
    return {"samples": int(len(index)), "mean_abs_N": float(err.mean()),
            "p95_abs_N": float(np.percentile(err, 95)),
            "mean_relative": float(err.mean() / max(ref.mean(), 1e-9))}


def run_ocp_demo(cfg: Config) -> dict:
    """Solve, plot and summarise the demo OCPs; writes plots into ``cfg.out_dir``."""
    os.makedirs(cfg.out_dir, exist_ok=True)
    t0 = time.perf_counter()
    with jax.enable_x64(cfg.x64):
        ocps, sols = jax.block_until_ready(solve_commands(cfg))
    seconds = time.perf_counter() - t0
    T = cfg.horizon()
    per_cmd = []
    for i, v in enumerate(cfg.commands):
        ocp_i = jax.tree.map(lambda a, i=i: a[i], ocps)
        sol_i = jax.tree.map(lambda a, i=i: a[i], sols)
        xs = np.asarray(sol_i.xs)
        mid = slice(T // 3, 2 * T // 3)
        name = f"ocp_{cfg.gait.name}_{i}.png"
        plot_solution(ocp_i, sol_i, v, os.path.join(cfg.out_dir, name),
                      f"{cfg.gait.name}, v_cmd = ({v[0]:+.2f}, {v[1]:+.2f}) m/s, "
                      f"cost {float(sol_i.cost):.1f}, {int(sol_i.iterations)} iterations")
        per_cmd.append({
            "v_cmd": v, "converged": bool(sol_i.converged), "status": int(sol_i.status),
            "iterations": int(sol_i.iterations), "cost": float(sol_i.cost),
            "com_height_min": float(xs[:, 2].min()), "com_height_max": float(xs[:, 2].max()),
            "mean_velocity_middle_third": xs[mid, 6:8].mean(axis=0).tolist(),
            "plot": name})
    return {"gait": cfg.gait.name, "horizon": T,
            "dtype": "float64" if cfg.x64 else "float32", "hessian": cfg.ocp.hessian,
            "solve_seconds_incl_compile": seconds, "solves": per_cmd}


def _num(x, fmt: str) -> str:
    """A metric for the summary; '-' where there is none (0 epochs trained, no full cycle)."""
    return "-" if x is None else format(x, fmt)


def summary_train(m: dict) -> str:
    d, v, q = m["dataset"], m["valuenet"], m["qp_force"]
    lines = [f"dataset: {d['samples']} samples"
             + (f" ({d['failed']} failed solves not stored)" if "failed" in d else ""),
             f"valuenet: {v['epochs']} epochs, train L1 {_num(v['train_l1'], '.4f')}, val L1 "
             f"{_num(v['val_l1'], '.4f')} (normalised), val rel. L1 g "
             f"{_num(v['val_rel_l1_g'], '.3f')}, Vvv {_num(v['val_rel_l1_Vvv'], '.3f')}"]
    if q:
        lines.append(f"QP forces, predicted vs true targets on {q['samples']} validation "
                     f"samples: mean |dF| {q['mean_abs_N']:.3f} N (p95 {q['p95_abs_N']:.3f} N, "
                     f"{q['mean_relative']:.1%} of |F|)")
    return "\n".join(lines)


def summary(metrics: dict) -> str:
    """A few printed lines for the end of the main job."""
    lines = [summary_ocp(metrics["ocp"]), summary_train(metrics)]
    loop = metrics.get("closed_loop", {})
    for source in ("valuenet", "boxddp"):
        for r in loop.get(source, []):
            lines.append(f"closed loop (centroidal, {source:8s}) v_cmd ({r['v_cmd'][0]:+.2f}, "
                         f"{r['v_cmd'][1]:+.2f}): velocity RMSE {r['velocity_rmse']:.3f} m/s, "
                         f"CoM z [{r['height_min']:.3f}, {r['height_max']:.3f}], "
                         f"{'FELL' if r['fell'] else 'no fall'}")
    mjx = metrics.get("closed_loop_mjx", {})
    for kind in ("own", "committed"):
        for gait, r in mjx.get(kind, {}).items():
            lines.append(summary_mjx(kind, gait, r, mjx["seconds"]))
    return "\n".join(lines)


def summary_mjx(kind: str, gait: str, r: dict, seconds: float) -> str:
    """One line per net on MJX: which commands it walked and how well it tracked them."""
    who = "this run's" if kind == "own" else "committed"
    n = len(r["commands"])
    walked = (f"walked all {n} commands" if not r["falls"] else
              f"FELL on {r['falls']}/{n} commands ("
              + ", ".join(f"({c[0]:+.2f}, {c[1]:+.2f})"
                          for c, f in zip(r["commands"], r["fell"], strict=True) if f) + ")")
    rmse = ", ".join(_num(v, ".3f") for v in r["velocity_rmse"])
    robot = r.get("robot", "solo12").capitalize()
    return (f"MJX {robot}, {who} {gait} ValueNet, {seconds:g} s per "
            f"command: {walked}; velocity RMSE per command [{rmse}] m/s")


def summary_ocp(metrics: dict) -> str:
    lines = [f"gait {metrics['gait']}: {len(metrics['solves'])} BoxDDP solves, horizon "
             f"{metrics['horizon']} knots, {metrics['dtype']}, "
             f"{metrics['solve_seconds_incl_compile']:.1f} s incl. compile"]
    for s in metrics["solves"]:
        v = s["mean_velocity_middle_third"]
        lines.append(
            f"  v_cmd ({s['v_cmd'][0]:+.2f}, {s['v_cmd'][1]:+.2f}) -> mean ({v[0]:+.2f}, "
            f"{v[1]:+.2f}) m/s, CoM z in [{s['com_height_min']:.3f}, {s['com_height_max']:.3f}]"
            f", {'converged' if s['converged'] else 'NOT converged'} in {s['iterations']} it")
    return "\n".join(lines)
