"""The experiment presets (issue 7): every preset and its sweep composes, the committed
checkpoint is picked per gait, the push grid, the analysis helpers against hand-computed
references, a tiny run of presets through ``vnqp-eval``'s library entry and the report
regenerated from those run directories alone."""

import dataclasses
import glob
import importlib.util
import json
import os

import numpy as np
import pytest
from hydra import compose, initialize_config_dir

from vnqp.apps import checkpoints, evaluate
from vnqp.apps import experiments as ex
from vnqp.apps.cli import CONF_DIR, to_config
from vnqp.apps.scenario import scenario_from_config
from vnqp.robot import solo12_constants
from vnqp.sim import CentroidalPlant
from vnqp.valuenet.committed import committed_checkpoint

PRESETS = sorted(os.path.splitext(os.path.basename(p))[0]
                 for p in glob.glob(os.path.join(CONF_DIR, "experiment", "*.yaml")))
EVAL_PRESETS = [p for p in PRESETS if p in ex.ANALYSES]
REPORT = os.path.join(os.path.dirname(__file__), "..", "experiments", "report.py")


def _report():
    spec = importlib.util.spec_from_file_location("report", REPORT)
    report = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(report)
    return report


rep = _report()  # the summaries across runs and the claims


def _compose(overrides, hydra=False):
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        return compose(config_name="config", overrides=overrides, return_hydra_config=hydra)


def _sweep_params(name) -> dict:
    cfg = _compose([f"experiment={name}"], hydra=True)
    return dict(cfg.hydra.sweeper.params or {})


def test_every_experiment_has_a_preset():
    assert set(ex.ANALYSES) <= set(PRESETS)


@pytest.mark.parametrize("name", PRESETS)
def test_preset_and_each_sweep_value_compose(name):
    """The preset validates, and so does every value of every swept key (one at a time)."""
    extra = ["train_data=/nonexistent"] if name == "learning_ablations_train" else []
    cfg = to_config(_compose([f"experiment={name}", *extra]))
    if name in ex.ANALYSES:
        assert cfg.eval.experiment == name
    for key, values in _sweep_params(name).items():
        # Hydra's sweep syntax: split the top-level commas (lists stay whole).
        depth, cur, vals = 0, "", []
        for ch in str(values):
            depth += ch == "["
            depth -= ch == "]"
            if ch == "," and depth == 0:
                vals.append(cur)
                cur = ""
            else:
                cur += ch
        vals.append(cur)
        assert len(vals) >= 2, (key, values)
        for v in vals:
            c = to_config(_compose([f"experiment={name}", f"{key}={v}", *extra]))
            assert c is not None


@pytest.mark.parametrize("gait", ["trot", "bound"])
def test_auto_checkpoint_is_the_gaits_committed_valuenet(gait):
    cfg = to_config(_compose(["experiment=tracking", f"gait={gait}"]))
    assert cfg.eval.checkpoint == "auto"
    path = checkpoints.resolve_checkpoint(cfg)
    assert os.path.samefile(path, committed_checkpoint(gait))
    cfg = dataclasses.replace(cfg, eval=dataclasses.replace(cfg.eval, checkpoint=path))
    ckpt, info = checkpoints.load_valuenet(cfg)  # raises for a checkpoint of another gait
    assert info["problem"]["gait_name"] == gait


def test_auto_checkpoint_without_a_committed_net():
    cfg = to_config(_compose(["experiment=tracking", "gait=pace"]))
    with pytest.raises(checkpoints.EvalSetupError, match="no committed solo12 ValueNet"):
        checkpoints.resolve_checkpoint(cfg)
    cfg = to_config(_compose(["experiment=vs_boxddp", "gait=pace", "eval.source=boxddp"]))
    assert checkpoints.resolve_checkpoint(cfg) is None


def test_push_grid_scenario():
    """Robot i: impulse i // D from direction i % D, as force impulse / duration."""
    cfg = to_config(_compose(["experiment=push", "eval.push_grid.impulses=[0.5,2.0]",
                              "eval.push_grid.directions=4", "eval.push_grid.duration=0.05",
                              "eval.push_grid.time=0.7"]))
    ev = cfg.eval
    assert ev.robots() == 8
    sc = scenario_from_config(ev, CentroidalPlant(solo12_constants()))
    f = np.asarray(sc.push_force)[:, -1]
    expect = np.array([[10, 0, 0], [0, 10, 0], [-10, 0, 0], [0, -10, 0],
                       [40, 0, 0], [0, 40, 0], [-40, 0, 0], [0, -40, 0]], float)
    np.testing.assert_allclose(f, expect, atol=1e-4)
    np.testing.assert_allclose(np.asarray(sc.push_start)[:, -1], 0.7, atol=1e-6)
    np.testing.assert_allclose(np.asarray(sc.push_end)[:, -1], 0.75, atol=1e-6)
    with pytest.raises(ValueError, match="push_grid"):
        to_config(_compose(["experiment=push", "eval.num_robots=3"]))


def test_force_stats_against_hand_computed():
    dt = 0.002
    f = np.zeros((1, 4, 12))
    f[0, :, 2] = [10.0, 11.0, 11.0, 0.0]  # FL fz; lifts off at step 3
    f[0, :, 5] = [5.0, 5.0, -1.0, -1.0]  # FR fz goes negative
    f[0, :, 3] = [0.0, 0.0, 1.0, 1.0]  # FR fx: |fx| 1 > 0.6 * fz once fz < 0
    f[0, 0, 1] = 6.0 + 0.005  # FL fy at step 0: 0.005 N outside 0.6 * 10, within tolerance
    c = np.zeros((1, 4, 4), bool)
    c[0, :3, 0] = True
    c[0, :, 1] = True
    s = ex.force_stats(f, c, dt, 0.6)
    d1 = np.sqrt(1.0 + 6.005**2)
    d2 = np.sqrt(6.0**2 + 1.0**2)
    d3 = 11.0
    assert s["mean_abs_dF"] == pytest.approx((d1 + d2 + d3) / 3)
    assert s["mean_abs_dF_no_switch"] == pytest.approx((d1 + d2) / 2)  # step 3 switches
    assert s["min_fz"] == pytest.approx(-1.0)
    assert s["neg_fz_fraction"] == pytest.approx(2 / 7)  # 7 stance foot-steps, 2 with fz<0
    assert s["cone_violation_fraction"] == pytest.approx(2 / 7)
    assert ex.force_stats(f, c, dt, 0.6, seconds=2 * dt)["steps"] == 2


def test_push_table_and_lowest_stable_rate():
    rows = [{"fell": f} for f in [False, False, False, True, True, True]]
    t = ex.push_table(rows, [0.5, 1.0, 2.0], 2)
    assert t["success_rate"] == [1.0, 0.5, 0.0]
    t = ex.push_table(rows, [0.5, 1.0, 2.0], 2, errors=[0.05, 0.2, 0.0, 0.0, 0.0, 0.0])
    assert t["success_rate"] == [0.5, 0.5, 0.0]  # 0.2 m/s > tol 0.1 (no control row)
    # with an unpushed control row drifting 0.15 m/s, errors below 0.25 count as recovered
    t = ex.push_table(rows, [0.0, 1.0, 2.0], 2, errors=[0.15, 0.1, 0.2, 0.3, 0.0, 0.0])
    assert t["control_error"] == pytest.approx(0.15)
    assert t["success_rate"] == [1.0, 0.5, 0.0]
    runs = [{"gait": "bound", "experiment": {"value_hz": hz, "falls": f}}
            for hz, f in [(500, 0), (250, 0), (125, 0), (62.5, 1), (31.25, 0)]]
    s = rep.lowest_stable_rate(runs)["bound"]
    assert s["lowest_stable_hz"] == 125  # 31.25 Hz stable but 62.5 Hz fell: not counted


def test_recovered():
    log = type("L", (), {})()
    x = np.zeros((2, 100, 12))
    x[0, -20:, 6] = 0.5 * np.where(np.arange(20) % 2, 1.0, -1.0)  # oscillates, mean 0
    x[1, -20:, 6] = 0.5  # robot 1 still moving at the end
    x[1, -20:-10, 6] = 0.0
    log.x, log.v_cmd = x, np.zeros((2, 100, 2))
    # window 0.2 s = 10 samples at 10 x 2 ms: robot 1's last 10 samples average 0.5 m/s
    np.testing.assert_array_equal(ex.recovered(log, 0.002, 10, window=0.2), [True, False])
    # window 0.4 s = 20 samples: robot 1 averages 0.25 m/s, still above 0.1
    np.testing.assert_array_equal(ex.recovered(log, 0.002, 10, window=0.4), [True, False])
    np.testing.assert_array_equal(ex.recovered(log, 0.002, 10, window=0.4, tol=0.3),
                                  [True, True])


def test_obstacles_summary_and_claim():
    """Per gait and height: success = 1 - fall rate; the claim row judges 2.5 cm."""
    def run(gait, h, falls):
        return {"gait": gait, "sim": "mjx", "seconds": 4.0,
                "aggregate": {"robots": 4, "falls": falls, "fall_rate": falls / 4,
                              "velocity_rmse_mean_standing": 0.1},
                "config": {"eval": {"obstacle_height": h, "commands": [[0.2, 0.0], [0.3, 0.0]]}}}

    runs = [run("trot", 0.04, 3), run("trot", 0.01, 0), run("trot", 0.025, 0),
            run("bound", 0.025, 1), run("bound", 0.01, 4)]
    s = rep.obstacles_summary(runs)
    assert [r["height"] for r in s["trot"]["rows"]] == [0.01, 0.025, 0.04]
    assert [r["success_rate"] for r in s["trot"]["rows"]] == [1.0, 1.0, 0.25]
    assert s["bound"]["rows"][1]["speeds"] == [0.2, 0.3]
    rows = {r["experiment"]: r for r in rep.claims({"obstacles": runs})}
    assert rows["3 obstacles (trot)"]["reproduced"] == "yes"
    assert rows["3 obstacles (bound)"]["reproduced"] == "partly"
    assert "2.5 cm 3/4" in rows["3 obstacles (bound)"]["ours"]


# ----------------------------------------------------------------------------- tiny runs

TINY = ["eval.seconds=0.3", "eval.settle=0.1", "eval.log_every=1"]


def _run(name, out, overrides):
    cfg = to_config(_compose([f"experiment={name}", *TINY, *overrides]))
    cfg = dataclasses.replace(cfg, out_dir=str(out))
    return evaluate.run(cfg)


@pytest.fixture(scope="module")
def tiny_runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("ex_runs")
    cmds = "eval.commands=[[0.3,0.0],[0.0,0.0]]"
    runs = {
        "push": _run("push", root / "push", ["eval.push_grid.impulses=[0.2,3.0]",
                                             "eval.push_grid.directions=1",
                                             "eval.push_grid.time=0.05", "eval.plot_robots=2"]),
        "tracking": _run("tracking", root / "tracking", [cmds, "eval.plot_robots=2"]),
        "force_smoothness": _run("force_smoothness", root / "fs", [cmds, "eval.plot_robots=2"]),
    }
    return root, runs


@pytest.mark.slow  # app smoke test: three experiment runs through vnqp-eval (~80 s)
def test_tiny_runs_write_experiment_metrics_and_plots(tiny_runs):
    root, runs = tiny_runs
    p = runs["push"]["experiment"]
    rows = runs["push"]["robots"]
    assert p["name"] == "push" and p["impulses"] == [0.2, 3.0]
    # success <= not fallen, robot by robot (recovery can only remove successes)
    assert all(s <= (not r["fell"]) for s, r in zip(np.ravel(p["success"]), rows, strict=True))
    t = runs["tracking"]["experiment"]
    assert t["velocity_rmse"] == [r["velocity_rmse"] for r in runs["tracking"]["robots"]]
    fs = runs["force_smoothness"]
    assert fs["gait"] == "bound"
    # the whole-run |ΔF| of robot 0 equals the generic per-robot metric (same definition)
    assert fs["experiment"]["whole_run"]["mean_abs_dF"] == pytest.approx(
        fs["robots"][0]["mean_force_change"], rel=1e-5)
    for name, sub, png in [("push", "push", "push_success.png"),
                           ("tracking", "tracking", "tracking_rmse.png"),
                           ("force_smoothness", "fs", "force_profile.png")]:
        assert os.path.exists(root / sub / png), name
        m = json.load(open(root / sub / "metrics.json"))
        assert m["config"]["eval"]["experiment"] == name and "seed" in m


@pytest.mark.slow  # shares the tiny runs above
def test_report_regenerates_from_run_dirs(tiny_runs, tmp_path):
    root, runs = tiny_runs
    report = rep
    out = tmp_path / "rep"
    s = report.build([str(root)], str(out))
    md = open(out / "report.md").read()
    # numbers equal the runs' metrics.json
    p = runs["push"]["experiment"]
    assert s["push"]["bound" if runs["push"]["gait"] == "bound" else "trot"]["success_rate"] \
        == p["success_rate"]
    tr = s["tracking"][runs["tracking"]["gait"]]
    rm = [r["velocity_rmse"] for r in runs["tracking"]["robots"]]
    assert [row[3] for row in tr["rows"]] == rm
    for v in rm:
        assert f"{v:.3f}" in md
    fs = runs["force_smoothness"]["experiment"]["first_second"]
    assert f"{fs['mean_abs_dF_no_switch']:.3f}" in md
    assert "| 3 obstacles |" in md and "not run" in md
    assert len(glob.glob(str(out / "figures" / "*.png"))) >= 3


@pytest.mark.slow
@pytest.mark.parametrize("name", ["constraints", "prediction_rate", "vs_boxddp",
                                  "noise_latency"])
def test_tiny_run_other_presets(name, tmp_path):
    m = _run(name, tmp_path, ["eval.commands=[[0.3,0.0]]", "eval.plot_robots=1",
                              "eval.timing_repeats=0"])
    assert m["experiment"]["name"] == name and m["aggregate"]["robots"] == 1


# ----------------------------------------------------------------------------- ablation knobs


def _train_tiny(**model_kw):
    from vnqp.valuenet import TrainConfig, ValueNetConfig, train
    from vnqp.valuenet.testing import synthetic_dataset

    ds = synthetic_dataset(8, 20)
    cfg = TrainConfig(model=ValueNetConfig(width=16, depth=2, targets="g", **model_kw),
                      epochs=2, batch_size=32, val_fraction=0.25, log_every=0)
    return train(cfg, ds), ds


def test_drop_foot_positions_makes_the_net_blind_to_them():
    from vnqp.valuenet import predict

    res, ds = _train_tiny(drop_foot_positions=True)
    phi = np.asarray(ds.features[:5], np.float32)
    moved = phi.copy()
    moved[:, 10:22] += np.random.default_rng(0).normal(size=(5, 12))
    g0, v0 = predict(res.params, phi)
    g1, v1 = predict(res.params, moved)
    np.testing.assert_array_equal(np.asarray(g0), np.asarray(g1))
    moved[:, 0] += 1.0  # an entry that is kept does change the output
    assert not np.allclose(np.asarray(predict(res.params, moved)[0]), np.asarray(g0))


def test_normalize_targets_off_is_the_identity_normaliser():
    res, ds = _train_tiny(normalize_targets=False)
    np.testing.assert_array_equal(np.asarray(res.params.targets.mean), 0.0)
    np.testing.assert_array_equal(np.asarray(res.params.targets.std), 1.0)
    res_on, _ = _train_tiny()
    y = np.concatenate([ds.g, ds.Vvv.reshape(len(ds.g), 36)], 1)
    # on: the training split's mean (the samples not held out for validation)
    tr = np.setdiff1d(np.arange(len(y)), np.asarray(res_on.val_index))
    np.testing.assert_allclose(np.asarray(res_on.params.targets.mean), y[tr].mean(0),
                               rtol=1e-9, atol=1e-9)


def test_fingerprint_records_every_model_switch():
    """Checkpoints (from format 3): the fingerprint (what a resume must match) holds every model
    field, the ablation switches included, and a switch changes it."""
    from vnqp.valuenet import TrainConfig, ValueNetConfig

    fp = TrainConfig().fingerprint()
    assert set(fp["model"]) == {f.name for f in dataclasses.fields(ValueNetConfig)}
    off = TrainConfig()
    off.model = dataclasses.replace(off.model, normalize_targets=False)
    assert off.fingerprint()["model"]["normalize_targets"] is False
    assert off.fingerprint() != fp


def test_reduced_vs_full_targets_claim():
    def run(kind, err, falls):
        return {"experiment": {"training": {"hessian": "full", "qp_force_mean_abs_N": err,
                                            "model": {"targets": kind}, "samples": 2400,
                                            "val_l1": 0.3}},
                "aggregate": {"falls": falls, "robots": 4}}

    rows = {r["experiment"]: r for r in rep.claims(
        {"learning_ablations": [run("full", 21.0, 4), run("velocity", 7.0, 3)]})}
    row = rows["8 reduced vs full targets (full Hessian)"]
    assert row["reproduced"] == "yes (offline QP forces)"
    assert "7.00 N reduced vs 21.00 N full" in row["ours"]
    assert "8 ablation (full Hessian, foot positions kept, full targets)" in rows


def test_learning_curve_table_from_main_job_runs(tmp_path):
    """experiments/learning_curve.py reads main-job metrics.json files: scheme from the data
    config, falls and RMSE from closed_loop_mjx.own, the cost from the dataset counts and
    timings."""
    path = os.path.join(os.path.dirname(__file__), "..", "experiments", "learning_curve.py")
    spec = importlib.util.spec_from_file_location("learning_curve", path)
    lc = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(lc)
    from vnqp.apps.config import Config

    for name, stride, pert, falls in (("a", 1, 0.0, 2), ("b", 5, 0.15, 0)):
        cfg = dataclasses.asdict(Config())
        cfg["data"].update(num_long=16 * stride, knot_stride=stride, perturb_pos=0.0,
                           perturb_angle=0.0, perturb_vel=pert, perturb_omega=0.0)
        run = tmp_path / name
        run.mkdir()
        (run / "metrics.json").write_text(json.dumps({
            "config": cfg, "dataset": {"samples": 100, "attempted": 120, "long": 16,
                                       **({"solve_seconds": 25.0} if name == "b" else {})},
            "valuenet": {"epochs": 4, "val_l1": 0.2}, "timings": {"datagen_s": 10.0},
            "environment": {"device": "cpu:cpu"},
            "closed_loop_mjx": {"seconds": 10.0, "own": {"trot": {
                "falls": falls, "commands": [[0.3, 0.0], [0.6, 0.0]],
                "fell": [falls > 0, falls > 1], "velocity_rmse": [0.05, 0.5 if falls else 0.07]}},
                "committed": {}}}))
        (run / "other.json").write_text("[1, 2]")  # not a main job's: skipped
    pts = lc.collect([str(tmp_path)])
    assert [(q["scheme"], q["num_long"], q["falls"]) for q in pts] == [
        ("off_optimum_sparse", 80, 0), ("on_optimum", 16, 2)]
    assert pts[0]["rmse_max"] == pytest.approx(0.07) and pts[1]["rmse_median"] == 0.275
    # b resumed a dataset made earlier (10 s of wall time here, 25 s of solves recorded):
    # its cost is the recorded one; a's is its wall time.
    assert (pts[0]["datagen_s"], pts[1]["datagen_s"]) == (25.0, 10.0)
    # a dataset loaded whole (0.3 s) with no recorded solve time: cost unknown, not 0.3 s
    m = json.loads((tmp_path / "a" / "metrics.json").read_text())
    m["timings"]["datagen_s"] = 0.3
    (tmp_path / "d").mkdir()
    (tmp_path / "d" / "metrics.json").write_text(json.dumps(m))
    assert lc.collect([str(tmp_path / "d")])[0]["datagen_s"] is None
    # a run trained with symmetric copies is its own line of the curve
    m = json.loads((tmp_path / "b" / "metrics.json").read_text())
    m["valuenet"]["symmetries"] = ["turn", "mirror_y"]
    (tmp_path / "c").mkdir()
    (tmp_path / "c" / "metrics.json").write_text(json.dumps(m))
    assert [q["scheme"] for q in lc.collect([str(tmp_path / "c")])] == ["off_optimum_sparse+sym"]
    assert lc.scheme({**m["config"]["data"], "knot_stagger": True}) == \
        "off_optimum_sparse_staggered"
    lc.main([str(tmp_path), "--out", str(tmp_path / "out")])
    assert (tmp_path / "out" / "learning_curve.png").stat().st_size > 10_000
    table = (tmp_path / "out" / "learning_curve.md").read_text()
    assert "| trot | on_optimum | 16 | 0 | 120 | 100 |" in table
