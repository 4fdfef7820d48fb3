"""How much data does the method need? The learning curve from main-job run directories.

    vnqp -m experiment=learning_curve [gait=trot data.num_long=16,64 ...]
    python experiments/learning_curve.py multirun/vnqp [more dirs] --out docs/learning_curve

Reads every main-job ``metrics.json`` under the given directories that has its own net's
MJX result (``closed_loop_mjx.own``), and writes per (gait, sampling scheme, dataset size):
MJX falls and velocity RMSE over the run's commands, and what the dataset cost to make
(long and short solves, samples, datagen seconds, device); a run trained with symmetric
copies (``valuenet.symmetries``) is its scheme with ``+sym``. Out: ``learning_curve.json``,
``learning_curve.md`` (a table) and ``learning_curve.png`` (falls and RMSE against the
number of long trajectories, one line per gait and scheme).
"""

import argparse
import glob
import json
import os

import numpy as np


def scheme(data: dict) -> str:
    """The sampling scheme of a data config (vnqp/conf/sampling/): on or off the long optimum,
    from every knot or sparse (a knot stride; ``_staggered``: its starts staggered over the
    trajectories); ``_disc``: commands uniform over the disc."""
    off = any(data.get(k, 0.0) for k in ("perturb_pos", "perturb_angle", "perturb_vel",
                                         "perturb_omega"))
    stride = data.get("knot_stride", 1)
    name = "off_optimum" if off else "on_optimum"
    if stride != 1:
        name += "_sparse" if stride == 5 else f"_stride{stride}"
        name += "_staggered" if data.get("knot_stagger", False) else ""
    return name + ("_disc" if data.get("command_sampling", "speed") == "disc" else "")


def _datagen_seconds(m: dict) -> float | None:
    """The dataset's generation cost [s]: the run's datagen wall time, or, where the run
    resumed a dataset that an earlier run had (partly) made, the seconds its manifest
    records for solving the long problems and every shard once (``solve_seconds``), if
    larger; None where neither is known."""
    wall = m.get("timings", {}).get("datagen_s")
    solve = m.get("dataset", {}).get("solve_seconds")
    if solve is None and wall is not None and wall < 1.0:
        return None  # loaded whole from an earlier run whose manifest predates solve_seconds
    return wall if solve is None else max(solve, wall or 0.0)


def point(path: str) -> dict | None:
    """One run's learning-curve point (None: not a main job with its own MJX result)."""
    with open(path) as f:
        m = json.load(f)
    if not isinstance(m, dict):
        return None
    own = m.get("closed_loop_mjx", {}).get("own", {})
    if not own or "config" not in m:
        return None
    cfg, ds = m["config"], m["dataset"]
    (gait, r), = own.items()
    # the symmetries trained with (runs before the field: none; runs before metrics named
    # the ones used: those configured by name, "auto" was not the default yet)
    syms = m["valuenet"].get("symmetries", [s for s in cfg.get("valuenet", {}).get(
        "symmetries", []) if s != "auto"])
    rmse = np.array([np.nan if v is None else v for v in r["velocity_rmse"]], float)
    return {"run": os.path.dirname(path), "gait": gait,
            "scheme": scheme(cfg["data"]) + ("+sym" if syms else ""), "symmetries": syms,
            "num_long": cfg["data"]["num_long"], "knot_stride": cfg["data"].get("knot_stride", 1),
            "seed": cfg["data"]["seed"],
            "samples": ds["samples"], "short_solves": ds.get("attempted"),
            "long_solves": ds.get("long"), "datagen_s": _datagen_seconds(m),
            "train_s": m.get("timings", {}).get("train_and_qp_metric_s"),
            "device": m.get("environment", {}).get("device"),
            "epochs": m["valuenet"]["epochs"], "val_l1": m["valuenet"]["val_l1"],
            "val_r2_g": m["valuenet"].get("val_r2_g"),
            "commands": len(r["commands"]), "falls": r["falls"],
            "rmse_median": float(np.nanmedian(rmse)) if np.isfinite(rmse).any() else None,
            "rmse_max": float(np.nanmax(rmse)) if np.isfinite(rmse).any() else None,
            "rmse_no_fall_max": (float(rmse.max()) if not r["falls"] else None),
            "seconds": m["closed_loop_mjx"]["seconds"]}


def collect(dirs) -> list[dict]:
    pts = []
    for d in dirs:
        for p in sorted(glob.glob(os.path.join(d, "**", "metrics.json"), recursive=True)):
            if (q := point(p)) is not None:
                pts.append(q)
    return sorted(pts, key=lambda q: (q["gait"], q["scheme"], q["num_long"], q["seed"]))


def _f(v, f=".3f"):
    return "-" if v is None else format(v, f)


def table(pts: list[dict]) -> str:
    head = ("gait", "sampling", "long traj.", "seed", "short solves", "samples", "datagen [s]",
            "device", "val L1", "MJX falls", "RMSE median [m/s]", "RMSE max [m/s]")
    rows = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for q in pts:
        rows.append("| " + " | ".join(str(c) for c in (
            q["gait"], q["scheme"], q["num_long"], q["seed"], q["short_solves"], q["samples"],
            _f(q["datagen_s"], ".0f"), q["device"], _f(q["val_l1"]),
            f"{q['falls']}/{q['commands']}", _f(q["rmse_median"]), _f(q["rmse_max"]))) + " |")
    return "\n".join(rows)


def plot(pts: list[dict], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    lines = sorted({(q["gait"], q["scheme"]) for q in pts})
    for i, (gait, sch) in enumerate(lines):
        qs = [q for q in pts if (q["gait"], q["scheme"]) == (gait, sch)]
        xs = sorted({q["num_long"] for q in qs})
        style = dict(marker="o", ls="-" if gait == "trot" else "--", color=f"C{i}",
                     label=f"{gait}, {sch}")
        for a, key in ((ax[0], "falls"), (ax[1], "rmse_median")):
            val = [[np.nan if q[key] is None else q[key] for q in qs if q["num_long"] == x]
                   for x in xs]
            a.plot(xs, [np.mean(v) for v in val], **style)  # mean over seeds
            for x, v in zip(xs, val, strict=True):
                if len(v) > 1:  # every seed, faint
                    a.scatter([x] * len(v), v, color=f"C{i}", alpha=0.35, s=14)
    ticks = sorted({q["num_long"] for q in pts})
    for a in ax:
        a.set_xscale("log")
        a.set_xticks(ticks, [str(t) for t in ticks])
        a.minorticks_off()
        a.set_xlabel("long trajectories (distinct commands and initial states)")
        a.grid(alpha=0.3)
    n = max((q["commands"] for q in pts), default=7)
    ax[0].set_ylabel(f"MJX falls (of {n} commands; mean over seeds)")
    ax[0].set_ylim(-0.3, n + 0.3)
    ax[1].set_ylabel("velocity RMSE, median over commands [m/s]")
    ax[1].set_yscale("log")
    ax[0].legend(fontsize=7)
    fig.suptitle("Own ValueNet on Solo12 in MJX against dataset size")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dirs", nargs="+")
    ap.add_argument("--out", default="learning_curve")
    a = ap.parse_args(argv)
    pts = collect(a.dirs)
    if not pts:
        raise SystemExit(f"no main-job run with an own MJX result under {a.dirs}")
    os.makedirs(a.out, exist_ok=True)
    with open(os.path.join(a.out, "learning_curve.json"), "w") as f:
        json.dump(pts, f, indent=2)
    md = table(pts)
    with open(os.path.join(a.out, "learning_curve.md"), "w") as f:
        f.write(md + "\n")
    plot(pts, os.path.join(a.out, "learning_curve.png"))
    print(md)


if __name__ == "__main__":
    main()
