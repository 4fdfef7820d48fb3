"""Build vnqp's mesh-free MJCF of a robot for MJX from its example-robot-data URDF.

One builder for every robot; what differs is a :class:`Recipe` (:data:`RECIPES`: the URDF,
link names, foot radius, collision primitives, actuators, standing pose). The URDF is
parsed by MuJoCo (``mujoco.MjSpec.from_file``), which keeps its links, joints and
inertias; the spec is then edited:

* all mesh geoms and mesh assets are dropped; collision primitives are added instead:
  a sphere at each foot (the foot mesh's radius), a box on the base and capsules on the
  upper and lower legs;
* only robot-vs-floor contacts exist: robot geoms have ``contype=0, conaffinity=1``, the
  floor and obstacles ``contype=1, conaffinity=0``; friction 0.6, condim 3;
* a free joint on the base; the URDF's joint ranges are kept or removed (Solo12's ±10 rad
  are removed: unlimited);
* a torque motor per joint (``ctrlrange ±torque limit``) and rotor armature (Solo12:
  ``rotor_inertia · gear²`` = 4.5e-6 kg m² · 9² = 3.645e-4 kg m²);
* vnqp's foot names: a geom ``<leg>_foot`` and a site ``<leg>_FOOT`` at each foot centre,
  legs FL, FR, HL, HR (the robot's own hind-leg prefix, e.g. Go2's RL, RR, maps to HL, HR);
* a keyframe ``standing``: abduction 0, (hip, knee) = (±θ, ∓2θ) per leg (the recipe's sign
  pattern), so each foot lies under its hip, θ and the base height solved so that the feet
  touch z = 0 and the whole-body CoM is at ``com_height``;
* options for MJX: timestep 1 ms, Euler (eulerdamp off), Newton with ``iterations=1,
  ls_iterations=4`` (DESIGN §7 gives their throughput against the defaults); raise them on the
  ``MjModel.opt`` before ``mjx.put_model`` where accuracy matters more.

Regenerate the committed assets with ``python -m vnqp.robot.build [robot ...]``.

``build_mjcf`` needs example-robot-data; everything else in ``vnqp.robot`` reads the
committed ``assets/<robot>.xml`` and does not.
"""

from __future__ import annotations

import dataclasses
import importlib.metadata
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from xml.etree import ElementTree

import mujoco
import numpy as np

from vnqp.robot.constants import DEFAULT_ROBOT, FOOT_NAMES, FRICTION, ROBOTS, robot_spec

ERD = "cmeel.prefix/share/example-robot-data/robots/"


@dataclasses.dataclass(frozen=True)
class Recipe:
    """How one robot's MJCF is built from its URDF.

    Attributes:
      urdf: the URDF's path inside the example-robot-data distribution.
      legs: the URDF's leg prefixes in vnqp's order FL, FR, HL, HR.
      links: the URDF's (upper leg, lower leg, foot) link names, ``{leg}`` for the prefix.
      foot_radius: foot sphere radius [m]. segment: the hip→knee and knee→foot lengths [m]
        (equal, so knee = −2 hip puts the foot under the hip).
      torque_limits: (abduction, hip, knee) torque bounds [N m].
      armature: rotor armature of every leg joint [kg m²]. keep_ranges: keep the URDF's
        joint ranges (else unlimited).
      hip_signs: per leg the sign s of the standing pose (hip, knee) = (sθ, −2sθ).
      theta_range: bisection interval of θ [rad]. com_height: standing CoM height [m].
      collision: adds the base's and legs' primitives ``(spec, recipe)``.
    """

    urdf: str
    legs: tuple[str, ...]
    links: tuple[str, str, str]
    foot_radius: float
    segment: float
    torque_limits: tuple[float, float, float]
    armature: float
    keep_ranges: bool
    hip_signs: tuple[float, ...]
    theta_range: tuple[float, float]
    com_height: float
    collision: Callable


def urdf_path(robot: str = DEFAULT_ROBOT) -> Path:
    """Path of ``robot``'s URDF inside the installed example-robot-data distribution."""
    rel = RECIPES[robot].urdf
    path = Path(importlib.metadata.distribution("example-robot-data").locate_file(ERD + rel))
    if not path.exists():
        raise FileNotFoundError(f"{Path(rel).name} not found at {path}")
    return path


def _robot_geom(body, **kw):
    return body.add_geom(contype=0, conaffinity=1, condim=3, friction=[FRICTION, 0.005, 1e-4],
                         **kw)


GREY, DARK = [0.7, 0.7, 0.75, 1], [0.3, 0.3, 0.35, 1]


def _solo12_collision(spec: mujoco.MjSpec, r: Recipe) -> None:
    """Primitive collision shapes sized from the Solo12 URDF's meshes (bounding boxes)."""
    _robot_geom(spec.body("base_link"), name="base", type=mujoco.mjtGeom.mjGEOM_BOX,
                pos=[0, 0, 0.0015], size=[0.224, 0.1095, 0.0265], rgba=GREY)
    for leg in FOOT_NAMES:
        side = 1.0 if leg[1] == "L" else -1.0
        _robot_geom(spec.body(f"{leg}_UPPER_LEG"), name=f"{leg}_upper",
                    type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[0.018, 0, 0],
                    fromto=[0, side * 0.018, 0, 0, side * 0.018, -r.segment], rgba=GREY)
        _robot_geom(spec.body(f"{leg}_LOWER_LEG"), name=f"{leg}_lower",
                    type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[0.011, 0, 0],
                    fromto=[0, side * 0.008, 0, 0, side * 0.008, -0.13], rgba=DARK)


def _go2_collision(spec: mujoco.MjSpec, r: Recipe) -> None:
    """Go2: the trunk's box (the URDF's base collision box), a capsule along each thigh and
    calf (radii from the leg meshes' widths)."""
    _robot_geom(spec.body("base"), name="base", type=mujoco.mjtGeom.mjGEOM_BOX,
                size=[0.1881, 0.04675, 0.057], rgba=GREY)
    for leg, prefix in zip(FOOT_NAMES, r.legs, strict=True):
        _robot_geom(spec.body(f"{prefix}_thigh"), name=f"{leg}_upper",
                    type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[0.02, 0, 0],
                    fromto=[0, 0, 0, 0, 0, -r.segment], rgba=GREY)
        _robot_geom(spec.body(f"{prefix}_calf"), name=f"{leg}_lower",
                    type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[0.012, 0, 0],
                    fromto=[0.008, 0, 0, 0.008, 0, -0.17], rgba=DARK)


RECIPES = {
    "solo12": Recipe(
        urdf="solo_description/robots/solo12.urdf", legs=FOOT_NAMES,
        links=("{leg}_UPPER_LEG", "{leg}_LOWER_LEG", "{leg}_FOOT"),
        foot_radius=0.016, segment=0.16, torque_limits=(2.7, 2.7, 2.7),
        armature=4.5e-6 * 9.0**2, keep_ranges=False, hip_signs=(1, 1, -1, -1),
        theta_range=(0.3, 1.5), com_height=0.21, collision=_solo12_collision),
    # Go2: torque limits and joint ranges are the URDF's (effort 23.7 / 23.7 / 45.43 N m);
    # armature 0.01 kg m² and foot radius 0.022 m as in MuJoCo Menagerie's Go2; all knees
    # point backwards, (hip, knee) = (θ, −2θ) on every leg.
    "go2": Recipe(
        urdf="go2_description/urdf/go2.urdf", legs=("FL", "FR", "RL", "RR"),
        links=("{leg}_thigh", "{leg}_calf", "{leg}_foot"),
        foot_radius=0.022, segment=0.213, torque_limits=(23.7, 23.7, 45.43),
        armature=0.01, keep_ranges=True, hip_signs=(1, 1, 1, 1),
        theta_range=(0.45, 1.3), com_height=0.27, collision=_go2_collision),
}


def _add_feet(spec: mujoco.MjSpec, r: Recipe) -> None:
    for leg, prefix in zip(FOOT_NAMES, r.legs, strict=True):
        foot = spec.body(r.links[2].format(leg=prefix))
        _robot_geom(foot, name=f"{leg}_foot", type=mujoco.mjtGeom.mjGEOM_SPHERE,
                    size=[r.foot_radius, 0, 0], rgba=DARK)
        foot.add_site(name=f"{leg}_FOOT", size=[0.005, 0, 0])


def _add_floor(spec: mujoco.MjSpec, obstacles: Sequence[Sequence[float]]) -> None:
    """Floor plane and boxes ``(x, y, sx, sy, height)``: centre x/y, full side lengths."""
    static = dict(contype=1, conaffinity=0, condim=3, friction=[FRICTION, 0.005, 1e-4])
    spec.worldbody.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0, 0, 0.05],
                            rgba=[0.8, 0.85, 0.9, 1], **static)
    for i, (x, y, sx, sy, h) in enumerate(obstacles):
        spec.worldbody.add_geom(name=f"obstacle{i}", type=mujoco.mjtGeom.mjGEOM_BOX,
                                pos=[x, y, h / 2], size=[sx / 2, sy / 2, h / 2],
                                rgba=[0.6, 0.4, 0.3, 1], **static)
    spec.worldbody.add_light(name="sun", pos=[0, 0, 3], dir=[0, 0, -1],
                            type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL)


def _standing_qpos(model: mujoco.MjModel, r: Recipe, theta: float, base_z: float
                   ) -> np.ndarray:
    """qpos [19] with abduction 0, (hip, knee) = (sθ, −2sθ), s the recipe's per-leg sign."""
    legs = [[0.0, s * theta, -2 * s * theta] for s in r.hip_signs]
    qpos = np.concatenate([[0, 0, base_z, 1, 0, 0, 0], np.ravel(legs)])
    assert qpos.shape == (model.nq,)
    return qpos


def solve_standing(model: mujoco.MjModel, r: Recipe, com_height: float) -> np.ndarray:
    """Standing qpos [19]: feet touching z = 0 under the hips, whole-body CoM at ``com_height``.

    With equal segment lengths L, ``knee = −2 hip`` puts the foot under the hip and the foot
    centre ``2 L cos θ`` below it, so ``base_z = r_foot + 2 L cos θ``; θ is found by
    bisection on the CoM height (decreasing in θ on the recipe's interval).
    """
    data = mujoco.MjData(model)
    base = model.jnt_bodyid[0]

    def qpos(theta):
        return _standing_qpos(model, r, theta, r.foot_radius + 2 * r.segment * np.cos(theta))

    def com_z(theta):
        data.qpos[:] = qpos(theta)
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        return data.subtree_com[base, 2]

    lo, hi = r.theta_range
    if not com_z(hi) < com_height < com_z(lo):
        raise ValueError(f"com_height {com_height} out of reach")
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if com_z(mid) > com_height else (lo, mid)
    return qpos(0.5 * (lo + hi))


def build_spec(
    robot: str = DEFAULT_ROBOT,
    torque_limit: float | None = None,
    armature: float | None = None,
    damping: float = 0.0,
    com_height: float | None = None,
    obstacles: Sequence[Sequence[float]] = (),
    iterations: int = 1,
    ls_iterations: int = 4,
) -> mujoco.MjSpec:
    """The edited ``MjSpec`` of ``robot`` (see the module docstring; None: the recipe's
    torque limits, armature and CoM height); ``build_mjcf`` writes it out."""
    r, names = RECIPES[robot], robot_spec(robot)
    spec = mujoco.MjSpec.from_file(str(urdf_path(robot)))
    spec.modelname = robot
    for geom in list(spec.geoms):
        spec.delete(geom)
    for mesh in list(spec.meshes):
        spec.delete(mesh)
    spec.compiler.fusestatic = True  # fixed links (feet, rotors) merge into their parents
    spec.body(names.base_body).add_freejoint(name="root")
    limits = r.torque_limits if torque_limit is None else (torque_limit,) * 3
    for i, name in enumerate(names.joint_names):
        joint = spec.joint(name)
        if not r.keep_ranges:
            joint.limited = mujoco.mjtLimited.mjLIMITED_FALSE
            joint.range = [0, 0]
        joint.armature = r.armature if armature is None else armature
        joint.damping = [damping, 0, 0]
        joint.frictionloss = 0.0
        joint.actfrclimited = mujoco.mjtLimited.mjLIMITED_FALSE  # the motor's ctrlrange bounds
        joint.actfrcrange = [0, 0]
        lim = limits[i % 3]
        spec.add_actuator(name=name, target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT,
                          gear=[1, 0, 0, 0, 0, 0],
                          ctrllimited=mujoco.mjtLimited.mjLIMITED_TRUE, ctrlrange=[-lim, lim])
    r.collision(spec, r)
    _add_feet(spec, r)
    _add_floor(spec, obstacles)

    opt = spec.option
    opt.timestep = 0.001
    opt.iterations = iterations
    opt.ls_iterations = ls_iterations
    opt.integrator = mujoco.mjtIntegrator.mjINT_EULER
    opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_EULERDAMP

    qpos = solve_standing(spec.compile(), r, r.com_height if com_height is None else com_height)
    spec.add_key(name="standing", qpos=qpos, ctrl=np.zeros(len(names.joint_names)))
    return spec


def _fmt(values) -> str:
    return " ".join(repr(float(v)) for v in np.ravel(values))


def _full_precision(xml: str, model: mujoco.MjModel, robot: str) -> str:
    """``MjSpec.to_xml`` prints 6 significant digits; rewrite the inertials and the keyframe
    (the numbers not typed in the URDF) with all 17, so the file compiles to the same
    ``MjModel`` as the spec does."""
    root = ElementTree.fromstring(xml)
    for body in root.iter("body"):
        b = model.body(body.get("name")).id
        body.find("inertial").attrib.update(
            pos=_fmt(model.body_ipos[b]), quat=_fmt(model.body_iquat[b]),
            mass=_fmt(model.body_mass[b]), diaginertia=_fmt(model.body_inertia[b]))
    for key in root.iter("key"):
        key.set("qpos", _fmt(model.key(key.get("name")).qpos))
    ElementTree.indent(root)
    header = f"<!-- Generated by vnqp/robot/build.py from example-robot-data's " \
             f"{Path(RECIPES[robot].urdf).name}. -->\n"
    return header + ElementTree.tostring(root, encoding="unicode") + "\n"


def build_mjcf(robot: str = DEFAULT_ROBOT, path: str | Path | None = None, **kwargs) -> str:
    """MJCF text of ``robot``'s model; written to ``path`` if given (``robot_spec(robot).mjcf``
    to refresh the committed asset). ``kwargs`` go to ``build_spec`` (``torque_limit``,
    ``armature``, ``damping``, ``com_height``, ``obstacles=[(x, y, sx, sy, height), ...]``,
    ``iterations``, ``ls_iterations``)."""
    spec = build_spec(robot, **kwargs)
    xml = _full_precision(spec.to_xml(), spec.compile(), robot)
    if path is not None:
        Path(path).write_text(xml)
    return xml


if __name__ == "__main__":
    for name in sys.argv[1:] or sorted(RECIPES):
        build_mjcf(name, ROBOTS[name].mjcf)
        print(f"wrote {ROBOTS[name].mjcf}")
