"""The committed ValueNets shipped with the package: Solo12's in
``vnqp/assets/valuenet/<gait>/``, another robot's in ``vnqp/assets/valuenet/<robot>/<gait>/``."""

import os

from vnqp.robot.constants import DEFAULT_ROBOT, ROBOTS

COMMITTED_VALUENETS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                                   "assets", "valuenet")


def _root(robot: str) -> str:
    if robot not in ROBOTS:
        raise ValueError(f"unknown robot {robot!r} (known: {sorted(ROBOTS)})")
    return COMMITTED_VALUENETS if robot == DEFAULT_ROBOT else os.path.join(COMMITTED_VALUENETS,
                                                                           robot)


def committed_valuenets(robot: str = DEFAULT_ROBOT) -> list[str]:
    """Gaits with a committed ValueNet for ``robot``."""
    root = _root(robot)
    if not os.path.isdir(root):
        return []
    return sorted(d for d in os.listdir(root)
                  if os.path.isdir(os.path.join(root, d)) and d not in ROBOTS)


def committed_checkpoint(gait: str, robot: str = DEFAULT_ROBOT) -> str:
    """The checkpoint directory of ``robot``'s committed ``gait`` ValueNet; ValueError naming
    the committed gaits when there is none."""
    if gait not in committed_valuenets(robot):
        raise ValueError(f"no committed {robot} ValueNet for gait {gait!r} (committed: "
                         f"{committed_valuenets(robot)})")
    return os.path.join(_root(robot), gait)
