"""Example: solve trot (or bound) problems at several commanded velocities and plot each
solution (CoM velocity vs command, CoM height, vertical force per foot).

    python experiments/plot_ocp.py --gait bound --out plots/
"""

import argparse

from vnqp.config import Config, GaitConfig
from vnqp.pipeline import run_ocp_demo, summary_ocp


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gait", default="trot", choices=["trot", "bound", "pace", "pronk"])
    ap.add_argument("--out", default="plots")
    args = ap.parse_args()
    cycle = 0.2 if args.gait == "bound" else 0.4
    cfg = Config(gait=GaitConfig(name=args.gait, cycle=cycle), out_dir=args.out).validate()
    print(summary_ocp(run_ocp_demo(cfg)))
    print(f"plots in {args.out}/")


if __name__ == "__main__":
    main()
