"""States a closed loop visits, labelled by BoxDDP (DAgger-style data for the ValueNet).

A ValueNet trained on states along (and next to) optimal trajectories meets other states in
closed loop — on Solo12 in MJX the legs, slip and contact timing push the base off the
centroidal model's optimum — and its errors there compound. The remedy is DAgger's: run
the learned controller, collect the states it visits, label them with the optimiser it
imitates, add them to the data and train again.

- :func:`visited_states` takes the inputs the value source saw from an MJX rollout log
  (``RolloutConfig(log=(..., "source_inputs"))``): the estimate x, φ, the gait clock, the
  planned velocity and the footholds, for every logged step before a robot fell.
- :func:`label_states` re-poses at each such state the short BoxDDP problem that
  :func:`vnqp.sim.sources.ddp_source` would solve there (``plan_from`` over the same
  clock, planned velocity and footholds; the OCP settings of ``problem``), solves it to
  convergence from gravity compensation and returns the converged solves as a
  :class:`Dataset` (features recomputed from the plan — equal to the logged φ — and the
  knot-1 targets, as :mod:`vnqp.data.generate` stores them). Unconverged or non-finite
  solves are counted and left out.
- :func:`merge_datasets` concatenates datasets for training (trajectory ids kept distinct,
  so the train/validation split stays by trajectory).
"""

import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np

from vnqp.data.config import DataConfig
from vnqp.data.features import features, value_targets
from vnqp.data.solves import _map_chunked, bucket
from vnqp.data.store import SAMPLE_FIELDS, Dataset
from vnqp.gait import GaitConfig
from vnqp.ocp import OCPConfig, gravity_compensation, problem_from_config, problem_record, solve
from vnqp.robot import solo12_constants

STATE_FIELDS = ("x", "phi", "clock", "vel_plan", "plan_feet", "contact", "v_cmd", "traj_id",
                "knot")


def visited_states(log, fall_height: float = 0.12, fall_tilt: float = 0.6,
                   traj_offset: int = 0) -> dict:
    """The logged source inputs of every robot up to (not including) its first failed or
    fallen step, flattened: dict of numpy arrays [M, ...] (``STATE_FIELDS``; ``traj_id`` =
    robot index + ``traj_offset``, ``knot`` = log index; ``v_cmd`` = the command the
    controller followed, ramped, where logged). Thresholds are stricter than a
    fall's so that states of a robot already going down are left out."""
    if log.phi is None:
        raise ValueError("the rollout did not log the value source's inputs; build it with "
                         "RolloutConfig(log=(..., 'source_inputs'))")
    x = np.asarray(log.x_seen)
    bad = (np.asarray(log.failed) | (x[..., 2] < fall_height)
           | np.any(np.abs(x[..., 3:5]) > fall_tilt, axis=-1)
           | ~np.all(np.isfinite(x), axis=-1))
    n, t = bad.shape
    first_bad = np.where(bad.any(axis=1), bad.argmax(axis=1), t)
    keep = np.arange(t)[None, :] < first_bad[:, None]
    robot, knot = np.nonzero(keep)

    def take(a):
        return np.asarray(a)[robot, knot]

    return {"x": take(log.x_seen), "phi": take(log.phi), "clock": take(log.clock),
            "vel_plan": take(log.vel_plan), "plan_feet": take(log.plan_feet),
            "contact": take(log.contact).astype(bool),
            "v_cmd": take(log.v_cmd if log.v_follow is None else log.v_follow),
            "traj_id": (robot + traj_offset).astype(np.int32), "knot": knot.astype(np.int32)}


def _label_fn(gait_cfg: GaitConfig, ocp: OCPConfig, data: DataConfig):
    from vnqp.sim.sources import SourceInput, plan_from

    gait = gait_cfg.gait()
    Ts = int(round(data.short_cycles * float(gait.cycle) / ocp.dt))

    def one(s, _):
        x = s["x"]
        dtype = x.dtype
        cs = SourceInput(s["clock"], s["vel_plan"], s["plan_feet"], s["contact"], s["v_cmd"],
                         jnp.zeros((), jnp.int32), jnp.zeros((), dtype))
        shoulders = jnp.asarray(solo12_constants().nominal_feet, dtype)
        plan = plan_from(gait, x, cs, shoulders, Ts, ocp.dt)
        problem = problem_from_config(plan, s["v_cmd"], ocp, dtype=dtype)
        us0 = gravity_compensation(problem.contact, problem.mass).astype(dtype)
        sol = solve(problem, x, us0, max_iterations=data.max_iterations_long,
                    tolerance=data.tolerance, hessian=data.hessian)
        g, Vvv = value_targets(sol.Vx[1], sol.Vxx[1], sol.xs[1])
        phi = features(x, plan.foot_pos[0], plan.contact[0], s["v_cmd"],
                       plan.time_to_switch[0])
        out = {"features": phi, "g": g, "Vvv": Vvv, "foot_pos": plan.foot_pos[0],
               "contact": plan.contact[0], "iterations": sol.iterations, "cost": sol.cost}
        finite = jnp.all(jnp.array([jnp.all(jnp.isfinite(out[k]))
                                    for k in ("features", "g", "Vvv", "cost")]))
        out["ok"] = sol.converged & finite
        return out

    return one


def label_states(states: dict, gait: GaitConfig, ocp: OCPConfig,
                 data: DataConfig | None = None, log=print, batch: int = 256) -> Dataset:
    """BoxDDP labels at ``states`` (:func:`visited_states`): a :class:`Dataset` of the
    converged solves; its manifest records the config, the counts and ``source: dagger``.
    Solves in float64 when ``data.x64`` (as the generated datasets)."""
    data = DataConfig() if data is None else data
    n = int(states["x"].shape[0])
    if n == 0:
        raise ValueError("label_states: no states to label (every robot fell at once?)")
    t0 = time.perf_counter()
    with jax.enable_x64(data.x64):
        dtype = jnp.float64 if data.x64 else jnp.float32
        inp = {k: jnp.asarray(states[k], dtype) for k in ("x", "clock", "vel_plan",
                                                          "plan_feet", "v_cmd")}
        inp["contact"] = jnp.asarray(states["contact"], bool)
        out = _map_chunked(_label_fn(gait, ocp, data), inp, (), bucket(n, batch))
    ok = np.asarray(out.pop("ok"), bool)
    arrays = {**out, "x0": np.asarray(states["x"], np.float64),
              "v_cmd": np.asarray(states["v_cmd"], np.float64),
              "traj_id": np.asarray(states["traj_id"], np.int32),
              "knot": np.asarray(states["knot"], np.int32)}
    arrays = {k: np.asarray(v)[ok] for k, v in arrays.items()}
    arrays["contact"] = arrays["contact"].astype(bool)
    arrays["iterations"] = arrays["iterations"].astype(np.int32)
    dt = time.perf_counter() - t0
    counts = {"attempted": n, "samples": int(ok.sum()), "failed": int(n - ok.sum())}
    log(f"[dagger] labelled {counts['samples']}/{n} visited states with BoxDDP "
        f"({n / max(dt, 1e-9):.1f} solves/s, {dt:.0f} s)")
    manifest = {"source": "dagger", "counts": counts, "seconds": dt,
                "config": {"data": dataclasses.asdict(data),
                           "problem": problem_record(gait, ocp)}}
    return Dataset(**{k: arrays[k] for k in SAMPLE_FIELDS}, manifest=manifest)


def merge_datasets(*datasets: Dataset) -> Dataset:
    """One dataset of all samples; each part's ``traj_id`` is offset past the previous
    parts' so trajectories stay distinct. The manifest keeps the first part's config and
    lists the parts (the merged data is identified by its arrays' hash when trained on)."""
    if not datasets:
        raise ValueError("merge_datasets needs at least one dataset")
    parts, offset = [], 0
    for d in datasets:
        a = d.arrays()
        a["traj_id"] = a["traj_id"].astype(np.int64) + offset
        offset = int(a["traj_id"].max()) + 1 if len(d) else offset
        parts.append(a)
    arrays = {k: np.concatenate([p[k].astype(np.result_type(*[q[k] for q in parts]))
                                 for p in parts]) for k in SAMPLE_FIELDS}
    arrays["traj_id"] = arrays["traj_id"].astype(np.int32)
    manifest = {"source": "merged",
                "config": datasets[0].manifest.get("config", {}),
                "parts": [{"source": d.manifest.get("source", "generated"),
                           "config_hash": d.manifest.get("config_hash"), "samples": len(d)}
                          for d in datasets],
                "counts": {"samples": int(arrays["features"].shape[0])}}
    return Dataset(**arrays, manifest=manifest)
