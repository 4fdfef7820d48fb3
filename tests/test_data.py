"""Dataset generation: counts, targets against direct solves, warm start, resume, corruption,
determinism, 1 vs 2 devices, config errors."""

import dataclasses
import json
import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vnqp.data import (
    CorruptDatasetError,
    DataConfig,
    features,
    generate,
    load_dataset,
    save_dataset,
    store,
)
from vnqp.gait import GaitConfig, contact_schedule, trot
from vnqp.ocp import OCPConfig, configs_from_record, force_bounds, make_problem, solve

# Tiny: long 1 cycle (100 knots), short 0.5 cycle (50 knots) from each of 10 knots, on the
# long optimum.
ON_OPTIMUM = dict(knot_stride=1, perturb_pos=0.0, perturb_angle=0.0, perturb_vel=0.0,
                  perturb_omega=0.0)
# Library calls for the solves' algebra: half the compile time of the CPU default
# ("unrolled", tested equal to it in tests/test_ocp.py).
TINY = DataConfig(num_long=3, seed=7, long_cycles=1.0, short_cycles=0.5, sample_cycles=0.1,
                  shard_long=1, tolerance=1e-12, cold_start_probe=8, batch_short=16,
                  linalg="library", **ON_OPTIMUM)
GAIT, OCP = GaitConfig(), OCPConfig()


def _quiet(*_):
    pass


@pytest.fixture(scope="module")
def tiny():
    return generate(TINY, GAIT, OCP, log=_quiet)


def test_counts_and_finiteness(tiny):
    m = tiny.manifest
    knots = OCP.knots(TINY.sample_cycles, GAIT)
    assert m["counts"]["attempted"] == TINY.num_long * knots
    assert len(tiny) == m["counts"]["attempted"] - m["counts"]["failed"]
    assert m["counts"]["failed"] <= 0.1 * m["counts"]["attempted"]
    for name, a in tiny.arrays().items():
        assert a.shape[0] == len(tiny), name
        assert np.all(np.isfinite(a.astype(float))), name
    assert tiny.features.shape == (len(tiny), 32) and tiny.Vvv.shape == (len(tiny), 6, 6)
    np.testing.assert_allclose(tiny.Vvv, np.swapaxes(tiny.Vvv, 1, 2), rtol=0, atol=0)
    assert tiny.g.dtype == np.float64  # float64 by default
    # Every sample's (traj_id, knot) is unique and within the sampled range.
    pairs = set(zip(tiny.traj_id.tolist(), tiny.knot.tolist(), strict=True))
    assert len(pairs) == len(tiny) and tiny.knot.max() < knots


def test_warm_start_reduces_iterations(tiny):
    w = tiny.manifest["warm_start"]
    assert w["n"] >= 4
    assert w["warm_mean_iterations"] < w["cold_mean_iterations"]


def test_targets_match_direct_solve(tiny):
    """Rebuild sampled short problems from the public API, solve cold, recompute targets."""
    _check_against_direct_solves(tiny, TINY, 4)


def _check_against_direct_solves(tiny, cfg, n):
    rng = np.random.default_rng(0)
    Tl, Ts = OCP.knots(cfg.long_cycles, GAIT), OCP.knots(cfg.short_cycles, GAIT)
    from vnqp.data import sample_long

    x0_long, v_long = sample_long(cfg, OCP)
    with jax.enable_x64(True):
        for i in rng.choice(len(tiny), n, replace=False):
            j, t = int(tiny.traj_id[i]), int(tiny.knot[i])
            long = make_problem(trot(), jnp.asarray(x0_long[j]), jnp.asarray(v_long[j]), OCP,
                                horizon=Tl)
            sched = contact_schedule(trot(), 0.0, Tl, OCP.dt)
            np.testing.assert_array_equal(sched.contact, long.contact)
            lb, ub = force_bounds(long.contact[t:t + Ts], OCP.fz_max, OCP.f_xy_max)
            short = long._replace(foot_pos=long.foot_pos[t:t + Ts],
                                  contact=long.contact[t:t + Ts],
                                  x_ref=long.x_ref[t:t + Ts + 1], u_lb=lb, u_ub=ub)
            x0 = jnp.asarray(tiny.x0[i])
            sol = solve(short, x0, tolerance=1e-12, max_iterations=300, hessian="full")
            assert bool(sol.converged)
            Vx1, Vxx1, xs1 = np.asarray(sol.Vx[1]), np.asarray(sol.Vxx[1]), np.asarray(sol.xs[1])
            g_ref = Vx1[6:] - Vxx1[6:, 6:] @ xs1[6:]
            np.testing.assert_allclose(tiny.g[i], g_ref, rtol=1e-5,
                                       atol=1e-6 * np.abs(g_ref).max())
            np.testing.assert_allclose(tiny.Vvv[i], Vxx1[6:, 6:], rtol=1e-5,
                                       atol=1e-6 * np.abs(Vxx1).max())
            phi = features(x0, short.foot_pos[0], short.contact[0], jnp.asarray(v_long[j]),
                           sched.time_to_switch[t])
            np.testing.assert_allclose(tiny.features[i], phi, rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(tiny.cost[i], float(sol.cost), rtol=1e-9)


def test_deterministic_for_fixed_seed(tiny):
    again = generate(TINY, GAIT, OCP, log=_quiet)
    for name, a in tiny.arrays().items():
        np.testing.assert_array_equal(a, getattr(again, name), err_msg=name)
    other = generate(dataclasses.replace(TINY, seed=8), GAIT, OCP, log=_quiet)
    assert not np.allclose(other.x0[:5], tiny.x0[:5])


def test_perturbed_starts(tiny):
    """perturb_*: short problems start at the long state plus a bounded offset (a different
    one per knot); their targets are still those of a direct (cold) solve from that start."""
    lim = np.repeat([0.01, 0.05, 0.1, 0.2], 3)
    cfg = dataclasses.replace(TINY, perturb_pos=0.01, perturb_angle=0.05, perturb_vel=0.1,
                              perturb_omega=0.2)
    pert = generate(cfg, GAIT, OCP, log=_quiet)
    # The warm start tracks the long solution with its gains (it would drift off it open
    # loop): well under a cold start's iterations.
    w = pert.manifest["warm_start"]
    assert w["n"] >= 4 and w["warm_mean_iterations"] < 0.6 * w["cold_mean_iterations"], w
    assert pert.manifest["config_hash"] != tiny.manifest["config_hash"]
    ref = {(int(j), int(t)): x for j, t, x in zip(tiny.traj_id, tiny.knot, tiny.x0, strict=True)}
    d = np.array([x - ref[(int(j), int(t))]
                  for j, t, x in zip(pert.traj_id, pert.knot, pert.x0, strict=True)
                  if (int(j), int(t)) in ref])
    assert len(d) >= 0.9 * len(pert)
    assert np.all(np.abs(d) <= lim + 1e-12)
    assert np.all(np.abs(d).max(axis=0) > 0.5 * lim)  # every component is perturbed
    assert len(np.unique(d[:, 0])) == len(d)  # a different offset per problem
    _check_against_direct_solves(pert, cfg, 2)


def test_knot_stride_keeps_every_kth_sample(tiny):
    """knot_stride=k starts short problems only at knots 0, k, 2k, ...: the same problems,
    so the same samples as those of the stride-1 dataset at these knots."""
    cfg = dataclasses.replace(TINY, knot_stride=3, cold_start_probe=0)
    sub = generate(cfg, GAIT, OCP, log=_quiet)
    assert sub.manifest["config_hash"] != tiny.manifest["config_hash"]
    knots = OCP.knots(TINY.sample_cycles, GAIT)
    assert sub.manifest["counts"]["attempted"] == TINY.num_long * len(range(0, knots, 3))
    assert set(sub.knot.tolist()) <= set(range(0, knots, 3))
    ref = {(int(j), int(t)): i for i, (j, t) in enumerate(zip(tiny.traj_id, tiny.knot,
                                                              strict=True))}
    idx = [ref[(int(j), int(t))] for j, t in zip(sub.traj_id, sub.knot, strict=True)]
    np.testing.assert_allclose(sub.g, tiny.g[idx], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(sub.Vvv, tiny.Vvv[idx], rtol=1e-9, atol=1e-9)


def test_knot_stagger_starts_trajectory_j_at_j_mod_k(tiny):
    """knot_stagger: trajectory j's short problems start at j mod k, j mod k + k, ...
    (floor(knots / k) of them), so the dataset covers every phase that the stride skips;
    each sample is the stride-1 dataset's at the same (trajectory, knot)."""
    cfg = dataclasses.replace(TINY, knot_stride=3, knot_stagger=True, cold_start_probe=0)
    sub = generate(cfg, GAIT, OCP, log=_quiet)
    knots = OCP.knots(TINY.sample_cycles, GAIT)
    assert sub.manifest["counts"]["attempted"] == TINY.num_long * (knots // 3)
    from vnqp.data import config_hash

    assert sub.manifest["config_hash"] != config_hash(
        dataclasses.replace(cfg, knot_stagger=False), GAIT, OCP)
    want = {(j, j % 3 + 3 * i) for j in range(TINY.num_long) for i in range(knots // 3)}
    got = set(zip(sub.traj_id.tolist(), sub.knot.tolist(), strict=True))
    assert got <= want and len(got) >= len(want) - sub.manifest["counts"]["failed"]
    assert {t % 3 for _, t in got} == {0, 1, 2}
    ref = {(int(j), int(t)): i for i, (j, t) in enumerate(zip(tiny.traj_id, tiny.knot,
                                                              strict=True))}
    idx = [ref[(int(j), int(t))] for j, t in zip(sub.traj_id, sub.knot, strict=True)]
    np.testing.assert_allclose(sub.g, tiny.g[idx], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(sub.Vvv, tiny.Vvv[idx], rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("name", ["paper_h200/dataset_manifest_trot.json",
                                  "paper_h200/dataset_manifest_bound.json",
                                  "bound_h200/dataset_manifest_opt.json"])
def test_hash_of_committed_datasets_is_their_configs(name):
    """A committed paper-scale manifest's config hash is its recorded config's (so the
    dataset resumes), and the recorded problem round-trips through (GaitConfig, OCPConfig);
    a record without a field is refused, naming it and the upgrade script."""
    from vnqp.data import config_hash
    from vnqp.ocp import problem_record

    path = os.path.join(os.path.dirname(__file__), "..", "experiments", "results", name)
    with open(path) as f:
        m = json.load(f)
    from vnqp.data import data_from_record

    data = data_from_record(m["config"]["data"], path)
    gait, ocp = configs_from_record(m["config"]["problem"])
    assert problem_record(gait, ocp) == m["config"]["problem"]
    assert config_hash(data, gait, ocp) == m["config_hash"]
    short = {k: v for k, v in m["config"]["data"].items() if k != "knot_stride"}
    with pytest.raises(ValueError, match=r"lacks \['knot_stride'\].*upgrade_datasets\.py"):
        data_from_record(short, path)


class _Kill(Exception):
    pass


def test_kill_resume_and_corrupt_shard(tiny, tmp_path):
    out = str(tmp_path / "ds")

    def kill_after_first_shard(msg):
        if msg.startswith("[datagen] shard 1/"):
            raise _Kill

    with pytest.raises(_Kill):
        generate(TINY, GAIT, OCP, out_dir=out, log=kill_after_first_shard)
    assert os.path.exists(os.path.join(out, "shard_00000.npz"))
    assert not os.path.exists(os.path.join(out, "shard_00001.npz"))
    with pytest.raises(CorruptDatasetError, match="did not finish"):
        load_dataset(out)
    first = os.stat(os.path.join(out, "shard_00000.npz")).st_mtime_ns
    with open(os.path.join(out, store.part_file(0, 1))) as f:
        killed = json.load(f)  # what the killed run had done: the long stage and shard 0
    logs = []
    resumed = generate(TINY, GAIT, OCP, out_dir=out, log=logs.append)
    # The generation cost counts the killed run's work once: its long stage and shard 0
    # as recorded before the kill, plus the shards solved after.
    after = resumed.manifest["shards"]
    assert after[0]["seconds"] == killed["shards"][0]["seconds"] > 0
    assert resumed.manifest["solve_seconds"] == pytest.approx(
        killed["long"]["seconds"] + sum(e["seconds"] for e in after))
    assert any("resuming" in m for m in logs)
    assert not any(m.startswith("[datagen] shard 1/") for m in logs), "shard 0 was redone"
    assert os.stat(os.path.join(out, "shard_00000.npz")).st_mtime_ns == first
    for name, a in tiny.arrays().items():
        np.testing.assert_array_equal(a, getattr(resumed, name), err_msg=name)
    loaded = load_dataset(out)
    for name, a in tiny.arrays().items():
        np.testing.assert_array_equal(a, getattr(loaded, name), err_msg=name)
    assert loaded.manifest_hash == resumed.manifest_hash
    # Readable without vnqp: plain numpy.
    with np.load(os.path.join(out, "shard_00001.npz")) as z:
        assert z["g"].shape[1] == 6
    # Truncate a shard: detected on load, regenerated on resume.
    path = os.path.join(out, "shard_00001.npz")
    with open(path, "r+b") as f:
        f.truncate(os.path.getsize(path) // 2)
    with pytest.raises(CorruptDatasetError, match="shard_00001.npz"):
        load_dataset(out)
    logs = []
    fixed = generate(TINY, GAIT, OCP, out_dir=out, log=logs.append)
    assert any("shard_00001.npz" in m and "regenerating" in m for m in logs)
    np.testing.assert_array_equal(fixed.g, tiny.g)
    # Another config into the same directory is refused.
    with pytest.raises(ValueError, match="another config"):
        generate(dataclasses.replace(TINY, seed=1), GAIT, OCP, out_dir=out, log=_quiet)
    # save_dataset / load_dataset round trip of an in-memory dataset.
    save_dataset(tiny, str(tmp_path / "saved"), shard_size=7)
    back = load_dataset(str(tmp_path / "saved"))
    np.testing.assert_array_equal(back.Vvv, tiny.Vvv)
    with open(tmp_path / "saved" / "manifest.json") as f:
        assert json.load(f)["num_shards"] == -(-len(tiny) // 7)


def test_a_version_1_directory_is_refused_then_upgraded_and_resumed(tiny, tmp_path):
    """A half-written single-process directory of format version 1 (config.data without the
    fields added later, config.problem without Solo12's robot, the long solutions in long.npz
    listed in manifest.json, no manifest part) is refused, naming the file and the upgrade
    script; after experiments/upgrade_datasets.py it resumes: its shards and long solutions
    are reused after their checksums verify, the rest is generated, and the result is the
    dataset of one uninterrupted run."""
    sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "experiments"))
    import upgrade_datasets

    out = str(tmp_path / "old")
    generate(TINY, GAIT, OCP, out_dir=out, log=_quiet)
    mpath = os.path.join(out, "manifest.json")
    with open(mpath) as f:
        m = json.load(f)
    (lg,) = m["long"]["parts"]
    os.rename(os.path.join(out, lg["file"]), os.path.join(out, "long.npz"))
    m["long"] = {k: lg[k] for k in ("failed", "mean_iterations", "seconds", "sha256")}
    m.pop("processes")
    m["shards"], m["complete"] = m["shards"][:1], False
    data = m["config"]["data"]
    for k, v in upgrade_datasets.V1_VALUES.items():
        if data[k] == v:
            data.pop(k)
    m["config"]["problem"].pop("robot")
    m["format_version"] = 1
    m["config_hash"] = upgrade_datasets.v1_hash(m["config"])
    store.write_json(mpath, m)
    os.remove(os.path.join(out, store.part_file(0, 1)))
    for i in (1, 2):
        os.remove(os.path.join(out, store.shard_file(i)))
    with pytest.raises(ValueError, match=r"manifest\.json: format_version 1.*upgrade_datasets"):
        generate(TINY, GAIT, OCP, out_dir=out, log=_quiet)
    with pytest.raises(ValueError, match=r"manifest\.json: format_version 1.*upgrade_datasets"):
        load_dataset(out)
    upgrade_datasets.upgrade_dir(out)
    logs = []
    again = generate(TINY, GAIT, OCP, out_dir=out, log=logs.append)
    assert any("1/3 shards verified" in m for m in logs), logs
    assert any("long solutions verified" in m for m in logs), logs
    assert not any(m.startswith("[datagen] shard 1/") for m in logs)
    assert sum(m.startswith("[datagen] shard") for m in logs) == 2
    for name, a in tiny.arrays().items():
        np.testing.assert_array_equal(a, getattr(again, name), err_msg=name)
    assert load_dataset(out).manifest["counts"] == tiny.manifest["counts"]
    assert load_dataset(out).manifest["solve_seconds"] > 0


def test_local_worker_processes_give_the_same_dataset(tiny, tmp_path):
    """data.workers=2: a second process generates part 1 of 2 beside this one; the merged
    dataset is the one-process dataset, sample for sample, and the cold-start probe (solved
    in shard 0's batches) is there."""
    out = str(tmp_path / "two")
    logs = []
    two = generate(dataclasses.replace(TINY, workers=2), GAIT, OCP, out_dir=out,
                   log=logs.append)
    assert any("2 processes" in m for m in logs), logs
    assert sorted(store.part_files(out)) == [store.part_file(i, 2) for i in range(2)]
    assert two.manifest["counts"] == tiny.manifest["counts"]
    assert two.manifest["warm_start"] == tiny.manifest["warm_start"]
    for name, a in tiny.arrays().items():
        np.testing.assert_array_equal(getattr(two, name), a, err_msg=name)


@pytest.mark.slow  # ~21 s (a subprocess with 2 host devices)
def test_two_devices_give_the_same_dataset(tiny, tmp_path):
    script = textwrap.dedent(f"""
        import dataclasses, jax, numpy as np
        assert jax.local_device_count() == 2, jax.devices()
        from vnqp.data import DataConfig, generate
        from vnqp.gait import GaitConfig
        from vnqp.ocp import OCPConfig
        cfg = DataConfig(**{dataclasses.asdict(TINY)!r})
        ds = generate(cfg, GaitConfig(), OCPConfig(), log=lambda *a: None)
        np.savez({str(tmp_path / 'two.npz')!r}, **ds.arrays())
    """)
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2",
               JAX_PLATFORMS="cpu")
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         env=env, timeout=900)
    assert out.returncode == 0, out.stderr[-3000:]
    with np.load(tmp_path / "two.npz") as z:
        for name, a in tiny.arrays().items():
            np.testing.assert_allclose(z[name], a, rtol=1e-9, atol=1e-9, err_msg=name)


@pytest.mark.parametrize("change,field", [
    ({"num_long": -1}, "data.num_long"), ({"shard_long": 0}, "data.shard_long"),
    ({"sample_cycles": 2.0}, "data.sample_cycles"), ({"hessian": "exact"}, "data.hessian"),
    ({"v_max": 0.9}, "data.v_max"), ({"knot_stride": 0}, "data.knot_stride"),
    ({"linalg": "lapack"}, "data.linalg"),
])
def test_bad_config_fails_at_start(change, field):
    with pytest.raises(ValueError, match=field):
        generate(dataclasses.replace(TINY, **change), GAIT, OCP, log=_quiet)


def test_unknown_gait_fails_at_start():
    with pytest.raises(ValueError, match="gallop"):
        generate(TINY, GaitConfig(name="gallop"), OCP, log=_quiet)


def test_straggler_compaction_gives_the_same_targets(tiny):
    """Two-pass solves (2 iterations, or the default 4, then the rest) reach the one-pass
    optimum."""
    one = generate(dataclasses.replace(TINY, compaction_iterations=0, cold_start_probe=0),
                   GAIT, OCP, log=_quiet)
    two = generate(dataclasses.replace(TINY, compaction_iterations=2, cold_start_probe=0),
                   GAIT, OCP, log=_quiet)
    assert np.all(two.iterations >= 2) and np.any(one.iterations > 2)
    for ds in (two, tiny):
        assert len(ds) == len(one)
        np.testing.assert_allclose(ds.cost, one.cost, rtol=1e-9)
        np.testing.assert_allclose(ds.g, one.g, rtol=1e-5, atol=1e-6 * np.abs(one.g).max())
        np.testing.assert_allclose(ds.Vvv, one.Vvv, rtol=1e-5,
                                   atol=1e-6 * np.abs(one.Vvv).max())


@pytest.mark.slow  # the full-expansion targets are an ablation's; ~18 s
def test_full_expansion_targets_reduce_to_g_and_vvv(tmp_path):
    """data.store_expansion keeps (V^x₁, V^xx₁, x̂₁); the "full" targets built from them
    reduce, at the sample's own state (s₁ = s₀ + dt v₀), to the stored (g, V^vv) — the
    paper's reduction — and survive a save/load; training on them round-trips through a
    checkpoint; a dataset without them is refused by name."""
    from vnqp.valuenet import TrainConfig, ValueNetConfig, load_checkpoint, predict, train
    from vnqp.valuenet.model import full_targets, reduce_full

    cfg = dataclasses.replace(TINY, store_expansion=True, cold_start_probe=0)
    ds = generate(cfg, GAIT, OCP, out_dir=str(tmp_path / "ds"), log=_quiet)
    assert ds.extra["Vx1"].shape == (len(ds), 12) and ds.extra["Vxx1"].shape == (len(ds), 12, 12)
    again = load_dataset(str(tmp_path / "ds"))
    np.testing.assert_array_equal(again.extra["Vxx1"], ds.extra["Vxx1"])
    y = full_targets(ds.extra["Vx1"], ds.extra["Vxx1"], ds.extra["x1"], ds.x0)
    with jax.enable_x64(True):
        g, vvv = reduce_full(jnp.asarray(ds.features), jnp.asarray(y))
    np.testing.assert_allclose(g, ds.g, rtol=1e-8, atol=1e-8 * np.abs(ds.g).max())
    np.testing.assert_allclose(vvv, ds.Vvv, rtol=1e-12, atol=1e-12 * np.abs(ds.Vvv).max())
    model = ValueNetConfig(targets="full", width=16, depth=1)
    tc = TrainConfig(model=model, epochs=2, batch_size=8, log_every=0,
                     ckpt_dir=str(tmp_path / "ck"))
    res = train(tc, ds)
    ck = load_checkpoint(tc.ckpt_dir, model=model)
    assert ck.problem == ds.manifest["config"]["problem"]  # the record travels with the net
    for a, b in zip(predict(ck.params, ds.features[:4]), predict(res.params, ds.features[:4]),
                    strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert np.asarray(predict(ck.params, ds.features[0])[1]).shape == (6, 6)
    plain = generate(dataclasses.replace(TINY, cold_start_probe=0), GAIT, OCP, log=_quiet)
    with pytest.raises(ValueError, match="store_expansion"):
        train(dataclasses.replace(tc, ckpt_dir=None), plain)


# --- every setting reaches the problems generation solves ---------------------------------

# An OCPConfig whose every field differs from the default.
OCP_CHANGED = {"dt": 0.005, "horizon_cycles": 0.25,
               "q": [0.5, 0.5, 2e4, 50.0, 60.0, 70.0, 20.0, 25.0, 30.0, 2.0, 3.0, 4.0],
               "q_final_factor": 20.0, "r": 2e-3, "fz_max": 25.0, "f_xy_max": 12.0,
               "com_height": 0.25, "max_iterations": 7, "tolerance": 1e-7, "hessian": "full",
               "robot": "go2"}
GAIT_CHANGED = {"name": "pace", "cycle": 0.3, "stance_fraction": 0.6}


def problem_carries(problem, ocp) -> dict:
    """{field: whether ``problem`` (a CentroidalOCP) holds that setting of ``ocp``}, one
    entry per vnqp.ocp.PROBLEM_FIELDS, then ``robot`` (its mass and inertia)."""
    from vnqp.ocp import PROBLEM_FIELDS
    from vnqp.robot import robot_constants

    q = np.asarray(ocp.q)
    contact = np.asarray(problem.contact)
    ub = np.asarray(problem.u_ub).reshape(*contact.shape, 3)[contact]
    lb = np.asarray(problem.u_lb).reshape(*contact.shape, 3)[contact]
    checks = {
        "dt": np.allclose(problem.dt, ocp.dt, rtol=1e-7, atol=0),
        "q": np.allclose(problem.q, q, rtol=1e-7, atol=0),
        "q_final_factor": np.allclose(problem.q_final, ocp.q_final_factor * q, rtol=1e-7),
        "r": np.allclose(problem.r, ocp.r, rtol=1e-7, atol=0),
        "fz_max": contact.any() and np.allclose(ub[:, 2], ocp.fz_max) and np.all(lb[:, 2] == 0),
        "f_xy_max": np.allclose(ub[:, :2], ocp.f_xy_max) and np.allclose(lb[:, :2],
                                                                         -ocp.f_xy_max),
        "com_height": np.allclose(problem.x_ref[:, 2], ocp.com_height, rtol=1e-7, atol=0),
        "robot": np.allclose(problem.mass, robot_constants(ocp.robot).mass, rtol=1e-7)
        and np.allclose(problem.inertia, robot_constants(ocp.robot).inertia, rtol=1e-6),
    }
    assert tuple(checks) == (*PROBLEM_FIELDS, "robot")  # a new field needs its check here
    return checks


def _differ(a, b) -> bool:
    """Whether two pytrees of arrays differ in structure, shape or any value."""
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    return len(la) != len(lb) or any(
        np.shape(x) != np.shape(y) or not np.array_equal(x, y) for x, y in zip(la, lb,
                                                                                strict=True))


def test_the_changed_configs_change_every_field():
    from vnqp.ocp import PROBLEM_FIELDS, SOLVE_FIELDS

    names = [f.name for f in dataclasses.fields(OCPConfig)]
    assert set(OCP_CHANGED) == set(names) == set(PROBLEM_FIELDS) | set(SOLVE_FIELDS) | {"robot"}
    assert not set(PROBLEM_FIELDS) & set(SOLVE_FIELDS)
    assert all(v != getattr(OCP, k) for k, v in OCP_CHANGED.items())
    assert set(GAIT_CHANGED) == {f.name for f in dataclasses.fields(GaitConfig)}
    assert all(v != getattr(GAIT, k) for k, v in GAIT_CHANGED.items())


@pytest.mark.parametrize("field", ["dt", "q", "q_final_factor", "r", "fz_max", "f_xy_max",
                                   "com_height", "robot"])
def test_every_problem_field_reaches_the_generated_problems(field):
    """Change one field of the OCP config: the long and short problems generation solves
    (built by the functions of its batched solves) change with it and hold the new value;
    the dataset's hash changes too."""
    from vnqp.data import config_hash
    from vnqp.data.solves import generation_problems

    changed = dataclasses.replace(OCP, **{field: OCP_CHANGED[field]})
    with jax.enable_x64(TINY.x64):
        base = generation_problems(TINY, GAIT, OCP, j=1, t=3)
        new = generation_problems(TINY, GAIT, changed, j=1, t=3)
    for b, n in zip(base, new, strict=True):
        assert all(problem_carries(b, OCP).values())
        assert all(problem_carries(n, changed).values()), problem_carries(n, changed)
        assert _differ(b, n), f"ocp.{field} did not change the problem"
    assert config_hash(TINY, GAIT, changed) != config_hash(TINY, GAIT, OCP)


@pytest.mark.parametrize("field", ["name", "cycle", "stance_fraction"])
def test_every_gait_field_reaches_the_generated_problems(field):
    from vnqp.data import config_hash
    from vnqp.data.solves import generation_problems

    changed = dataclasses.replace(GAIT, **{field: GAIT_CHANGED[field]})
    with jax.enable_x64(TINY.x64):
        base = generation_problems(TINY, GAIT, OCP)
        new = generation_problems(TINY, changed, OCP)
    for b, n in zip(base, new, strict=True):
        assert _differ(b.contact, n.contact), f"gait.{field} did not change the schedule"
    assert config_hash(TINY, changed, OCP) != config_hash(TINY, GAIT, OCP)


@pytest.mark.parametrize("field", ["horizon_cycles", "max_iterations", "tolerance", "hessian"])
def test_solve_fields_do_not_enter_the_dataset(field):
    """The OCP's receding-horizon solve settings (vnqp.ocp.SOLVE_FIELDS) are not the
    dataset's: its horizons, iteration caps, tolerance and Hessian are DataConfig's
    (long/short_cycles, max_iterations_long/short, tolerance, hessian). So they leave the
    problems, the record and the hash alone (and a sweep over them regenerates nothing)."""
    from vnqp.data import config_hash
    from vnqp.data.solves import generation_problems
    from vnqp.ocp import problem_record

    changed = dataclasses.replace(OCP, **{field: OCP_CHANGED[field]})
    assert problem_record(GAIT, changed) == problem_record(GAIT, OCP)
    assert config_hash(TINY, GAIT, changed) == config_hash(TINY, GAIT, OCP)
    with jax.enable_x64(TINY.x64):
        assert not _differ(generation_problems(TINY, GAIT, OCP),
                           generation_problems(TINY, GAIT, changed))


def test_problem_record_round_trip():
    """A checkpoint's / manifest's problem dict <-> (GaitConfig, OCPConfig): the record
    holds the gait and every problem field; the solve fields come from the base config."""
    from vnqp.ocp import problem_record
    from vnqp.ocp.config import RECORD_KEYS

    gait = GaitConfig(**GAIT_CHANGED)
    ocp = OCPConfig(**OCP_CHANGED)
    rec = problem_record(gait, ocp)
    assert tuple(rec) == RECORD_KEYS
    assert json.loads(json.dumps(rec)) == rec
    g, o = configs_from_record(rec)
    assert g == gait and problem_record(g, o) == rec
    assert all(getattr(o, k) == getattr(OCP, k) for k in ("horizon_cycles", "max_iterations",
                                                         "tolerance", "hessian"))
    g, o = configs_from_record(rec, ocp=ocp)
    assert o == ocp and o.q is not ocp.q
    # Keys a record lacks come from the base configs; unknown keys are refused.
    g, o = configs_from_record({"gait_name": "bound", "cycle": 0.2})
    assert g == GaitConfig("bound", 0.2) and o == OCP
    with pytest.raises(ValueError, match="unknown keys"):
        configs_from_record({**rec, "mu": 0.6})



@pytest.mark.parametrize("gait", ["trot", "bound"])
def test_committed_checkpoints_problem_round_trips(gait):
    """The committed ValueNets' recorded problem reads back into configs and out unchanged
    (read from the checkpoint's JSON item directly)."""
    from vnqp.ocp import problem_record
    from vnqp.valuenet.committed import COMMITTED_VALUENETS

    (meta,) = [os.path.join(r, "metadata") for r, _, files in
               os.walk(os.path.join(COMMITTED_VALUENETS, gait)) if r.endswith("meta")
               and "metadata" in files]
    with open(meta) as f:
        rec = json.load(f)["problem"]
    g, o = configs_from_record(rec)
    assert g.name == gait and problem_record(g, o) == rec


def test_feature_layout_names_every_block_of_phi():
    """PHI's named slices tile φ in order, and features() puts each block where PHI says."""
    from vnqp.data import FEATURE_NAMES, NUM_FEATURES, PHI

    blocks = [getattr(PHI, f) for f in PHI._fields]
    assert blocks[0].start == 0 and blocks[-1].stop == NUM_FEATURES == len(FEATURE_NAMES) == 32
    assert all(a.stop == b.start for a, b in zip(blocks, blocks[1:], strict=False))
    assert PHI.state == slice(0, 10)
    names = np.array(FEATURE_NAMES)
    assert list(names[PHI.pose]) == ["z", "roll", "pitch", "yaw"]
    assert list(names[PHI.velocity]) == ["vx", "vy", "vz", "wx", "wy", "wz"]
    assert list(names[PHI.feet][:3]) == ["FL_x", "FL_y", "FL_z"]
    assert all(n.endswith("_contact") for n in names[PHI.contact])
    assert list(names[PHI.command]) == ["cmd_vx", "cmd_vy"]
    assert all(n.endswith("_time_to_switch") for n in names[PHI.time_to_switch])
    rng = np.random.default_rng(0)
    x, feet = rng.normal(size=12), rng.normal(size=(4, 3))
    contact, v, tts = np.array([1, 0, 0, 1], bool), rng.normal(size=2), rng.uniform(size=4)
    with jax.enable_x64(True):
        phi = np.asarray(features(jnp.asarray(x), jnp.asarray(feet), jnp.asarray(contact),
                                  jnp.asarray(v), jnp.asarray(tts)))
    np.testing.assert_array_equal(phi[PHI.pose], x[2:6])
    np.testing.assert_array_equal(phi[PHI.velocity], x[6:12])
    np.testing.assert_array_equal(phi[PHI.state], x[2:12])
    np.testing.assert_array_equal(phi[PHI.feet], (feet - x[:3]).ravel())
    np.testing.assert_array_equal(phi[PHI.contact], contact.astype(float))
    np.testing.assert_array_equal(phi[PHI.command], v)
    np.testing.assert_array_equal(phi[PHI.time_to_switch], tts)


def test_disc_command_sampling_keeps_the_range_and_moves_mass_to_full_speed():
    """command_sampling=disc: |v_cmd| ≤ v_max with P(|v| ≤ r) = (r / v_max)² (uniform over
    the disc), against r / v_max for "speed"; "speed" is the stream the datasets were made
    with (same commands as before the option)."""
    from vnqp.data import sample_long

    n, vmax = 20000, 0.6
    speed = np.linalg.norm(sample_long(DataConfig(num_long=n), OCP)[1], axis=1)
    disc = np.linalg.norm(sample_long(DataConfig(num_long=n, command_sampling="disc"),
                                      OCP)[1], axis=1)
    assert disc.max() <= vmax and speed.max() <= vmax
    for r in (0.2, 0.4, 0.5):  # binomial std of the fraction < 0.004 at n = 20000
        assert abs(np.mean(disc <= r) - (r / vmax) ** 2) < 0.015
        assert abs(np.mean(speed <= r) - r / vmax) < 0.015
    rng = np.random.default_rng(DataConfig().seed)  # the original draw order
    rng.uniform(-1.0, 1.0, (n, 12))
    ang = rng.uniform(0.0, 2 * np.pi, n)
    sp = rng.uniform(0.0, vmax, n)
    np.testing.assert_array_equal(sample_long(DataConfig(num_long=n), OCP)[1],
                                  np.stack([sp * np.cos(ang), sp * np.sin(ang)], axis=-1))
    with pytest.raises(ValueError, match="data.command_sampling"):
        generate(dataclasses.replace(TINY, command_sampling="ring"), GAIT, OCP, log=_quiet)


def test_short_stage_progress_lines():
    """A shard of several batches logs a line per batch (done/n, rate, ETA); a shard of one
    batch logs none (its shard line says it); no log, no callback."""
    from vnqp.data.solves import _progress_line

    logs = []
    p = _progress_line(logs.append, "short problems")
    for done in (4, 8, 10):
        p(done, 10)
    assert [m.split(" (")[0] for m in logs] == [f"[datagen] short problems {d}/10"
                                                for d in (4, 8, 10)]
    assert all("/s, ETA" in m for m in logs) and logs[-1].endswith("ETA 0 s)")
    one = []
    q = _progress_line(one.append, "short problems")
    q(10, 10)
    assert one == [] and _progress_line(None, "x") is None
