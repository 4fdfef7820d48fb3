"""ValueNet (vnqp.valuenet): normaliser round trip, split by trajectory, predict against a
numpy forward pass, learning a known function, bit-exact resume after a kill, checkpoint
mismatch errors, float64 mode and no retracing across epochs."""

import dataclasses
import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vnqp.valuenet import (
    CheckpointMismatchError,
    Normalizer,
    TrainConfig,
    ValueNetConfig,
    ValueNetParams,
    fit_normalizer,
    init_net,
    load_checkpoint,
    make_predict,
    predict,
    split_by_trajectory,
    train,
)
from vnqp.valuenet import training as train_mod
from vnqp.valuenet.testing import synthetic_dataset, target_function

SMALL = ValueNetConfig(targets="g", width=16, depth=2)


def _tiny_cfg(tmp, **kw):
    base = dict(model=SMALL, epochs=6, batch_size=32, learning_rate=1e-3, checkpoint_every=2,
                log_every=0, ckpt_dir=str(tmp / "ckpt"))
    base.update(kw)
    return TrainConfig(**base)


@pytest.fixture(scope="module")
def tiny_data():
    return synthetic_dataset(40, 20, feature_dim=6, seed=3)


def _tree_equal(a, b):
    la, lb = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
    return len(la) == len(lb) and all(np.array_equal(np.asarray(x), np.asarray(y))
                                      for x, y in zip(la, lb, strict=True))


def _strip_times(metrics):
    return [{k: v for k, v in m.items() if k != "epoch_time_s"} for m in metrics]


# ----------------------------------------------------------------------------- normaliser


def test_normalizer_round_trip_and_statistics():
    rng = np.random.default_rng(0)
    scales = 10.0 ** np.linspace(-3, 6, 9)
    y = rng.normal(size=(5000, 9)) * scales + 3.0 * scales
    y = np.concatenate([y, np.full((5000, 1), 7.5e4)], axis=1)  # constant component
    n = fit_normalizer(y)
    np.testing.assert_array_equal(n.std[-1], 1.0)  # guarded, not 0
    z = n.normalize(y)
    np.testing.assert_allclose(z[:, :-1].mean(0), 0.0, atol=1e-12)
    np.testing.assert_allclose(z[:, :-1].std(0), 1.0, rtol=1e-12)
    np.testing.assert_array_equal(z[:, -1], 0.0)
    # "exact": within float64 rounding, |Δ| ≤ 4 ulp of (|y| + |mean|)
    eps = np.finfo(np.float64).eps
    back = n.denormalize(z)
    assert (np.abs(back - y) <= 4 * eps * (np.abs(y) + np.abs(n.mean))).all()
    with jax.enable_x64(True):  # the same in jax on device
        nj = Normalizer(jnp.asarray(n.mean), jnp.asarray(n.std))
        back_j = np.asarray(jax.jit(lambda v: nj.denormalize(nj.normalize(v)))(jnp.asarray(y)))
    assert (np.abs(back_j - y) <= 4 * eps * (np.abs(y) + np.abs(n.mean))).all()
    # the JSON form stored in checkpoints is exact
    n2 = Normalizer.from_json(json.loads(json.dumps(n.to_json())))
    np.testing.assert_array_equal(n2.mean, n.mean)
    np.testing.assert_array_equal(n2.std, n.std)


def test_split_by_trajectory():
    tid = np.repeat(np.arange(50), 7)[np.random.default_rng(1).permutation(350)]
    tr, va = split_by_trajectory(tid, 0.2, seed=5)
    assert set(tid[tr]).isdisjoint(set(tid[va]))
    np.testing.assert_array_equal(np.sort(np.concatenate([tr, va])), np.arange(350))
    assert len(np.unique(tid[va])) == 10
    tr2, va2 = split_by_trajectory(tid, 0.2, seed=5)
    np.testing.assert_array_equal(va, va2)
    assert not np.array_equal(va, split_by_trajectory(tid, 0.2, seed=6)[1])
    assert len(split_by_trajectory(tid, 0.0, seed=5)[1]) == 0


# ----------------------------------------------------------------------------- predict


def _numpy_forward(params: ValueNetParams, phi):
    """Independent float64 reference of predict (numpy, tanh MLP)."""
    p = jax.tree_util.tree_map(lambda a: np.asarray(a, np.float64), params.net["params"])
    x = (phi - params.features.mean) / params.features.std
    for i in range(params.config.depth):
        x = np.tanh(x @ p[f"hidden_{i}"]["kernel"] + p[f"hidden_{i}"]["bias"])
    y = (x @ p["head"]["kernel"] + p["head"]["bias"]) * params.targets.std + params.targets.mean
    a = y[..., 6:].reshape(*y.shape[:-1], 6, 6)
    return y[..., :6], 0.5 * (a + np.swapaxes(a, -1, -2))


def test_predict_symmetric_matches_numpy_and_vmaps():
    F = 7
    rng = np.random.default_rng(2)
    cfg = ValueNetConfig(targets="g", width=32, depth=3)
    params = ValueNetParams(
        net=init_net(cfg, F, jax.random.PRNGKey(1)),
        features=Normalizer(rng.normal(size=F), rng.uniform(0.5, 2, F)),
        targets=Normalizer(rng.normal(size=42) * 1e4, 10.0 ** rng.uniform(1, 5, 42)),
        config=cfg)
    phi = rng.normal(size=(64, F))
    g, v = jax.jit(predict)(params, phi)
    assert g.shape == (64, 6) and v.shape == (64, 6, 6) and g.dtype == jnp.float32
    np.testing.assert_array_equal(np.asarray(v), np.swapaxes(np.asarray(v), 1, 2))
    g_ref, v_ref = _numpy_forward(params, phi)
    scale_g = np.abs(params.targets.std[:6]) + np.abs(params.targets.mean[:6])
    scale_v = (np.abs(params.targets.std[6:]) + np.abs(params.targets.mean[6:])).reshape(6, 6)
    assert (np.abs(np.asarray(g) - g_ref) <= 1e-5 * scale_g).all()
    assert (np.abs(np.asarray(v) - v_ref) <= 1e-5 * np.maximum(scale_v, scale_v.T)).all()
    gb, vb = make_predict(params)(phi)  # weights bound as constants: the same numbers
    assert (np.abs(np.asarray(gb) - g_ref) <= 1e-5 * scale_g).all()
    assert (np.abs(np.asarray(vb) - v_ref) <= 1e-5 * np.maximum(scale_v, scale_v.T)).all()
    g1, v1 = jax.vmap(predict, in_axes=(None, 0))(params, phi)
    g0, v0 = predict(params, phi[0])
    assert g0.shape == (6,) and v0.shape == (6, 6)
    assert (np.abs(np.asarray(g1) - g_ref) <= 1e-5 * scale_g).all()  # vmapped: same bound
    assert (np.abs(np.asarray(v1) - v_ref) <= 1e-5 * np.maximum(scale_v, scale_v.T)).all()
    assert (np.abs(np.asarray(g0) - g_ref[0]) <= 1e-5 * scale_g).all()


def test_velocity_targets_round_trip_and_reject_indefinite_vvv():
    """targets='velocity': decode(encode(g, V)) = (g, V) to 1e-9 relative (float64 host
    encode, float32 decode is checked by the learning tests); Δv is the minimiser of
    gᵀv' + ½ v'ᵀ V v' minus v = φ[4:10]."""
    from vnqp.valuenet.model import decode_targets, encode_targets

    rng = np.random.default_rng(5)
    n = 50
    phi = rng.normal(size=(n, 32))
    m = rng.normal(size=(n, 6, 6))
    vvv = m @ np.swapaxes(m, 1, 2) * 1e3 + 10 * np.eye(6)
    g = rng.normal(size=(n, 6)) * 300
    cfg = ValueNetConfig(targets="velocity")
    y = encode_targets(cfg, phi, g, vvv)
    v_star = np.linalg.solve(vvv, -g[..., None])[..., 0]
    np.testing.assert_allclose(y[:, :6], v_star - phi[:, 4:10], rtol=1e-10, atol=1e-12)
    with jax.enable_x64(True):
        g2, v2 = decode_targets(cfg, jnp.asarray(phi), jnp.asarray(y))
    np.testing.assert_allclose(np.asarray(g2), g, rtol=1e-9, atol=1e-9 * np.abs(g).max())
    np.testing.assert_allclose(np.asarray(v2), vvv, rtol=1e-12)
    vvv[7, 2, 2] = -1e5
    with pytest.raises(ValueError, match="positive definite V\\^vv; 1 samples.*index 7"):
        encode_targets(cfg, phi, g, vvv)
    with pytest.raises(ValueError, match="model.targets='x'"):
        ValueNetConfig(targets="x").validate()


# ----------------------------------------------------------------------------- learning


@pytest.fixture(scope="module")
def learned(tmp_path_factory):
    ds = synthetic_dataset(200, 50, feature_dim=8, seed=0)
    log = tmp_path_factory.mktemp("learned") / "log"
    cfg = TrainConfig(model=ValueNetConfig(targets="g", width=64, depth=2), epochs=40,
                      learning_rate=1e-3,
                      val_fraction=0.2, log_every=0, log_dir=str(log))
    return ds, cfg, train(cfg, ds)


def test_learns_known_function(learned):
    ds, cfg, res = learned
    # fresh trajectories (another seed), compared with the known function itself
    fresh = synthetic_dataset(100, 50, feature_dim=8, seed=11)
    g_true, v_true = target_function(8)(fresh.features)
    g, v = (np.asarray(a, np.float64) for a in predict(res.params, fresh.features))
    rel_g = np.abs(g - g_true).sum() / np.abs(g_true).sum()
    rel_v = np.abs(v - v_true).sum() / np.abs(v_true).sum()
    assert rel_g < 0.10 and rel_v < 0.06, (rel_g, rel_v)
    # the training mean would score ~1 (g) and ~0.4 (V^vv): the net is far below both
    mean_g = np.abs(g_true - res.params.targets.mean[:6]).sum() / np.abs(g_true).sum()
    assert rel_g < 0.15 * mean_g
    # the logged validation metrics agree with an independent recomputation on val_index
    vi = res.val_index
    gv, vv = (np.asarray(a, np.float64) for a in predict(res.params, ds.features[vi]))
    rel_gv = np.abs(gv - ds.g[vi]).sum() / np.abs(ds.g[vi]).sum()
    last = res.metrics[-1]
    np.testing.assert_allclose(last["val_rel_l1_g"], rel_gv, rtol=1e-3)
    assert last["val_r2_g"] > 0.95 and last["val_r2_vvv"] > 0.85
    assert np.isnan(last["r2_V55"]) and np.isfinite(last["r2_V44"])  # constant entry
    assert res.metrics[-1]["val_l1"] < 0.5 * res.metrics[0]["val_l1"]
    # logs: one CSV row and JSON entry per epoch, and the plot
    log = cfg.log_dir
    with open(os.path.join(log, "metrics.json")) as f:
        assert [m["epoch"] for m in json.load(f)] == list(range(1, cfg.epochs + 1))
    with open(os.path.join(log, "metrics.csv")) as f:
        assert len(f.read().strip().splitlines()) == cfg.epochs + 1
    assert os.path.getsize(os.path.join(log, "learning_curves.png")) > 10_000


# ----------------------------------------------------------------------------- checkpoints


class _Kill(Exception):
    pass


def test_resume_after_kill_equals_uninterrupted(tiny_data, tmp_path):
    ref = train(_tiny_cfg(tmp_path, ckpt_dir=None), tiny_data)

    def kill_at_5(m):
        if m["epoch"] == 5:
            raise _Kill

    cfg = _tiny_cfg(tmp_path)
    with pytest.raises(_Kill):  # killed after epoch 5; last checkpoint is epoch 4
        train(cfg, tiny_data, callback=kill_at_5)
    res = train(cfg, tiny_data)
    assert res.resumed_from == 4 and res.epoch == 6
    assert _tree_equal(res.params.net, ref.params.net)
    assert _tree_equal(res.opt_state, ref.opt_state)
    np.testing.assert_equal(_strip_times(res.metrics), _strip_times(ref.metrics))  # NaN==NaN
    # "epochs=k, then epochs=K on the same dir" extends the run to the same result
    short = _tiny_cfg(tmp_path, ckpt_dir=str(tmp_path / "ext"), epochs=3)
    assert train(short, tiny_data).resumed_from == 0
    ext = train(dataclasses.replace(short, epochs=6), tiny_data)
    assert ext.resumed_from == 3 and _tree_equal(ext.params.net, ref.params.net)
    # the saved network predicts like the trained one
    ck = load_checkpoint(cfg.ckpt_dir, model=SMALL, feature_dim=6, targets=ref.normalizer)
    assert ck.epoch == 6 and ck.step == 6 * ref.steps_per_epoch
    assert ck.dataset_hash == ref.dataset_hash
    phi = tiny_data.features[:16]
    for a, b in zip(predict(ck.params, phi), predict(ref.params, phi), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_fine_tune_from_checkpoint(tiny_data, tmp_path):
    """init_from: the base net's weights and normalisers are the start (0 epochs: the same
    predictions); training on other data starts from a lower loss than a fresh net."""
    base = train(_tiny_cfg(tmp_path, ckpt_dir=str(tmp_path / "base")), tiny_data)
    other = synthetic_dataset(40, 20, feature_dim=6, seed=4)
    zero = train(_tiny_cfg(tmp_path, ckpt_dir=None, epochs=0, init_from=str(tmp_path / "base")),
                 other)
    phi = other.features[:16]
    for a, b in zip(predict(zero.params, phi), predict(base.params, phi), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    tuned = train(_tiny_cfg(tmp_path, ckpt_dir=None, epochs=1, init_from=str(tmp_path / "base")),
                  other)
    fresh = train(_tiny_cfg(tmp_path, ckpt_dir=None, epochs=1), other)
    np.testing.assert_array_equal(tuned.params.targets.mean, base.params.targets.mean)
    assert not np.array_equal(fresh.params.targets.mean, base.params.targets.mean)
    assert tuned.metrics[0]["val_l1"] < fresh.metrics[0]["val_l1"]
    with pytest.raises(CheckpointMismatchError, match="width"):
        train(_tiny_cfg(tmp_path, ckpt_dir=None, init_from=str(tmp_path / "base"),
                        model=dataclasses.replace(SMALL, width=8)), other)


def test_checkpoint_mismatch_errors(tiny_data, tmp_path):
    cfg = _tiny_cfg(tmp_path, epochs=2)
    train(cfg, tiny_data)
    wider = dataclasses.replace(cfg, model=ValueNetConfig(targets="g", width=32, depth=2))
    with pytest.raises(CheckpointMismatchError, match=r"model\.width: checkpoint 16, expected 32"):
        train(wider, tiny_data)
    with pytest.raises(CheckpointMismatchError, match=r"learning_rate"):
        train(dataclasses.replace(cfg, learning_rate=1e-4), tiny_data)
    other = synthetic_dataset(40, 20, feature_dim=6, seed=4)
    with pytest.raises(CheckpointMismatchError, match="dataset_hash"):
        train(cfg, other)
    with pytest.raises(CheckpointMismatchError, match=r"model\.depth: checkpoint 2, expected 3"):
        load_checkpoint(cfg.ckpt_dir, model=ValueNetConfig(targets="g", width=16, depth=3))
    with pytest.raises(CheckpointMismatchError, match="feature_dim: checkpoint 6, expected 32"):
        load_checkpoint(cfg.ckpt_dir, feature_dim=32)
    ck = load_checkpoint(cfg.ckpt_dir)
    shifted = Normalizer(ck.params.targets.mean + 1.0, ck.params.targets.std)
    with pytest.raises(CheckpointMismatchError, match="target normaliser differs"):
        load_checkpoint(cfg.ckpt_dir, targets=shifted)
    with pytest.raises(CheckpointMismatchError, match="dimension 42, expected 27"):
        load_checkpoint(cfg.ckpt_dir, targets=Normalizer(np.zeros(27), np.ones(27)))
    # a checkpoint whose arrays disagree with its metadata (tampered): clear error too
    ckpt = os.path.join(cfg.ckpt_dir, "2", "meta", "metadata")
    meta = json.load(open(ckpt))
    meta["config"]["model"]["width"] = 8
    json.dump(meta, open(ckpt, "w"))
    with pytest.raises(CheckpointMismatchError, match="shapes"):
        load_checkpoint(cfg.ckpt_dir)
    # explicit restart discards the foreign checkpoints
    res = train(dataclasses.replace(wider, restart=True), tiny_data)
    assert res.resumed_from == 0
    assert load_checkpoint(cfg.ckpt_dir).config.model.width == 32


def test_float64_mode(tiny_data, tmp_path):
    with jax.enable_x64(True):
        res = train(_tiny_cfg(tmp_path, epochs=2), tiny_data)
        g, v = predict(res.params, tiny_data.features[:4])
        assert all(a.dtype == jnp.float64 for a in jax.tree_util.tree_leaves(res.params.net))
        assert g.dtype == jnp.float64 and v.dtype == jnp.float64
        ck = load_checkpoint(res_dir := str(tmp_path / "ckpt"))
        assert _tree_equal(ck.params.net, res.params.net), res_dir


def test_epochs_do_not_retrace(tiny_data):
    before = train_mod._train_epoch._cache_size()
    train(TrainConfig(model=ValueNetConfig(targets="g", width=12, depth=1), epochs=4, batch_size=32,
                      log_every=0), tiny_data)
    assert train_mod._train_epoch._cache_size() == before + 1


def test_a_format_2_checkpoint_is_refused_and_upgraded_bit_for_bit(tiny_data, tmp_path):
    """A checkpoint in format 2 (its config without ``symmetries``/``init_from``,
    ``normalize_features`` recorded) is refused with the upgrade command; the upgrade
    rewrites its metadata, the arrays untouched, and the config reads as it was written."""
    import sys

    sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "experiments"))
    from upgrade_checkpoints import upgrade

    cfg = _tiny_cfg(tmp_path, epochs=2, symmetries=[])
    ref = train(cfg, tiny_data)
    meta_path = os.path.join(cfg.ckpt_dir, "2", "meta", "metadata")
    meta = json.load(open(meta_path))
    for k in ("symmetries", "init_from"):
        meta["config"].pop(k)
        meta["fingerprint"].pop(k)
    meta["config"]["model"]["normalize_features"] = True
    json.dump({**meta, "format": "vnqp.valuenet/2"}, open(meta_path, "w"))
    with pytest.raises(CheckpointMismatchError, match="upgrade_checkpoints.py"):
        load_checkpoint(cfg.ckpt_dir)
    upgrade(cfg.ckpt_dir)
    ck = load_checkpoint(cfg.ckpt_dir)
    assert _tree_equal(ck.params.net, ref.params.net)
    assert ck.config == cfg and ck.epoch == 2
    again = train(dataclasses.replace(cfg, epochs=3), tiny_data)  # resumes the upgraded one
    assert again.resumed_from == 2


def test_a_format_3_checkpoint_is_refused_naming_the_robot_and_upgraded():
    """Format 3 left Solo12's robot out of ``problem``: the reader refuses such metadata,
    naming the field and the upgrade script, and the upgrade gives the committed trot net's
    format-4 metadata back."""
    import sys

    from vnqp.valuenet.checkpoint import _check_meta

    sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "experiments"))
    from upgrade_checkpoints import upgraded_meta

    path = os.path.join(os.path.dirname(__file__), "..", "vnqp", "assets", "valuenet", "trot")
    (meta_path,) = [os.path.join(r, "metadata") for r, _, files in os.walk(path)
                    if r.endswith("meta") and "metadata" in files]
    meta = json.load(open(meta_path))
    assert meta["problem"]["robot"] == "solo12"
    old = {**meta, "format": "vnqp.valuenet/3",
           "problem": {k: v for k, v in meta["problem"].items() if k != "robot"}}
    with pytest.raises(CheckpointMismatchError,
                       match=r"lacks problem\.robot; upgrade it: python .*upgrade_checkpoints"):
        _check_meta(old, path)
    assert upgraded_meta(old) == meta


@pytest.mark.slow
def test_paper_architecture_learns_paper_shaped_data():
    """3 × 256 tanh, Adam 3e-4, batch 128 on 61k samples with F = 32, 16 epochs (~20 s).

    Measured (CPU, seed 0): relative L1 0.099 (g), 0.012 (V^vv) on fresh trajectories.
    """
    ds = synthetic_dataset(2048, 30, feature_dim=32, seed=0)
    res = train(TrainConfig(model=ValueNetConfig(targets="g"), epochs=16, log_every=0), ds)
    fresh = synthetic_dataset(200, 30, feature_dim=32, seed=9)
    g_true, v_true = target_function(32)(fresh.features)
    g, v = (np.asarray(a, np.float64) for a in predict(res.params, fresh.features))
    assert np.abs(g - g_true).sum() / np.abs(g_true).sum() < 0.13
    assert np.abs(v - v_true).sum() / np.abs(v_true).sum() < 0.02
    assert res.metrics[-1]["val_r2_g"] > 0.97 and res.metrics[-1]["val_r2_vvv"] > 0.9


def test_committed_checkpoint_records_the_ablation_switches():
    """The committed trot net (the whole config recorded) matches a config at the
    switches' defaults and is refused, naming the field, for another value."""
    path = os.path.join(os.path.dirname(__file__), "..", "vnqp", "assets", "valuenet", "trot")
    ck = load_checkpoint(path, model=ValueNetConfig())
    assert ck.params.config.drop_foot_positions is False
    with pytest.raises(CheckpointMismatchError, match="drop_foot_positions"):
        load_checkpoint(path, model=ValueNetConfig(drop_foot_positions=True))
