"""Closed-loop metrics, the same names for every plant, from full-rate accumulators.

One fall definition (:func:`fallen`): CoM below ``FALL_HEIGHT`` or |roll| / |pitch| above
``FALL_TILT``, or a robot whose state left the finite numbers (``failed``).

Per robot (:func:`finalize`, numpy [N]):
  velocity_rmse [m/s]: CoM x/y velocity against the scenario's command, from ``settle`` on;
  velocity_rmse_cycle [m/s]: RMS over windows of one gait cycle of the window-mean error
  (the tracking measure for gaits that oscillate within a cycle; NaN before one window);
  fell, failed (bool), fall_time [s] (inf: none); height_min, height_max [m];
  min_fz [N]: smallest commanded F_z of a stance foot; mean_force_change [N]: mean |ΔF| per
  control step (12-vector norm); qp_failures: steps whose QP status is not accurate;
  slip [m]: ∫ |horizontal sole velocity| dt over the steps a foot is in stance (this step
  and the last), summed over feet (0 on the centroidal model); torque_saturation: fraction
  of joint-steps clipped (0 where the plant takes forces).
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from vnqp.qp import QPStatus

FALL_HEIGHT = 0.1  # [m] CoM below: fallen
FALL_TILT = 0.8  # [rad] |roll| or |pitch| above: fallen


def fallen(x, height: float = FALL_HEIGHT, tilt: float = FALL_TILT):
    """True where state(s) x [..., 12] are fallen (CoM low or tilted)."""
    return (x[..., 2] < height) | jnp.any(jnp.abs(x[..., 3:5]) > tilt, axis=-1)


class Accumulators(NamedTuple):
    """Full-rate running sums of one robot (leading axis N in a result).

    sq_err, n_err: Σ |ċ_xy − v_cmd|² and its count after ``settle``; fell, failed: bool;
    fall_time [s]; min_fz [N]; force_change: Σ |F_k − F_{k−1}|; prev_forces [12];
    slip [4] [m]; saturated: count of clipped joint torques; steps; qp_failures;
    height_min / height_max; prev_contact [4]; cyc_err [2], cyc_n: the velocity error summed
    over the current window of one gait cycle, and its steps; cyc_sq, cyc_count:
    Σ |window-mean error|² over completed windows, and their count.
    """

    sq_err: jax.Array
    n_err: jax.Array
    fell: jax.Array
    failed: jax.Array
    fall_time: jax.Array
    min_fz: jax.Array
    force_change: jax.Array
    prev_forces: jax.Array
    slip: jax.Array
    saturated: jax.Array
    steps: jax.Array
    qp_failures: jax.Array
    height_min: jax.Array
    height_max: jax.Array
    prev_contact: jax.Array
    cyc_err: jax.Array
    cyc_n: jax.Array
    cyc_sq: jax.Array
    cyc_count: jax.Array


def init_accumulators(contact0, failed0, dtype) -> Accumulators:
    inf = jnp.asarray(jnp.inf, dtype)
    zero = jnp.zeros((), dtype)
    return Accumulators(zero, zero, jnp.zeros((), bool), failed0, inf, inf, zero,
                        jnp.full(12, jnp.nan, dtype), jnp.zeros(4, dtype), zero, zero, zero,
                        inf, -inf, contact0, jnp.zeros(2, dtype), zero, zero, zero)


def accumulate(acc: Accumulators, *, t, x, v_cmd, forces, contact, qp_status, saturated,
               sole_vel, failed, dt: float, settle: float, cycle_steps: int) -> Accumulators:
    """One control step's update (one robot): ``x`` [12] the true state at the step's
    start, ``v_cmd`` [2] the scenario's command, ``forces`` [4, 3] commanded, ``contact``
    [4], ``qp_status`` [], ``saturated`` [12], ``sole_vel`` [4, 3], ``failed`` [] (after
    this step), ``t`` [s]."""
    dtype = x.dtype
    live = ~failed
    track = (t >= settle) & live
    e = x[6:8] - v_cmd
    cyc_err = acc.cyc_err + jnp.where(track, e, 0.0)
    cyc_n = acc.cyc_n + track.astype(dtype)
    close = cyc_n >= cycle_steps
    cyc_sq = acc.cyc_sq + jnp.where(close, jnp.sum((cyc_err / cycle_steps) ** 2), 0.0)
    cyc_count = acc.cyc_count + close.astype(dtype)
    cyc_err, cyc_n = jnp.where(close, 0.0, cyc_err), jnp.where(close, 0.0, cyc_n)
    down = live & fallen(x)
    fall_time = jnp.where(down & ~acc.fell, jnp.minimum(acc.fall_time, t), acc.fall_time)
    fz = jnp.where(contact, forces[:, 2], jnp.inf)
    f12 = forces.reshape(12)
    df = jnp.linalg.norm(f12 - acc.prev_forces)
    both = contact & acc.prev_contact
    step_slip = dt * jnp.linalg.norm(sole_vel[:, :2], axis=-1)
    return Accumulators(
        sq_err=acc.sq_err + jnp.where(track, jnp.sum(e**2), 0.0),
        n_err=acc.n_err + track.astype(dtype),
        fell=acc.fell | down, failed=failed, fall_time=fall_time,
        min_fz=jnp.where(live, jnp.minimum(acc.min_fz, jnp.min(fz)), acc.min_fz),
        force_change=acc.force_change + jnp.where(live & jnp.isfinite(df), df, 0.0),
        prev_forces=f12,
        slip=acc.slip + jnp.where(both & live, step_slip, 0.0),
        saturated=acc.saturated + jnp.where(live, jnp.sum(saturated), 0).astype(dtype),
        steps=acc.steps + 1,
        qp_failures=acc.qp_failures + (~QPStatus.accurate(qp_status)).astype(dtype),
        height_min=jnp.minimum(acc.height_min, jnp.where(live, x[2], jnp.inf)),
        height_max=jnp.maximum(acc.height_max, jnp.where(live, x[2], -jnp.inf)),
        prev_contact=contact, cyc_err=cyc_err, cyc_n=cyc_n, cyc_sq=cyc_sq,
        cyc_count=cyc_count)


def finalize(acc: Accumulators) -> dict:
    """Per-robot metrics (module docstring), numpy [N]."""
    a = jax.tree.map(np.asarray, acc)
    return {
        "velocity_rmse": np.sqrt(a.sq_err / np.maximum(a.n_err, 1)),
        "velocity_rmse_cycle": np.where(a.cyc_count > 0,
                                        np.sqrt(a.cyc_sq / np.maximum(a.cyc_count, 1)), np.nan),
        "fell": a.fell | a.failed,
        "failed": a.failed,
        "fall_time": a.fall_time,
        "height_min": a.height_min,
        "height_max": a.height_max,
        "min_fz": a.min_fz,
        "mean_force_change": a.force_change / np.maximum(a.steps - 1, 1),
        "qp_failures": a.qp_failures.astype(np.int64),
        "slip": a.slip.sum(axis=-1),
        "torque_saturation": a.saturated / np.maximum(12 * a.steps, 1),
    }


PER_ROBOT_KEYS = ("velocity_rmse", "velocity_rmse_cycle", "fell", "failed", "fall_time",
                  "height_min", "height_max", "min_fz", "mean_force_change", "qp_failures",
                  "slip", "torque_saturation")


def _num(v):
    """A JSON-safe Python number (non-finite -> None)."""
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    v = float(v)
    return v if np.isfinite(v) else None


def _finite(fn, a):
    """``fn`` over the finite entries of ``a`` (None when there are none)."""
    a = np.asarray(a, np.float64)
    return _num(fn(a[np.isfinite(a)])) if np.isfinite(a).any() else None


def tabulate(per_robot: dict, cmd_time, cmd, steps: int) -> tuple[list[dict], dict]:
    """Per-robot rows (with the robot's command, or schedule as rows [t, vx, vy]) and the
    aggregate over the batch: counts, and means / worst values over the robots whose state
    stayed finite (``_standing``: and did not fall)."""
    m = {k: np.asarray(v) for k, v in per_robot.items()}
    cmd_time, cmd = np.asarray(cmd_time), np.asarray(cmd)
    B = cmd.shape[0]
    rows = []
    for i in range(B):
        r = {"robot": i, "v_cmd": cmd[i, 0].tolist() if cmd.shape[1] == 1 else
             [[float(t), *c] for t, c in zip(cmd_time[i], cmd[i].tolist(), strict=True)]}
        r.update({k: (_num(m[k][i]) if k in m else None) for k in PER_ROBOT_KEYS})
        rows.append(r)
    rmse = np.where(m["failed"], np.nan, m["velocity_rmse"])
    up = ~m["fell"]
    agg = {"robots": B, "falls": int(m["fell"].sum()), "fall_rate": float(m["fell"].mean()),
           "nonfinite": int(m["failed"].sum()),
           "velocity_rmse_mean": _finite(np.mean, rmse),
           "velocity_rmse_max": _finite(np.max, rmse),
           "velocity_rmse_mean_standing": _finite(np.mean, rmse[up]),
           "velocity_rmse_cycle_mean_standing": _finite(np.mean, m["velocity_rmse_cycle"][up]),
           "min_fz": _finite(np.min, m["min_fz"]),
           "mean_force_change": _finite(np.mean, m["mean_force_change"]),
           "qp_failures": int(m["qp_failures"].sum()),
           "qp_failure_rate": float(m["qp_failures"].sum()) / (B * steps),
           "slip_mean": _finite(np.mean, m["slip"]),
           "torque_saturation_mean": _finite(np.mean, m["torque_saturation"])}
    return rows, agg


def summarize(m: dict) -> dict:
    """Batch summary for JSON: mean, max and min of each float metric, counts of flags."""
    out = {}
    for k, v in m.items():
        v = np.asarray(v)
        if v.dtype == bool:
            out[f"{k}_count"] = int(v.sum())
        else:
            f = v[np.isfinite(v)]
            out[f"{k}_mean"] = float(np.mean(f)) if f.size else None
            out[f"{k}_max"] = float(np.max(f)) if f.size else None
            out[f"{k}_min"] = float(np.min(f)) if f.size else None
    return out


def by_factor(factors: dict, fell, rmse, *, bins: int = 5, rmse_tol: float = 0.1,
              ranges: dict | None = None) -> dict:
    """Success per bin of every factor of a randomised batch.

    ``factors``: {name: [N]} (the draw, :meth:`vnqp.sim.scenario.ScenarioConfig.draw`);
    ``fell`` [N] bool, ``rmse`` [N] velocity RMSE. Each factor's range (``ranges[name]``
    (lo, hi), else the drawn min and max) is cut into ``bins`` equal bins; per bin: robots,
    ``walked`` (the rate that did not fall), ``tracked`` (did not fall and RMSE ≤
    ``rmse_tol``), the median RMSE of those that walked. Returns {name: {edges, robots,
    walked, tracked, rmse_median}} (JSON-safe lists).
    """
    fell = np.asarray(fell, bool)
    rmse = np.asarray(rmse, np.float64)
    ok = ~fell & (np.nan_to_num(rmse, nan=np.inf) <= rmse_tol)
    out = {}
    for name, v in factors.items():
        v = np.asarray(v, np.float64)
        lo, hi = (ranges or {}).get(name, (float(v.min()), float(v.max())))
        edges = np.linspace(lo, hi if hi > lo else lo + 1e-12, bins + 1)
        idx = np.clip(np.searchsorted(edges, v, side="right") - 1, 0, bins - 1)
        rows = {"edges": edges.tolist(), "robots": [], "walked": [], "tracked": [],
                "rmse_median": []}
        for b in range(bins):
            sel = idx == b
            n = int(sel.sum())
            rows["robots"].append(n)
            rows["walked"].append(_num(np.mean(~fell[sel])) if n else None)
            rows["tracked"].append(_num(np.mean(ok[sel])) if n else None)
            up = sel & ~fell
            rows["rmse_median"].append(_finite(np.median, rmse[up]) if up.any() else None)
        out[name] = rows
    return out


def success(fell, rmse, rmse_tol: float = 0.1) -> dict:
    """Batch totals of a randomised run: robots, falls, the rates that walked the whole run
    and that tracked (walked with RMSE ≤ ``rmse_tol``), RMSE median and 95th percentile of
    the robots that walked."""
    fell = np.asarray(fell, bool)
    rmse = np.asarray(rmse, np.float64)
    up = ~fell & np.isfinite(rmse)
    return {"robots": int(fell.size), "falls": int(fell.sum()),
            "walked": _num(np.mean(~fell)),
            "tracked": _num(np.mean(up & (rmse <= rmse_tol))),
            "tracked_of_walked": _num(np.mean(rmse[up] <= rmse_tol)) if up.any() else None,
            "rmse_tol": rmse_tol,
            "rmse_median": _finite(np.median, rmse[up]) if up.any() else None,
            "rmse_p95": _finite(lambda a: np.percentile(a, 95), rmse[up]) if up.any() else None}
