"""Hydra configs: every group composes, schemas reject bad keys/types, values are validated,
the YAML files restate no defaults, every OCP setting reaches its consumers, the knot
interval is written once, and the main job runs at a tiny scale through the real entry
point."""

import ast
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hydra import compose, initialize_config_dir
from hydra.errors import ConfigCompositionException
from omegaconf.errors import ValidationError

from vnqp.apps.cli import CONF_DIR, compose_config, to_config
from vnqp.apps.config import Config
from vnqp.ocp import problem_record

GROUPS = {"gait": ["trot", "bound", "pace", "pronk"], "ocp": ["default"],
          "data": ["default", "paper"],
          "experiment": ["full_hessian_x64", "paper"]}


def _compose(overrides):
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        return compose(config_name="config", overrides=overrides)


@pytest.mark.parametrize("group,option", [(g, o) for g, opts in GROUPS.items() for o in opts])
def test_every_config_option_composes_and_validates(group, option):
    cfg = to_config(_compose([f"{group}={option}"]))
    assert isinstance(cfg, Config)
    if group == "gait":
        assert cfg.gait.name == option
    if group == "experiment":
        assert (cfg.x64 and cfg.ocp.hessian == "full") if option != "paper" else \
            cfg.data.num_long == 2048


def test_defaults_match_design():
    cfg = to_config(_compose([]))
    assert cfg.gait.name == "trot" and cfg.gait.cycle == 0.4
    assert cfg.horizon() == 250 and cfg.ocp.dt == 0.004
    assert cfg.ocp.q[2] == 1e4 and cfg.ocp.r == 1e-3 and cfg.ocp.fz_max == 30.0


def test_bound_preset_sets_its_own_ocp_weights():
    """gait=bound brings bound's OCP weights (vnqp/conf/gait/bound.yaml); the other gaits keep
    the default ones, and ocp.q on the command line still wins over the preset."""
    default = to_config(_compose([])).ocp.q
    b = to_config(_compose(["gait=bound"]))
    assert b.gait.cycle == 0.2 and b.ocp.q[4] == 10.0 and b.ocp.q[9:] == [0.01] * 3
    assert b.ocp.q[6:8] == [30.0, 30.0] and problem_record(b.gait, b.ocp)["q"] == b.ocp.q
    assert to_config(_compose(["gait=pace"])).ocp.q == default
    assert compose_config(["gait=bound"]) == b  # the scripts' entry to the same config
    mine = [0.0, 0.0, 1.0] + [2.0] * 9
    assert to_config(_compose(["gait=bound", f"ocp.q={mine}"])).ocp.q == mine


def test_robot_preset_sets_the_robot_and_its_problem():
    """``robot=go2`` sets the OCP's robot with its force bounds, force weight and CoM height,
    and no Solo12 net as the MJX reference; the default is Solo12 with OCPConfig's values."""
    from vnqp.ocp import OCPConfig

    go2 = to_config(_compose(["robot=go2"]))
    assert go2.ocp.robot == "go2" and go2.reference_gaits == []
    assert (go2.ocp.fz_max, go2.ocp.f_xy_max, go2.ocp.r, go2.ocp.com_height) == (
        193.0, 116.0, 2.4e-5, 0.27)
    solo = to_config(_compose([]))
    assert solo.ocp == OCPConfig() and solo.ocp.robot == "solo12"
    bound = to_config(_compose(["robot=go2", "gait=bound"]))
    assert bound.ocp.robot == "go2" and bound.ocp.q[4] == 10.0  # bound's own weights kept


def test_a_robots_ocp_numbers_derive_from_its_model():
    """Left unset, the OCP's force bounds, force weight and CoM height are the robot's:
    Solo12's are DESIGN's numbers exactly (its datasets keep their hashes); Go2's scale with
    its weight (16.085 kg, the URDF's link masses, against Solo12's 2.5 kg); f_xy_max
    follows a given fz_max with μ = 0.6; the Go2 preset keeps its rounded numbers."""
    from vnqp.ocp import OCPConfig
    from vnqp.ocp.config import robot_problem

    assert robot_problem("solo12") == {"fz_max": 30.0, "f_xy_max": 18.0, "r": 1e-3,
                                       "com_height": 0.21}
    s = 16.085 / 2.5
    go2 = to_config(_compose(["ocp.robot=go2"])).ocp
    np.testing.assert_allclose([go2.fz_max, go2.f_xy_max, go2.r, go2.com_height],
                               [30 * s, 18 * s, 1e-3 / s**2, 0.27], rtol=1e-5)
    assert OCPConfig(robot="go2") == go2
    assert to_config(_compose(["ocp.fz_max=25"])).ocp.f_xy_max == pytest.approx(15.0)
    preset = to_config(_compose(["robot=go2"])).ocp
    assert (preset.fz_max, preset.f_xy_max, preset.r) == (193.0, 116.0, 2.4e-5)
    assert abs(preset.f_xy_max - go2.f_xy_max) > 0.1  # why the preset keeps them


def test_unknown_key_and_wrong_type_fail_at_compose():
    with pytest.raises(ConfigCompositionException, match="ocp.horizon_cylces"):
        _compose(["ocp.horizon_cylces=3"])
    with pytest.raises((ValidationError, ConfigCompositionException), match="max_iterations"):
        _compose(["ocp.max_iterations=lots"])


@pytest.mark.parametrize("override,field", [
    ("gait.name=gallop", "gait.name"), ("gait.cycle=-1", "gait.cycle"),
    ("commands=[[0.9,0.0]]", "commands"), ("ocp.hessian=newton", "ocp.hessian"),
    ("ocp.fz_max=0", "ocp.fz_max"),
    ("reference_gaits=[pace]", "reference_gaits: no committed solo12 ValueNet for 'pace'"),
    ("ocp.robot=spot", "ocp.robot: unknown robot 'spot'"),
    ("commands=[[0.3,fast]]", r"commands\[0\] must be \[vx, vy\] \(numbers\), got \[0.3, 'fast'\]"),
    ("eval.commands=[[0.3,0.0,1.0]]", r"eval.commands\[0\] must be \[vx, vy\]"),
    ("eval.commands=[[nan,0.0]]", r"eval.commands\[0\]=\[nan, 0.0\] must be finite"),
    ("eval.command_schedule=[[0,0.3]]", r"eval.command_schedule\[0\] must be \[t, vx, vy\]"),
])
def test_bad_values_fail_naming_the_field(override, field):
    with pytest.raises(ValueError, match=field):
        to_config(_compose([override]))


def test_integer_command_entries_are_read_as_floats():
    """``[[0.3,0]]`` from the command line (an int inside a nested list, which OmegaConf's
    typed merge would reject) gives the same config as ``[[0.3,0.0]]``."""
    a = to_config(_compose(["commands=[[0.3,0]]", "eval.commands=[[0,-0.3],[0.6,0]]",
                            "eval.command_schedule=[[0,0.3,0],[1,0,0]]"]))
    b = to_config(_compose(["commands=[[0.3,0.0]]", "eval.commands=[[0.0,-0.3],[0.6,0.0]]",
                            "eval.command_schedule=[[0.0,0.3,0.0],[1.0,0.0,0.0]]"]))
    assert a == b and all(type(v) is float for row in a.eval.commands for v in row)


TINY_JOB = ["sampling=on_optimum", "ocp.horizon_cycles=0.5",
            "commands=[[0.2,0.0],[0.0,-0.2]]", "data.num_long=4",
            "data.long_cycles=1", "data.short_cycles=0.5", "data.sample_cycles=0.5",
            "data.cold_start_probe=8", "data.linalg=library", "valuenet.epochs=3",
            "valuenet.model.width=16",
            "valuenet.batch_size=32", "valuenet.val_fraction=0.25", "eval_seconds=0.4",
            "eval_exact_seconds=0.2", "mjx_seconds=0.1", "reference_gaits=[]"]


@pytest.mark.slow  # ~150 s cold on 2 cores (the whole main job, with its resume)
def test_main_job_runs_tiny(tmp_path):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    cmd = [sys.executable, "-m", "vnqp.apps.cli", f"hydra.run.dir={tmp_path}", *TINY_JOB]
    out = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=900)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "BoxDDP solves" in out.stdout and "valuenet: 3 epochs" in out.stdout
    assert "QP forces, predicted vs true" in out.stdout
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["ocp"]["horizon"] == 50 and len(metrics["ocp"]["solves"]) == 2
    assert all(s["converged"] for s in metrics["ocp"]["solves"])
    for s in metrics["ocp"]["solves"]:
        assert (tmp_path / s["plot"]).stat().st_size > 10_000
    # 4 long trajectories x 50 knots, all converged on this easy problem.
    assert metrics["dataset"]["samples"] == metrics["dataset"]["attempted"] == 200
    assert metrics["valuenet"]["epochs"] == 3 and metrics["qp_force"]["samples"] == 50
    assert (tmp_path / "valuenet" / "learning_curves.png").exists()
    loop = metrics["closed_loop"]
    assert len(loop["valuenet"]) == 2 and len(loop["boxddp"]) == 2
    assert all(not r["fell"] for r in loop["boxddp"])  # the exact value keeps it up
    assert "closed loop (centroidal, boxddp" in out.stdout
    assert (tmp_path / "dataset" / "manifest.json").exists()
    # This run's net on MJX, one robot per command (reference_gaits=[]: no committed nets).
    mjx = metrics["closed_loop_mjx"]
    assert mjx["committed"] == {} and list(mjx["own"]) == ["trot"]
    own = mjx["own"]["trot"]
    assert own["commands"] == [[0.2, 0.0], [0.0, -0.2]] and own["epoch"] == 3
    assert own["falls"] == sum(own["fell"]) and len(own["velocity_rmse"]) == 2
    assert (tmp_path / "mjx_own_trot" / "metrics.json").exists()
    assert "MJX Solo12, this run's trot ValueNet, 0.1 s per command" in out.stdout
    # Rerunning the same command resumes: nothing is regenerated or retrained (the closed
    # loops off: they do not enter the dataset's or the training's identity).
    again = subprocess.run([*cmd, "eval_seconds=0", "eval_exact_seconds=0", "mjx_seconds=0"],
                           capture_output=True, text=True, env=env, timeout=900)
    assert again.returncode == 0, again.stderr[-3000:]
    assert "resuming" in again.stdout and "[datagen] shard" not in again.stdout
    assert json.loads((tmp_path / "metrics.json").read_text())["valuenet"]["resumed_from"] == 3


@pytest.mark.slow  # ~40 s, two console scripts from an empty cache (the path it prints: the
# default test_the_quick_start_trains_on_the_path_datagen_writes in tests/test_cli.py)
def test_datagen_then_train_by_the_command_datagen_prints(tmp_path):
    """The README's hand-off, through the console scripts from a scratch directory:
    vnqp-datagen writes ``outputs/vnqp-datagen/<overrides>/dataset`` and prints the
    vnqp-train command for it, which trains there (the main job's tiny sizes, right after
    it in this file, so the compiled programs come from the persistent cache)."""
    import shlex

    from vnqp.apps.cli import run_name

    bin_dir = os.path.dirname(sys.executable)
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    data = [o for o in TINY_JOB if o.split("=")[0].split(".")[0] in ("sampling", "ocp", "data")]
    gen = subprocess.run([os.path.join(bin_dir, "vnqp-datagen"), *data], cwd=tmp_path,
                         capture_output=True, text=True, env=env, timeout=900)
    assert gen.returncode == 0, gen.stderr[-3000:]
    name = run_name(",".join(sorted(data)))
    dataset = tmp_path / "outputs" / "vnqp-datagen" / name / "dataset"
    assert f"200 samples in {dataset}" in gen.stdout
    cmd = shlex.split(gen.stdout.split("train a ValueNet on them: ")[1].splitlines()[0])
    assert cmd == ["vnqp-train", f"train_data='outputs/vnqp-datagen/{name}/dataset'"]
    assert (tmp_path / "outputs" / "vnqp-datagen" / name / "vnqp-datagen.log").exists()

    train = subprocess.run([os.path.join(bin_dir, cmd[0]), *cmd[1:], *TINY_JOB],
                           cwd=tmp_path, capture_output=True, text=True, env=env, timeout=900)
    assert train.returncode == 0, train.stderr[-3000:]
    assert "valuenet: 3 epochs" in train.stdout and "QP forces, predicted vs true" in train.stdout
    runs = list((tmp_path / "outputs" / "vnqp-train").iterdir())
    assert len(runs) == 1 and (runs[0] / "checkpoints").is_dir()
    summary = json.loads((runs[0] / "valuenet" / "summary.json").read_text())
    assert summary["dataset"]["samples"] == 200 and summary["valuenet"]["epochs"] == 3
    assert sorted(os.listdir(tmp_path / "outputs")) == ["vnqp-datagen", "vnqp-train"]


def test_run_directory_names_fit_the_filesystem():
    from vnqp.apps.cli import run_name

    assert run_name("") == "default"
    assert run_name("gait=bound") == "gait=bound"
    long = ",".join(f"data.field_{i}={i}" for i in range(40))
    name = run_name(long)
    assert len(name) <= 120 and name.startswith(long[:100])
    assert run_name(long) == name and run_name(long + "x") != name  # stable and distinct
    # no glob characters: orbax finishes no checkpoint under them
    assert run_name("commands=[[0.3,0.0]],x=a*b?") == "commands=((0.3,0.0)),x=a%b%"


def test_apps_turn_on_the_persistent_compilation_cache(tmp_path, monkeypatch):
    import jax

    from vnqp.apps.cli import compilation_cache

    before = jax.config.jax_compilation_cache_dir
    try:
        monkeypatch.setenv("VNQP_JAX_CACHE", str(tmp_path / "c"))
        assert compilation_cache() == str(tmp_path / "c")
        assert jax.config.jax_compilation_cache_dir == str(tmp_path / "c")
        monkeypatch.setenv("VNQP_JAX_CACHE", "")
        assert compilation_cache() is None  # off: the setting is left as it was
        assert jax.config.jax_compilation_cache_dir == str(tmp_path / "c")
    finally:
        jax.config.update("jax_compilation_cache_dir", before)


def test_main_job_summary_says_which_net_walks():
    """The printed summary says per MJX net whether it walked, naming the commands it fell
    on, with its RMSE per command ('-' where there is none)."""
    from vnqp.apps.pipeline import summary

    ocp = {"gait": "trot", "solves": [], "horizon": 250, "dtype": "float32",
           "solve_seconds_incl_compile": 1.0}
    row = {"v_cmd": [0.3, 0.0], "velocity_rmse": 2.0, "height_min": 0.1, "height_max": 0.3}
    net = {"falls": 1, "commands": [[0.3, 0.0], [-0.6, 0.0]], "fell": [False, True],
           "velocity_rmse": [0.041, None]}
    m = {"ocp": ocp, "dataset": {"samples": 2400},
         "valuenet": {"epochs": 1, "train_l1": 0.1, "val_l1": 0.2, "val_rel_l1_g": 0.3,
                      "val_rel_l1_Vvv": 0.4}, "qp_force": {},
         "closed_loop": {"valuenet": [{**row, "fell": True}, {**row, "fell": False}]},
         "closed_loop_mjx": {"seconds": 10.0, "own": {"trot": net}, "committed": {
             "bound": {**net, "falls": 0, "fell": [False, False],
                       "velocity_rmse": [0.03, 0.02]}}}}
    text = summary(m)
    assert ("MJX Solo12, this run's trot ValueNet, 10 s per command: FELL on 1/2 commands "
            "((-0.60, +0.00)); velocity RMSE per command [0.041, -] m/s") in text
    assert ("MJX Solo12, committed bound ValueNet, 10 s per command: walked all 2 commands; "
            "velocity RMSE per command [0.030, 0.020] m/s") in text


# --- the schema's defaults are the only defaults ------------------------------------------

STAGE_GROUPS = ("gait", "ocp", "data", "valuenet", "eval")


def test_composed_default_config_is_the_schema_default():
    """``vnqp`` with no overrides runs Config(): the YAML files change nothing."""
    assert compose_config([]) == Config()


def _leaves(d, prefix=""):
    for k, v in (d or {}).items():
        if isinstance(v, dict):
            yield from _leaves(v, f"{prefix}{k}.")
        else:
            yield f"{prefix}{k}", v


def _schema_default(path: str):
    obj = Config()
    for part in path.split("."):
        obj = getattr(obj, part)
    return obj


@pytest.mark.parametrize("path", sorted(str(p.relative_to(CONF_DIR)) for g in STAGE_GROUPS
                                        for p in (Path(CONF_DIR) / g).glob("*.yaml")))
def test_stage_group_files_restate_no_defaults(path):
    """A stage's group file (vnqp/conf/<group>/*.yaml) sets only what its preset changes: a value
    equal to the schema's default would be a second copy that can drift (a gait preset's
    ``name`` is its identity and may equal the default)."""
    import yaml

    text = (Path(CONF_DIR) / path).read_text()
    doc = yaml.safe_load(text) or {}
    doc.pop("defaults", None)
    group = path.split("/")[0]
    if "@package _global_" not in text:
        doc = {group: doc}
    restated = [(k, v) for k, v in _leaves(doc)
                if k != "gait.name" and v == _schema_default(k)]
    assert not restated, f"{path} restates schema defaults: {restated}"


# Every OCP setting reaches the BoxDDP source and the main job's reference loop:
# tests/test_config_flow.py; the dataset's problems: tests/test_data.py.


# --- the knot interval is written once ----------------------------------------------------

KNOT_INTERVAL = 0.004
# (file under vnqp/, name of an assignment whose literal is allowed; None: the whole file)
ALLOWED_KNOT_LITERALS = {("ocp/config.py", None), ("gait/pattern.py", "V_ALPHA_DT")}


def knot_interval_literals(root: Path) -> list[str]:
    """``file:line`` of every float literal equal to the knot interval in ``root/**/*.py``
    outside :data:`ALLOWED_KNOT_LITERALS`."""
    found = []
    for path in sorted(root.rglob("*.py")):
        rel = path.relative_to(root).as_posix()
        if (rel, None) in ALLOWED_KNOT_LITERALS:
            continue
        tree = ast.parse(path.read_text(), filename=str(path))
        allowed = set()
        for node in ast.walk(tree):
            targets = (node.targets if isinstance(node, ast.Assign)
                       else [node.target] if isinstance(node, ast.AnnAssign) else [])
            if any(isinstance(t, ast.Name) and (rel, t.id) in ALLOWED_KNOT_LITERALS
                   for t in targets):
                allowed |= {id(n) for n in ast.walk(node)}
        found += [f"{rel}:{n.lineno}" for n in ast.walk(tree)
                  if isinstance(n, ast.Constant) and type(n.value) is float
                  and n.value == KNOT_INTERVAL and id(n) not in allowed]
    return found


def test_no_literal_knot_interval_outside_the_ocp_config():
    """The knot interval is written once, as OCPConfig.dt's default; every other module
    takes it from an OCPConfig (gait/pattern.py's V_ALPHA_DT is the interval v_alpha is
    defined for, DESIGN §2: a definition, not a setting)."""
    import vnqp

    assert knot_interval_literals(Path(vnqp.__file__).parent) == []


def test_the_knot_interval_scan_finds_literals(tmp_path):
    """The scan above sees a literal in any spelling, and only V_ALPHA_DT's is allowed."""
    (tmp_path / "gait").mkdir()
    (tmp_path / "gait" / "pattern.py").write_text("V_ALPHA_DT = 0.004\nDT = 4e-3\n")
    (tmp_path / "ocp").mkdir()
    (tmp_path / "ocp" / "config.py").write_text("dt: float = 0.004\n")
    (tmp_path / "loop.py").write_text("def f(dt=0.004):\n    return 1 / 0.004, 0.0040\n")
    assert knot_interval_literals(tmp_path) == ["gait/pattern.py:2", "loop.py:1", "loop.py:2",
                                                "loop.py:2"]


@pytest.mark.parametrize("gait,manifest", [
    ("trot", "paper_h200/dataset_manifest_trot.json"),
    ("bound", "bound_h200/dataset_manifest_half.json")])
def test_paper_preset_rebuilds_the_committed_nets(gait, manifest):
    """`vnqp experiment=paper gait=<g>` asks for the committed net's dataset (the config hash
    recorded by the run that made it: bound's weights, off-optimum starts and seed come with
    its preset) and its training settings (the checkpoint's fingerprint). The committed
    datasets' long solves started from gravity compensation, with longer first passes before
    straggler compaction; today's start from the plan (data.long_start) with shorter ones:
    the same optima within the solve tolerance (docs/results.md), the settings apart."""
    import dataclasses

    from vnqp.data import config_hash
    from vnqp.valuenet import load_checkpoint
    from vnqp.valuenet.committed import committed_checkpoint

    cfg = compose_config(["experiment=paper", f"gait={gait}"])
    root = Path(__file__).parent.parent / "experiments" / "results"
    recorded = json.loads((root / manifest).read_text())
    assert cfg.data.long_start == "plan"
    old_start = dataclasses.replace(cfg.data, long_start="gravity", compaction_iterations=15,
                                    compaction_iterations_long=60)
    assert config_hash(old_start, cfg.gait, cfg.ocp) == recorded["config_hash"]
    ck = load_checkpoint(committed_checkpoint(gait))
    assert ck.problem == problem_record(cfg.gait, cfg.ocp)
    assert dataclasses.replace(ck.config, ckpt_dir=None, log_dir=None) == cfg.valuenet
