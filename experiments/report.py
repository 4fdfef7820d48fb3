"""One Markdown report of the paper's experiments (issue 7) from run directories alone.

    python experiments/report.py multirun/vnqp-eval outputs/vnqp-eval --out report/

Reads every ``metrics.json`` under the given directories (``vnqp-eval experiment=<name>``
runs; :func:`vnqp.apps.experiments.load_runs`), sets our numbers beside the paper's claims
(:func:`vnqp.apps.experiments.claims`), adds one section per experiment with its table and
figures (copied into ``<out>/figures/``), and states the scale (simulator, robots,
seconds, seeds) of every run. Writes ``<out>/report.md`` and ``<out>/report.json`` (the
numbers of the tables).
"""

import argparse
import json
import os
import shutil

from vnqp.apps import experiments as ex

SECTIONS = (("tracking", "1. Velocity tracking", ("tracking_plot", "velocity_plot")),
            ("push", "2. Push robustness", ("push_plot",)),
            ("obstacles", "3. Obstacles", ()),
            ("force_smoothness", "4. Force smoothness", ("force_profile_plot",)),
            ("constraints", "5. Necessity of the QP constraints", ()),
            ("prediction_rate", "6. Value prediction rate", ()),
            ("vs_boxddp", "7. Learned one-step QP vs receding-horizon BoxDDP", ()),
            ("learning_ablations", "8. Learning ablations", ()),
            ("noise_latency", "9. Sensor noise and latency", ()))


def _f(v, f=".3f"):
    return "-" if v is None else format(v, f)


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
        for g, s in sorted(ex.tracking_summary(runs).items()):
            lines += [f"**{g}** ({s['seconds']:g} s, {s['sim']}):", ""]
            lines += _table(["v_cmd [m/s]", "mean velocity [m/s]", "|mean − cmd| [m/s]",
                             "RMSE [m/s]", "fell"],
                            [(c, "-" if v is None else f"[{v[0]:+.3f}, {v[1]:+.3f}]",
                              _f(b), _f(e), "yes" if f else "no")
                             for c, v, b, e, f in s["rows"]])
            lines.append("")
    elif name == "push":
        for g, s in sorted(ex.push_summary(runs).items()):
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
                    rows.append((r["gait"], part, _f(fs["mean_abs_dF"]),
                                 _f(fs["mean_abs_dF_no_switch"]),
                                 _f(fs["max_abs_dF_no_switch"], ".2f"),
                                 _f(fs["mean_abs_F"], ".2f")))
        lines += _table(["gait", "window", "mean |ΔF| [N/step]", "off switches",
                         "max off switches", "mean |F| [N]"], rows)
    elif name == "obstacles":
        summary = ex.obstacles_summary(runs)
        rows = [(g, f"{100 * row['height']:g}", f"{row['robots'] - row['falls']}/{row['robots']}",
                 _f(row["rmse_standing"])) for g, s in sorted(summary.items())
                for row in s["rows"]]
        lines += _table(["gait", "height [cm]", "no fall", "RMSE standing [m/s]"], rows)
        lines += ["", _obstacles_plot(summary, out)]
    elif name == "constraints":
        rows = []
        for g, s in sorted(ex.constraints_summary(runs).items()):
            for c in (True, False):
                if c in s:
                    v = s[c]
                    rows.append((g, c, f"{v['falls']}/{v['robots']}", _f(v["min_fz"], ".2f"),
                                 _f(v["neg_fz_fraction"], ".2%"),
                                 _f(v["cone_violation_fraction"], ".2%"), _f(v["slip_mean"]),
                                 _f(v["rmse_mean"])))
        lines += _table(["gait", "constrained", "falls", "min Fz [N]", "Fz<0", "cone violated",
                         "slip [m]", "RMSE [m/s]"], rows)
    elif name == "prediction_rate":
        rows = []
        for r in sorted(runs, key=lambda r: (r["gait"], -r["value_hz"])):
            a = r["aggregate"]
            rows.append((r["gait"], f"{r['value_hz']:g}", f"{a['falls']}/{a['robots']}",
                         _f(a["velocity_rmse_mean_standing"])))
        lines += _table(["gait", "value rate [Hz]", "falls", "RMSE (standing) [m/s]"], rows)
        low = ex.lowest_stable_rate(runs)
        lines += ["", "Lowest stable rate: " + ", ".join(
            f"{g} {_f(s['lowest_stable_hz'], 'g')} Hz" for g, s in sorted(low.items()))]
    elif name == "vs_boxddp":
        rows = []
        for r in sorted(runs, key=lambda r: (r["gait"], r["source"])):
            a, t = r["aggregate"], r["experiment"].get("timing", {})
            rows.append((r["gait"], r["source"], f"{a['falls']}/{a['robots']}",
                         _f(a["velocity_rmse_mean"]), _f(t.get("ms_per_control_step"), ".2f"),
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
                         m.get("targets", "-"), t.get("samples", "-"), _f(t.get("val_l1")),
                         _f(t.get("qp_force_mean_abs_N"), ".2f"),
                         f"{a['falls']}/{a['robots']}", _f(a["velocity_rmse_mean_standing"])))
        lines += _table(["dataset Hessian", "normalise targets", "drop feet", "targets", "samples",
                         "val L1 (own units)", "QP force err [N]", "falls",
                         "RMSE standing [m/s]"], rows)
    elif name == "noise_latency":
        rows = []
        for r in sorted(runs, key=lambda r: (r["gait"], r["experiment"]["noise_std"],
                                             r["experiment"]["latency_s"])):
            a, e = r["aggregate"], r["experiment"]
            rows.append((r["gait"], e["noise_std"], f"{1e3 * e['latency_s']:g}",
                         f"{a['falls']}/{a['robots']}", _f(a["velocity_rmse_mean_standing"])))
        lines += _table(["gait", "noise std [m, rad, m/s, rad/s]", "latency [ms]", "falls",
                         "RMSE standing [m/s]"], rows)
    else:
        rows = [(_label(r), f"{r['aggregate']['falls']}/{r['aggregate']['robots']}",
                 _f(r["aggregate"]["velocity_rmse_mean"])) for r in runs]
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
    ax.axvline(100 * ex.OBSTACLE_CLAIM_HEIGHT, color="0.7", ls="--", lw=1)
    ax.set(xlabel="obstacle height [cm]", ylabel="success (no fall)", ylim=(-0.05, 1.05))
    ax.legend()
    fig.tight_layout()
    fig.savefig(os.path.join(out, "figures", "obstacles_success.png"), dpi=120)
    plt.close(fig)
    return "![obstacles: success vs height](figures/obstacles_success.png)"


def scale_rows(runs):
    """One row per run: experiment, overrides, simulator, robots, seconds, rates, seed."""
    return [(ex.experiment_of(r), _label(r), r.get("sim", "-"),
             r.get("aggregate", {}).get("robots", "-"), r.get("seconds", "-"),
             f"{r.get('control_hz', 0):g}/{r.get('value_hz', 0):g}", r.get("seed", "-"))
            for r in runs]


def build(roots, out: str, title: str = "vnqp: the paper's experiments",
          note: str = "") -> dict:
    """Write ``out/report.md`` (+ figures, ``report.json``) from the runs under ``roots``;
    returns the report's numbers (claims and per-experiment summaries)."""
    os.makedirs(os.path.join(out, "figures"), exist_ok=True)
    runs = [r for r in ex.load_runs(roots) if ex.experiment_of(r)]
    groups = ex.by_experiment(runs)
    rows = ex.claims(groups)
    md = [f"# {title}", "", *([note, ""] if note else []),
          "Generated by `experiments/report.py` from run directories alone "
          f"({len(runs)} runs). Criteria for *reproduced* are in `vnqp/experiments.py` "
          f"(tracking: no fall and |mean velocity − command| < {ex.TRACK_TOL} m/s after the "
          "settle time; the RMSE, which also counts the gait's own oscillation within a "
          "cycle, is listed beside it; push: every push up to "
          f"{ex.PUSH_TEST_IMPULSE:g} N s survived and recovered; smoothness: mean |ΔF| per "
          f"step off contact switches < {ex.SMOOTH_TOL:.0%} of mean |F|). Sims: "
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
                 "tracking": ex.tracking_summary(groups.get("tracking", [])),
                 "push": ex.push_summary(groups.get("push", [])),
                 "obstacles": ex.obstacles_summary(groups.get("obstacles", [])),
                 "prediction_rate": ex.lowest_stable_rate(groups.get("prediction_rate", []))}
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
