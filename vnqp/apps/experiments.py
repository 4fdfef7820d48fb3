"""The paper's experiments (issue 7): per-run analysis for ``vnqp-eval experiment=<name>``
and the cross-run summaries that ``experiments/report.py`` turns into the report.

Per run, :func:`analyze` (called by :func:`vnqp.apps.evaluate.run` when ``eval.experiment`` is
set) returns ``metrics["experiment"]`` — a dict with at least ``name`` — and writes the
experiment's extra PNGs into the run directory. It reads only the run's result: per-robot
rows (``metrics["robots"]``) and the full-rate logs of the plotted robots (presets that
need logs set ``eval.plot_robots`` and ``eval.log_every=1``).

Across runs, :func:`load_runs` reads run directories (``metrics.json`` written by
``vnqp-eval`` or by the main job / ``vnqp-train``) and the ``summarize_*`` functions
compute the numbers that the report sets beside the paper's claims. No Hydra here.
"""

import glob
import json
import os

import numpy as np

from vnqp.robot import FOOT_NAMES

ANALYSES = ("tracking", "push", "obstacles", "force_smoothness", "constraints",
            "prediction_rate", "vs_boxddp", "learning_ablations", "noise_latency",
            "robustness")
MU = 0.6  # friction coefficient of the QP's pyramid (vnqp.qp.ForceQPParams.mu)


# ----------------------------------------------------------------------------- per run


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def force_stats(forces, contact, dt: float, seconds: float | None = None,
                mu: float = MU) -> dict:
    """Force-profile statistics of logged robots over their first ``seconds`` (None: all).

    forces [b, T, 12] commanded (FL FR HL HR × xyz), contact [b, T, 4] scheduled, at the
    full control rate (``dt``). ``mean_abs_dF``: mean over steps of |F_t − F_{t−1}| (the
    12-vector norm, as :func:`vnqp.apps.evaluate.compute_metrics`); ``mean_abs_dF_no_switch``:
    the same over steps where no foot's scheduled contact changes (a lift-off or
    touch-down is a jump by design); ``mean_abs_F``: mean |F| over steps. Per stance
    foot-step: ``min_fz``, ``neg_fz_fraction`` (F_z < -tol) and ``cone_violation_fraction``
    (outside the QP's friction pyramid: max(|F_x|, |F_y|) > μ F_z + tol), ``tol`` = 0.01 N
    (the QP solver's residuals are far below it).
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
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 3))
    lab = [f"({c[0]:+.1f},{c[1]:+.1f})" if not isinstance(c[0], list) else "sched"
           for c in out["commands"]]
    v = [np.nan if x is None else x for x in out["velocity_rmse"]]
    ax.bar(range(len(v)), v, color=["C3" if f else "C0" for f in out["fell"]])
    ax.set_xticks(range(len(v)), lab, rotation=30, fontsize=7)
    ax.set_ylabel("velocity RMSE [m/s]")
    ax.set_title(f"{cfg.gait.name} on {ev.sim}: RMSE per command (red: fell)", fontsize=9)
    fig.tight_layout()
    fig.savefig(os.path.join(cfg.out_dir, "tracking_rmse.png"), dpi=100)
    plt.close(fig)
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
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5, 3))
    ax.plot(out["impulses"], out["success_rate"], "o-")
    ax.set_xlabel("impulse [N s]")
    ax.set_ylabel("success rate")
    ax.set_ylim(-0.05, 1.05)
    ax.set_title(f"{cfg.gait.name}: pushes from {pg.directions} directions "
                 f"({pg.duration:g} s)", fontsize=9)
    fig.tight_layout()
    fig.savefig(os.path.join(cfg.out_dir, "push_success.png"), dpi=100)
    plt.close(fig)
    return out, {"push_plot": "push_success.png"}


def _force_smoothness(res, cfg, rows):
    ev = cfg.eval
    if ev.log_every != 1 or res.log.forces.shape[0] == 0:
        return {"note": "needs eval.log_every=1 and eval.plot_robots >= 1"}, {}
    dt = 1.0 / ev.controller.control_hz
    out = {"first_second": force_stats(res.log.forces[:1], res.log.contact[:1], dt, 1.0),
           "whole_run": force_stats(res.log.forces[:1], res.log.contact[:1], dt)}
    plt = _plt()
    n = min(res.log.forces.shape[1], int(round(1.0 / dt)))
    t = (np.arange(n) + 1) * dt
    f = res.log.forces[0, :n].reshape(n, 4, 3)
    fig, ax = plt.subplots(4, 1, figsize=(7, 7), sharex=True)
    for k, foot in enumerate(FOOT_NAMES):
        for j, lab in enumerate("xyz"):
            ax[k].plot(t, f[:, k, j], lw=0.9, label=f"$F_{lab}$")
        ax[k].set_ylabel(f"{foot} [N]")
    ax[0].legend(ncol=3, fontsize=7)
    ax[-1].set_xlabel("time [s]")
    fs = out["first_second"]
    fig.suptitle(f"{cfg.gait.name}, v_cmd {rows[0]['v_cmd']}: first second; mean |ΔF| "
                 f"{fs['mean_abs_dF']:.2f} N/step ({fs['mean_abs_dF_no_switch']:.2f} off "
                 "contact switches)", fontsize=9)
    fig.tight_layout()
    fig.savefig(os.path.join(cfg.out_dir, "force_profile.png"), dpi=100)
    plt.close(fig)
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
                                    1.0 / ev.controller.control_hz)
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
    plt = _plt()
    cols = 4
    nrow = -(-len(names) // cols)
    fig, ax = plt.subplots(nrow, cols, figsize=(3.2 * cols, 2.4 * nrow), squeeze=False)
    for a, name in zip(ax.flat, names, strict=False):
        v = np.asarray(res.draw[name])
        a.scatter(v[~fell], rmse[~fell], s=4, c="C0", label="walked")
        if fell.any():
            a.scatter(v[fell], np.full(fell.sum(), 0.0), s=8, c="C3", marker="x", label="fell")
        a.axhline(ROBUSTNESS_RMSE, color="0.6", lw=0.6)
        a.set_xlabel(name, fontsize=8)
        a.set_ylabel("RMSE [m/s]", fontsize=8)
        t = table[name]
        mid = 0.5 * (np.asarray(t["edges"][:-1]) + np.asarray(t["edges"][1:]))
        b = a.twinx()
        b.plot(mid, [np.nan if w is None else w for w in t["tracked"]], "k.-", lw=1)
        b.set_ylim(-0.05, 1.05)
        b.tick_params(labelsize=7)
        a.tick_params(labelsize=7)
    for a in list(ax.flat)[len(names):]:
        a.axis("off")
    ax[0, 0].legend(fontsize=6)
    tot = out["totals"]
    fig.suptitle(f"{cfg.ocp.robot} {cfg.gait.name}: {tot['robots']} randomised robots, walked "
                 f"{tot['walked']:.1%}, tracked (RMSE ≤ {ROBUSTNESS_RMSE}) {tot['tracked']:.1%}"
                 " — dots: RMSE per robot (x: fell), line: tracked rate per bin (right axis)",
                 fontsize=8)
    fig.tight_layout()
    fig.savefig(os.path.join(cfg.out_dir, "robustness.png"), dpi=100)
    plt.close(fig)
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


# ----------------------------------------------------------------------------- across runs


def load_runs(roots) -> list[dict]:
    """Every ``metrics.json`` under the directories ``roots`` (recursively), each as the
    parsed dict plus ``_dir`` (its run directory) and ``_overrides`` (Hydra's
    ``.hydra/overrides.yaml`` when present), sorted by directory."""
    import yaml

    runs = []
    for root in roots:
        for path in sorted(glob.glob(os.path.join(root, "**", "metrics.json"), recursive=True)):
            with open(path) as f:
                m = json.load(f)
            d = os.path.dirname(path)
            ov = os.path.join(d, ".hydra", "overrides.yaml")
            m["_dir"] = d
            m["_overrides"] = yaml.safe_load(open(ov)) if os.path.exists(ov) else []
            runs.append(m)
    return runs


def experiment_of(run: dict) -> str | None:
    """The experiment a run belongs to: ``vnqp-eval``'s ``experiment.name``, or
    ``learning_ablations`` for a training run made with that preset."""
    e = run.get("experiment")
    if isinstance(e, dict) and e.get("name"):
        return e["name"]
    if any(str(o).startswith("experiment=learning_ablations") for o in run["_overrides"]):
        return "learning_ablations"
    return None


def by_experiment(runs: list[dict]) -> dict[str, list[dict]]:
    out: dict[str, list[dict]] = {}
    for r in runs:
        name = experiment_of(r)
        if name:
            out.setdefault(name, []).append(r)
    return out


def lowest_stable_rate(runs: list[dict]) -> dict[str, dict]:
    """Per gait, from ``prediction_rate`` runs: the value rates [Hz] tried, which were
    stable (no robot fell), and the lowest rate at and above which every rate tried was
    stable (None if the fastest already failed)."""
    out: dict[str, dict] = {}
    for r in runs:
        e = r["experiment"]
        g = out.setdefault(r["gait"], {"rates": {}})
        g["rates"][e["value_hz"]] = e["falls"] == 0
    for g in out.values():
        rates = sorted(g["rates"], reverse=True)
        lowest = None
        for hz in rates:
            if not g["rates"][hz]:
                break
            lowest = hz
        g["lowest_stable_hz"] = lowest
        g["rates"] = {str(k): g["rates"][k] for k in rates}
    return out


# ----------------------------------------------------------------------------- claims

TRACK_TOL = 0.05  # [m/s] |mean velocity - command| below which a command is "tracked well"
PUSH_TEST_IMPULSE = 1.0  # [N s] pushes up to this (~0.4 m/s on Solo12) must all be survived
SMOOTH_TOL = 0.05  # mean |ΔF| per step off contact switches, relative to mean |F|
OBSTACLE_CLAIM_HEIGHT = 0.025  # [m] the paper's obstacle height


def _gait_runs(runs, gait):
    return [r for r in runs if r["gait"] == gait]


def _fmt(v, f=".3f"):
    return "-" if v is None else format(v, f)


def tracking_summary(runs: list[dict]) -> dict[str, dict]:
    """Per gait: commands, falls, RMSE mean/max over robots that stayed up, and the
    per-command rows, from ``tracking`` runs (the last run of each gait)."""
    out = {}
    for r in runs:
        rows, e = r["robots"], r["experiment"]
        mv = e.get("mean_velocity") or [None] * len(rows)
        bias = e.get("mean_velocity_error") or [None] * len(rows)
        up = [x["velocity_rmse"] for x in rows if not x["fell"] and x["velocity_rmse"] is not None]
        ok = [not x["fell"] and b is not None and b < TRACK_TOL
              for x, b in zip(rows, bias, strict=True)]
        bu = [b for x, b in zip(rows, bias, strict=True) if not x["fell"] and b is not None]
        out[r["gait"]] = {"commands": len(rows), "falls": sum(bool(x["fell"]) for x in rows),
                          "rmse_mean_standing": float(np.mean(up)) if up else None,
                          "rmse_max_standing": float(np.max(up)) if up else None,
                          "mean_error_max_standing": float(np.max(bu)) if bu else None,
                          "tracked": int(sum(ok)),
                          "rows": [(x["v_cmd"], v, b, x["velocity_rmse"], x["fell"])
                                   for x, v, b in zip(rows, mv, bias, strict=True)],
                          "seconds": r["seconds"], "sim": r["sim"], "dir": r["_dir"]}
    return out


def push_summary(runs: list[dict]) -> dict[str, dict]:
    """Per gait: the success table and the largest impulse up to which every push of
    every smaller-or-equal impulse was survived (``max_full_success``; None: not even the
    smallest)."""
    out = {}
    for r in runs:
        e = r["experiment"]
        if "impulses" not in e:
            continue
        best = None
        for imp, sr in zip(e["impulses"], e["success_rate"], strict=True):
            if sr < 1.0:
                break
            best = imp
        out[r["gait"]] = {**{k: e[k] for k in ("impulses", "success_rate", "fall_rate",
                                                "directions", "criterion")},
                          "max_full_success": best, "dir": r["_dir"], "sim": r["sim"],
                          "push_duration": r["config"]["eval"]["push_grid"]["duration"]}
    return out


def obstacles_summary(runs: list[dict]) -> dict[str, dict]:
    """Per gait: obstacle heights [m] (sorted) with robots, falls, success rate (no fall) and
    the standing robots' velocity RMSE."""
    out: dict[str, dict] = {}
    for r in runs:
        a = r["aggregate"]
        out.setdefault(r["gait"], {"rows": [], "sim": r["sim"], "seconds": r["seconds"]})
        out[r["gait"]]["rows"].append({
            "height": float(r["config"]["eval"]["obstacle_height"]), "robots": a["robots"],
            "falls": a["falls"], "success_rate": 1.0 - a["fall_rate"],
            "rmse_standing": a["velocity_rmse_mean_standing"],
            "speeds": sorted({round(float(np.hypot(*c)), 3)
                              for c in r["config"]["eval"]["commands"]})})
    for s in out.values():
        s["rows"].sort(key=lambda row: row["height"])
    return out


def constraints_summary(runs: list[dict]) -> dict[str, dict]:
    """Per gait and ``constrained`` (True/False): falls, min Fz, negative-Fz and cone
    violation fractions, mean slip (MJX)."""
    out: dict[str, dict] = {}
    for r in runs:
        e = r["experiment"]
        f = e.get("forces", {})
        slips = [s for s in e.get("slip", []) if s is not None]
        out.setdefault(r["gait"], {})[bool(e["constrained"])] = {
            "falls": e["falls"], "robots": e["robots"], "min_fz": e["min_fz"],
            "neg_fz_fraction": f.get("neg_fz_fraction"),
            "cone_violation_fraction": f.get("cone_violation_fraction"),
            "slip_mean": float(np.mean(slips)) if slips else None,
            "rmse_mean": r["aggregate"]["velocity_rmse_mean"], "sim": r["sim"]}
    return out


def claims(groups: dict[str, list[dict]]) -> list[dict]:
    """Rows ``{experiment, paper, ours, reproduced}`` setting our numbers beside the
    paper's statements (criteria in the module constants, stated in the rows)."""
    rows = []
    add = lambda exp, paper, ours, rep: rows.append(  # noqa: E731
        {"experiment": exp, "paper": paper, "ours": ours, "reproduced": rep})
    tr = tracking_summary(groups.get("tracking", []))
    for g, s in sorted(tr.items()):
        ok = s["tracked"] == s["commands"]
        add(f"1 tracking ({g})", f"{g}: commanded velocity 'tracked very well' (fwd/back, "
            "several speeds, sim and robot)",
            f"{s['tracked']}/{s['commands']} commands (up to 0.6 m/s) tracked, falls "
            f"{s['falls']}; robots that stayed up: max |mean v − cmd| "
            f"{_fmt(s['mean_error_max_standing'])} m/s, RMSE mean "
            f"{_fmt(s['rmse_mean_standing'])}, max {_fmt(s['rmse_max_standing'])} m/s",
            "yes" if ok else ("partly" if s["tracked"] else "no"))
    ps = push_summary(groups.get("push", []))
    for g, s in sorted(ps.items()):
        small = [sr for imp, sr in zip(s["impulses"], s["success_rate"], strict=True)
                 if imp <= PUSH_TEST_IMPULSE + 1e-9]
        ok = bool(small) and min(small) == 1.0
        nofall = None
        for imp, fr in zip(s["impulses"], s["fall_rate"], strict=True):
            if fr > 0:
                break
            nofall = imp
        add(f"2 push ({g})", "robot stays stable under random manual pushes (real robot, "
            "qualitative)", f"no fall in any of {s['directions']} directions up to "
            f"{_fmt(nofall, 'g')} N s; success (recovered) up to "
            f"{_fmt(s['max_full_success'], 'g')} N s; success at "
            + ", ".join(f"{i:g}: {sr:.0%}" for i, sr in zip(s["impulses"], s["success_rate"],
                                                              strict=True)),
            ("yes" if ok else "no") + f" (criterion: every push <= {PUSH_TEST_IMPULSE:g} N s "
            "survived and recovered)")
    obs = obstacles_summary(groups.get("obstacles", []))
    for g, s in sorted(obs.items()):
        at = [row for row in s["rows"] if abs(row["height"] - OBSTACLE_CLAIM_HEIGHT) < 1e-9]
        sr = at[0]["success_rate"] if at else None
        add(f"3 obstacles ({g})", f"stable over {100 * OBSTACLE_CLAIM_HEIGHT:g} cm obstacles "
            "(real robot, trot and bound)",
            f"walking at {', '.join(f'{v:g}' for v in s['rows'][0]['speeds'])} m/s over a "
            "box across the path (" + s["sim"] + "), no fall: " + ", ".join(
                f"{100 * row['height']:g} cm {row['robots'] - row['falls']}/{row['robots']}"
                for row in s["rows"]),
            "not run at that height" if sr is None else
            "yes" if sr == 1.0 else "partly" if sr > 0 else "no")
    if not obs:
        add("3 obstacles", "stable over 2.5 cm obstacles (real robot)",
            "not run (vnqp-eval -m experiment=obstacles, MJX)", "not run")
    for r in groups.get("force_smoothness", []):
        fs = r["experiment"].get("first_second")
        if not fs:
            continue
        rel = fs["mean_abs_dF_no_switch"] / fs["mean_abs_F"]
        add(f"4 force smoothness ({r['gait']})", "force profile of the first second of "
            "bounding 'quite smooth' in simulation",
            f"mean |ΔF| {fs['mean_abs_dF_no_switch']:.3f} N/step off contact switches "
            f"({fs['mean_abs_dF']:.3f} with them; max {fs['max_abs_dF_no_switch']:.2f}) vs "
            f"mean |F| {fs['mean_abs_F']:.1f} N: {rel:.1%}",
            ("yes" if rel < SMOOTH_TOL else "no") + f" (criterion: < {SMOOTH_TOL:.0%})"
            if r["gait"] == "bound" else "(trot: no claim)")
    cs = constraints_summary(groups.get("constraints", []))
    for g, s in sorted(cs.items()):
        on, off = s.get(True), s.get(False)
        if not (on and off):
            continue
        ours = (f"unconstrained: min Fz {_fmt(off['min_fz'], '.2f')} N, Fz<0 in "
                f"{_fmt(off['neg_fz_fraction'], '.1%')} of stance foot-steps, cone violated in "
                f"{_fmt(off['cone_violation_fraction'], '.1%')}, slip {_fmt(off['slip_mean'])}, "
                f"falls {off['falls']}/{off['robots']}; constrained: min Fz "
                f"{_fmt(on['min_fz'], '.2f')} N, falls {on['falls']}/{on['robots']}")
        if g == "trot":
            rep = "yes" if (off["min_fz"] or 0) < 0 and off["falls"] == 0 else "no"
            paper = "trot without QP bounds: negative Fz applied, motion stays robust"
        else:
            rep = "yes" if off["falls"] > on["falls"] else "no"
            paper = "bound without QP bounds: legs slip, motion becomes unstable"
            if rep == "no" and off["sim"] == "centroidal":
                rep = "no (the centroidal model cannot slip; needs MJX)"
        add(f"5 constraints ({g})", paper, ours, rep)
    lr = lowest_stable_rate(groups.get("prediction_rate", []))
    for g, s in sorted(lr.items()):
        tried = ", ".join(f"{float(k):g} Hz {'ok' if v else 'fell'}" for k, v in
                          s["rates"].items())
        low = s["lowest_stable_hz"]
        if g == "bound":
            rep = ("yes" if low == 62.5 else
                   "no (stable at lower rates too)" if low is not None and low < 62.5 else "no")
            paper = "bound stable with the value at 500 → 62.5 Hz, unstable below"
        else:
            rep, paper = "(no claim for trot)", "-"
        add(f"6 prediction rate ({g})", paper, f"lowest stable {_fmt(low, 'g')} Hz ({tried})",
            rep)
    for r in groups.get("vs_boxddp", []):
        t = r["experiment"].get("timing", {})
        add(f"7 vs BoxDDP ({r['gait']}, {r['source']})", "(beyond the paper)",
            f"RMSE mean {_fmt(r['aggregate']['velocity_rmse_mean'])} m/s, falls "
            f"{r['aggregate']['falls']}/{r['aggregate']['robots']}, "
            f"{_fmt(t.get('ms_per_control_step'), '.2f')} ms per control step "
            f"({t.get('robots')} robots batched)", "-")
    abl = groups.get("learning_ablations", [])
    for hess in sorted({str(r["experiment"].get("training", {}).get("hessian")) for r in abl}):
        by = {}
        for r in abl:
            t = r["experiment"].get("training", {})
            m = t.get("model") or {}
            if str(t.get("hessian")) == hess and not m.get("drop_foot_positions"):
                by[bool(m.get("normalize_targets", True))] = (t.get("qp_force_mean_abs_N"),
                                                              r["aggregate"]["falls"],
                                                              r["aggregate"]["robots"])
        if True in by and False in by and by[True][0] is not None and by[False][0] is not None:
            (e1, f1, n1), (e0, f0, n0) = by[True], by[False]
            add(f"8 target normalisation ({hess} Hessian)", "normalising the predicted "
                "gradient and Hessian (zero mean, unit variance) mediates the QP's "
                "sensitivity to small prediction errors",
                f"QP force error vs true targets {e1:.2f} N normalised vs {e0:.2f} N not; "
                f"closed loop falls {f1}/{n1} vs {f0}/{n0}",
                ("yes (offline QP forces)" if e1 < e0 else "no")
                + ("; closed loop inconclusive (both fail at this data scale)"
                   if f1 == n1 and f0 == n0 else ""))
    kinds = {}
    for r in abl:
        t = r["experiment"].get("training", {})
        m = t.get("model") or {}
        if m.get("normalize_targets", True) and not m.get("drop_foot_positions"):
            kinds[(str(t.get("hessian")), m.get("targets", "g"))] = (
                t.get("qp_force_mean_abs_N"), r["aggregate"]["falls"], r["aggregate"]["robots"])
    for (hess, kind), (e_full, f_full, n_full) in sorted(kinds.items()):
        red = kinds.get((hess, "velocity")) or kinds.get((hess, "g"))
        if kind != "full" or red is None or e_full is None or red[0] is None:
            continue
        add(f"8 reduced vs full targets ({hess} Hessian)", "learning the reduced "
            "(g, V^vv) instead of the full (V^x, V^xx) is 'very important to yield good "
            "results'", f"QP force error vs true targets {red[0]:.2f} N reduced vs "
            f"{e_full:.2f} N full; closed loop falls {red[1]}/{red[2]} vs {f_full}/{n_full}",
            ("yes (offline QP forces)" if red[0] < e_full else "no")
            + ("; closed loop inconclusive (both fail at this data scale)"
               if red[1] == red[2] and f_full == n_full else ""))
    for r in abl:
        t = r["experiment"].get("training", {})
        m = t.get("model") or {}
        if m.get("normalize_targets", True):
            add(f"8 ablation ({t.get('hessian')} Hessian, foot positions "
                f"{'dropped' if m.get('drop_foot_positions') else 'kept'}, "
                f"{m.get('targets', 'g')} targets)",
                "(beyond the paper)", f"QP force error {_fmt(t.get('qp_force_mean_abs_N'), '.2f')}"
                f" N, val L1 {_fmt(t.get('val_l1'))}, closed-loop falls "
                f"{r['aggregate']['falls']}/{r['aggregate']['robots']} ({t.get('samples')} "
                "training samples)", "-")
    return rows
