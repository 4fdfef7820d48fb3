"""The ValueNet training loop: L1 on normalised targets, Adam, one jitted call per epoch.

``train(cfg, dataset)`` prepares the data (:mod:`vnqp.valuenet.data`: split by trajectory,
symmetric copies, targets, normalisers), resumes from or starts a checkpoint directory
(:mod:`vnqp.valuenet.checkpoint`), runs the epochs and logs them
(:mod:`vnqp.valuenet.metrics`).

The training split lives on the device for the whole run. One epoch is one jitted call: a
permutation from ``fold_in(shuffle_key, epoch)`` (so a resumed run draws the same batches),
the last partial batch dropped, and a ``lax.scan`` of Adam steps over the ``N // B``
minibatches gathered on device; the host sees one scalar (mean train loss) per epoch.
Validation is one more jitted call per epoch.

Data parallel (``TrainConfig.devices``; default all devices, across processes after
``jax.distributed.initialize``): a 1-D mesh ``("batch",)``; the data, parameters and
optimiser state are replicated on every device, and inside the scan each minibatch's
indices and rows are sharded over the mesh, so every device gathers and differentiates
``B / n`` rows and XLA all-reduces the gradient. The result equals one device's up to the
order of the sums (``tests/test_scaling.py``); choose ``batch_size`` divisible by the
device count.
"""

import dataclasses
import functools
import os
import time
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from vnqp.valuenet import checkpoint
from vnqp.valuenet.config import TrainConfig, ValueNetConfig
from vnqp.valuenet.data import prepare
from vnqp.valuenet.metrics import epoch_metrics, log_epoch, plot_learning_curves, write_metrics
from vnqp.valuenet.model import ValueNetModel, ValueNetParams, init_net
from vnqp.valuenet.normalizer import Normalizer


@dataclasses.dataclass(frozen=True)
class TrainResult:
    """Outcome of :func:`train`.

    ``params``: trained :class:`ValueNetParams` (use with :func:`predict`); ``metrics``: one
    dict per epoch (all epochs, including those before a resume); ``train_index``,
    ``val_index``: sample indices [N_train], [N_val] into the dataset (the symmetric copies
    trained on as well are not in it; ``symmetries_used`` names them); ``resumed_from``:
    epoch of the checkpoint training resumed from (0: fresh start).
    """

    params: ValueNetParams
    opt_state: Any
    metrics: list[dict]
    epoch: int
    steps_per_epoch: int
    resumed_from: int
    train_index: np.ndarray
    val_index: np.ndarray
    dataset_hash: str
    wall_time_s: float
    symmetries_used: tuple = ()  # names, vnqp.data.symmetry

    @property
    def normalizer(self) -> Normalizer:
        """The target normaliser (also in ``params.targets``)."""
        return self.params.targets


# ----------------------------------------------------------------------------- jitted steps


def _l1(model, net, x, y):
    return jnp.mean(jnp.abs(model.apply(net, x) - y))


def _shard_rows(a, mesh: Mesh | None):
    """``a`` [B, ...] split over the mesh's batch axis (inside jit); unchanged without one."""
    if mesh is None:
        return a
    return jax.lax.with_sharding_constraint(a, NamedSharding(mesh, P("batch")))


@functools.partial(jax.jit, static_argnames=("config", "batch_size", "unroll", "mesh"))
def _train_epoch(net, opt_state, x, y, key, learning_rate, *, config: ValueNetConfig,
                 batch_size: int, unroll: int, mesh: Mesh | None = None):
    """One epoch of Adam steps. x [N, F], y [N, 42] normalised, on device (replicated
    over ``mesh``, whose batch axis then splits every minibatch).

    Returns (net, opt_state, mean minibatch loss over the epoch).
    """
    dtype = x.dtype
    model = ValueNetModel(config, param_dtype=dtype)
    tx = optax.adam(learning_rate)
    n_batches = x.shape[0] // batch_size
    perm = jax.random.permutation(key, x.shape[0])[: n_batches * batch_size]
    batches = perm.reshape(n_batches, batch_size)

    def step(carry, idx):
        net, opt_state = carry
        idx = _shard_rows(idx, mesh)
        xb, yb = _shard_rows(x[idx], mesh), _shard_rows(y[idx], mesh)
        loss, grads = jax.value_and_grad(functools.partial(_l1, model))(net, xb, yb)
        updates, opt_state = tx.update(grads, opt_state, net)
        return (optax.apply_updates(net, updates), opt_state), loss

    (net, opt_state), losses = jax.lax.scan(step, (net, opt_state), batches, unroll=unroll)
    return net, opt_state, jnp.mean(losses)


@functools.partial(jax.jit, static_argnames=("config", "mesh"))
def _evaluate(net, x, y, *, config: ValueNetConfig, mesh: Mesh | None = None):
    """Per-component mean |error| and mean squared error [42] in normalised units."""
    x, y = _shard_rows(x, mesh), _shard_rows(y, mesh)
    err = ValueNetModel(config, param_dtype=x.dtype).apply(net, x) - y
    return jnp.mean(jnp.abs(err), axis=0), jnp.mean(err**2, axis=0)


def _init_opt_state(net, learning_rate):
    return optax.adam(learning_rate).init(net)


def train_mesh(devices: int = 0) -> Mesh | None:
    """The 1-D ``("batch",)`` mesh of data-parallel training over the first ``devices`` of
    ``jax.devices()`` (0: all of them, every process's after ``jax.distributed.initialize``);
    None for one device."""
    devs = jax.devices()
    n = len(devs) if devices == 0 else devices
    if n > len(devs):
        raise ValueError(f"devices={devices}, but JAX sees {len(devs)}: {devs}")
    if jax.process_count() > 1 and n != len(devs):
        raise ValueError(f"with {jax.process_count()} processes training uses every device: "
                         f"devices must be 0 or {len(devs)}, got {devices}")
    return None if n == 1 else Mesh(np.array(devs[:n]), ("batch",))


def _replicated(tree, mesh: Mesh | None):
    """Every leaf as a global array replicated over ``mesh`` (works across processes)."""
    if mesh is None:
        return tree
    sharding = NamedSharding(mesh, P())

    def put(a):
        a = np.asarray(a)
        return jax.make_array_from_callback(a.shape, sharding, lambda idx: a[idx])

    return jax.tree.map(put, tree)


def _unreplicated(tree, mesh: Mesh | None):
    """Replicated global arrays back to ordinary (uncommitted) single-device ones."""
    if mesh is None:
        return tree
    return jax.tree.map(lambda a: jnp.asarray(np.asarray(a)), tree)


# ----------------------------------------------------------------------------- the loop


def train(cfg: TrainConfig, dataset, *,
          callback: Callable[[dict], None] | None = None) -> TrainResult:
    """Train a ValueNet on ``dataset`` (in memory; :mod:`vnqp.valuenet.data` names its fields).

    Trains ``cfg.epochs`` epochs, resuming from ``cfg.ckpt_dir`` when it holds a matching
    checkpoint, saves one every ``cfg.checkpoint_every`` epochs and after the last, and
    writes ``metrics.csv``/``metrics.json``/``learning_curves.png`` to ``cfg.log_dir``.
    ``callback(metrics)`` runs after each epoch (and its checkpoint); an exception there
    stops training like a kill would. Compute dtype: float32, or float64 under x64.
    """
    cfg.validate()
    t_start = time.perf_counter()
    is_main = jax.process_index() == 0  # writes logs and metrics files
    d = prepare(cfg, dataset, log=bool(cfg.log_every) and is_main)
    dtype = jnp.asarray(0.0).dtype
    steps_per_epoch = len(d.x_train) // cfg.batch_size
    lr = jnp.asarray(cfg.learning_rate, dtype)
    mesh = train_mesh(cfg.devices)
    x_tr, y_tr = _replicated((jnp.asarray(d.x_train, dtype), jnp.asarray(d.y_train, dtype)),
                             mesh)
    val = None if d.x_val is None else _replicated(
        (jnp.asarray(d.x_val, dtype), jnp.asarray(d.y_val, dtype)), mesh)
    init_key, shuffle_key = jax.random.split(jax.random.PRNGKey(cfg.seed))
    net = init_net(cfg.model, d.feature_dim, init_key, dtype)
    if d.base_net is not None:
        net = jax.tree.map(lambda a, b: jnp.asarray(b, a.dtype), net, d.base_net)
    header = checkpoint.run_header(
        cfg, dataset_hash=d.dataset_hash, feature_dim=d.feature_dim, dtype=dtype,
        steps_per_epoch=steps_per_epoch, targets=d.targets, features=d.features,
        n_train=len(d.x_train), n_val=len(d.val_index), symmetries_used=d.symmetries_used,
        val_traj=d.val_traj, problem=d.problem)
    ckpt_dir = os.path.abspath(cfg.ckpt_dir) if cfg.ckpt_dir else None
    with checkpoint.opened(ckpt_dir, cfg.max_to_keep) as mngr:
        net, opt_state, history, start = checkpoint.resume_or_init(
            mngr, cfg, header, net, _init_opt_state(net, lr),
            log=bool(cfg.log_every) and is_main)
        net, opt_state = _replicated((net, opt_state), mesh)
        for epoch in range(start + 1, cfg.epochs + 1):
            t0 = time.perf_counter()
            net, opt_state, loss = _train_epoch(
                net, opt_state, x_tr, y_tr, jax.random.fold_in(shuffle_key, epoch), lr,
                config=cfg.model, batch_size=cfg.batch_size, unroll=cfg.scan_unroll, mesh=mesh)
            errors = None if val is None else _evaluate(net, *val, config=cfg.model, mesh=mesh)
            m = epoch_metrics(epoch, epoch * steps_per_epoch, loss, errors, d, cfg.model)
            m["epoch_time_s"] = time.perf_counter() - t0
            history.append(m)
            due = epoch % cfg.checkpoint_every == 0 or epoch == cfg.epochs
            if mngr is not None and due:
                checkpoint.save(mngr, epoch, net, opt_state, header, history)
            if is_main:
                log_epoch(cfg, history, steps_per_epoch, due)
            if callback is not None:
                callback(m)
    net, opt_state = _unreplicated((net, opt_state), mesh)
    if cfg.log_dir and is_main:
        write_metrics(cfg.log_dir, history)
        if history:
            plot_learning_curves(history, os.path.join(cfg.log_dir, "learning_curves.png"))
    params = ValueNetParams(net=net, features=d.features, targets=d.targets, config=cfg.model)
    return TrainResult(params=params, opt_state=opt_state, metrics=history,
                       epoch=max(start, cfg.epochs), steps_per_epoch=steps_per_epoch,
                       resumed_from=start, train_index=d.train_index, val_index=d.val_index,
                       dataset_hash=d.dataset_hash, wall_time_s=time.perf_counter() - t_start,
                       symmetries_used=d.symmetries_used)
