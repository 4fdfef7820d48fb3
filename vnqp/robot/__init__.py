"""Solo12: the MJX model (MJCF built from example-robot-data's URDF) and its constants."""

from vnqp.robot.constants import (
    FOOT_NAMES,
    FOOT_SITES,
    JOINT_NAMES,
    MJCF_PATH,
    TORQUE_LIMIT,
    RobotConstants,
    composite_inertia,
    load_model,
    solo12_constants,
)


def build_mjcf(*args, **kwargs) -> str:
    """``vnqp.robot.build.build_mjcf``, imported lazily (it needs example-robot-data)."""
    from vnqp.robot.build import build_mjcf as _build

    return _build(*args, **kwargs)


__all__ = [
    "FOOT_NAMES",
    "FOOT_SITES",
    "JOINT_NAMES",
    "MJCF_PATH",
    "TORQUE_LIMIT",
    "RobotConstants",
    "build_mjcf",
    "composite_inertia",
    "load_model",
    "solo12_constants",
]
