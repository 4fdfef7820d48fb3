"""One ValueNet on MJX under several controller settings (``ControllerConfig`` overrides),
7 commands × 10 s each: falls, velocity RMSE and slip per command. The gain table of
docs/robots.md was measured with it:

    python experiments/controller_settings.py CHECKPOINT_DIR '{}' '{"kp_swing": 4000}' \
        [--out results.json]

Each setting is a JSON object of :class:`vnqp.sim.ControllerConfig` fields; the robot, gait
and OCP settings are the checkpoint's.
"""

import argparse
import json
import time

import jax.numpy as jnp
import numpy as np

COMMANDS = [[0.3, 0.0], [0.6, 0.0], [-0.3, 0.0], [-0.6, 0.0], [0.0, 0.3], [0.0, -0.3],
            [0.0, 0.6]]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("checkpoint")
    ap.add_argument("settings", nargs="+", help="JSON objects of ControllerConfig fields")
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)

    from vnqp.ocp import configs_from_record
    from vnqp.robot import robot_constants
    from vnqp.sim.controller import ControllerConfig, controller_params
    from vnqp.sim.metrics import finalize
    from vnqp.sim.mjx_plant import load_mjx_model
    from vnqp.sim.rollout import RolloutConfig, make_rollout
    from vnqp.sim.scenario import make_scenario
    from vnqp.sim.sources import valuenet_source
    from vnqp.valuenet import load_checkpoint

    ck = load_checkpoint(args.checkpoint)
    gait, ocp = configs_from_record(ck.problem)
    robot = robot_constants(ocp.robot)
    plant = load_mjx_model(robot=ocp.robot)
    source = valuenet_source(ck.params)
    rows = []
    for spec in args.settings:
        kw = json.loads(spec)
        cfg = ControllerConfig(**kw)
        params = controller_params(cfg, gait.gait(), ocp, robot)
        steps = int(round(args.seconds * cfg.control_hz))
        fn = make_rollout(plant, params, source, RolloutConfig(steps=steps, log=(), settle=0.5))
        t0 = time.perf_counter()
        m = finalize(fn(make_scenario(plant, len(COMMANDS), jnp.asarray(COMMANDS))).acc)
        row = {"settings": kw, "gains": cfg.gains(ocp.robot), "commands": COMMANDS,
               "falls": int(np.sum(m["fell"])), "fell": np.asarray(m["fell"]).tolist(),
               "velocity_rmse": np.asarray(m["velocity_rmse"]).round(4).tolist(),
               "slip": np.asarray(m["slip"]).round(3).tolist(),
               "seconds": round(time.perf_counter() - t0, 1)}
        rows.append(row)
        print(json.dumps(row), flush=True)
    if args.out:
        with open(args.out, "w") as f:
            json.dump({"checkpoint": args.checkpoint, "robot": ocp.robot, "gait": gait.name,
                       "rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()
