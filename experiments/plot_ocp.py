"""Example: solve trot (or bound) problems at several commanded velocities and plot each
solution (CoM velocity vs command, CoM height, vertical force per foot).

    python experiments/plot_ocp.py --gait bound --out plots/

The gait's preset comes from the Hydra configs (``vnqp/conf/gait/<gait>.yaml``: its cycle and,
for bound, its own OCP weights), as ``vnqp gait=<gait>`` would compose it; further
arguments are Hydra overrides (``ocp.q=[...]``).
"""

import argparse
import dataclasses

from vnqp.apps.cli import compose_config
from vnqp.apps.pipeline import run_ocp_demo, summary_ocp


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gait", default="trot", choices=["trot", "bound", "pace", "pronk"])
    ap.add_argument("--out", default="plots")
    ap.add_argument("overrides", nargs="*", help="Hydra overrides, e.g. ocp.hessian=full")
    args = ap.parse_args()
    cfg = compose_config([f"gait={args.gait}", *args.overrides])
    cfg = dataclasses.replace(cfg, out_dir=args.out)
    print(summary_ocp(run_ocp_demo(cfg)))
    print(f"plots in {args.out}/")


if __name__ == "__main__":
    main()
