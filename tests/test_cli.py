"""The apps' command line as the README gives it: each app's job name and run directories,
flags after overrides (``--cfg``, ``-m ... --cfg``, ``--help``), one-line validation errors
that leave no run directory, every Quick start command through its app, and the README's
check command run for real. Most run the entry points in-process (Hydra's ``--cfg`` and
``--help`` paths, and the checks before Hydra starts, compile nothing)."""

import json
import os
import shlex
import subprocess
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

from vnqp.apps import cli
from vnqp.valuenet.committed import committed_checkpoint

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text().splitlines()
BIN = Path(sys.executable).parent  # the venv's console scripts
APPS = {"vnqp": cli.main, "vnqp-datagen": cli.datagen, "vnqp-train": cli.train,
        "vnqp-eval": cli.evaluate}


def _app(monkeypatch, argv) -> int:
    """Run ``argv`` (``[app, args...]``) in-process as the console script would; the exit
    status. Only for what stops before Hydra runs a job or prints ``--help`` (both set up
    logging on pytest's captured streams, which breaks every later test of the process),
    or runs with ``hydra/job_logging=none hydra/hydra_logging=none``."""
    assert "--help" not in argv, argv
    monkeypatch.setattr(sys, "argv", list(argv))
    try:
        APPS[argv[0]]()
    except SystemExit as e:
        return 0 if e.code is None else e.code
    return 0


def _written(path: Path) -> list[str]:
    return sorted(p.name for p in path.iterdir())


@pytest.fixture
def cwd(tmp_path, monkeypatch):
    """A scratch working directory; the apps' compilation cache left alone."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("VNQP_JAX_CACHE", "")
    return tmp_path


@pytest.mark.parametrize("app", list(APPS))
def test_each_app_has_its_own_job_name_and_run_directories(app):
    with initialize_config_dir(config_dir=cli.CONF_DIR, version_base="1.3"):
        cfg = compose(config_name=app, overrides=["data.num_long=256"],
                      return_hydra_config=True)
    assert cfg.hydra.job.name == app
    assert cfg.hydra.run.dir == f"outputs/{app}/data.num_long=256"
    assert cfg.hydra.sweep.dir == f"multirun/{app}"
    assert cli.check(app, ["data.num_long=256"], run=False) == cli.compose_config(
        ["data.num_long=256"])  # the same job config for every app


def test_flags_work_after_overrides(cwd, monkeypatch, capsys):
    assert _app(monkeypatch, ["vnqp-eval", "eval.seconds=1", "--cfg", "job"]) == 0
    out = capsys.readouterr().out
    assert "  seconds: 1.0\n" in out and "checkpoint: null" in out

    argv = ["vnqp-eval", "-m", "eval.checkpoint=auto", "eval.controller.friction_faces=4",
            "eval.controller.qp_solver=active_set,ipm", "eval.seconds=1", "--cfg", "job"]
    assert _app(monkeypatch, argv) == 0
    out = capsys.readouterr().out
    assert out.count("# job ") == 2 and "    qp_solver: active_set\n" in out
    assert ("# job 1: eval.checkpoint=auto eval.controller.friction_faces=4 "
            "eval.controller.qp_solver=ipm eval.seconds=1") in out
    assert "    qp_solver: ipm\n" in out and out.count("  seconds: 1.0\n") == 2

    # -m after the overrides; a sweep the experiment preset sets (both gaits)
    assert _app(monkeypatch, ["vnqp-eval", "experiment=tracking", "-m", "--cfg", "job"]) == 0
    out = capsys.readouterr().out
    assert out.count("# job ") == 2 and "  name: bound\n" in out and "  name: trot\n" in out

    assert _written(cwd) == []  # printing a config writes nothing


def test_the_installed_script_takes_flags_after_overrides(tmp_path):
    """The console script itself, in a fresh process (whose import prints no third-party
    noise; ``--help`` sets up Hydra's logging, so not in-process)."""
    def script(*args):
        res = subprocess.run([str(BIN / "vnqp-eval"), *args], cwd=tmp_path,
                             capture_output=True, text=True, timeout=120)
        assert res.returncode == 0, res.stderr
        assert "warp" not in res.stdout + res.stderr and res.stderr == ""
        return res.stdout

    assert "  seconds: 1.0\n" in script("eval.seconds=1", "--cfg", "job")
    out = script("eval.seconds=1", "--help")
    assert out.startswith("vnqp-eval: a closed-loop scenario")
    assert "eval.checkpoint (auto: the gait's committed net" in out
    assert "gait: bound, pace, pronk, trot\n" in out and "robot: go2, solo12\n" in out
    assert "_schema" not in out and "  seconds: 1.0\n" in out  # the config, overridden
    assert os.listdir(tmp_path) == []


@pytest.mark.parametrize("argv,message", [
    (["vnqp-eval", "eval.checkpoint=auto", "eval.commands=[[0.9,0.0]]"],
     "vnqp-eval: eval.commands[0]=[0.9, 0.0]: |v_cmd| must be <= 0.6 m/s"),
    (["vnqp-eval", "eval.seconds=-1", "--cfg", "job"],
     "vnqp-eval: eval.seconds must be > 0, got -1.0"),
    (["vnqp-eval"], "vnqp-eval: eval.checkpoint is required with eval.source=valuenet: "
     "eval.checkpoint=auto runs the gait's committed ValueNet"),
    (["vnqp", "data.num_long=0"], "vnqp: data.num_long must be >= 1"),
    (["vnqp", "-m", "gait=trot,bound", "commands=[[0.7,0.0]]"],
     "vnqp: commands[0]=[0.7, 0.0]: |v_cmd| must be <= 0.6 m/s"),
    (["vnqp-datagen", "data.v_max=0.9"], "vnqp-datagen: data.v_max"),
    (["vnqp-train"], "vnqp-train: vnqp-train needs train_data=<dataset dir>"),
    (["vnqp-train", "train_data=nowhere"], "vnqp-train: train_data='nowhere': no dataset"),
])
def test_a_bad_value_fails_in_one_line_and_writes_nothing(cwd, monkeypatch, capsys, argv,
                                                          message):
    def started(**kwargs):
        raise AssertionError(f"{argv}: Hydra started, the bad value was not caught before")

    monkeypatch.setattr(cli.hydra, "main", started)
    assert _app(monkeypatch, argv) == 2
    err = capsys.readouterr().err
    assert err.startswith(message) and err.count("\n") == 1, err
    assert _written(cwd) == []


def test_a_checkpoint_that_does_not_fit_fails_in_one_line_and_leaves_no_run_dir(
        cwd, monkeypatch, capsys):
    """Found once the job runs (the trot net asked to bound): the same one line, and the
    run directory Hydra had made is gone again."""
    argv = ["vnqp-eval", "gait=bound", f"eval.checkpoint={committed_checkpoint('trot')}",
            "hydra/job_logging=none", "hydra/hydra_logging=none"]
    assert _app(monkeypatch, argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("vnqp-eval: checkpoint ") and err.count("\n") == 1, err
    assert "was trained for another gait" in err
    assert _written(cwd) == []


def _quick_start() -> list[list[str]]:
    """The README Quick start block's commands, as argv lists."""
    start = README.index("## Quick start")
    begin = README.index("```bash", start) + 1
    end = README.index("```", begin)
    return [argv for line in README[begin:end] if (argv := shlex.split(line, comments=True))]


def _check_command() -> list[str]:
    """The check in the README's install line (line 4): its ``vnqp-eval ...`` command."""
    parts = [shlex.split(p, comments=True) for p in README[3].split("&&")]
    return next(p for p in parts if p and p[0] == "vnqp-eval")


def test_the_readme_gives_the_check_then_the_main_job():
    line4 = README[3].split("#")[0]
    assert "pip install" in line4 and line4.rstrip().endswith("&& vnqp")
    assert "pytest" in README[4]
    check = _check_command()
    assert check == ["vnqp-eval", "eval.checkpoint=auto", "eval.seconds=1"]
    assert _quick_start()[0] == check


def test_every_quick_start_command_is_accepted_by_its_app(cwd, monkeypatch, capsys):
    """Each command as written, through its own app's entry point, stopped before it runs
    (``--cfg job``): its flags parse, every job of a sweep composes and validates. (The
    check, the datagen → train hand-off and the main job also run for real: the ``slow``
    tests below and in tests/test_config.py; .ci/run runs the check from the wheel.)"""
    commands = _quick_start()
    assert {c[0] for c in commands} == set(APPS) and len(commands) >= 10
    for argv in commands:
        if "--help" in argv:  # sets up Hydra's logging: in a process of its own
            res = subprocess.run([str(BIN / argv[0]), *argv[1:]], cwd=cwd,
                                 capture_output=True, text=True, timeout=120)
            assert res.returncode == 0 and res.stdout.startswith(f"{argv[0]}: "), argv
            continue
        assert _app(monkeypatch, [*argv, "--cfg", "job"]) == 0, argv
        out = capsys.readouterr().out
        assert ("# job 1:" in out) == ("-m" in argv), argv
    assert _written(cwd) == []


def test_the_quick_start_trains_on_the_path_datagen_writes():
    """The README's vnqp-train path is the run directory vnqp-datagen gets from its
    overrides (``outputs/vnqp-datagen/<overrides>/dataset``; the runs:
    tests/test_config.py)."""
    commands = _quick_start()
    datagen = next(c for c in commands if c[0] == "vnqp-datagen")
    train = next(c for c in commands if c[0] == "vnqp-train")
    name = cli.run_name(",".join(sorted(datagen[1:])))
    assert train[1:] == [f"train_data='outputs/vnqp-datagen/{name}/dataset'"]


@pytest.mark.slow  # ~40 s from an empty cache; .ci/run runs the same command from the wheel
def test_the_check_runs_and_says_what_happened(tmp_path):
    """The README's check, as written, from a scratch directory: the table (with the
    checkpoint and the legend of its columns) on the console and in the run's log, the
    robot walking at the command."""
    res = subprocess.run([str(BIN / _check_command()[0]), *_check_command()[1:]],
                         cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    run = tmp_path / "outputs" / "vnqp-eval" / "eval.checkpoint=auto,eval.seconds=1"
    m = json.loads((run / "metrics.json").read_text())
    assert m["checkpoint"]["path"] == committed_checkpoint("trot") and m["seconds"] == 1.0
    assert m["aggregate"]["falls"] == 0 and m["robots"][0]["velocity_rmse"] < 0.05
    log = (run / "vnqp-eval.log").read_text()
    for text in (res.stdout, log):
        assert f"ValueNet {committed_checkpoint('trot')} (epoch 256)" in text
        assert "all: falls 0/1" in text and "per cycle:" in text and "τ sat:" in text
    assert f"outputs in {run}" in res.stdout
    assert "warp" not in res.stdout + res.stderr
    assert (run / "velocity.png").stat().st_size > 10_000
    assert os.listdir(tmp_path) == ["outputs"]


def _tiny(argv: list[str]) -> list[str]:
    """``argv`` with tiny sizes appended (a later override wins)."""
    from test_config import TINY_JOB

    return [*argv, *(TINY_JOB if argv[0] == "vnqp" else ["eval.seconds=0.2", "eval.settle=0.1"])]


RUNS = [c for c in _quick_start() if c[0] in ("vnqp", "vnqp-eval") and "--cfg" not in c
        and "--help" not in c and c != _check_command()]


@pytest.mark.slow  # all together ~10 min on 2 CPU cores (main jobs, MJX, sweeps)
@pytest.mark.parametrize("argv", RUNS, ids=" ".join)
def test_every_quick_start_command_runs_at_tiny_sizes(tmp_path, argv):
    """The Quick start's other runs for real, at tiny sizes: each job of the command writes
    its metrics.json into its app's run (or sweep) directory. (The check: above; datagen
    and train: tests/test_config.py.)"""
    cmd = _tiny(argv)
    res = subprocess.run([str(BIN / cmd[0]), *cmd[1:]], cwd=tmp_path, capture_output=True,
                         text=True, timeout=1800, env=dict(os.environ, PYTHONUNBUFFERED="1"))
    assert res.returncode == 0, res.stderr[-3000:]
    top = "multirun" if "-m" in argv else "outputs"
    jobs = cli.sweep_jobs(argv[0], [a for a in cmd[1:] if a != "-m"]) if "-m" in argv else [0]
    found = list((tmp_path / top / argv[0]).glob("*/metrics.json"))  # one per run dir
    assert len(found) == len(jobs), (res.stdout[-3000:], found)
