"""The robots (Solo12, the default, and Unitree Go2): their MJX models (MJCF built from
example-robot-data's URDFs by :mod:`vnqp.robot.build`) and the constants derived from them."""

from vnqp.robot.constants import (
    DEFAULT_ROBOT,
    FOOT_GEOMS,
    FOOT_NAMES,
    FOOT_SITES,
    FRICTION,
    GRAVITY,
    JOINT_NAMES,
    MJCF_PATH,
    ROBOTS,
    RobotConstants,
    RobotSpec,
    composite_inertia,
    load_model,
    robot_constants,
    robot_spec,
    solo12_constants,
)


def build_mjcf(*args, **kwargs) -> str:
    """``vnqp.robot.build.build_mjcf``, imported lazily (it needs example-robot-data)."""
    from vnqp.robot.build import build_mjcf as _build

    return _build(*args, **kwargs)


__all__ = [
    "DEFAULT_ROBOT",
    "FOOT_GEOMS",
    "FOOT_NAMES",
    "FOOT_SITES",
    "FRICTION",
    "GRAVITY",
    "JOINT_NAMES",
    "MJCF_PATH",
    "ROBOTS",
    "RobotConstants",
    "RobotSpec",
    "build_mjcf",
    "composite_inertia",
    "load_model",
    "robot_constants",
    "robot_spec",
    "solo12_constants",
]
