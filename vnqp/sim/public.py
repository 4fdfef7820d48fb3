"""The public ValueNetQP controller for any plant: a MuJoCo model's ``qpos, qvel`` in, its
``ctrl`` out::

    ctrl = Controller.load("trot")                        # or plant=mj_model, checkpoint=DIR,
                                                          # robot="go2"
    state = ctrl.init(qpos, qvel, v_cmd)
    state, u, info = ctrl.step(state, qpos, qvel, v_cmd)  # every ctrl.dt; d.ctrl[:] = u

One control step (one jitted call, :meth:`Controller.step_fn`)::

    plant qpos [nq], qvel [nv]
      → vnqp layout (:class:`PlantLayout`): q [19] = (base position, base quaternion wxyz,
        12 joint angles in the robot's joint_names order), v [18] = (base linear velocity, world;
        base angular velocity, base frame: MuJoCo's free joint; 12 joint rates)
      → vnqp's own MJX model of the robot at (q, v): kinematics, CoM positions and velocities,
        bias forces ``qfrc_bias = RNE(q, v, q̈ = 0)`` (gravity + Coriolis, computed here at
        this state: the plant's own data is not used)
      → :func:`vnqp.sim.mjx_plant.estimate` → :func:`vnqp.sim.controller.step`
      → τ [12] → u [nu] = τ[joint of actuator a] / (gear_a · gain_a).

The plant must be the controller's robot (:data:`vnqp.robot.ROBOTS`; vnqp's model of it
supplies kinematics and inertia, the robot constants the foot radius): its base body frame
the one of vnqp's model, its leg joints vnqp's axes and zeros. Only names and orders may
differ; they are matched by the robot's joint names (:func:`plant_layout`).
"""

from __future__ import annotations

import math
import warnings
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from vnqp.robot import DEFAULT_ROBOT, load_model, robot_constants, robot_spec
from vnqp.sim import controller as ctl
from vnqp.sim.controller import ControllerConfig, ControllerParams, ControllerState
from vnqp.sim.sources import ValueSource

# ----------------------------------------------------------------------------- plant layout


class PlantLayout(NamedTuple):
    """Where vnqp's quantities sit in a plant's vectors (numpy; static).

    Attributes:
      qpos_index: [19] plant qpos addresses of (base pos [3], quat wxyz [4], 12 joints in
        the robot's joint order, :attr:`vnqp.robot.RobotSpec.joint_names`).
      qvel_index: [18] plant qvel addresses of (base lin. vel. [3], ang. vel. [3], 12 joints).
      act_joint: [nu] for each plant actuator, the index in joint order of the joint it
        drives (0 for an actuator on no leg joint; its scale is 0).
      act_scale: [nu] ctrl per N m of joint torque, 1 / (gear · gain) (0: not a leg actuator).
      qpos0: [nq] the plant's reference qpos (``model.qpos0``), the base of
        :meth:`to_plant_qpos`.
      nq, nv, nu: the plant's sizes. base_joint: the free joint's name.
    """

    qpos_index: np.ndarray
    qvel_index: np.ndarray
    act_joint: np.ndarray
    act_scale: np.ndarray
    qpos0: np.ndarray
    nq: int
    nv: int
    nu: int
    base_joint: str

    def to_plant_qpos(self, q) -> np.ndarray:
        """[nq] plant qpos holding vnqp-layout ``q`` [19] (other entries: ``qpos0``)."""
        out = np.array(self.qpos0, np.float64)
        out[self.qpos_index] = np.asarray(q, np.float64)
        return out


def _name(model, obj, i) -> str:
    return mujoco.mj_id2name(model, obj, i) or f"<unnamed #{i}>"


def _free_joint(model: mujoco.MjModel, leg_joint: int) -> int:
    """The base: the plant's free joint (the one on the leg joints' ancestry if several)."""
    free = [j for j in range(model.njnt) if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE]
    names = [_name(model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(model.njnt)]
    if not free:
        raise ValueError(f"plant has no free joint (the floating base); joints: {names}")
    if len(free) == 1:
        return free[0]
    ancestors, b = set(), int(model.jnt_bodyid[leg_joint])
    while b > 0:
        ancestors.add(b)
        b = int(model.body_parentid[b])
    on_chain = [j for j in free if int(model.jnt_bodyid[j]) in ancestors]
    if len(on_chain) != 1:
        raise ValueError(f"plant has {len(free)} free joints {[names[j] for j in free]} and "
                         f"{len(on_chain)} of them carry the legs; expected exactly one")
    return on_chain[0]


def _torque_scale(model: mujoco.MjModel, a: int, joint: str) -> float:
    """ctrl per N m of actuator ``a`` (on ``joint``): 1 / (gear · gainprm[0]); ValueError
    unless the actuator's force is ``gear · gain · ctrl`` (a motor: no dynamics, fixed gain,
    no bias)."""
    name = _name(model, mujoco.mjtObj.mjOBJ_ACTUATOR, a)
    dyn, gain, bias = (int(model.actuator_dyntype[a]), int(model.actuator_gaintype[a]),
                       int(model.actuator_biastype[a]))
    biasprm = np.asarray(model.actuator_biasprm[a])
    gear, k = float(model.actuator_gear[a, 0]), float(model.actuator_gainprm[a, 0])
    torque_like = (dyn == mujoco.mjtDyn.mjDYN_NONE and gain == mujoco.mjtGain.mjGAIN_FIXED
                   and (bias == mujoco.mjtBias.mjBIAS_NONE
                        or (bias == mujoco.mjtBias.mjBIAS_AFFINE and not biasprm.any())))
    if not torque_like:
        raise ValueError(
            f"actuator {name!r} on joint {joint!r} is not a torque actuator (dyntype "
            f"{mujoco.mjtDyn(dyn).name}, gaintype {mujoco.mjtGain(gain).name}, biastype "
            f"{mujoco.mjtBias(bias).name}, biasprm {biasprm[:3].tolist()}): the controller "
            "outputs joint torques; use a <motor> or a gain-only <general> actuator")
    if gear * k == 0.0:
        raise ValueError(f"actuator {name!r} on joint {joint!r} has gear {gear} and gain {k}: "
                         "it applies no torque")
    return 1.0 / (gear * k)


def plant_layout(model: mujoco.MjModel | None = None, robot: str = DEFAULT_ROBOT
                 ) -> PlantLayout:
    """The name map between a plant (a ``mujoco.MjModel``; None: vnqp's committed model of
    ``robot``) and vnqp's layout.

    Rules: every name in ``robot``'s joint names (:attr:`vnqp.robot.RobotSpec.joint_names`)
    must be a hinge joint of the plant
    (its qpos / qvel addresses from ``jnt_qposadr`` / ``jnt_dofadr``); the base is the
    plant's free joint (found by type; with several, the one carrying the legs); each leg
    joint is driven by exactly one actuator, found through ``actuator_trnid`` (joint
    transmission), of force ``gear · gainprm[0] · ctrl`` (a ``<motor>``, or a ``<general>``
    with fixed gain, no dynamics, no or zero bias), so ``ctrl = τ / (gear · gainprm[0])``.
    Actuators on other joints get ctrl 0. Anything else raises ValueError naming it.
    """
    model = load_model(robot) if model is None else model
    names = robot_spec(robot).joint_names
    J = mujoco.mjtObj.mjOBJ_JOINT
    joints = {_name(model, J, j): j for j in range(model.njnt)}
    ids = []
    for n in names:
        if n not in joints:
            raise ValueError(f"plant has no joint named {n!r}; joints: {list(joints)}")
        j = joints[n]
        if model.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE:
            raise ValueError(f"plant joint {n!r} is a {mujoco.mjtJoint(model.jnt_type[j]).name}"
                             ", expected a hinge")
        ids.append(j)
    base = _free_joint(model, ids[0])
    qa, da = int(model.jnt_qposadr[base]), int(model.jnt_dofadr[base])
    qpos_index = np.concatenate([np.arange(qa, qa + 7), model.jnt_qposadr[ids]]).astype(np.int32)
    qvel_index = np.concatenate([np.arange(da, da + 6), model.jnt_dofadr[ids]]).astype(np.int32)

    act_joint = np.zeros(model.nu, np.int32)
    act_scale = np.zeros(model.nu, np.float64)
    leg = {j: i for i, j in enumerate(ids)}
    driven: dict[int, list[int]] = {i: [] for i in range(12)}
    for a in range(model.nu):
        if model.actuator_trntype[a] != mujoco.mjtTrn.mjTRN_JOINT:
            continue
        i = leg.get(int(model.actuator_trnid[a, 0]))
        if i is None:
            continue
        driven[i].append(a)
        act_joint[a] = i
        act_scale[a] = _torque_scale(model, a, names[i])
    A = mujoco.mjtObj.mjOBJ_ACTUATOR
    for i, acts in driven.items():
        if not acts:
            raise ValueError(f"no actuator drives joint {names[i]!r}; actuators: "
                             f"{[_name(model, A, a) for a in range(model.nu)]}")
        if len(acts) > 1:
            raise ValueError(f"joint {names[i]!r} is driven by {len(acts)} actuators "
                             f"{[_name(model, A, a) for a in acts]}; expected one")
    return PlantLayout(qpos_index, qvel_index, act_joint, act_scale,
                       np.array(model.qpos0, np.float64), int(model.nq), int(model.nv),
                       int(model.nu), _name(model, J, base))


# ----------------------------------------------------------------------------- plant check


class PlantWarning(UserWarning):
    """The plant differs from the controller's robot (:func:`plant_differences`)."""


# Tolerances of the plant check: relative for mass and torque limits, absolute [m] for the
# foot radius and foot positions (relative to the base at the standing joint angles), and
# the physics time step [s].
PLANT_TOLERANCES = {"mass": 0.02, "foot_radius": 0.001, "feet": 0.005, "torque_limit": 0.05,
                    "timestep": 1e-9}


def _base_body(model: mujoco.MjModel, robot: str) -> int:
    """The body of the plant's free joint (the base)."""
    leg = model.joint(robot_spec(robot).joint_names[0]).id
    return int(model.jnt_bodyid[_free_joint(model, leg)])


def _plant_feet(model: mujoco.MjModel, layout: PlantLayout, robot: str):
    """(radius [4], centre [4, 3] in the base frame) of each leg's foot in ``model`` at the
    robot's standing joint angles: the sphere geom of the leg's knee subtree farthest from
    the knee axis."""
    data = mujoco.MjData(model)
    q = robot_constants(robot).qpos_standing.copy()
    q[:3], q[3:7] = 0.0, (1.0, 0.0, 0.0, 0.0)
    data.qpos[:] = layout.to_plant_qpos(q)
    mujoco.mj_kinematics(model, data)
    names = robot_spec(robot).joint_names
    radii, centres = [], []
    base = _base_body(model, robot)
    R, p0 = data.xmat[base].reshape(3, 3), data.xpos[base]
    for leg in range(4):
        knee = model.joint(names[3 * leg + 2])
        body = int(knee.bodyid[0])
        sub = {body}
        for b in range(model.nbody):  # descendants of the knee's body (ids grow downwards)
            if int(model.body_parentid[b]) in sub:
                sub.add(b)
        spheres = [g for g in range(model.ngeom) if int(model.geom_bodyid[g]) in sub
                   and model.geom_type[g] == mujoco.mjtGeom.mjGEOM_SPHERE]
        if not spheres:
            return None
        anchor = data.xanchor[knee.id]
        g = max(spheres, key=lambda g: np.linalg.norm(data.geom_xpos[g] - anchor))
        radii.append(float(model.geom_size[g, 0]))
        centres.append(R.T @ (data.geom_xpos[g] - p0))
    return np.array(radii), np.array(centres)


def plant_differences(model: mujoco.MjModel, layout: PlantLayout, robot: str,
                      tolerances: dict | None = None) -> list[str]:
    """What differs between a plant and the controller's robot (vnqp's model of it) past a
    tolerance (:data:`PLANT_TOLERANCES`), one sentence per quantity: total mass, foot
    radius, foot positions relative to the base at the standing joint angles, per-joint
    torque limits (ctrlrange / forcerange through the actuator's scale) and the physics
    time step. The controller assumes vnqp's model for all of them (its estimate, QP and
    torques); a difference is not an error, but the controller was not tuned for it."""
    tol = {**PLANT_TOLERANCES, **(tolerances or {})}
    own = load_model(robot)
    c = robot_constants(robot)
    out = []
    m = float(np.sum(model.body_mass))
    if abs(m - c.mass) > tol["mass"] * c.mass:
        out.append(f"total mass {m:.4g} kg is {100 * (m - c.mass) / c.mass:+.1f} % from the "
                   f"controller's {robot} ({c.mass:.4g} kg; tolerance "
                   f"{100 * tol['mass']:g} %)")
    feet = _plant_feet(model, layout, robot)
    mine = _plant_feet(own, plant_layout(own, robot), robot)
    if feet is None:
        out.append("foot geometry: no sphere geom on a leg's knee subtree (the controller "
                   f"assumes {robot}'s sphere feet of radius {c.foot_radius:.4g} m)")
    else:
        dr = np.abs(feet[0] - mine[0]).max()
        if dr > tol["foot_radius"]:
            out.append(f"foot radius {feet[0].round(4).tolist()} m differs from the "
                       f"controller's {mine[0][0]:.4g} m by up to {1e3 * dr:.1f} mm (tolerance "
                       f"{1e3 * tol['foot_radius']:g} mm)")
        dp = np.linalg.norm(feet[1] - mine[1], axis=-1).max()
        if dp > tol["feet"]:
            out.append(f"foot positions (relative to the base at the standing joint angles) "
                       f"differ from the controller's by up to {1e3 * dp:.1f} mm (tolerance "
                       f"{1e3 * tol['feet']:g} mm)")
    limits = np.full(12, np.inf)
    for a in range(model.nu):
        if layout.act_scale[a] == 0:
            continue
        j = int(layout.act_joint[a])
        if model.actuator_ctrllimited[a]:
            limits[j] = min(limits[j], np.abs(model.actuator_ctrlrange[a]).min()
                            / layout.act_scale[a])
        if model.actuator_forcelimited[a]:
            gear = float(model.actuator_gear[a, 0])
            limits[j] = min(limits[j], np.abs(model.actuator_forcerange[a]).min() * abs(gear))
    rel = np.abs(limits - c.torque_limit) / c.torque_limit
    if np.any(rel > tol["torque_limit"]):
        names = robot_spec(robot).joint_names
        bad = [f"{names[j]} {limits[j]:.4g} N m" for j in np.nonzero(rel > tol["torque_limit"])[0]]
        out.append(f"actuator torque limits differ from the controller's "
                   f"({c.torque_limit.round(4).tolist()[:3]} N m per leg) by more than "
                   f"{100 * tol['torque_limit']:g} %: {', '.join(bad)}")
    dt, dt0 = float(model.opt.timestep), float(own.opt.timestep)
    if abs(dt - dt0) > tol["timestep"]:
        out.append(f"time step {dt:g} s differs from the controller's model ({dt0:g} s)")
    return out


def standing_qpos(model: mujoco.MjModel, layout: PlantLayout, robot: str,
                  floor: float = 0.0) -> np.ndarray:
    """[nq] the robot's standing pose in the plant's layout with the base raised or lowered
    so that the plant's lowest foot sphere touches ``floor`` [m] (the plant's own foot
    geometry: :func:`_plant_feet`); vnqp's keyframe as is where its feet are within 1 µm
    of the floor (vnqp's own models)."""
    q = robot_constants(robot).qpos_standing.copy()
    feet = _plant_feet(model, layout, robot)
    if feet is None:
        return layout.to_plant_qpos(q)
    data = mujoco.MjData(model)
    data.qpos[:] = layout.to_plant_qpos(q)
    mujoco.mj_kinematics(model, data)
    base = _base_body(model, robot)
    R, p0 = data.xmat[base].reshape(3, 3), data.xpos[base]
    low = min(float((p0 + R @ c)[2]) - r for r, c in zip(*feet, strict=True))
    if abs(low - floor) > 1e-6:
        q[2] += floor - low
    return layout.to_plant_qpos(q)


# ----------------------------------------------------------------------------- controller


def _arr(a):
    """Lists and tuples as float64 numpy arrays (a jit signature of their own otherwise)."""
    return np.asarray(a, np.float64) if isinstance(a, (list, tuple)) else a


class CommandWarning(UserWarning):
    """A command outside the range the controller's ValueNet was trained for."""


class State(NamedTuple):
    """The public controller's state (one robot; batched: ``ctrl`` with a leading axis,
    ``step`` shared). ctrl: :class:`vnqp.sim.controller.ControllerState`; step: [] int32
    control steps taken (the value source's hold counter)."""

    ctrl: ControllerState
    step: jax.Array


class Info(NamedTuple):
    """What one step computed (one robot). Measured: only the plant's qpos / qvel (base pose
    and velocity, joint angles and rates); ``x``, ``foot_pos`` and ``leg_bias`` are the
    model's estimate from them (vnqp's model of the robot: its masses, inertia and feet,
    not the plant's); ``forces`` assume the model's mass and friction (``ControllerConfig.
    mu``) and rigid ground.

    x [12] the estimate [c, rpy ZYX, ċ, ω world]; contact [4] bool planned stance flags
    (FL, FR, HL, HR); forces [4, 3] the QP's ground-reaction forces (world, ground on
    foot) [N]; qp_status [] int32 (:class:`vnqp.qp.QPStatus` bits; 0: solved); tau [12]
    joint torques in the robot's joint order [N m] (after the ±torque-limit clip); saturated [12]
    bool (clipped); foot_pos [4, 3] foot centres, foot_des [4, 3] their impedance targets
    (world) [m]; leg_bias [12] the leg joints' bias forces used (gravity + Coriolis at the
    given state, joint order) [N m]; v_follow [2] the command followed (ramped).
    """

    x: jax.Array
    contact: jax.Array
    forces: jax.Array
    qp_status: jax.Array
    tau: jax.Array
    saturated: jax.Array
    foot_pos: jax.Array
    foot_des: jax.Array
    leg_bias: jax.Array
    v_follow: jax.Array


def problem_settings(problem: dict):
    """(gait, OCP settings) recorded in a checkpoint's ``problem`` dict
    (:func:`vnqp.ocp.configs_from_record`; ``ocp.robot`` is the net's robot)."""
    from vnqp.ocp.config import configs_from_record

    gait, ocp = configs_from_record(problem)
    return gait.validate().gait(), ocp.validate()


class Controller:
    """ValueNetQP for a plant given as a MuJoCo model (module docstring).

    Holds structure only (parameters, the value source, the internal MJX model, the name
    map); the state is the :class:`State` pytree passed in and out.

    Attributes:
      params: :class:`vnqp.sim.controller.ControllerParams`. source: the value source.
      layout: :class:`PlantLayout`. model: the internal :class:`vnqp.sim.mjx_plant.MJXPlant`.
      dt: control period [s]; the caller steps the plant ``dt`` between calls.
      standing_qpos: [nq] the robot's standing pose in the plant's qpos layout, the base at
        the height that puts the plant's own feet on the floor (:func:`standing_qpos`;
        read-only).
      plant_differences: what the plant check found (:func:`plant_differences`; each one
        also a :class:`PlantWarning` at construction; empty for vnqp's own model).
      init, step: :meth:`init_fn`, :meth:`step_fn` jitted (one robot; the compiled functions
        are ``init_jit``, ``step_jit``).
      init_batch, step_batch: the same for B robots (qpos [B, nq], qvel [B, nv], v_cmd
        [B, 2]; u [B, nu], Info fields [B, ...]); the step counter stays shared (unbatched),
        so a held value source is a real branch.
      estimate: jitted :meth:`estimate_fn`. stand: jitted :meth:`stand_fn` (the settle
        phase before ``init``).
      step_fn, init_fn: the pure functions (jit / vmap them as you like; under a plain
        ``jax.vmap(step_fn)`` the counter is batched and a held source's branch becomes a
        select: the same numbers, both branches computed).
      problem: the checkpoint's recorded gait / OCP settings (None if built by hand).
      robot: the robot's name (:data:`vnqp.robot.ROBOTS`).
      max_speed: the largest command speed [m/s] the net was trained for (the gait's,
        :data:`vnqp.gait.gaits.MAX_SPEED`, unless given; inf for a hand-built controller
        of no recorded gait); ``init`` / ``step`` warn above it (:class:`CommandWarning`).
    """

    def __init__(self, params: ControllerParams, source: ValueSource,
                 plant: mujoco.MjModel | None = None, *, problem: dict | None = None,
                 robot: str = DEFAULT_ROBOT, max_speed: float | None = None):
        from vnqp.gait.gaits import MAX_SPEED
        from vnqp.sim.mjx_plant import load_mjx_model

        self.params = params
        self.source = source
        self.problem = problem
        self.robot = robot
        gait = (problem or {}).get("gait_name")
        self.max_speed = float(max_speed if max_speed is not None
                               else MAX_SPEED.get(gait, float("inf")))
        self._last_command = (None, None)  # (the last immutable command, as passed on)
        self.layout = plant_layout(plant, robot)
        self.model = load_mjx_model(robot=robot)  # kinematics, inertia, bias forces
        self.dtype = self.model.mx.body_mass.dtype
        lay = self.layout
        self._qpos_index = jnp.asarray(lay.qpos_index)
        self._qvel_index = jnp.asarray(lay.qvel_index)
        self._act_joint = jnp.asarray(lay.act_joint)
        self._act_scale = jnp.asarray(lay.act_scale, self.dtype)
        own = plant is None
        self.plant_differences = [] if own else plant_differences(plant, lay, robot)
        for line in self.plant_differences:
            warnings.warn(f"plant check: {line}", PlantWarning, stacklevel=3)
        self.standing_qpos = (lay.to_plant_qpos(robot_constants(robot).qpos_standing) if own
                              else standing_qpos(plant, lay, robot))
        self.standing_qpos.flags.writeable = False
        self.init_jit = jax.jit(self.init_fn)
        self.step_jit = jax.jit(self.step_fn)
        batched = State(0, None)
        self.init_batch_jit = jax.jit(self._init_batch_fn)
        self.step_batch_jit = jax.jit(jax.vmap(self.step_fn, in_axes=(batched, 0, 0, 0),
                                               out_axes=(batched, 0, 0)))
        self.estimate = jax.jit(self.estimate_fn)
        self.stand_jit = jax.jit(self.stand_fn)

    @classmethod
    def load(cls, gait: str, *, checkpoint: str | Path | None = None,
             plant: mujoco.MjModel | None = None,
             config: ControllerConfig | None = None,
             robot: str | None = None) -> Controller:
        """The controller of ``gait`` with a ValueNet checkpoint (None: ``robot``'s committed
        one, :func:`vnqp.valuenet.committed.committed_checkpoint`). The gait, OCP settings
        and robot come from the checkpoint's recorded ``problem`` (it must record one, for
        this gait; ``robot``, if given, must be the checkpoint's), the controller's from
        ``config`` (None: ``ControllerConfig()``; its gains None: the robot's).
        ``plant``: the ``mujoco.MjModel`` whose qpos / qvel / ctrl the controller reads and
        writes (None: vnqp's committed model of the robot)."""
        from vnqp.sim.sources import held, valuenet_source
        from vnqp.valuenet import load_checkpoint
        from vnqp.valuenet.committed import committed_checkpoint

        path = Path(committed_checkpoint(gait, robot or DEFAULT_ROBOT) if checkpoint is None
                    else checkpoint)
        ckpt = load_checkpoint(str(path))
        if not ckpt.problem:
            raise ValueError(f"checkpoint {path} records no problem (gait / OCP settings); "
                             "build the controller with Controller(params, source, plant)")
        if ckpt.problem.get("gait_name") != gait:
            raise ValueError(f"checkpoint {path} is a {ckpt.problem.get('gait_name')!r} "
                             f"ValueNet, not {gait!r}")
        cfg = ControllerConfig() if config is None else config
        g, ocp = problem_settings(ckpt.problem)
        if robot is not None and robot != ocp.robot:
            raise ValueError(f"checkpoint {path} is a {ocp.robot!r} ValueNet, not {robot!r}")
        params = ctl.controller_params(cfg, g, ocp, robot_constants(ocp.robot))
        source = held(valuenet_source(ckpt.params), cfg.value_divisor)
        return cls(params, source, plant, problem=dict(ckpt.problem), robot=ocp.robot)

    @property
    def dt(self) -> float:
        return float(self.params.control_dt)

    # --- jitted entry points (lists / tuples become arrays, so they do not retrace) -------

    def init(self, qpos, qvel, v_cmd, key=None) -> State:
        """Jitted :meth:`init_fn` (one robot)."""
        return self.init_jit(_arr(qpos), _arr(qvel), self._command(v_cmd), key)

    def step(self, state: State, qpos, qvel, v_cmd) -> tuple[State, jax.Array, Info]:
        """Jitted :meth:`step_fn` (one robot): one compiled call per control step."""
        return self.step_jit(state, _arr(qpos), _arr(qvel), self._command(v_cmd))

    def init_batch(self, qpos, qvel, v_cmd, key=None) -> State:
        """Jitted batched init: qpos [B, nq], qvel [B, nv], v_cmd [B, 2]."""
        return self.init_batch_jit(_arr(qpos), _arr(qvel), self._command(v_cmd), key)

    def step_batch(self, state: State, qpos, qvel, v_cmd) -> tuple[State, jax.Array, Info]:
        """Jitted batched step (:meth:`step_fn` vmapped, the step counter shared)."""
        return self.step_batch_jit(state, _arr(qpos), _arr(qvel), self._command(v_cmd))

    def _command(self, v_cmd):
        """``v_cmd`` [..., 2] as the jitted functions take it; a :class:`CommandWarning`
        (Python's default filter shows it once per calling line) when a speed exceeds
        :attr:`max_speed`, the largest command the net was trained and evaluated for. A
        traced command (a caller's own jit) is not checked; an immutable one (a tuple, a
        JAX array) passed again as the same object is not checked again."""
        last, arr = self._last_command
        if v_cmd is last:
            return arr
        arr = _arr(v_cmd)
        if isinstance(arr, jax.core.Tracer):
            return arr
        v = np.asarray(arr)
        speed = (math.hypot(float(v[0]), float(v[1])) if v.shape == (2,)
                 else float(np.max(np.hypot(v[..., 0], v[..., 1]))))
        if not speed <= self.max_speed + 1e-9:
            warnings.warn(
                f"v_cmd {v.tolist()}: speed {speed:.3g} m/s is above ctrl.max_speed="
                f"{self.max_speed:g} m/s, the largest command this ValueNet was trained "
                "for; the controller extrapolates (vnqp-eval refuses such commands)",
                CommandWarning, stacklevel=3)
        if isinstance(v_cmd, tuple | jax.Array):
            self._last_command = (v_cmd, arr)
        return arr

    # --- pure functions ------------------------------------------------------------------

    def to_vnqp(self, qpos, qvel):
        """(q [19], v [18]) in vnqp's layout from the plant's qpos [nq], qvel [nv]."""
        qpos = jnp.asarray(qpos, self.dtype)
        qvel = jnp.asarray(qvel, self.dtype)
        return qpos[self._qpos_index], qvel[self._qvel_index]

    def estimate_fn(self, qpos, qvel) -> ctl.Estimate:
        """The controller's :class:`vnqp.sim.controller.Estimate` at the plant's state
        (qpos [nq], qvel [nv]), from vnqp's MJX model; ``leg_bias`` = ``qfrc_bias`` of the
        leg joints (joint order) at this state."""
        from mujoco import mjx

        from vnqp.sim.mjx_plant import estimate, refresh

        q, v = self.to_vnqp(qpos, qvel)
        mx = self.model.mx
        d = mjx.make_data(mx).replace(qpos=q, qvel=v)
        d = mjx.rne(mx, refresh(self.model, d))
        return estimate(self.model, d)

    STAND_KP = 8.0  # [N m/rad per kg of the robot] the settle phase's joint stiffness
    STAND_KD = 0.025  # [s] its damping as a fraction of the stiffness

    def stand_fn(self, qpos, qvel, kp=None, kd=None):
        """The settle phase's ctrl [nu] (stand, then start the gait: docs/controller.md):
        a joint PD to the standing joint angles plus the leg joints' bias forces (gravity
        and Coriolis from vnqp's model at this state), clipped to the torque limits.
        ``kp`` [N m/rad] None: :attr:`STAND_KP` × the robot's mass; ``kd`` [N m s/rad]
        None: :attr:`STAND_KD` × kp."""
        kp = self.STAND_KP * robot_constants(self.robot).mass if kp is None else kp
        kd = self.STAND_KD * kp if kd is None else kd
        q, v = self.to_vnqp(qpos, qvel)
        q_stand = jnp.asarray(robot_constants(self.robot).qpos_standing[7:], self.dtype)
        est = self.estimate_fn(qpos, qvel)
        lim = self.params.torque_limit.astype(self.dtype)
        tau = jnp.clip(kp * (q_stand - q[7:]) - kd * v[6:] + est.leg_bias, -lim, lim)
        return self.to_ctrl(tau)

    def stand(self, qpos, qvel):
        """Jitted :meth:`stand_fn` (one robot, default gains)."""
        return self.stand_jit(_arr(qpos), _arr(qvel))

    def to_ctrl(self, tau):
        """The plant's ctrl [nu] of joint torques ``tau`` [12] (joint order)."""
        return tau[self._act_joint] * self._act_scale

    def init_fn(self, qpos, qvel, v_cmd, key=None) -> State:
        """State at t = 0 from the plant's qpos [nq], qvel [nv] and the command [2] [m/s]
        (``key``: PRNG key of the controller's estimate noise, unused without noise)."""
        est = self.estimate_fn(qpos, qvel)
        key = jax.random.PRNGKey(0) if key is None else key
        cs = ctl.init(self.params, self.source, est, jnp.asarray(v_cmd, self.dtype), key)
        return State(cs, jnp.zeros((), jnp.int32))

    def step_fn(self, state: State, qpos, qvel, v_cmd) -> tuple[State, jax.Array, Info]:
        """One control step: (state, qpos [nq], qvel [nv], v_cmd [2]) → (state, u [nu], info
        :class:`Info`). ``u`` is the plant's ``ctrl``, to hold for ``dt``."""
        est = self.estimate_fn(qpos, qvel)
        cs, out = ctl.step(self.params, self.source, state.ctrl, est,
                           jnp.asarray(v_cmd, self.dtype), state.step)
        info = Info(est.x, out.contact, out.forces, out.qp_status, out.tau, out.saturated,
                    est.foot_pos, out.foot_des, est.leg_bias, out.v_follow)
        return State(cs, state.step + 1), self.to_ctrl(out.tau), info

    def _init_batch_fn(self, qpos, qvel, v_cmd, key=None) -> State:
        """Batched :meth:`init_fn`: qpos [B, nq], qvel [B, nv], v_cmd [B, 2] (``key``: one
        key, split per robot)."""
        B = qpos.shape[0]
        key = jax.random.PRNGKey(0) if key is None else key
        states = jax.vmap(self.init_fn)(qpos, qvel, v_cmd, jax.random.split(key, B))
        return State(states.ctrl, jnp.zeros((), jnp.int32))
