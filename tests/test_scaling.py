"""Scaling: data-parallel ValueNet training on 2 (forced host) devices matches 1 device,
checkpoints resume across device counts, and dataset generation split over processes
merges into the manifest and data of a one-process run."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from test_data import GAIT, OCP, TINY

from vnqp.data import generate, load_dataset
from vnqp.data.store import part_file
from vnqp.distributed import settings_from_env

TWO_DEVICES = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2",
                   JAX_PLATFORMS="cpu")

# Runs in a subprocess (the device count is fixed when JAX starts). Trains the same model
# on the same data with devices=1 and devices=2 and saves params and metrics of both.
_DP_SCRIPT = """
import dataclasses, json, sys
import jax, numpy as np
from vnqp.valuenet import TrainConfig, ValueNetConfig, train
from vnqp.valuenet import training as T
from vnqp.valuenet.testing import synthetic_dataset

out, tmp = sys.argv[1], sys.argv[2]
assert jax.device_count() == 2, jax.devices()
ds = synthetic_dataset(40, 20, feature_dim=6, seed=3)
res = {}
for x64 in (False, True):
    with jax.enable_x64(x64):
        for d in (1, 2):
            cfg = TrainConfig(model=ValueNetConfig(targets="g", width=16, depth=2), epochs=6,
                              batch_size=32,
                              learning_rate=1e-3, log_every=0, devices=d)
            r = train(cfg, ds)
            tag = f"{'f64' if x64 else 'f32'}_d{d}"
            for i, leaf in enumerate(jax.tree.leaves(r.params.net)):
                res[f"{tag}_param{i}"] = np.asarray(leaf)
            for k in ("train_l1", "val_l1", "val_r2_g"):
                res[f"{tag}_{k}"] = np.array([m[k] for m in r.metrics])
        # Resume across device counts: 3 epochs on 2 devices, then 3 more on 1.
        if x64:
            ck = dataclasses.replace(cfg, ckpt_dir=f"{tmp}/ckpt", checkpoint_every=1)
            train(dataclasses.replace(ck, epochs=3, devices=2), ds)
            r = train(dataclasses.replace(ck, devices=1), ds)
            assert r.resumed_from == 3, r.resumed_from
            for i, leaf in enumerate(jax.tree.leaves(r.params.net)):
                res[f"resumed_param{i}"] = np.asarray(leaf)
# The 2-device epoch is really split: its compiled program all-reduces the gradient.
mesh = T.train_mesh(2)
x = T._replicated(np.zeros((64, 6), np.float32), mesh)
y = T._replicated(np.zeros((64, 42), np.float32), mesh)
net = T._replicated(T.init_net(cfg.model, 6, jax.random.PRNGKey(0)), mesh)
opt = T._replicated(T._init_opt_state(net, 1e-3), mesh)
hlo = T._train_epoch.lower(net, opt, x, y, jax.random.PRNGKey(1), np.float32(1e-3),
                           config=cfg.model, batch_size=32, unroll=1, mesh=mesh
                           ).compile().as_text()
res["all_reduce"] = np.array("all-reduce" in hlo)
np.savez(out, **res)
"""


@pytest.mark.slow  # ~20 s; data-parallel training also runs in the GPU scripts
def test_data_parallel_training_matches_one_device(tmp_path):
    script = tmp_path / "dp.py"
    script.write_text(_DP_SCRIPT)
    out = subprocess.run([sys.executable, str(script), str(tmp_path / "dp.npz"), str(tmp_path)],
                         capture_output=True, text=True, env=TWO_DEVICES, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    with np.load(tmp_path / "dp.npz") as z:
        r = dict(z)
    assert bool(r["all_reduce"])
    n_leaves = sum(k.startswith("f64_d1_param") for k in r)
    assert n_leaves == 6  # 3 Dense layers x (kernel, bias)
    for i in range(n_leaves):
        p1, p2 = r[f"f64_d1_param{i}"], r[f"f64_d2_param{i}"]
        # float64: only the order of the gradient sums differs, ~1e-16 per step.
        np.testing.assert_allclose(p2, p1, rtol=0, atol=1e-12 * np.abs(p1).max())
        # resumed on 1 device from a 2-device checkpoint: same as uninterrupted, 1e-12 too
        np.testing.assert_allclose(r[f"resumed_param{i}"], p1, rtol=0,
                                   atol=1e-12 * np.abs(p1).max())
        # float32: Adam steps are ~lr = 1e-3 whatever the gradient's size, so gradients
        # near zero whose sign flips under rounding move a parameter by up to a step;
        # after 144 steps the parameters agree to 1e-4 (0.1 lr; measured ~1e-5).
        np.testing.assert_allclose(r[f"f32_d2_param{i}"], r[f"f32_d1_param{i}"], rtol=0,
                                   atol=1e-4)
    for k in ("train_l1", "val_l1", "val_r2_g"):
        np.testing.assert_allclose(r[f"f64_d2_{k}"], r[f"f64_d1_{k}"], rtol=1e-10, err_msg=k)
        np.testing.assert_allclose(r[f"f32_d2_{k}"], r[f"f32_d1_{k}"], rtol=1e-4, atol=1e-6,
                                   err_msg=k)


def _quiet(*_):
    pass


def test_datagen_over_two_processes_merges_to_the_one_process_dataset(tmp_path):
    """Two processes (index/count set by hand, no jax.distributed): each writes only its
    own files; the last to finish merges a manifest equal to a one-process run's."""
    one = generate(TINY, GAIT, OCP, out_dir=str(tmp_path / "one"), log=_quiet)
    out = str(tmp_path / "two")
    logs = []
    part1 = generate(TINY, GAIT, OCP, out_dir=out, log=logs.append, process_index=1,
                     process_count=2)
    assert not os.path.exists(os.path.join(out, "manifest.json"))  # part 0 still missing
    assert set(np.unique(part1.traj_id)) == {1, 2}  # 3 shards of 1 long: process 1 owns 1, 2
    assert set(os.listdir(out)) == {part_file(1, 2), "long_000001-000003.npz",
                                    "shard_00001.npz", "shard_00002.npz"}
    both = generate(TINY, GAIT, OCP, out_dir=out, log=logs.append, process_index=0,
                    process_count=2)
    assert any("merged into manifest.json" in m for m in logs)
    with open(os.path.join(tmp_path, "one", "manifest.json")) as f:
        ref = json.load(f)
    with open(os.path.join(out, "manifest.json")) as f:
        merged = json.load(f)
    for key in ("format", "format_version", "config", "config_hash", "num_shards", "counts",
                "warm_start", "complete", "dtype", "hessian"):
        assert merged[key] == ref[key], key
    # Shard entries agree but for the checksums (.npz files carry write times) and the
    # solve times; the merged cost is the two processes' work, each shard once.
    def same(s):
        return {k: v for k, v in s.items() if k not in ("sha256", "seconds")}

    assert [same(s) for s in merged["shards"]] == [same(s) for s in ref["shards"]]
    assert merged["solve_seconds"] == pytest.approx(
        merged["long"]["seconds"] + sum(s["seconds"] for s in merged["shards"]))
    assert merged["long"]["seconds"] == pytest.approx(
        sum(p["seconds"] for p in merged["long"]["parts"]))
    assert merged["long"]["failed"] == ref["long"]["failed"]
    assert merged["long"]["mean_iterations"] == pytest.approx(ref["long"]["mean_iterations"])
    loaded = load_dataset(out)  # verifies every shard against the merged checksums
    assert loaded.manifest_hash == both.manifest_hash
    for name, a in one.arrays().items():
        # the long problems ran in other batches: same tolerance as 1 vs 2 devices
        np.testing.assert_allclose(getattr(loaded, name), a, rtol=1e-9, atol=1e-9,
                                   err_msg=name)
    # Rerunning either process reuses everything and keeps the merged manifest.
    logs.clear()
    again = generate(TINY, GAIT, OCP, out_dir=out, log=logs.append, process_index=1,
                     process_count=2)
    assert not any("shard" in m and "converged" in m for m in logs), logs
    assert len(again) == len(one)
    with pytest.raises(ValueError, match="process_index"):
        generate(TINY, GAIT, OCP, out_dir=out, process_index=2, process_count=2)


@pytest.mark.parametrize("env,mode,kwargs", [
    ({}, "single", {}),
    ({"VNQP_COORDINATOR": "node0:1234", "VNQP_NUM_PROCESSES": "4", "VNQP_PROCESS_ID": "3"},
     "explicit", {"coordinator_address": "node0:1234", "num_processes": 4, "process_id": 3}),
    ({"VNQP_NUM_PROCESSES": "8", "VNQP_PROCESS_ID": "0"}, "independent",
     {"num_processes": 8, "process_id": 0}),
    ({"SLURM_JOB_ID": "7", "SLURM_STEP_NODELIST": "n[1-2]", "SLURM_STEP_NUM_TASKS": "2"},
     "slurm", {}),
    ({"SLURM_JOB_ID": "7", "SLURM_STEP_NODELIST": "n1", "SLURM_STEP_NUM_TASKS": "1"},
     "single", {}),
    ({"SLURM_JOB_ID": "7", "SLURM_NTASKS": "4"}, "single", {}),  # batch script, not srun
    ({"VNQP_DISTRIBUTED": "0", "SLURM_STEP_NODELIST": "n1", "SLURM_STEP_NUM_TASKS": "2"},
     "single", {}),
])
def test_distributed_settings_from_env(env, mode, kwargs):
    assert settings_from_env(env) == (mode, kwargs)


@pytest.mark.parametrize("env,match", [
    ({"VNQP_COORDINATOR": "a:1"}, "together"),
    ({"VNQP_NUM_PROCESSES": "2", "VNQP_PROCESS_ID": "2"}, "VNQP_PROCESS_ID=2"),
    ({"VNQP_NUM_PROCESSES": "two", "VNQP_PROCESS_ID": "0"}, "not an integer"),
])
def test_distributed_settings_errors(env, match):
    with pytest.raises(ValueError, match=match):
        settings_from_env(env)


@pytest.mark.slow  # ~45 s CPU: two vnqp-datagen processes
def test_datagen_cli_two_independent_processes_at_once(tmp_path):
    """``VNQP_NUM_PROCESSES=2 VNQP_PROCESS_ID=i vnqp-datagen`` started together: each
    process writes its own shards; whichever finishes last merges one complete manifest."""
    job = ["data.num_long=4", "data.shard_long=1", "data.long_cycles=1",
           "data.short_cycles=0.5", "data.sample_cycles=0.1", "data.cold_start_probe=0",
           f"hydra.run.dir={tmp_path}"]
    procs = [subprocess.Popen(
        [sys.executable, "-c", "from vnqp.apps.cli import datagen; datagen()", *job],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env=dict(os.environ, VNQP_NUM_PROCESSES="2", VNQP_PROCESS_ID=str(i)))
        for i in range(2)]
    outs = [p.communicate(timeout=600) for p in procs]
    for p, (_, err) in zip(procs, outs, strict=True):
        assert p.returncode == 0, err[-3000:]
    for i, (out, _) in enumerate(outs):  # process i generated only its own 2 shards
        assert out.count(f"[datagen] part {i}/2 shard") == 2, out
        assert f"part {1 - i}/2 shard" not in out
    ds = load_dataset(str(tmp_path / "dataset"))
    m = ds.manifest
    assert m["complete"] and [s["index"] for s in m["shards"]] == [0, 1, 2, 3]
    assert [p["shards"] for p in m["processes"]] == [[0, 2], [2, 4]]
    assert sorted(np.unique(ds.traj_id)) == [0, 1, 2, 3]
    assert len(ds) == m["counts"]["samples"] == sum(s["samples"] for s in m["shards"])
    assert m["counts"]["attempted"] == 4 * 10  # 0.1 cycle = 10 knots per long trajectory
    # The training jobs refuse independent processes (they would clobber each other).
    out = subprocess.run([sys.executable, "-m", "vnqp.apps.cli", f"hydra.run.dir={tmp_path}/x"],
                         capture_output=True, text=True, timeout=300,
                         env=dict(os.environ, VNQP_NUM_PROCESSES="2", VNQP_PROCESS_ID="0"))
    assert out.returncode != 0 and "split only vnqp-datagen" in out.stderr


_DIST_SCRIPT = """
import sys
import jax
import numpy as np
from vnqp.distributed import initialize_from_env

info = initialize_from_env()  # from VNQP_COORDINATOR / VNQP_NUM_PROCESSES / VNQP_PROCESS_ID
assert info.mode == "distributed" and jax.process_count() == 2 and jax.device_count() == 2
sys.path.insert(0, sys.argv[2])
from test_data import GAIT, OCP, TINY
from vnqp.data import generate
from vnqp.valuenet import TrainConfig, ValueNetConfig, train
from vnqp.valuenet.testing import synthetic_dataset

out = sys.argv[1]
ds = generate(TINY, GAIT, OCP, out_dir=f"{out}/ds", log=lambda *a: None)
with jax.enable_x64(True):
    cfg = TrainConfig(model=ValueNetConfig(targets="g", width=16, depth=2), epochs=4, batch_size=32,
                      learning_rate=1e-3, log_every=0, ckpt_dir=f"{out}/ckpt",
                      log_dir=f"{out}/log", checkpoint_every=2)
    res = train(cfg, synthetic_dataset(40, 20, feature_dim=6, seed=3))
np.savez(f"{out}/p{info.index}.npz", **{f"data_{k}": v for k, v in ds.arrays().items()},
         **{f"param{i}": np.asarray(p) for i, p in enumerate(jax.tree.leaves(res.params.net))})
"""


@pytest.mark.slow  # two jax.distributed CPU processes (gloo), ~1 min
def test_real_jax_distributed_two_processes(tmp_path):
    """Two processes under jax.distributed (one CPU device each): every process returns
    the whole dataset (each generated half), and training over both processes' devices
    equals one-device training."""
    import socket

    import jax

    from vnqp.valuenet import TrainConfig, ValueNetConfig, train
    from vnqp.valuenet.testing import synthetic_dataset

    with socket.socket() as s:
        s.bind(("localhost", 0))
        port = s.getsockname()[1]
    script = tmp_path / "dist.py"
    script.write_text(_DIST_SCRIPT)
    tests_dir = os.path.dirname(os.path.abspath(__file__))
    procs = [subprocess.Popen(
        [sys.executable, str(script), str(tmp_path), tests_dir], stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True,
        env=dict(os.environ, JAX_PLATFORMS="cpu", JAX_CPU_COLLECTIVES_IMPLEMENTATION="gloo",
                 VNQP_COORDINATOR=f"localhost:{port}", VNQP_NUM_PROCESSES="2",
                 VNQP_PROCESS_ID=str(i))) for i in range(2)]
    outs = [p.communicate(timeout=600) for p in procs]
    for p, (_, err) in zip(procs, outs, strict=True):
        assert p.returncode == 0, err[-3000:]
    one = generate(TINY, GAIT, OCP, log=_quiet)
    with jax.enable_x64(True):
        ref = train(TrainConfig(model=ValueNetConfig(targets="g", width=16, depth=2), epochs=4,
                                batch_size=32, learning_rate=1e-3, log_every=0, devices=1),
                    synthetic_dataset(40, 20, feature_dim=6, seed=3))
    ref_params = [np.asarray(p) for p in jax.tree.leaves(ref.params.net)]
    for i in range(2):
        with np.load(tmp_path / f"p{i}.npz") as z:
            for name, a in one.arrays().items():
                np.testing.assert_allclose(z[f"data_{name}"], a, rtol=1e-9, atol=1e-9)
            for k, p in enumerate(ref_params):
                np.testing.assert_allclose(z[f"param{k}"], p, rtol=0,
                                           atol=1e-12 * np.abs(p).max())
    assert (tmp_path / "log" / "metrics.json").exists()  # written by process 0
