"""Sweeps: the SLURM (submitit) and local (joblib) launcher configs compose, a tiny joblib
multirun of the main job writes a summary table that matches each run's metrics.json, and
``python -m vnqp.apps.sweep`` regenerates it after a killed run."""

import csv
import json
import os
import subprocess
import sys

import numpy as np
import pytest
import yaml
from hydra import compose, initialize_config_dir
from hydra.errors import ConfigCompositionException
from test_config import TINY_JOB

from vnqp.apps.cli import CONF_DIR
from vnqp.apps.sweep import flatten, parse_overrides


def _compose_hydra(overrides):
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        return compose(config_name="config", overrides=overrides, return_hydra_config=True)


def test_slurm_launcher_config_composes_and_instantiates():
    from hydra.utils import instantiate

    cfg = _compose_hydra(["hydra/launcher=slurm", "hydra.launcher.partition=gpu",
                          "hydra.launcher.gpus_per_node=4"])
    lc = cfg.hydra.launcher
    assert lc._target_.endswith("submitit_launcher.SlurmLauncher")
    assert (lc.partition, lc.gpus_per_node, lc.tasks_per_node, lc.nodes) == ("gpu", 4, 1, 1)
    assert lc.timeout_min == 240 and lc.cpus_per_task == 16 and lc.mem_gb == 64
    launcher = instantiate(lc)  # builds the launcher object; submitting needs a cluster
    assert type(launcher).__name__ == "SlurmLauncher"
    assert launcher.params["partition"] == "gpu"
    with pytest.raises(ConfigCompositionException, match="partiton"):
        _compose_hydra(["hydra/launcher=slurm", "hydra.launcher.partiton=gpu"])


def test_local_launcher_config_composes():
    lc = _compose_hydra(["hydra/launcher=local"]).hydra.launcher
    assert lc._target_.endswith("JoblibLauncher") and lc.n_jobs == 2
    cb = _compose_hydra([]).hydra.callbacks.sweep_summary
    assert cb._target_ == "vnqp.apps.hydra_callbacks.SweepSummary"


def test_flatten_and_parse_overrides():
    m = {"a": {"b": 1, "c": [1.5, 2]}, "runs": [{"x": 1.0, "ok": True}, {"x": 3.0, "ok": False}],
         "s": "txt", "n": None}
    assert flatten(m) == {"a.b": 1, "a.c": "[1.5, 2]", "runs.0.x": 1.0, "runs.0.ok": True,
                          "runs.1.x": 3.0, "runs.1.ok": False, "s": "txt", "n": None}
    assert parse_overrides(["gait=bound", "+x.y=[1,2]", "~z", "k=a=b"]) == \
        {"gait": "bound", "x.y": "[1,2]", "z": None, "k": "a=b"}


def _read_csv(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _close(cell: str, value) -> bool:
    return np.isclose(float(cell), float(value), rtol=1e-12, atol=0)


def test_summary_of_written_runs(tmp_path):
    """The sweep table from run directories as Hydra and the main job leave them (job
    number, overrides, metrics.json): one row per run in job order, the overrides as
    columns, metrics flattened, list metrics averaged in the Markdown, a killed run named."""
    from vnqp.apps.sweep import summarize

    sweep = tmp_path / "sweep"
    runs = {"b": (1, "bound", [0.1, 0.3]), "a": (0, "trot", [0.2, 0.4])}
    for name, (num, gait, rmse) in runs.items():
        hydra = sweep / name / ".hydra"
        hydra.mkdir(parents=True)
        (hydra / "overrides.yaml").write_text(yaml.safe_dump([f"gait={gait}",
                                                             "data.num_long=4"]))
        (hydra / "hydra.yaml").write_text(yaml.safe_dump({"hydra": {"job": {"num": num}}}))
        metrics = {"dataset": {"samples": 10 * (num + 1)}, "valuenet": {"epochs": 3},
                   "closed_loop": {"valuenet": [{"v_cmd": [0.2, 0.0], "velocity_rmse": r}
                                                for r in rmse]}}
        (sweep / name / "metrics.json").write_text(json.dumps(metrics))
    summarize(str(sweep))
    rows = _read_csv(sweep / "summary.csv")
    assert [r["gait"] for r in rows] == ["trot", "bound"]  # job order, not path order
    assert [r["dataset.samples"] for r in rows] == ["10", "20"]
    assert rows[0]["closed_loop.valuenet.1.velocity_rmse"] == "0.4"
    assert rows[0]["closed_loop.valuenet.0.v_cmd"] == "[0.2, 0.0]"
    md = (sweep / "summary.md").read_text()
    assert "`data.num_long=4`" in md  # shared by all runs: above the table
    header = next(line for line in md.splitlines() if line.startswith("| job"))
    cols = [c.strip() for c in header.strip("|").split("|")]
    assert "data.num_long" not in cols
    body = [[c.strip() for c in line.strip("|").split("|")]
            for line in md.splitlines()[md.splitlines().index(header) + 2:]
            if line.startswith("|")]
    rmse = cols.index("closed_loop.valuenet.*.velocity_rmse (mean)")
    np.testing.assert_allclose([float(b[rmse]) for b in body], [0.3, 0.2], rtol=1e-6)
    os.remove(sweep / "b" / "metrics.json")
    summarize(str(sweep))
    assert [r["status"] for r in _read_csv(sweep / "summary.csv")] == ["ok", "no metrics.json"]


@pytest.mark.slow  # two main jobs through the joblib launcher: ~2.5 min on 2 cores
def test_joblib_multirun_writes_the_sweep_summary(tmp_path):
    sweep = tmp_path / "sweep"
    job = [o for o in TINY_JOB if not o.startswith("eval_exact_seconds=")]
    cmd = [sys.executable, "-m", "vnqp.apps.cli", "-m", "hydra/launcher=local",
           f"hydra.sweep.dir={sweep}", *job, "eval_exact_seconds=0", "gait=trot,bound"]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=900,
                         env=dict(os.environ, PYTHONUNBUFFERED="1"))
    assert out.returncode == 0, out.stderr[-3000:]
    rows = _read_csv(sweep / "summary.csv")
    assert [r["gait"] for r in rows] == ["trot", "bound"]  # Hydra's job order
    for r in rows:
        run = sweep / r["run"]
        with open(run / "metrics.json") as f:
            m = json.load(f)
        with open(run / ".hydra" / "config.yaml") as f:
            assert yaml.safe_load(f)["gait"]["name"] == r["gait"]
        assert r["status"] == "ok" and r["data.num_long"] == "4"
        assert int(r["dataset.samples"]) == m["dataset"]["samples"]
        assert _close(r["valuenet.val_l1"], m["valuenet"]["val_l1"])
        assert int(r["metrics:valuenet.epochs"]) == m["valuenet"]["epochs"] == 3
        assert m["ocp"]["gait"] == r["gait"] == r["ocp.gait"]
        for i, loop in enumerate(m["closed_loop"]["valuenet"]):
            assert _close(r[f"closed_loop.valuenet.{i}.velocity_rmse"], loop["velocity_rmse"])
        assert r["closed_loop.valuenet.0.v_cmd"] == "[0.2, 0.0]"
    # The Markdown table: one row per run, list metrics as means over the commands.
    md = (sweep / "summary.md").read_text().splitlines()
    header = next(line for line in md if line.startswith("| job"))
    cols = [c.strip() for c in header.strip("|").split("|")]
    body = [[c.strip() for c in line.strip("|").split("|")]
            for line in md[md.index(header) + 2:] if line.startswith("|")]
    assert [b[cols.index("gait")] for b in body] == ["trot", "bound"]
    assert "data.num_long" not in cols and "`data.num_long=4`" in "\n".join(md)
    rmse = cols.index("closed_loop.valuenet.*.velocity_rmse (mean)")
    for b, r in zip(body, rows, strict=True):
        with open(sweep / r["run"] / "metrics.json") as f:
            loops = json.load(f)["closed_loop"]["valuenet"]
        ref = np.mean([x["velocity_rmse"] for x in loops])
        np.testing.assert_allclose(float(b[rmse]), ref, rtol=1e-5)
    # A run killed before its metrics.json: the regenerated table says so.
    os.remove(sweep / rows[1]["run"] / "metrics.json")
    again = subprocess.run([sys.executable, "-m", "vnqp.apps.sweep", str(sweep)],
                           capture_output=True, text=True, timeout=120)
    assert again.returncode == 0, again.stderr[-2000:]
    rows2 = _read_csv(sweep / "summary.csv")
    assert [r["status"] for r in rows2] == ["ok", "no metrics.json"]
    assert rows2[1]["gait"] == "bound" and rows2[1]["dataset.samples"] == ""
    assert rows2[0]["valuenet.val_l1"] == rows[0]["valuenet.val_l1"]
