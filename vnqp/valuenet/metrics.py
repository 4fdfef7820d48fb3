"""Per-epoch training metrics, the progress line and the run's log files.

One dict per epoch: ``epoch``, ``step``, ``train_l1`` (mean minibatch L1, normalised),
``val_l1`` (normalised), ``val_rel_l1_g`` / ``val_rel_l1_vvv`` (physical |error| summed over
the first block's / the Hessian block's components over their summed mean |target|),
``val_r2_g`` / ``val_r2_vvv`` (mean R² of each block; constant components left out),
``r2_<name>`` per output and ``epoch_time_s``. ``write_metrics`` writes them as
``metrics.csv`` and ``metrics.json``; ``plot_learning_curves`` as ``learning_curves.png``.
"""

import csv
import json
import os

import numpy as np

from vnqp.valuenet.config import ValueNetConfig
from vnqp.valuenet.model import N_G, N_X

TARGET_NAMES = ([f"g{i}" for i in range(N_G)]
                + [f"V{i}{j}" for i in range(N_G) for j in range(N_G)])
FULL_NAMES = ([f"a{i}" for i in range(N_X)]
              + [f"X{i}_{j}" for i in range(N_X) for j in range(N_X)])


def epoch_metrics(epoch: int, step: int, train_l1, val, data, config: ValueNetConfig) -> dict:
    """The metrics of one epoch. ``val``: (per-component mean |error|, mean squared error)
    in normalised units, or None without a validation split; ``data``: the
    :class:`vnqp.valuenet.data.TrainingData` (its ``val_var``, ``val_abs_mean`` and target
    normaliser)."""
    k = N_X if config.targets == "full" else N_G  # outputs before the Hessian block
    names = FULL_NAMES if k == N_X else TARGET_NAMES
    m = {"epoch": epoch, "step": step, "train_l1": float(train_l1)}
    if val is None:
        m.update(val_l1=float("nan"), val_rel_l1_g=float("nan"), val_rel_l1_vvv=float("nan"),
                 val_r2_g=float("nan"), val_r2_vvv=float("nan"))
        return m
    mae, mse = (np.asarray(a, np.float64) for a in val)
    val_var, val_abs_mean = data.val_var, data.val_abs_mean
    with np.errstate(divide="ignore", invalid="ignore"):
        r2 = np.where(val_var > 0, 1.0 - mse / val_var, np.nan)
        phys = mae * data.targets.std  # mean |error| per component, physical units
        rel_g = phys[:k].sum() / val_abs_mean[:k].sum()
        rel_v = phys[k:].sum() / val_abs_mean[k:].sum()
    m.update(val_l1=float(mae.mean()), val_rel_l1_g=float(rel_g), val_rel_l1_vvv=float(rel_v),
             val_r2_g=float(np.nanmean(r2[:k])) if np.isfinite(r2[:k]).any() else np.nan,
             val_r2_vvv=(float(np.nanmean(r2[k:])) if np.isfinite(r2[k:]).any()
                         else float("nan")))
    m.update({f"r2_{n}": float(v) for n, v in zip(names, r2, strict=True)})
    return m


def _fmt_time(s: float) -> str:
    s = int(round(s))
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"


def progress_line(m: dict, epochs: int, steps_per_epoch: int, batch_size: int,
                  typical_epoch_s: float) -> str:
    """``[valuenet] epoch e/E`` with the losses, R², throughput and the time left."""
    rate = steps_per_epoch / m["epoch_time_s"]
    return (f"[valuenet] epoch {m['epoch']}/{epochs} train_l1 {m['train_l1']:.4f} "
            f"val_l1 {m['val_l1']:.4f} R²(g) {m['val_r2_g']:.3f} "
            f"R²(Vvv) {m['val_r2_vvv']:.3f} | {rate:,.0f} steps/s "
            f"{rate * batch_size:,.0f} samples/s | "
            f"ETA {_fmt_time(typical_epoch_s * (epochs - m['epoch']))}")


def log_epoch(cfg, metrics: list[dict], steps_per_epoch: int, checkpointed: bool) -> None:
    """After an epoch (``metrics[-1]``) of a run with ``cfg`` (a TrainConfig): the log files
    at the checkpoint or progress cadence (each write rewrites the whole history, so a long
    run is not O(epochs²)) and the progress line every ``cfg.log_every`` epochs and at the
    last. Call it on the main process only."""
    epoch = metrics[-1]["epoch"]
    progress = cfg.log_every and epoch % cfg.log_every == 0
    if cfg.log_dir and (checkpointed or progress):
        write_metrics(cfg.log_dir, metrics)
    if cfg.log_every and (progress or epoch == cfg.epochs):
        times = [m["epoch_time_s"] for m in metrics]
        typical = float(np.median(times[1:] if len(times) > 1 else times))
        print(progress_line(metrics[-1], cfg.epochs, steps_per_epoch, cfg.batch_size,
                            typical), flush=True)


def write_metrics(log_dir: str, metrics: list[dict]) -> None:
    """``metrics.csv`` and ``metrics.json`` (one row / entry per epoch) in ``log_dir``."""
    os.makedirs(log_dir, exist_ok=True)
    with open(os.path.join(log_dir, "metrics.json"), "w") as f:
        json.dump(metrics, f, indent=1)
    if metrics:
        keys = list(dict.fromkeys(k for m in metrics for k in m))
        with open(os.path.join(log_dir, "metrics.csv"), "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=keys)
            w.writeheader()
            w.writerows(metrics)


def plot_learning_curves(metrics: list[dict], path: str) -> None:
    """Train/val L1 (normalised) and validation R² of g and V^vv against epoch, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ep = [m["epoch"] for m in metrics]
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.8))
    a.semilogy(ep, [m["train_l1"] for m in metrics], label="train")
    a.semilogy(ep, [m["val_l1"] for m in metrics], label="validation")
    a.set(xlabel="epoch", ylabel="L1 (normalised targets)", title="loss")
    a.legend()
    b.plot(ep, [m["val_r2_g"] for m in metrics], label="g (mean over 6)")
    b.plot(ep, [m["val_r2_vvv"] for m in metrics], label="V^vv (mean over 36)")
    b.set(xlabel="epoch", ylabel="R²", title="validation R²")
    b.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
