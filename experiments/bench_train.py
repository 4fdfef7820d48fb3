"""Benchmark: ValueNet training throughput and the paper's full schedule.

On synthetic data of the paper's shape (``--samples`` ≈ 313000, F = 32 features, 42
targets, 2048 trajectories), measures

* ``scan``: the library's epoch (one jitted ``lax.scan`` over the minibatches, data on
  device) — steps/s and samples/s, per ``--unroll`` value;
* ``naive``: the baseline in the same run — a Python loop calling one jitted Adam step per
  minibatch, each batch sliced on the host and copied to the device;
* ``train``: ``vnqp.valuenet.train`` end to end for ``--epochs`` epochs (validation, metrics,
  checkpoint at the end), and the projected wall time of 256 epochs from its median epoch;
  with ``--full`` it runs the whole 256-epoch schedule and reports the actual wall time;
* ``devices`` (``--devices 1 2 ...``): the scanned epoch data parallel over that many
  devices (``TrainConfig.devices``: batch axis sharded, data and parameters replicated),
  each against the same data; on a CPU force host devices with
  ``XLA_FLAGS=--xla_force_host_platform_device_count=N`` (they share the same cores, so
  this measures the overhead of the split, not a speed-up).

    python experiments/bench_train.py --samples 313000 --epochs 3 --out results/x.json
    python experiments/bench_train.py --full --out experiments/results/bench_train_gpu.json
    XLA_FLAGS=--xla_force_host_platform_device_count=2 python experiments/bench_train.py \
        --samples 40000 --epochs 3 --unroll 1 --naive-steps 0 --train-epochs 0 --devices 1 2
"""

import argparse
import functools
import os
import tempfile
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

from vnqp.benchmarking import environment, write_json
from vnqp.valuenet import (
    TrainConfig,
    ValueNetConfig,
    as_arrays,
    fit_normalizer,
    split_by_trajectory,
    train,
)
from vnqp.valuenet import training as T
from vnqp.valuenet.testing import synthetic_dataset

PAPER_SAMPLES = 313_000
PAPER_EPOCHS = 256
PAPER_TRAJ = 2048


def paper_shaped_data(samples: int, features: int, seed: int = 0):
    knots = -(-samples // PAPER_TRAJ)
    ds = synthetic_dataset(PAPER_TRAJ, knots, feature_dim=features, seed=seed,
                           dtype=np.float32)
    return ds._replace(**{k: getattr(ds, k)[:samples]
                          for k in ("features", "g", "Vvv", "traj_id", "knot")})


def bench_scan(cfg: TrainConfig, x, y, epochs: int, unroll: int, devices: int = 1) -> dict:
    """Time the library's scanned epoch (``_train_epoch``) on device-resident data,
    data parallel over ``devices`` devices."""
    mesh = T.train_mesh(devices)
    net = T.init_net(cfg.model, x.shape[1], jax.random.PRNGKey(0), x.dtype)
    lr = jnp.asarray(cfg.learning_rate, x.dtype)
    opt = T._init_opt_state(net, lr)
    x, y, net, opt = T._replicated((x, y, net, opt), mesh)
    run = functools.partial(T._train_epoch, config=cfg.model, batch_size=cfg.batch_size,
                            unroll=unroll, mesh=mesh)
    key = jax.random.PRNGKey(1)
    t0 = time.perf_counter()
    net, opt, loss = jax.block_until_ready(run(net, opt, x, y, key, lr))
    first = time.perf_counter() - t0
    times = []
    for e in range(epochs):
        t0 = time.perf_counter()
        net, opt, loss = jax.block_until_ready(run(net, opt, x, y, jax.random.fold_in(key, e),
                                                   lr))
        times.append(time.perf_counter() - t0)
    steps = x.shape[0] // cfg.batch_size
    t = float(np.median(times))
    return {"unroll": unroll, "devices": devices, "steps_per_epoch": steps, "epoch_s": t,
            "first_epoch_s_with_compile": first, "steps_per_s": steps / t,
            "samples_per_s": steps * cfg.batch_size / t, "epochs_timed": epochs,
            "final_loss": float(loss)}


def bench_naive(cfg: TrainConfig, x_host, y_host, n_steps: int) -> dict:
    """Baseline: one jitted step per Python iteration, host batches copied to the device."""
    model = T.ValueNetModel(cfg.model, param_dtype=jnp.float32)
    tx = optax.adam(cfg.learning_rate)

    @jax.jit
    def step(net, opt, xb, yb):
        loss, grads = jax.value_and_grad(functools.partial(T._l1, model))(net, xb, yb)
        updates, opt = tx.update(grads, opt, net)
        return optax.apply_updates(net, updates), opt, loss

    net = T.init_net(cfg.model, x_host.shape[1], jax.random.PRNGKey(0))
    opt = tx.init(net)
    rng = np.random.default_rng(0)
    B = cfg.batch_size

    def loop(net, opt, n):
        perm = rng.permutation(x_host.shape[0])
        loss = None
        for i in range(n):
            idx = perm[(i * B) % (len(perm) - B):][:B]
            net, opt, loss = step(net, opt, jnp.asarray(x_host[idx]), jnp.asarray(y_host[idx]))
        return jax.block_until_ready((net, opt, loss))

    net, opt, _ = loop(net, opt, 3)  # compile
    t0 = time.perf_counter()
    loop(net, opt, n_steps)
    t = time.perf_counter() - t0
    return {"steps": n_steps, "wall_s": t, "steps_per_s": n_steps / t,
            "samples_per_s": n_steps * B / t}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=PAPER_SAMPLES)
    ap.add_argument("--features", type=int, default=32)
    ap.add_argument("--width", type=int, default=256)
    ap.add_argument("--depth", type=int, default=3)
    ap.add_argument("--batch", type=int, default=128)
    ap.add_argument("--epochs", type=int, default=3,
                    help="epochs timed (scan and train); the schedule is projected")
    ap.add_argument("--unroll", type=int, nargs="+", default=[1, 4])
    ap.add_argument("--naive-steps", type=int, default=2000)
    ap.add_argument("--full", action="store_true", help="also run all 256 epochs via train()")
    ap.add_argument("--devices", type=int, nargs="*", default=[],
                    help="also time the scanned epoch data parallel over these device counts")
    ap.add_argument("--train-epochs", type=int, default=None,
                    help="epochs of the end-to-end train() run (default --epochs; 0: skip)")
    ap.add_argument("--out", default="experiments/results/bench_train_cpu.json")
    args = ap.parse_args()

    t0 = time.perf_counter()
    ds = paper_shaped_data(args.samples, args.features)
    data_s = time.perf_counter() - t0
    cfg = TrainConfig(model=ValueNetConfig(width=args.width, depth=args.depth),
                      batch_size=args.batch, log_every=1)
    data = as_arrays(ds)
    tr, _ = split_by_trajectory(data.traj_id, cfg.val_fraction, cfg.seed)
    tn, fn = fit_normalizer(data.targets[tr]), fit_normalizer(data.features[tr])
    x_host = fn.normalize(data.features[tr].astype(np.float64)).astype(np.float32)
    y_host = tn.normalize(data.targets[tr].astype(np.float64)).astype(np.float32)
    x, y = jax.device_put(x_host), jax.device_put(y_host)

    record = {"benchmark": "bench_train", **environment(),
              "args": vars(args), "dtype": "float32", "n_train": int(len(tr)),
              "synthetic_data_s": data_s}
    print(f"device {record['device']}; {args.samples} samples, {len(tr)} train")

    record["scan"] = []
    for u in args.unroll:
        r = bench_scan(cfg, x, y, args.epochs, u)
        print(f"scan unroll={u}: {r['steps_per_s']:,.0f} steps/s, "
              f"{r['samples_per_s']:,.0f} samples/s, epoch {r['epoch_s']:.2f} s")
        record["scan"].append(r)
    best = max(record["scan"], key=lambda r: r["steps_per_s"])
    if args.devices:
        record["scan_devices"] = []
        for d in args.devices:
            r = bench_scan(cfg, x, y, args.epochs, best["unroll"], devices=d)
            print(f"scan on {d} device(s): {r['steps_per_s']:,.0f} steps/s, "
                  f"epoch {r['epoch_s']:.2f} s, final loss {r['final_loss']:.6f}")
            record["scan_devices"].append(r)
    if args.naive_steps:
        naive = bench_naive(cfg, x_host, y_host, args.naive_steps)
        print(f"naive per-step loop: {naive['steps_per_s']:,.0f} steps/s")
        record["naive"] = naive
        record["speedup_scan_over_naive"] = best["steps_per_s"] / naive["steps_per_s"]

    # End to end through the library (validation, metrics, checkpoint), then the schedule.
    epochs = PAPER_EPOCHS if args.full else (args.epochs if args.train_epochs is None
                                             else args.train_epochs)
    if epochs == 0:
        write_json(args.out, record)
        return
    with tempfile.TemporaryDirectory() as tmp:
        run_cfg = TrainConfig(model=cfg.model, batch_size=args.batch, epochs=epochs,
                              scan_unroll=best["unroll"], ckpt_dir=os.path.join(tmp, "ckpt"),
                              checkpoint_every=16, log_every=1 if epochs <= 16 else 16)
        t0 = time.perf_counter()
        res = train(run_cfg, ds)
        wall = time.perf_counter() - t0
    ep_times = [m["epoch_time_s"] for m in res.metrics]
    per_epoch = float(np.median(ep_times[1:] if len(ep_times) > 1 else ep_times))
    overhead = wall - sum(ep_times[1:]) if len(ep_times) > 1 else wall - per_epoch
    projected = overhead + per_epoch * (PAPER_EPOCHS - 1)
    scale = PAPER_SAMPLES / args.samples
    record["train"] = {
        "epochs": epochs, "scan_unroll": best["unroll"], "wall_s": wall,
        "median_epoch_s": per_epoch, "first_epoch_s": ep_times[0],
        "steps_per_s": res.steps_per_epoch / per_epoch,
        "samples_per_s": res.steps_per_epoch * args.batch / per_epoch,
        "final_val_l1": res.metrics[-1]["val_l1"],
        "projected_full_schedule_s": projected,
        "projected_full_schedule_paper_samples_s": overhead + per_epoch * scale
        * (PAPER_EPOCHS - 1),
        "actual_full_schedule_s": wall if args.full else None,
        "note": "wall_s includes normalising, hashing, validation, metrics and checkpoints, "
                "not compilation (the scan benchmark compiled the same epoch function)",
    }
    print(f"train(): {record['train']['steps_per_s']:,.0f} steps/s, epoch {per_epoch:.2f} s; "
          f"256 epochs: projected {projected:.0f} s"
          + (f", actual {wall:.0f} s" if args.full else ""))
    write_json(args.out, record)


if __name__ == "__main__":
    main()
