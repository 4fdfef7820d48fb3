"""The paper's experiments (issue 7), one run at a time: the analysis of
``vnqp-eval experiment=<name>``.

:func:`analyze` (called by :func:`vnqp.apps.evaluate.run` when ``eval.experiment`` is set)
returns ``metrics["experiment"]`` — a dict with at least ``name`` — and writes the
experiment's figures (:mod:`vnqp.apps.plots`) into the run directory. It reads only the
run's result: per-robot rows (``metrics["robots"]``) and the full-rate logs of the plotted
robots (presets that need logs set ``eval.plot_robots`` and ``eval.log_every=1``). The
summaries across runs, the paper's claims and the criteria they are judged by are
``experiments/report.py``'s.
"""

import json
import os

import numpy as np

from vnqp.apps import plots
from vnqp.robot import FOOT_NAMES

ANALYSES = ("tracking", "push", "obstacles", "force_smoothness", "constraints",
            "prediction_rate", "vs_boxddp", "learning_ablations", "noise_latency",
            "robustness")


def force_stats(forces, contact, dt: float, mu: float, seconds: float | None = None) -> dict:
    """Force-profile statistics of logged robots over their first ``seconds`` (None: all).

    forces [b, T, 12] commanded (FL FR HL HR × xyz), contact [b, T, 4] scheduled, at the
    full control rate (``dt``). ``mean_abs_dF``: mean over steps of |F_t − F_{t−1}| (the
    12-vector norm, as :func:`vnqp.apps.evaluate.compute_metrics`); ``mean_abs_dF_no_switch``:
    the same over steps where no foot's scheduled contact changes (a lift-off or
    touch-down is a jump by design); ``mean_abs_F``: mean |F| over steps. Per stance
    foot-step: ``min_fz``, ``neg_fz_fraction`` (F_z < -tol) and ``cone_violation_fraction``
    (outside the QP's friction pyramid of coefficient ``mu``: max(|F_x|, |F_y|) >
    μ F_z + tol), ``tol`` = 0.01 N (the QP solver's residuals are far below it).
    """
    tol = 0.01
    f = np.asarray(forces, np.float64)
    c = np.asarray(contact, bool)
    if seconds is not None:
        n = max(2, int(round(seconds / dt)))
        f, c = f[:, :n], c[:, :n]
    df = np.linalg.norm(np.diff(f, axis=1), axis=-1)  # [b, T-1]
    switch = np.any(c[:, 1:] != c[:, :-1], axis=-1)
    f4 = f.reshape(*f.shape[:2], 4, 3)
    fz, fxy = f4[..., 2], np.abs(f4[..., :2]).max(axis=-1)
    st = c
    per_foot = np.linalg.norm(np.diff(f4, axis=1), axis=-1)  # [b, T-1, 4]
    return {
        "steps": int(f.shape[1]),
        "mean_abs_dF": float(df.mean()),
        "max_abs_dF": float(df.max()),
        "mean_abs_dF_no_switch": float(df[~switch].mean()) if (~switch).any() else None,
        "max_abs_dF_no_switch": float(df[~switch].max()) if (~switch).any() else None,
        "mean_abs_dF_per_foot": {k: float(per_foot[..., i].mean())
                                 for i, k in enumerate(FOOT_NAMES)},
        "mean_abs_F": float(np.linalg.norm(f, axis=-1).mean()),
        "min_fz": float(fz[st].min()) if st.any() else None,
        "neg_fz_fraction": float((fz[st] < -tol).mean()) if st.any() else None,
        "cone_violation_fraction": float((fxy[st] > mu * fz[st] + tol).mean())
        if st.any() else None,
    }


RECOVER_WINDOW = 0.8  # [s] at the end of a push run: two 0.4 s gait cycles
RECOVER_TOL = 0.1  # [m/s] |mean (v - v_cmd)| over that window


def velocity_error(log, control_dt: float, log_every: int,
                   window: float = RECOVER_WINDOW) -> np.ndarray:
    """[b] |mean (ċ_xy − v_cmd)| over the last ``window`` seconds of the logs (x [b, T, 12],
    v_cmd [b, T, 2]). The average is over whole gait cycles, so the gait's own oscillation
    within a cycle (large in bounding) cancels and a drift or a run-away does not."""
    k = max(1, int(round(window / (control_dt * log_every))))
    err = np.asarray(log.x)[:, -k:, 6:8] - np.asarray(log.v_cmd)[:, -k:]
    return np.linalg.norm(err.mean(axis=1), axis=-1)


def recovered(log, control_dt: float, log_every: int, window: float = RECOVER_WINDOW,
              tol: float = RECOVER_TOL) -> np.ndarray:
    """[b] bool: :func:`velocity_error` below ``tol``."""
    return velocity_error(log, control_dt, log_every, window) < tol


def push_table(rows: list[dict], impulses, directions: int, errors=None,
               tol: float = RECOVER_TOL) -> dict:
    """Success per impulse from the rows of a ``push_grid`` batch (robot i: impulse
    ``i // directions``, direction ``i % directions``): not fallen and, where ``errors``
    [B] (:func:`velocity_error`) are given, back at the command by the end: an error below
    ``tol`` plus the largest error of the unpushed robots (impulse 0, when in the grid), so
    a gait that drifts on its own is judged against its own drift."""
    fell = np.asarray([bool(r["fell"]) for r in rows])
    n, shape = len(impulses) * directions, (len(impulses), directions)
    ok = ~fell[:n]
    out = {"criterion": "not fallen"}
    if errors is not None:
        e = np.asarray(errors, np.float64)[:n]
        ctrl = [i for i, v in enumerate(impulses) if v == 0]
        base = float(e.reshape(shape)[ctrl].max()) if ctrl else 0.0
        ok = ok & (e < base + tol)
        out["criterion"] = (f"not fallen and |mean(v - v_cmd)| over the last {RECOVER_WINDOW}"
                            f" s below {tol} m/s + the unpushed robots' {base:.3f} m/s")
        out["velocity_error"] = e.reshape(shape).tolist()
        out["control_error"] = base
    grid = ok.reshape(shape)
    return {**out, "fall_rate": fell[:n].reshape(shape).mean(axis=1).tolist(),
            "impulses": [float(v) for v in impulses], "directions": directions,
            "direction_deg": [360.0 * k / directions for k in range(directions)],
            "success_rate": grid.mean(axis=1).tolist(),
            "success": grid.astype(int).tolist()}


def _tracking(res, cfg, rows):
    ev = cfg.eval
    out = {"commands": [r["v_cmd"] for r in rows],
           "velocity_rmse": [r["velocity_rmse"] for r in rows],
           "fell": [r["fell"] for r in rows]}
    n = res.log.x.shape[0]
    if n:
        k = min(int(round(ev.settle * ev.controller.control_hz / ev.log_every)),
                res.log.x.shape[1] - 1)
        mv = np.asarray(res.log.x)[:, k:, 6:8].mean(axis=1)
        bias = np.linalg.norm(mv - np.asarray(res.log.v_cmd)[:, k:].mean(axis=1), axis=-1)
        out["mean_velocity"] = mv.tolist() + [None] * (len(rows) - n)
        out["mean_velocity_error"] = bias.tolist() + [None] * (len(rows) - n)
    plots.tracking_rmse(out["commands"], out["velocity_rmse"], out["fell"],
                        f"{cfg.gait.name} on {ev.sim}: RMSE per command (red: fell)",
                        os.path.join(cfg.out_dir, "tracking_rmse.png"))
    return out, {"tracking_plot": "tracking_rmse.png"}


def _push(res, cfg, rows):
    pg = cfg.eval.push_grid
    if not pg.impulses:
        return {"note": "no eval.push_grid"}, {}
    ev = cfg.eval
    err = None
    if res.log.x.shape[0] >= len(rows):
        err = velocity_error(res.log, 1.0 / ev.controller.control_hz, ev.log_every)
    out = push_table(rows, pg.impulses, pg.directions, err)
    plots.push_success(out["impulses"], out["success_rate"],
                       f"{cfg.gait.name}: pushes from {pg.directions} directions "
                       f"({pg.duration:g} s)", os.path.join(cfg.out_dir, "push_success.png"))
    return out, {"push_plot": "push_success.png"}


def _force_smoothness(res, cfg, rows):
    ev = cfg.eval
    if ev.log_every != 1 or res.log.forces.shape[0] == 0:
        return {"note": "needs eval.log_every=1 and eval.plot_robots >= 1"}, {}
    dt = 1.0 / ev.controller.control_hz
    mu = ev.controller.mu
    out = {"first_second": force_stats(res.log.forces[:1], res.log.contact[:1], dt, mu, 1.0),
           "whole_run": force_stats(res.log.forces[:1], res.log.contact[:1], dt, mu)}
    n = min(res.log.forces.shape[1], int(round(1.0 / dt)))
    fs = out["first_second"]
    plots.force_profile(res.log.forces[0, :n], dt,
                        f"{cfg.gait.name}, v_cmd {rows[0]['v_cmd']}: first second; mean |ΔF| "
                        f"{fs['mean_abs_dF']:.2f} N/step ({fs['mean_abs_dF_no_switch']:.2f} off "
                        "contact switches)", os.path.join(cfg.out_dir, "force_profile.png"))
    return out, {"force_profile_plot": "force_profile.png"}


def _constraints(res, cfg, rows):
    ev = cfg.eval
    out = {"constrained": ev.controller.constrained,
           "falls": int(sum(bool(r["fell"]) for r in rows)), "robots": len(rows),
           "min_fz": min((r["min_fz"] for r in rows if r["min_fz"] is not None),
                         default=None),
           "slip": [r["slip"] for r in rows]}
    if ev.log_every == 1 and res.log.forces.shape[0]:
        out["forces"] = force_stats(res.log.forces, res.log.contact,
                                    1.0 / ev.controller.control_hz, ev.controller.mu)
    return out, {}


def _prediction_rate(res, cfg, rows):
    c = cfg.eval.controller
    return {"value_hz": c.control_hz / c.value_divisor, "value_divisor": c.value_divisor,
            "falls": int(sum(bool(r["fell"]) for r in rows)), "robots": len(rows)}, {}


def _vs_boxddp(res, cfg, rows):
    out = {"source": cfg.eval.source, "timing": dict(res.timing)}
    pg = cfg.eval.push_grid
    if pg.impulses:
        ev = cfg.eval
        err = (velocity_error(res.log, 1.0 / ev.controller.control_hz, ev.log_every)
               if res.log.x.shape[0] >= len(rows) else None)
        out["push"] = push_table(rows, pg.impulses, pg.directions, err)
    return out, {}


def _noise_latency(res, cfg, rows):
    ev = cfg.eval
    return {"noise_std": list(ev.noise_std),
            "latency_s": ev.latency_steps() / ev.controller.control_hz,
            "falls": int(sum(bool(r["fell"]) for r in rows)), "robots": len(rows)}, {}


ROBUSTNESS_BINS = 5
ROBUSTNESS_RMSE = 0.1  # [m/s] a robot "tracked" when it walked with at most this RMSE


def _robustness(res, cfg, rows):
    """Randomised plants (``eval.scenario``): totals, success per bin of every drawn factor
    (:func:`vnqp.sim.metrics.by_factor`), the per-robot draw beside its fall and RMSE
    (``robustness.csv``), and plots of success and RMSE against each factor."""
    from vnqp.sim.metrics import by_factor, success

    if not res.draw:
        return {"note": "no eval.scenario (robots 0)"}, {}
    fell = np.asarray(res.metrics["fell"], bool)
    rmse = np.where(np.asarray(res.metrics["failed"]), np.nan, res.metrics["velocity_rmse"])
    ranges = cfg.eval.scenario.ranges(cfg.gait.max_speed())
    table = by_factor(res.draw, fell, rmse, bins=ROBUSTNESS_BINS, rmse_tol=ROBUSTNESS_RMSE,
                      ranges=ranges)
    out = {"robot": cfg.ocp.robot, "gait": cfg.gait.name,
           "totals": success(fell, rmse, ROBUSTNESS_RMSE), "by_factor": table,
           "ranges": {k: list(v) for k, v in ranges.items()}}
    names = list(res.draw)
    with open(os.path.join(cfg.out_dir, "robustness.csv"), "w") as f:
        f.write(",".join(["robot", *names, "fell", "fall_time", "velocity_rmse"]) + "\n")
        for i in range(fell.size):
            vals = [f"{res.draw[k][i]:.6g}" for k in names]
            f.write(",".join([str(i), *vals, str(int(fell[i])),
                              f"{res.metrics['fall_time'][i]:.4g}", f"{rmse[i]:.5g}"]) + "\n")
    tot = out["totals"]
    plots.robustness(res.draw, fell, rmse, table, ROBUSTNESS_RMSE,
                     f"{cfg.ocp.robot} {cfg.gait.name}: {tot['robots']} randomised robots, "
                     f"walked {tot['walked']:.1%}, tracked (RMSE ≤ {ROBUSTNESS_RMSE}) "
                     f"{tot['tracked']:.1%} — dots: RMSE per robot (x: fell), line: tracked "
                     "rate per bin (right axis)", os.path.join(cfg.out_dir, "robustness.png"))
    return out, {"robustness_plot": "robustness.png", "robustness_csv": "robustness.csv"}


def robustness_table(out: dict) -> str:
    """A text table of one robustness run's ``metrics["experiment"]``: per factor, the
    tracked rate (walked rate) per bin."""
    lines = []
    for name, t in out["by_factor"].items():
        e = t["edges"]
        cells = [f"[{e[i]:.3g},{e[i + 1]:.3g}) n={t['robots'][i]}: "
                 + ("-" if t["tracked"][i] is None else
                    f"{t['tracked'][i]:.0%} ({t['walked'][i]:.0%})")
                 for i in range(len(t["robots"]))]
        lines.append(f"{name:>18}  " + " | ".join(cells))
    return "\n".join(lines)


def training_run_info(checkpoint: str | None) -> dict:
    """What a checkpoint's training run (the directory holding ``checkpoints/``) records:
    its Hydra overrides, ``train_data`` and ValueNet model config (``.hydra/config.yaml``),
    the dataset's value Hessian (its manifest) and validation metrics
    (``valuenet/summary.json``); empty where absent."""
    import yaml

    if not checkpoint:
        return {}
    run = os.path.dirname(os.path.normpath(checkpoint))
    out: dict = {"run": run}
    ov = os.path.join(run, ".hydra", "overrides.yaml")
    if os.path.exists(ov):
        out["overrides"] = [str(o) for o in yaml.safe_load(open(ov)) or []]
    cf = os.path.join(run, ".hydra", "config.yaml")
    if os.path.exists(cf):
        c = yaml.safe_load(open(cf))
        out["model"] = c.get("valuenet", {}).get("model")
        out["train_data"] = c.get("train_data")
        man = os.path.join(str(out["train_data"]), "manifest.json")
        if out["train_data"] and os.path.exists(man):
            d = json.load(open(man))["config"]
            out["hessian"] = d.get("data", {}).get("hessian")
            out["gait"] = d.get("problem", {}).get("gait_name")
    sm = os.path.join(run, "valuenet", "summary.json")
    if os.path.exists(sm):
        s = json.load(open(sm))
        out["samples"] = s.get("dataset", {}).get("samples")
        out["val_l1"] = s.get("valuenet", {}).get("val_l1")
        out["qp_force_mean_abs_N"] = s.get("qp_force", {}).get("mean_abs_N")
    return out


def _learning_ablations(res, cfg, rows):
    return {"training": training_run_info(cfg.eval.checkpoint),
            "falls": int(sum(bool(r["fell"]) for r in rows)), "robots": len(rows)}, {}


def _generic(res, cfg, rows):
    return {}, {}


_ANALYZE = {"tracking": _tracking, "push": _push, "obstacles": _generic,
            "force_smoothness": _force_smoothness, "constraints": _constraints,
            "prediction_rate": _prediction_rate, "vs_boxddp": _vs_boxddp,
            "learning_ablations": _learning_ablations, "noise_latency": _noise_latency,
            "robustness": _robustness}


def analyze(name: str, res, cfg, rows: list[dict]) -> tuple[dict, dict]:
    """(``metrics["experiment"]``, {file key: PNG name}) for experiment ``name`` of one
    ``vnqp-eval`` run (``res``: :class:`vnqp.apps.evaluate.EvalResult`; ``rows``: per-robot
    rows of :func:`vnqp.apps.evaluate.tabulate`); PNGs are written into ``cfg.out_dir``."""
    if name not in _ANALYZE:
        raise ValueError(f"eval.experiment={name!r} is not one of {ANALYSES}")
    out, files = _ANALYZE[name](res, cfg, rows)
    return {"name": name, **out}, files
