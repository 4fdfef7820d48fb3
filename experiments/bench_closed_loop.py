"""Closed-loop throughput on MJX (issue 6): controlled robot-steps/s (whole-body controller
at 500 Hz + physics at 1 kHz, trot) for N robots, beside bare MJX steps/s of the same model
with the same solver options, in the same run.

    python experiments/bench_closed_loop.py                       # CPU: 1, 16, 64 robots
    python experiments/bench_closed_loop.py --robots 1 1024 4096 32768 --time-limit 500 \\
        --breakdown 4096 --out experiments/results/bench_closed_loop_h100.json     # GPU

A "robot-step" is one physics step (1 ms) of one robot; the controlled figure includes the
controller (state estimate, foothold plan, value source, force QP, impedance law) every
``control_dt``. The value source is ``tracking_source`` (no trained net), or a ValueNet
checkpoint with ``--checkpoint``. Sizes are run in order and skipped once the time limit
would be passed. ``--randomize``: every robot on its own plant drawn from the robustness
distribution (``vnqp/conf/eval/scenario/robustness.yaml``: per-robot model fields under
vmap, latency, one push, a command), and the bare MJX run on the same per-robot models.
"""

import argparse
import json
import time

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from vnqp.benchmarking import environment, loop_census, loops_with_trip, time_call, write_json
from vnqp.gait import get_gait
from vnqp.ocp import OCPConfig
from vnqp.qp import solve_force_qp
from vnqp.robot import solo12_constants
from vnqp.sim import controller as ctl
from vnqp.sim.controller import ControllerConfig, controller_params
from vnqp.sim.metrics import finalize, summarize
from vnqp.sim.mjx_plant import estimate, load_mjx_model, refresh
from vnqp.sim.rollout import RolloutConfig, make_rollout
from vnqp.sim.scenario import make_scenario
from vnqp.sim.sources import held, plan_from, tracking_source, valuenet_source


def bare_mjx(sim, n: int, physics_steps: int):
    """jitted fn(qpos [N, 19], fields) -> final qpos: ``physics_steps`` MJX steps of N robots,
    zero torque (contact count is fixed in MJX, so the cost does not depend on the motion);
    ``fields``: per-robot model fields ({name: [N, ...]}, ``Scenario.plant``) or None."""

    def one(qpos, fields):
        mx = sim.mx if fields is None else sim.mx.replace(**fields)
        d = mjx.make_data(mx).replace(qpos=qpos)
        d = jax.lax.fori_loop(0, physics_steps, lambda _, dd: mjx.step(mx, dd), d)
        return d.qpos

    return jax.jit(jax.vmap(one))


def robustness_scenario(sim, n: int, control_dt: float, max_speed: float):
    """The robustness distribution's scenario for n robots (its YAML, seed 0)."""
    import os

    import yaml

    import vnqp
    from vnqp.sim.scenario import ScenarioConfig

    path = os.path.join(os.path.dirname(vnqp.__file__), "conf", "eval", "scenario",
                        "robustness.yaml")
    with open(path) as f:
        fields = yaml.safe_load(f)
    cfg = ScenarioConfig(**{**fields, "robots": n})
    return cfg.build(sim, control_dt=control_dt, max_speed=max_speed)


def step_census(compiled, trip: int) -> dict:
    """What one trip of the compiled program's loop of ``trip`` steps launches (one control
    step of the rollout, one physics step of bare MJX): kernels at its own level, launches
    in all (inner loops at their trip counts, data-dependent ones at one iteration), and
    its inner loops (trip None: data-dependent, one host round trip per iteration on a
    GPU)."""
    bodies = loops_with_trip(loop_census(compiled.as_text()), trip)
    if not bodies:
        return {"error": f"no loop of {trip} trips (unrolled?)"}
    b = bodies[0]

    def inner(c):
        return [{"trip": lp["trip"], "launches": lp["body"]["total"] + lp["condition"],
                 "inner": inner(lp["body"])} for lp in c["loops"]]

    return {"kernels": b["kernels"], "launches": b["total"],
            "data_dependent_loops": b["dynamic_loops"], "loops": inner(b)}


def breakdown(sim, source, params, n: int, repeats: int) -> dict:
    """Median ms per call of the pieces of one control step for N robots (each jitted alone):
    the physics substeps, kinematics + estimate, foothold plan, force QP, whole controller."""
    robot = solo12_constants()
    mx = sim.mx
    sh = jnp.asarray(robot.nominal_feet, jnp.float32)
    substeps = sim.substeps(params.control_dt)
    q = jnp.broadcast_to(jnp.asarray(robot.qpos_standing, jnp.float32), (n, 19))
    d = jax.jit(jax.vmap(lambda qq: refresh(sim, mjx.make_data(mx).replace(qpos=qq))))(q)
    kin = jax.jit(jax.vmap(lambda dd: estimate(sim, dd)))(d)
    keys = jax.random.split(jax.random.PRNGKey(0), n)
    ws = jax.jit(jax.vmap(lambda k, key: ctl.init(params, source, k, jnp.zeros(2), key)))(
        kin, keys)
    gait = params.gait

    def physics(dd):
        return jax.lax.fori_loop(0, substeps, lambda _, x: mjx.step(mx, x), dd)

    def plan(k, w):
        return plan_from(gait, k.x, w, sh, 1, params.knot_dt).foot_pos[0]

    def qp(k, w):
        return solve_force_qp(jnp.zeros(6), 1e3 * jnp.eye(6), k.x[6:], k.x[:3], w.feet,
                              w.contact, params.qp).forces

    def control(k, w):
        return ctl.step(params, source, w, k, jnp.zeros(2), 0)[1].tau

    pieces = {"physics_substeps": (physics, (d,)),
              "refresh_estimate": (lambda dd: estimate(sim, refresh(sim, dd)), (d,)),
              "foothold_plan": (plan, (kin, ws)), "force_qp": (qp, (kin, ws)),
              "controller_step": (control, (kin, ws))}
    out = {}
    for name, (fn, args) in pieces.items():
        t, _ = time_call(jax.jit(jax.vmap(fn)), *args, repeats=repeats)
        out[name + "_ms"] = 1e3 * t
    print(f"N={n} breakdown (ms): " + ", ".join(f"{k} {v:.3g}" for k, v in out.items()))
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--robots", type=int, nargs="+", default=[1, 16, 64])
    ap.add_argument("--duration", type=float, default=0.2, help="simulated s per timed call")
    ap.add_argument("--time-limit", type=float, default=600.0, help="s for the whole run")
    ap.add_argument("--gait", default="trot")
    ap.add_argument("--v", type=float, default=0.3, help="commanded forward velocity")
    ap.add_argument("--iterations", type=int, default=None, help="MJX solver iterations")
    ap.add_argument("--ls-iterations", type=int, default=None)
    ap.add_argument("--value-every", type=int, default=1)
    ap.add_argument("--unconstrained", action="store_true")
    ap.add_argument("--friction-faces", type=int, default=ControllerConfig().friction_faces,
                    help="faces of the QP's friction pyramid (default: the controller's; "
                         "4: the paper's)")
    ap.add_argument("--checkpoint", default=None, help="ValueNet checkpoint (else tracking)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--breakdown", type=int, nargs="*", default=[],
                    help="robot counts at which to time the pieces of a control step")
    ap.add_argument("--randomize", action="store_true",
                    help="per-robot plants of the robustness distribution")
    ap.add_argument("--robot", default="solo12")
    ap.add_argument("--census", action="store_true",
                    help="count the kernels one control step launches (first size; compiles "
                    "both programs once more)")
    ap.add_argument("--out", default="experiments/results/bench_closed_loop_cpu.json")
    a = ap.parse_args()
    start = time.perf_counter()

    from vnqp.robot import robot_constants

    robot = robot_constants(a.robot)
    sim = load_mjx_model(iterations=a.iterations, ls_iterations=a.ls_iterations, robot=a.robot)
    gait = get_gait(a.gait)
    if a.checkpoint:
        from vnqp.valuenet import load_checkpoint

        source = valuenet_source(load_checkpoint(a.checkpoint).params)
    else:
        source = tracking_source(robot)
    source = held(source, a.value_every)
    latency = 5 if a.randomize else 0  # the distribution's 10 ms at 500 Hz
    ocp = OCPConfig(robot=a.robot)
    if a.robot != "solo12":  # the robot preset's force bounds (vnqp/conf/robot/<robot>.yaml)
        import os

        import yaml

        import vnqp

        with open(os.path.join(os.path.dirname(vnqp.__file__), "conf", "robot",
                               f"{a.robot}.yaml")) as f:
            ocp = OCPConfig(**yaml.safe_load(f)["ocp"])
    params = controller_params(ControllerConfig(constrained=not a.unconstrained,
                                                command_accel=0.0, value_divisor=a.value_every,
                                                latency_buffer=latency,
                                                friction_faces=a.friction_faces).validate(),
                               gait, ocp, robot)
    control_steps = int(round(a.duration / params.control_dt))
    physics_steps = int(round(a.duration / sim.timestep))
    cfg = RolloutConfig(steps=control_steps, log_every=control_steps, settle=0.0, log=())
    controlled = make_rollout(sim, params, source, cfg)

    record = {**environment(), "gait": a.gait, "v_cmd": a.v, "duration": a.duration,
              "control_dt": params.control_dt, "physics_dt": sim.timestep,
              "solver": {"iterations": int(sim.mj.opt.iterations),
                         "ls_iterations": int(sim.mj.opt.ls_iterations)},
              "value_every": a.value_every, "constrained": not a.unconstrained,
              "friction_faces": a.friction_faces,
              "source": a.checkpoint or "tracking_source", "robot": a.robot,
              "randomized": a.randomize, "sizes": []}
    last = None
    for n in a.robots:
        elapsed = time.perf_counter() - start
        if last is not None and elapsed + last(n) > a.time_limit:
            print(f"skip N={n}: time limit")
            record["sizes"].append({"robots": n, "skipped": "time limit"})
            continue
        sc = (robustness_scenario(sim, n, params.control_dt, 0.6) if a.randomize
              else make_scenario(sim, n, v_cmd=(a.v, 0.0)))
        t0 = time.perf_counter()
        jax.block_until_ready(controlled(sc))
        compile_ctl = time.perf_counter() - t0
        t_ctl, res = time_call(controlled, sc, repeats=a.repeats)
        bare = bare_mjx(sim, n, physics_steps)
        q = sc.start[0]
        t0 = time.perf_counter()
        jax.block_until_ready(bare(q, sc.plant))
        compile_bare = time.perf_counter() - t0
        t_bare, _ = time_call(bare, q, sc.plant, repeats=a.repeats)
        if a.census and "census" not in record:
            record["census"] = {
                "control_step": step_census(controlled.lower(sc).compile(), control_steps),
                "physics_step": step_census(bare.lower(q, sc.plant).compile(), physics_steps)}
            print("census:", json.dumps(record["census"]), flush=True)
        row = {
            "robots": n,
            "controlled_steps_per_s": n * physics_steps / t_ctl,
            "controlled_control_steps_per_s": n * control_steps / t_ctl,
            "bare_mjx_steps_per_s": n * physics_steps / t_bare,
            "ratio_controlled_to_bare": t_bare / t_ctl,
            "seconds_controlled": t_ctl, "seconds_bare": t_bare,
            "compile_s_controlled": compile_ctl, "compile_s_bare": compile_bare,
            "metrics": summarize(finalize(res.acc)),
        }
        record["sizes"].append(row)
        print(f"N={n:6d}  controlled {row['controlled_steps_per_s']:.3g} steps/s  bare "
              f"{row['bare_mjx_steps_per_s']:.3g} steps/s  ratio "
              f"{row['ratio_controlled_to_bare']:.2f}  (compile {compile_ctl:.0f} s)", flush=True)
        # Estimated cost of a size: compiles again; on a CPU the runs scale linearly in N,
        # on a GPU far less until it saturates (the JSON is rewritten after every size, so a
        # size that overruns the command's time limit loses only itself).
        cpu = jax.default_backend() == "cpu"
        last = (lambda m, c=compile_ctl + compile_bare, r=(t_ctl + t_bare) * (a.repeats + 2),
                k=n, cpu=cpu: c + (r * max(m / k, 1.0) if cpu else r))
        record["wall_s"] = time.perf_counter() - start
        write_json(a.out, record)
    record["breakdown"] = {}
    for n in a.breakdown:
        if time.perf_counter() - start > a.time_limit:
            break
        record["breakdown"][str(n)] = breakdown(sim, source, params, n, a.repeats)
    record["wall_s"] = time.perf_counter() - start
    write_json(a.out, record)
    return record


if __name__ == "__main__":
    np.set_printoptions(precision=4)
    main()
