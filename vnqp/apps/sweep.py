"""One table across the runs of a sweep directory (Hydra multirun), as CSV and Markdown.

A run is a directory under the sweep directory holding ``.hydra/overrides.yaml`` (written
by Hydra for every job); its row has

* ``run``: the run directory relative to the sweep directory, and ``status``: ``ok``, or
  ``no metrics.json`` for a run that was killed or failed before writing it;
* one column per overridden key (``gait``, ``valuenet.model.width``, ...) with the value
  as given on the command line;
* the run's ``metrics.json`` flattened: nested keys joined by dots, list elements by their
  index (``closed_loop.valuenet.0.velocity_rmse``); lists of scalars stay one cell (JSON);
  a metric key equal to an override key is prefixed ``metrics:``.

``summary.csv`` holds every column. ``summary.md`` is for reading: the overrides that vary
across runs (those shared by all are listed above the table), then the metrics matched by
``MARKDOWN_COLUMNS`` (patterns over the flattened keys), list elements aggregated (numbers:
mean over the list; booleans: ``true/total``).

Rows are ordered by Hydra's job number (``.hydra/hydra.yaml``), then by path. Run
directories derive from the overrides (vnqp/conf/config.yaml), so a sweep directory also holds
earlier sweeps' runs: the table covers every run found there. Regenerate it after a killed
sweep with ``python -m vnqp.apps.sweep SWEEP_DIR``. No Hydra here: the multirun callback
(:mod:`vnqp.apps.hydra_callbacks`) calls :func:`summarize`.
"""

import argparse
import csv
import fnmatch
import json
import math
import os
import re
from collections.abc import Sequence

import yaml

METRICS_FILE = "metrics.json"
# Markdown columns (fnmatch patterns over flattened keys; list indices written as ``*``).
MARKDOWN_COLUMNS = (
    "dataset.samples", "dataset.convergence_rate", "valuenet.epochs", "valuenet.val_l1",
    "valuenet.val_rel_l1_g", "valuenet.val_rel_l1_Vvv", "valuenet.val_r2_g",
    "valuenet.val_r2_Vvv", "qp_force.mean_abs_N", "closed_loop.*.*.velocity_rmse",
    "closed_loop.*.*.fell", "aggregate.robots", "aggregate.falls",
    "aggregate.velocity_rmse_mean_standing", "aggregate.velocity_rmse_cycle_mean_standing",
    "aggregate.qp_failures", "timings.*",
)
_INDEX = re.compile(r"(?<=\.)\d+(?=\.|$)")


def flatten(obj, prefix: str = "") -> dict:
    """Nested dicts/lists of scalars as ``{dotted.key: scalar}`` (see module docstring)."""
    out: dict = {}
    if isinstance(obj, dict):
        for k, v in obj.items():
            out.update(flatten(v, f"{prefix}{k}."))
    elif isinstance(obj, list | tuple) and any(isinstance(v, dict | list | tuple) for v in obj):
        for i, v in enumerate(obj):
            out.update(flatten(v, f"{prefix}{i}."))
    elif isinstance(obj, list | tuple):
        out[prefix[:-1]] = json.dumps(list(obj))
    else:
        out[prefix[:-1]] = obj
    return out


def parse_overrides(overrides: Sequence[str]) -> dict:
    """``["gait=bound", "+x.y=1"]`` -> ``{"gait": "bound", "x.y": "1"}`` (values as given)."""
    out = {}
    for o in overrides:
        key, sep, value = o.partition("=")
        out[key.lstrip("+~")] = value if sep else None
    return out


def find_runs(sweep_dir: str) -> list[str]:
    """Run directories (holding ``.hydra/overrides.yaml``) under ``sweep_dir``, sorted by
    Hydra job number, then path."""
    runs = []
    for root, dirs, files in os.walk(sweep_dir):
        if os.path.basename(root) == ".hydra" and "overrides.yaml" in files:
            runs.append(os.path.dirname(root))
            dirs[:] = []
    return sorted(runs, key=lambda r: (_job_num(r), os.path.relpath(r, sweep_dir)))


def _job_num(run: str) -> float:
    try:
        with open(os.path.join(run, ".hydra", "hydra.yaml")) as f:
            return float(yaml.safe_load(f)["hydra"]["job"]["num"])
    except (OSError, KeyError, TypeError, ValueError, yaml.YAMLError):
        return math.inf


def collect(sweep_dir: str) -> tuple[list[dict], list[str]]:
    """Rows (one dict per run) and the override column names, in first-seen order."""
    rows, override_keys = [], {}
    for run in find_runs(sweep_dir):
        with open(os.path.join(run, ".hydra", "overrides.yaml")) as f:
            overrides = parse_overrides(yaml.safe_load(f) or [])
        override_keys.update(dict.fromkeys(overrides))
        row = {"run": os.path.relpath(run, sweep_dir), **overrides}
        path = os.path.join(run, METRICS_FILE)
        try:
            with open(path) as f:
                metrics = json.load(f)
            row["status"] = "ok"
        except (OSError, json.JSONDecodeError):
            metrics, row["status"] = {}, f"no {METRICS_FILE}"
        # A metric named like an override key (valuenet.epochs) gets a "metrics:" prefix.
        row.update({(f"metrics:{k}" if k in row else k): v
                    for k, v in flatten(metrics).items()})
        rows.append(row)
    return rows, list(override_keys)


def _columns(rows: list[dict], first: list[str]) -> list[str]:
    cols = dict.fromkeys(first)
    for r in rows:
        cols.update(dict.fromkeys(r))
    return list(cols)


def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v).replace("|", "\\|").replace("\n", " ")


def _markdown_values(row: dict, patterns: Sequence[str]) -> dict:
    """The row's metrics matching ``patterns``, list elements aggregated per pattern key."""
    groups: dict = {}
    for k, v in row.items():
        generic = _INDEX.sub("*", k)
        if any(fnmatch.fnmatchcase(generic.removeprefix("metrics:"), p) for p in patterns):
            groups.setdefault(generic, []).append(v)
    out = {}
    for k, vs in groups.items():
        if "*" not in k:
            out[k] = vs[0]
        elif all(isinstance(v, bool) for v in vs):
            out[f"{k} (true)"] = f"{sum(vs)}/{len(vs)}"
        elif all(isinstance(v, int | float) and not isinstance(v, bool) for v in vs):
            out[f"{k} (mean)"] = sum(vs) / len(vs)
    return out


def summarize(sweep_dir: str, markdown_columns: Sequence[str] = MARKDOWN_COLUMNS) -> dict:
    """Write ``summary.csv`` and ``summary.md`` into ``sweep_dir``; return
    ``{"runs", "csv", "markdown", "columns"}`` (the CSV columns)."""
    rows, override_keys = collect(sweep_dir)
    head = ["run", *override_keys, "status"]
    cols = _columns(rows, head)
    csv_path = os.path.join(sweep_dir, "summary.csv")
    with open(csv_path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for r in rows:
            w.writerow(["" if r.get(c) is None else r[c] for c in cols])
    # Markdown: overrides shared by every run go above the table, the varying ones into it.
    same = {k: rows[0].get(k) for k in override_keys
            if all(k in r and r[k] == rows[0].get(k) for r in rows)}
    varying = [k for k in override_keys if k not in same]
    md_rows = [{"job": i, **{c: r.get(c) for c in varying}, "status": r["status"],
                **_markdown_values({k: v for k, v in r.items() if k not in head},
                                   markdown_columns)} for i, r in enumerate(rows)]
    md_cols = _columns(md_rows, ["job", *varying, "status"])
    lines = [f"# Sweep summary: {os.path.abspath(sweep_dir)}", "",
             f"{len(rows)} runs (job: row of summary.csv, which also holds the run "
             f"directories and every column of every run's {METRICS_FILE})."]
    if same:
        lines.append("Every run: " + " ".join(f"`{k}={v}`" for k, v in same.items()) + ".")
    lines += ["", "| " + " | ".join(md_cols) + " |", "|" + "---|" * len(md_cols)]
    lines += ["| " + " | ".join(_cell(r.get(c)) for c in md_cols) + " |" for r in md_rows]
    md_path = os.path.join(sweep_dir, "summary.md")
    with open(md_path, "w") as f:
        f.write("\n".join(lines) + "\n")
    return {"runs": len(rows), "csv": csv_path, "markdown": md_path, "columns": cols}


def main(argv: Sequence[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description="Write summary.csv and summary.md of a sweep "
                                 "directory (one row per run, from each run's metrics.json).")
    ap.add_argument("sweep_dir")
    args = ap.parse_args(argv)
    out = summarize(args.sweep_dir)
    print(f"{out['runs']} runs -> {out['csv']}, {out['markdown']}")


if __name__ == "__main__":
    main()
