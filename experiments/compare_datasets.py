"""Compare two datasets of the same problems sample by sample (the same answers check).

Samples are matched by (long trajectory, start knot); for each field the per-sample
``max |b − a| / max |a|`` is summarised (median, 99th percentile, max), beside the sample
counts on each side. Each input is a dataset directory (``vnqp.data.load_dataset``) or an
``.npz`` with the fields ``traj_id, knot, x0, g, Vvv, cost, iterations``.

To check a solver change, generate the same config with the old code (a ``git worktree``
of the old commit on ``PYTHONPATH``) and the new one, then:

    python experiments/compare_datasets.py OLD NEW --out experiments/results/x.json
"""

import argparse

import numpy as np

FIELDS = ("x0", "g", "Vvv", "cost")


def load(path: str) -> dict:
    if path.endswith(".npz"):
        with np.load(path) as z:
            return {k: z[k] for k in z.files}
    from vnqp.data import load_dataset

    ds = load_dataset(path)
    return {k: getattr(ds, k) for k in ("traj_id", "knot", "iterations", *FIELDS)}


def compare(a: dict, b: dict) -> dict:
    ka = {(int(j), int(t)): i for i, (j, t) in enumerate(zip(a["traj_id"], a["knot"], strict=True))}
    kb = {(int(j), int(t)): i for i, (j, t) in enumerate(zip(b["traj_id"], b["knot"], strict=True))}
    both = sorted(set(ka) & set(kb))
    out = {"samples_a": len(ka), "samples_b": len(kb), "common": len(both),
           "mean_iterations_a": float(np.mean(a["iterations"])),
           "mean_iterations_b": float(np.mean(b["iterations"])), "relative_difference": {}}
    ia, ib = [ka[k] for k in both], [kb[k] for k in both]
    for f in FIELDS:
        A = np.asarray(a[f])[ia].reshape(len(both), -1)
        B = np.asarray(b[f])[ib].reshape(len(both), -1)
        rel = np.abs(B - A).max(axis=1) / np.maximum(np.abs(A).max(axis=1), 1e-300)
        out["relative_difference"][f] = {"median": float(np.median(rel)),
                                         "p99": float(np.percentile(rel, 99)),
                                         "max": float(rel.max())}
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("a")
    ap.add_argument("b")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    r = {"a": args.a, "b": args.b, **compare(load(args.a), load(args.b))}
    print(r)
    if args.out:
        from vnqp.benchmarking import environment, write_json

        write_json(args.out, {"benchmark": "compare_datasets", **environment(), **r})


if __name__ == "__main__":
    main()
