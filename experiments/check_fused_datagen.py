"""The dataset path with BoxDDP's fused kernels against the XLA passes: the GPU's path
(``vmap`` over problems, straggler compaction) forced on any backend, a tiny dataset
generated twice (``data.kernel=xla`` and ``fused``, library algebra), compared array by
array (largest difference relative to the array's largest value). On a CPU the fused
kernels run in Pallas' interpreter (minutes).

    python experiments/check_fused_datagen.py OUT_DIR
"""

import os
import sys
import time

import numpy as np


def main():
    out = sys.argv[1] if len(sys.argv) > 1 else "/tmp/check_fused_datagen"
    import jax

    jax.config.update("jax_enable_x64", True)
    from vnqp.data import DataConfig, generate, solves
    from vnqp.gait import GaitConfig
    from vnqp.ocp import OCPConfig

    solves._sequential = lambda: False  # the GPU's loop structure on any backend
    for kernel in ("xla", "fused"):
        t0 = time.time()
        generate(DataConfig(num_long=2, shard_long=2, workers=1, knot_stride=25,
                            kernel=kernel, linalg="library", batch_long=2, batch_short=16),
                 GaitConfig(), OCPConfig(), out_dir=os.path.join(out, kernel))
        print(f"{kernel}: {time.time() - t0:.1f} s", flush=True)
    for f in sorted(os.listdir(os.path.join(out, "xla"))):
        if not f.endswith(".npz"):
            continue
        a, b = (np.load(os.path.join(out, k, f)) for k in ("xla", "fused"))
        for k in a.files:
            x, y = a[k], b[k]
            if x.dtype.kind == "f":
                d = np.max(np.abs(x - y)) / (np.max(np.abs(x)) + 1e-300) if x.size else 0.0
                print(f"{f} {k} {x.shape}: relative {d:.1e}")
            else:
                print(f"{f} {k} {x.shape}: {'equal' if np.array_equal(x, y) else 'DIFFERENT'}")


if __name__ == "__main__":
    sys.exit(main())
