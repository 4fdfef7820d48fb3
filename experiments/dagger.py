"""DAgger for the ValueNet on Solo12 in MJX: run the learned controller, label the states it
visits with BoxDDP, fine-tune on them, repeat (``experiments/dagger_labels.py``).

    python experiments/dagger.py --gait bound --checkpoint vnqp/assets/valuenet/bound \\
        --data runs/bound_perturbed/dataset --rounds 2 --out runs/dagger_bound

Round k: (1) MJX rollouts of ``--robots`` robots with the current net, commands drawn
uniformly in direction and in speed up to the gait's limit (the first robots take the
evaluation commands), every ``--label-every`` control steps logged; (2) the visited states
up to a robot's fall labelled by BoxDDP; (3) fine-tuning (``init_from`` the current net,
its normalisers kept) on the ``--data`` datasets plus every round's labels so far; (4) the
new net evaluated by ``vnqp-eval``'s code on MJX (``--eval-seconds`` per evaluation
command). Each round's labels, checkpoints and evaluation land in ``<out>/round_<k>/``; a
rerun reuses finished pieces. ``<out>/dagger.json`` holds the per-round record (falls,
RMSE, samples, times) with the environment.
"""

import argparse
import dataclasses
import json
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from vnqp.apps.cli import compose_config
from vnqp.benchmarking import environment
from vnqp.data import load_dataset, save_dataset
from vnqp.gait.gaits import MAX_SPEED

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from dagger_labels import label_states, merge_datasets, visited_states  # noqa: E402

EVAL_COMMANDS = [[0.3, 0.0], [0.6, 0.0], [-0.3, 0.0], [-0.6, 0.0], [0.0, 0.3], [0.0, -0.3],
                 [0.0, 0.6]]


def _commands(n: int, vmax: float, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    ang, speed = rng.uniform(0, 2 * np.pi, n), rng.uniform(0, vmax, n)
    cmd = np.stack([speed * np.cos(ang), speed * np.sin(ang)], -1)
    k = min(n, len(EVAL_COMMANDS))
    cmd[:k] = np.asarray(EVAL_COMMANDS[:k])
    return cmd


def collect(cfg, params, n: int, seconds: float, every: int, seed: int, offset: int) -> dict:
    """Visited states of n robots driven by the ValueNet ``params`` on MJX."""
    from vnqp.apps import evaluate as ev
    from vnqp.robot import solo12_constants
    from vnqp.sim import RolloutConfig, finalize, make_rollout, make_scenario, valuenet_source
    from vnqp.sim.controller import controller_params
    from vnqp.sim.mjx_plant import load_mjx_model

    plant = load_mjx_model()
    ctrl = controller_params(ev.controller_config(cfg), cfg.gait_model(), cfg.ocp,
                             solo12_constants())
    rc = RolloutConfig(steps=int(round(seconds * cfg.eval.controller.control_hz)) // every * every,
                       log_every=every, settle=0.5, log=("source_inputs",))
    fn = make_rollout(plant, ctrl, valuenet_source(params), rc)
    cmd = _commands(n, MAX_SPEED[cfg.gait.name], seed)
    res = jax.block_until_ready(fn(make_scenario(plant, n, v_cmd=jnp.asarray(cmd), seed=seed)))
    fell = np.asarray(finalize(res.acc)["fell"])
    states = visited_states(jax.tree.map(np.asarray, res.log), traj_offset=offset)
    return states, {"robots": n, "fell": int(fell.sum()), "states": int(len(states["x"]))}


def evaluate_mjx(cfg, ckpt: str, seconds: float, out_dir: str) -> dict:
    from vnqp.apps import evaluate as ev

    c = dataclasses.replace(cfg, out_dir=out_dir, eval=dataclasses.replace(
        cfg.eval, checkpoint=ckpt, sim="mjx", seconds=seconds, commands=EVAL_COMMANDS,
        settle=1.0, log_every=10))
    m = ev.run(c)
    print(ev.summary(m), flush=True)
    return {"aggregate": m["aggregate"],
            "per_command": [{"v_cmd": r["v_cmd"], "fell": r["fell"],
                             "velocity_rmse": r["velocity_rmse"],
                             "velocity_rmse_cycle": r.get("velocity_rmse_cycle")}
                            for r in m["robots"]]}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gait", default="bound")
    ap.add_argument("--checkpoint", required=True, help="the starting ValueNet (ckpt dir)")
    ap.add_argument("--data", nargs="*", default=[], help="datasets trained on every round")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--robots", type=int, default=14)
    ap.add_argument("--seconds", type=float, default=4.0, help="per collection rollout")
    ap.add_argument("--label-every", type=int, default=10, help="control steps per label")
    ap.add_argument("--epochs", type=int, default=64)
    ap.add_argument("--lr", type=float, default=1e-4)
    ap.add_argument("--eval-seconds", type=float, default=10.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    from vnqp.valuenet import load_checkpoint, train

    cfg = compose_config([f"gait={a.gait}"])
    base = [load_dataset(p) for p in a.data]
    record = {**environment(), "args": vars(a), "rounds": []}
    ckpt = os.path.abspath(a.checkpoint)
    labels = []
    os.makedirs(a.out, exist_ok=True)
    if a.eval_seconds > 0:
        record["start"] = evaluate_mjx(cfg, ckpt, a.eval_seconds,
                                       os.path.join(a.out, "round_0", "eval"))
    for k in range(1, a.rounds + 1):
        rd = os.path.join(a.out, f"round_{k}")
        row = {"round": k, "from": ckpt}
        t0 = time.perf_counter()
        lab_dir = os.path.join(rd, "labels")
        if os.path.exists(os.path.join(lab_dir, "manifest.json")):
            ds = load_dataset(lab_dir)
        else:
            params = load_checkpoint(ckpt).params
            states, info = collect(cfg, params, a.robots, a.seconds, a.label_every,
                                   a.seed + k, offset=1000 * k)
            row["collect"] = {**info, "seconds": time.perf_counter() - t0}
            print(f"[dagger] round {k}: {info['states']} states from {info['robots']} robots "
                  f"({info['fell']} fell)", flush=True)
            ds = label_states(states, cfg.gait, cfg.ocp, cfg.data)
            save_dataset(ds, lab_dir)
        labels.append(ds)
        row["labels"] = {"samples": len(ds), "seconds": time.perf_counter() - t0}
        merged = merge_datasets(*base, *labels)
        t1 = time.perf_counter()
        tc = dataclasses.replace(cfg.valuenet, init_from=ckpt, epochs=a.epochs,
                                 learning_rate=a.lr, ckpt_dir=os.path.join(rd, "checkpoints"),
                                 log_dir=os.path.join(rd, "valuenet"))
        res = train(tc, merged)
        row["train"] = {"samples": len(merged), "val_l1": res.metrics[-1]["val_l1"],
                        "seconds": time.perf_counter() - t1}
        ckpt = tc.ckpt_dir
        if a.eval_seconds > 0:
            row["eval"] = evaluate_mjx(cfg, ckpt, a.eval_seconds, os.path.join(rd, "eval"))
        record["rounds"].append(row)
        with open(os.path.join(a.out, "dagger.json"), "w") as f:
            json.dump(record, f, indent=1, default=str)
    print(f"[dagger] final net: {ckpt}")
    return record


if __name__ == "__main__":
    main()
