"""The robots vnqp knows: names (typed here, :data:`ROBOTS`) and physical constants (derived
from each robot's committed MJCF, :func:`robot_constants`).

Foot / leg order everywhere: FL, FR, HL, HR (a robot whose URDF calls its hind legs RL, RR
maps them onto HL, HR). Joint order per leg: abduction, hip, knee (Solo12: HAA, HFE, KFE).
Every builder (:mod:`vnqp.robot.build`) gives its model vnqp's foot names, the geoms
``<leg>_foot`` and the sites ``<leg>_FOOT``; joints and the base keep the robot's names
(:class:`RobotSpec`). Nothing physical is typed in here: mass, inertia, standing pose,
nominal feet, foot radius and torque limits are read from the model.
"""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path

import mujoco
import numpy as np

FOOT_NAMES = ("FL", "FR", "HL", "HR")
FOOT_SITES = tuple(f"{leg}_FOOT" for leg in FOOT_NAMES)
FOOT_GEOMS = tuple(f"{leg}_foot" for leg in FOOT_NAMES)
STANDING_KEY = "standing"
ASSETS = Path(__file__).parent / "assets"
DEFAULT_ROBOT = "solo12"
# The world every robot stands in: gravity [m/s²] (the centroidal model's, the MJCFs' own is
# MuJoCo's default, the same value), and the ground's friction coefficient μ: the floor of
# every generated MJCF, the tangential force bound of the OCP (ocp.f_xy_max = μ fz_max) and
# the force QP's friction pyramid by default (ControllerConfig.mu).
GRAVITY = 9.81
FRICTION = 0.6


@dataclasses.dataclass(frozen=True)
class RobotSpec:
    """What is typed for one robot: its names and the controller's default gains.

    Attributes:
      name: the robot's name (``robot=<name>``, ``ocp.robot``; its MJCF is
        ``assets/<name>.xml``).
      joint_names: the 12 leg joints (and their actuators), FL, FR, HL, HR × (abduction,
        hip, knee), as the robot's model names them.
      base_body: the floating base's body. hip_bodies: per leg, the body whose origin is the
        abduction joint (the shoulder the footholds are planned from).
      gains: the whole-body controller's defaults for this robot (``kp_swing``, ``kd_swing``,
        ``kp_stance``, ``kd_stance`` per foot [N/m, N s/m], ``apex_height`` [m]);
        :class:`vnqp.sim.ControllerConfig` fields left None take them.
    """

    name: str
    joint_names: tuple[str, ...]
    base_body: str
    hip_bodies: tuple[str, ...]
    gains: dict = dataclasses.field(default_factory=dict)

    @property
    def mjcf(self) -> Path:
        return ASSETS / f"{self.name}.xml"


def _legs(pattern: str, legs=FOOT_NAMES) -> tuple[str, ...]:
    return tuple(pattern.format(leg=leg) for leg in legs)


ROBOTS = {
    "solo12": RobotSpec(
        name="solo12",
        joint_names=tuple(f"{leg}_{j}" for leg in FOOT_NAMES for j in ("HAA", "HFE", "KFE")),
        base_body="base_link", hip_bodies=_legs("{leg}_SHOULDER"),
        gains=dict(kp_swing=400.0, kd_swing=8.0, kp_stance=50.0, kd_stance=6.0,
                   apex_height=0.05)),
    # Unitree Go2 (example-robot-data's go2.urdf): hind legs RL, RR. Stance gains: Solo12's
    # scaled by the leg mass ratio (2.20 kg / 0.335 kg = 6.6); swing gains 15× Solo12's
    # (on MJX up to 30 % lower velocity RMSE than 6.6×, docs/robots.md); the apex by the leg
    # length ratio (1.33).
    "go2": RobotSpec(
        name="go2",
        joint_names=tuple(f"{leg}_{j}_joint" for leg in ("FL", "FR", "RL", "RR")
                          for j in ("hip", "thigh", "calf")),
        base_body="base", hip_bodies=_legs("{leg}_hip", ("FL", "FR", "RL", "RR")),
        gains=dict(kp_swing=6000.0, kd_swing=120.0, kp_stance=330.0, kd_stance=40.0,
                   apex_height=0.07)),
}


def robot_spec(name: str) -> RobotSpec:
    """The :class:`RobotSpec` of ``name``; ValueError naming the known robots."""
    if name not in ROBOTS:
        raise ValueError(f"unknown robot {name!r} (known: {sorted(ROBOTS)})")
    return ROBOTS[name]


# The default robot's names (Solo12).
JOINT_NAMES = ROBOTS[DEFAULT_ROBOT].joint_names
MJCF_PATH = ROBOTS[DEFAULT_ROBOT].mjcf
BASE_BODY = ROBOTS[DEFAULT_ROBOT].base_body


def load_model(robot: str = DEFAULT_ROBOT) -> mujoco.MjModel:
    """The committed MJCF of ``robot`` (no example-robot-data needed)."""
    return mujoco.MjModel.from_xml_path(str(robot_spec(robot).mjcf))


@dataclasses.dataclass(frozen=True)
class RobotConstants:
    """A robot's constants at its standing keyframe, world frame, base yaw = 0.

    Attributes:
      name: the robot (:data:`ROBOTS`). joint_names: its 12 leg joints (vnqp's order).
      mass: total mass [kg].
      inertia: [3, 3] composite rigid-body inertia about the whole-body CoM [kg m²].
      com_height: whole-body CoM height when standing [m].
      com_offset: [3] whole-body CoM minus base origin (world frame, standing) [m].
      shoulders: [4, 3] hip (abduction joint) positions minus the CoM, FL, FR, HL, HR [m].
      nominal_feet: [4, 3] foot centres minus the CoM (foot z = foot radius) [m].
      foot_radius: foot sphere radius [m].
      torque_limit: [12] joint torque bounds [N·m] (the actuators' ctrlrange), joint order.
      qpos_standing: [19] standing keyframe qpos (base pos, quat wxyz, 12 joints).
    """

    name: str
    joint_names: tuple[str, ...]
    mass: float
    inertia: np.ndarray
    com_height: float
    com_offset: np.ndarray
    shoulders: np.ndarray
    nominal_feet: np.ndarray
    foot_radius: float
    torque_limit: np.ndarray
    qpos_standing: np.ndarray


def composite_inertia(model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
    """[3, 3] inertia of all bodies about their joint CoM, world frame (after mj_forward):
    ``Σ_b R_b diag(I_b) R_bᵀ + m_b (|d_b|² 1 − d_b d_bᵀ)``, ``d_b = xipos_b − com``."""
    com = data.subtree_com[0]
    total = np.zeros((3, 3))
    for b in range(1, model.nbody):
        rot = data.ximat[b].reshape(3, 3)
        d = data.xipos[b] - com
        total += rot @ np.diag(model.body_inertia[b]) @ rot.T
        total += model.body_mass[b] * (d @ d * np.eye(3) - np.outer(d, d))
    return total


def _readonly(a) -> np.ndarray:
    a = np.array(a, dtype=np.float64)
    a.flags.writeable = False
    return a


@functools.cache
def robot_constants(robot: str = DEFAULT_ROBOT) -> RobotConstants:
    """Constants of ``robot`` derived from its committed MJCF at the ``standing`` keyframe."""
    spec = robot_spec(robot)
    model = load_model(robot)
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key(STANDING_KEY).id)
    mujoco.mj_forward(model, data)
    com = data.subtree_com[0].copy()
    hips = np.stack([data.xpos[model.body(b).id] for b in spec.hip_bodies])
    feet = np.stack([data.site_xpos[model.site(s).id] for s in FOOT_SITES])
    limits = [model.actuator_ctrlrange[model.actuator(j).id, 1] for j in spec.joint_names]
    return RobotConstants(
        name=robot,
        joint_names=spec.joint_names,
        mass=float(model.body_mass.sum()),
        inertia=_readonly(composite_inertia(model, data)),
        com_height=float(com[2]),
        com_offset=_readonly(com - data.xpos[model.body(spec.base_body).id]),
        shoulders=_readonly(hips - com),
        nominal_feet=_readonly(feet - com),
        foot_radius=float(model.geom_size[model.geom(FOOT_GEOMS[0]).id, 0]),
        torque_limit=_readonly(limits),
        qpos_standing=_readonly(model.key(STANDING_KEY).qpos),
    )


def solo12_constants() -> RobotConstants:
    """``robot_constants("solo12")``."""
    return robot_constants("solo12")
