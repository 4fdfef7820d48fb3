"""One Markdown report of the paper's experiments (issue 7) from run directories alone.

    python experiments/report.py multirun/vnqp-eval outputs/vnqp-eval --out report/

Reads every ``metrics.json`` under the given directories (``vnqp-eval experiment=<name>``
runs, each analysed by :mod:`vnqp.apps.experiments`; :func:`load_runs`), summarises them
per experiment across runs (``*_summary``, :func:`lowest_stable_rate`), sets our numbers
beside the paper's claims (:func:`claims`, judged by the criteria below), adds one section
per experiment with its table and figures (copied into ``<out>/figures/``), and states the
scale (simulator, robots, seconds, seeds) of every run. Writes ``<out>/report.md`` and
``<out>/report.json`` (the numbers of the tables).
"""

import argparse
import glob
import json
import os
import shutil

import numpy as np

# The criteria a claim is judged "reproduced" by.
TRACK_TOL = 0.05  # [m/s] |mean velocity - command| below which a command is "tracked well"
PUSH_TEST_IMPULSE = 1.0  # [N s] pushes up to this (~0.4 m/s on Solo12) must all be survived
SMOOTH_TOL = 0.05  # mean |ΔF| per step off contact switches, relative to mean |F|
OBSTACLE_CLAIM_HEIGHT = 0.025  # [m] the paper's obstacle height


# ----------------------------------------------------------------------------- runs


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


# ----------------------------------------------------------------------------- summaries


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


# ----------------------------------------------------------------------------- claims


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


# ----------------------------------------------------------------------------- the report

SECTIONS = (("tracking", "1. Velocity tracking", ("tracking_plot", "velocity_plot")),
            ("push", "2. Push robustness", ("push_plot",)),
            ("obstacles", "3. Obstacles", ()),
            ("force_smoothness", "4. Force smoothness", ("force_profile_plot",)),
            ("constraints", "5. Necessity of the QP constraints", ()),
            ("prediction_rate", "6. Value prediction rate", ()),
            ("vs_boxddp", "7. Learned one-step QP vs receding-horizon BoxDDP", ()),
            ("learning_ablations", "8. Learning ablations", ()),
            ("noise_latency", "9. Sensor noise and latency", ()))


def _table(head, rows):
    out = ["| " + " | ".join(h.replace("|", "\\|") for h in head) + " |",
           "|" + "---|" * len(head)]
    out += ["| " + " | ".join(str(c).replace("|", "\\|") for c in r) + " |" for r in rows]
    return out


def _label(run, drop=("experiment=",)):
    ov = [o for o in run["_overrides"] if not any(str(o).startswith(d) for d in drop)]
    return ", ".join(ov) or os.path.basename(run["_dir"])


def _figures(run, keys, out, tag):
    lines = []
    for k in keys:
        name = run.get("files", {}).get(k)
        src = os.path.join(run["_dir"], name) if name else None
        if src and os.path.exists(src):
            dst = f"{tag}_{name}"
            shutil.copy(src, os.path.join(out, "figures", dst))
            lines.append(f"![{tag} {k}](figures/{dst})")
    return lines


def _section(name, runs, out):
    lines = []
    if name == "tracking":
        for g, s in sorted(tracking_summary(runs).items()):
            lines += [f"**{g}** ({s['seconds']:g} s, {s['sim']}):", ""]
            lines += _table(["v_cmd [m/s]", "mean velocity [m/s]", "|mean − cmd| [m/s]",
                             "RMSE [m/s]", "fell"],
                            [(c, "-" if v is None else f"[{v[0]:+.3f}, {v[1]:+.3f}]",
                              _fmt(b), _fmt(e), "yes" if f else "no")
                             for c, v, b, e, f in s["rows"]])
            lines.append("")
    elif name == "push":
        for g, s in sorted(push_summary(runs).items()):
            lines += [f"**{g}** ({s['directions']} directions, {s['push_duration']:g} s "
                      f"pushes; success: {s['criterion']}):", ""]
            lines += _table(["impulse [N s]", "success", "fell"],
                            [(i, f"{sr:.0%}", f"{fr:.0%}") for i, sr, fr in
                             zip(s["impulses"], s["success_rate"], s["fall_rate"],
                                 strict=True)])
            lines.append("")
    elif name == "force_smoothness":
        rows = []
        for r in runs:
            for part in ("first_second", "whole_run"):
                fs = r["experiment"].get(part)
                if fs:
                    rows.append((r["gait"], part, _fmt(fs["mean_abs_dF"]),
                                 _fmt(fs["mean_abs_dF_no_switch"]),
                                 _fmt(fs["max_abs_dF_no_switch"], ".2f"),
                                 _fmt(fs["mean_abs_F"], ".2f")))
        lines += _table(["gait", "window", "mean |ΔF| [N/step]", "off switches",
                         "max off switches", "mean |F| [N]"], rows)
    elif name == "obstacles":
        summary = obstacles_summary(runs)
        rows = [(g, f"{100 * row['height']:g}", f"{row['robots'] - row['falls']}/{row['robots']}",
                 _fmt(row["rmse_standing"])) for g, s in sorted(summary.items())
                for row in s["rows"]]
        lines += _table(["gait", "height [cm]", "no fall", "RMSE standing [m/s]"], rows)
        lines += ["", _obstacles_plot(summary, out)]
    elif name == "constraints":
        rows = []
        for g, s in sorted(constraints_summary(runs).items()):
            for c in (True, False):
                if c in s:
                    v = s[c]
                    rows.append((g, c, f"{v['falls']}/{v['robots']}", _fmt(v["min_fz"], ".2f"),
                                 _fmt(v["neg_fz_fraction"], ".2%"),
                                 _fmt(v["cone_violation_fraction"], ".2%"), _fmt(v["slip_mean"]),
                                 _fmt(v["rmse_mean"])))
        lines += _table(["gait", "constrained", "falls", "min Fz [N]", "Fz<0", "cone violated",
                         "slip [m]", "RMSE [m/s]"], rows)
    elif name == "prediction_rate":
        rows = []
        for r in sorted(runs, key=lambda r: (r["gait"], -r["value_hz"])):
            a = r["aggregate"]
            rows.append((r["gait"], f"{r['value_hz']:g}", f"{a['falls']}/{a['robots']}",
                         _fmt(a["velocity_rmse_mean_standing"])))
        lines += _table(["gait", "value rate [Hz]", "falls", "RMSE (standing) [m/s]"], rows)
        low = lowest_stable_rate(runs)
        lines += ["", "Lowest stable rate: " + ", ".join(
            f"{g} {_fmt(s['lowest_stable_hz'], 'g')} Hz" for g, s in sorted(low.items()))]
    elif name == "vs_boxddp":
        rows = []
        for r in sorted(runs, key=lambda r: (r["gait"], r["source"])):
            a, t = r["aggregate"], r["experiment"].get("timing", {})
            rows.append((r["gait"], r["source"], f"{a['falls']}/{a['robots']}",
                         _fmt(a["velocity_rmse_mean"]), _fmt(t.get("ms_per_control_step"), ".2f"),
                         t.get("robots", "-"), r["config"]["eval"]["ddp_iterations"]
                         if r["source"] == "boxddp" else "-"))
        lines += _table(["gait", "source", "falls", "RMSE [m/s]", "ms / control step",
                         "robots batched", "DDP iterations"], rows)
    elif name == "learning_ablations":
        rows = []
        for r in runs:
            t = r["experiment"].get("training", {})
            a = r["aggregate"]
            m = t.get("model") or {}
            rows.append((t.get("hessian", "-"),
                         m.get("normalize_targets", "-"), m.get("drop_foot_positions", "-"),
                         m.get("targets", "-"), t.get("samples", "-"), _fmt(t.get("val_l1")),
                         _fmt(t.get("qp_force_mean_abs_N"), ".2f"),
                         f"{a['falls']}/{a['robots']}", _fmt(a["velocity_rmse_mean_standing"])))
        lines += _table(["dataset Hessian", "normalise targets", "drop feet", "targets", "samples",
                         "val L1 (own units)", "QP force err [N]", "falls",
                         "RMSE standing [m/s]"], rows)
    elif name == "noise_latency":
        rows = []
        for r in sorted(runs, key=lambda r: (r["gait"], r["experiment"]["noise_std"],
                                             r["experiment"]["latency_s"])):
            a, e = r["aggregate"], r["experiment"]
            rows.append((r["gait"], e["noise_std"], f"{1e3 * e['latency_s']:g}",
                         f"{a['falls']}/{a['robots']}", _fmt(a["velocity_rmse_mean_standing"])))
        lines += _table(["gait", "noise std [m, rad, m/s, rad/s]", "latency [ms]", "falls",
                         "RMSE standing [m/s]"], rows)
    else:
        rows = [(_label(r), f"{r['aggregate']['falls']}/{r['aggregate']['robots']}",
                 _fmt(r["aggregate"]["velocity_rmse_mean"])) for r in runs]
        lines += _table(["run", "falls", "RMSE [m/s]"], rows)
    return lines


def _obstacles_plot(summary, out):
    """Success rate vs obstacle height per gait, as figures/obstacles_success.png."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(4.5, 3))
    for g, s in sorted(summary.items()):
        ax.plot([100 * r["height"] for r in s["rows"]], [r["success_rate"] for r in s["rows"]],
                "o-", label=g)
    ax.axvline(100 * OBSTACLE_CLAIM_HEIGHT, color="0.7", ls="--", lw=1)
    ax.set(xlabel="obstacle height [cm]", ylabel="success (no fall)", ylim=(-0.05, 1.05))
    ax.legend()
    fig.tight_layout()
    fig.savefig(os.path.join(out, "figures", "obstacles_success.png"), dpi=120)
    plt.close(fig)
    return "![obstacles: success vs height](figures/obstacles_success.png)"


def scale_rows(runs):
    """One row per run: experiment, overrides, simulator, robots, seconds, rates, seed."""
    return [(experiment_of(r), _label(r), r.get("sim", "-"),
             r.get("aggregate", {}).get("robots", "-"), r.get("seconds", "-"),
             f"{r.get('control_hz', 0):g}/{r.get('value_hz', 0):g}", r.get("seed", "-"))
            for r in runs]


def build(roots, out: str, title: str = "vnqp: the paper's experiments",
          note: str = "") -> dict:
    """Write ``out/report.md`` (+ figures, ``report.json``) from the runs under ``roots``;
    returns the report's numbers (claims and per-experiment summaries)."""
    os.makedirs(os.path.join(out, "figures"), exist_ok=True)
    runs = [r for r in load_runs(roots) if experiment_of(r)]
    groups = by_experiment(runs)
    rows = claims(groups)
    md = [f"# {title}", "", *([note, ""] if note else []),
          "Generated by `experiments/report.py` from run directories alone "
          f"({len(runs)} runs). Criteria for *reproduced* are in `experiments/report.py` "
          f"(tracking: no fall and |mean velocity − command| < {TRACK_TOL} m/s after the "
          "settle time; the RMSE, which also counts the gait's own oscillation within a "
          "cycle, is listed beside it; push: every push up to "
          f"{PUSH_TEST_IMPULSE:g} N s survived and recovered; smoothness: mean |ΔF| per "
          f"step off contact switches < {SMOOTH_TOL:.0%} of mean |F|). Sims: "
          + ", ".join(sorted({str(r.get('sim')) for r in runs})) + ".", "",
          "## Claims", ""]
    md += _table(["experiment", "paper", "ours", "reproduced"],
                 [(r["experiment"], r["paper"], r["ours"], r["reproduced"]) for r in rows])
    summaries = {}
    for name, heading, figs in SECTIONS:
        md += ["", f"## {heading}", ""]
        rs = groups.get(name, [])
        if not rs:
            md.append("Not run.")
            continue
        md += _section(name, rs, out)
        for r in rs:
            tag = f"{name}_{_label(r)}".replace(",", "_").replace("=", "-")
            tag = "".join(c if c.isalnum() or c in "_-." else "_" for c in tag)[:80]
            f = _figures(r, figs, out, tag)
            if f:
                md += ["", f"*{_label(r)}*", "", *f]
    md += ["", "## Scale of every run", ""]
    md += _table(["experiment", "overrides", "sim", "robots", "seconds",
                  "control/value Hz", "seed"], scale_rows(runs))
    summaries = {"claims": rows,
                 "tracking": tracking_summary(groups.get("tracking", [])),
                 "push": push_summary(groups.get("push", [])),
                 "obstacles": obstacles_summary(groups.get("obstacles", [])),
                 "prediction_rate": lowest_stable_rate(groups.get("prediction_rate", []))}
    with open(os.path.join(out, "report.md"), "w") as f:
        f.write("\n".join(md) + "\n")
    with open(os.path.join(out, "report.json"), "w") as f:
        json.dump(summaries, f, indent=1, default=str)
    return summaries


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("roots", nargs="+", help="run or sweep directories (searched recursively)")
    p.add_argument("--out", default="report")
    p.add_argument("--title", default="vnqp: the paper's experiments")
    p.add_argument("--note", default="", help="a paragraph under the title (e.g. the scale)")
    a = p.parse_args(argv)
    build(a.roots, a.out, a.title, a.note)
    print(f"report in {os.path.join(a.out, 'report.md')}")


if __name__ == "__main__":
    main()
