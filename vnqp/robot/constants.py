"""Solo12 facts: names and limits (typed here), physical constants (derived from the model).

Foot / leg order everywhere: FL, FR, HL, HR. Joint order per leg: HAA, HFE, KFE.
``solo12_constants()`` computes the numbers the centroidal model needs from the committed
MJCF at its ``standing`` keyframe; nothing physical is typed in.
"""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path

import mujoco
import numpy as np

FOOT_NAMES = ("FL", "FR", "HL", "HR")
JOINT_NAMES = tuple(f"{leg}_{j}" for leg in FOOT_NAMES for j in ("HAA", "HFE", "KFE"))
FOOT_SITES = tuple(f"{leg}_FOOT" for leg in FOOT_NAMES)
BASE_BODY = "base_link"
STANDING_KEY = "standing"
TORQUE_LIMIT = 2.7  # N·m, Solo12 joint torque limit
MJCF_PATH = Path(__file__).parent / "assets" / "solo12.xml"


def load_model(path: str | Path = MJCF_PATH) -> mujoco.MjModel:
    """The committed Solo12 MJCF (no example-robot-data needed)."""
    return mujoco.MjModel.from_xml_path(str(path))


@dataclasses.dataclass(frozen=True)
class RobotConstants:
    """Solo12 constants at the standing keyframe, world frame, base yaw = 0.

    Attributes:
      mass: total mass [kg].
      inertia: [3, 3] composite rigid-body inertia about the whole-body CoM [kg m²].
      com_height: whole-body CoM height when standing [m].
      com_offset: [3] whole-body CoM minus base origin (world frame, standing) [m].
      shoulders: [4, 3] hip (HAA joint) positions minus the CoM, FL, FR, HL, HR [m].
      nominal_feet: [4, 3] foot centres minus the CoM (foot z = foot radius) [m].
      foot_radius: foot sphere radius [m].
      torque_limit: joint torque bound [N·m] (actuator ctrlrange).
      qpos_standing: [19] standing keyframe qpos (base pos, quat wxyz, 12 joints).
    """

    mass: float
    inertia: np.ndarray
    com_height: float
    com_offset: np.ndarray
    shoulders: np.ndarray
    nominal_feet: np.ndarray
    foot_radius: float
    torque_limit: float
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
def solo12_constants() -> RobotConstants:
    """Constants derived from the committed MJCF at the ``standing`` keyframe."""
    model = load_model()
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key(STANDING_KEY).id)
    mujoco.mj_forward(model, data)
    com = data.subtree_com[0].copy()
    hips = np.stack([data.xpos[model.body(f"{leg}_SHOULDER").id] for leg in FOOT_NAMES])
    feet = np.stack([data.site_xpos[model.site(s).id] for s in FOOT_SITES])
    foot_geom = model.geom(f"{FOOT_NAMES[0]}_foot").id
    return RobotConstants(
        mass=float(model.body_mass.sum()),
        inertia=_readonly(composite_inertia(model, data)),
        com_height=float(com[2]),
        com_offset=_readonly(com - data.xpos[model.body(BASE_BODY).id]),
        shoulders=_readonly(hips - com),
        nominal_feet=_readonly(feet - com),
        foot_radius=float(model.geom_size[foot_geom, 0]),
        torque_limit=float(model.actuator_ctrlrange[0, 1]),
        qpos_standing=_readonly(model.key(STANDING_KEY).qpos),
    )
