"""The ValueNetQP controller: one state, one ``init``, one ``step``, for every plant.

Every control step (``control_dt``) of one robot, from a plant's :class:`Estimate`:

    command ramp → estimate (yaw unwrapped, noise, latency) → gait clock and plan (contact
    flags, time to switch, footholds: stance feet at their measured contact points, swing
    feet at their next planned foothold, the dataset's pattern generator) → φ(x) →
    (g, V^vv) from a value source (:mod:`vnqp.sim.sources`; held between evaluations by
    :func:`vnqp.sim.sources.held`) → force QP (knot interval ``qp.dt``) → F [4, 3] →
    impedance law (:mod:`vnqp.sim.impedance`) → joint torques [12].

A plant that applies forces directly (the centroidal model) gives an estimate without leg
kinematics (``leg_jac`` None); the impedance law is then skipped and its outputs are zero.
A whole-body plant (a robot in MJX, MuJoCo C, the real one) applies ``Output.tau`` (joint
order FL, FR, HL, HR × abduction, hip, knee; :attr:`vnqp.robot.RobotSpec.joint_names`).

The foot contact point used by the centroidal model (QP, φ) is the foot centre minus the
sphere radius in z, so that a standing foot sits at z = 0 as in the dataset's plans.
"""

from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from vnqp.data.features import features
from vnqp.gait import Gait, contact_schedule
from vnqp.gait.pattern import raibert_foothold, relax_velocity
from vnqp.ocp.config import OCPConfig
from vnqp.qp import ForceQPParams, QPStatus, solve_force_qp
from vnqp.robot.constants import FRICTION
from vnqp.sim.impedance import leg_torques, swing_trajectory
from vnqp.sim.sources import SourceInput, ValueSource, plan_from


@struct.dataclass
class ControllerParams:
    """Controller settings (a pytree; fields that set shapes or the program are static).

    Attributes:
      gait: the gait (static). qp: force-QP parameters (``qp.dt``: the OCP's knot interval).
      shoulders: [4, 3] neutral footholds relative to the CoM (the robot's nominal feet).
      foot_radius: foot sphere radius [m] (static; from the robot constants).
      kp_swing, kd_swing: swing-foot impedance [N/m], [N s/m] (world frame).
      kp_stance, kd_stance: impedance of a stance foot to its touchdown position.
      apex_height: swing apex above max(liftoff z, touchdown z) [m].
      torque_limit: [12] joint torque bounds [N m] (joint order); torques are clipped to them.
      bias_compensation: add the leg joints' bias forces (gravity + Coriolis) to the law, so
        that a static stance foot's ground force is the commanded one (static).
      rolling_anchor: a stance foot's target moves with the foot sphere's rolling, so the
        stance impedance acts on slip alone; False: a fixed spring to the touchdown centre,
        which pushes the robot along its motion by k_p r Δθ (static).
      command_accel: rate limit of the command the controller follows [m/s²] (static; 0: a
        step): :func:`ramp_command` from the initial velocity.
      control_dt: control period [s] (static).
      latency_buffer: length of the estimate delay line in control steps (static); each
        robot's delay (:class:`SensorModel`) is at most this.
      knot_dt: the pattern generator's knot interval [s] (static; the OCP's).
      plan_feedback: rate [1/s] at which the planned CoM velocity is pulled to the measured
        one (static; 0: off).
    """

    gait: Gait = struct.field(pytree_node=False)
    qp: ForceQPParams = struct.field(default_factory=ForceQPParams)
    shoulders: jax.Array = None
    foot_radius: float = struct.field(pytree_node=False, default=0.0)
    kp_swing: float = 400.0
    kd_swing: float = 8.0
    kp_stance: float = 50.0
    kd_stance: float = 6.0
    apex_height: float = 0.05
    torque_limit: jax.Array = None
    bias_compensation: bool = struct.field(pytree_node=False, default=True)
    rolling_anchor: bool = struct.field(pytree_node=False, default=True)
    command_accel: float = struct.field(pytree_node=False, default=0.0)
    control_dt: float = struct.field(pytree_node=False, default=0.002)
    latency_buffer: int = struct.field(pytree_node=False, default=0)
    knot_dt: float = struct.field(pytree_node=False, default=OCPConfig().dt)
    plan_feedback: float = struct.field(pytree_node=False, default=0.0)


GAIN_FIELDS = ("kp_swing", "kd_swing", "kp_stance", "kd_stance", "apex_height")


@dataclass
class ControllerConfig:
    """The controller's settings (JAX-free; :func:`controller_params` builds the runtime
    :class:`ControllerParams` from it, the gait, the OCP settings and the robot).

    Attributes:
      control_hz: control rate [Hz]. value_divisor: the value source runs every k-th control
        step and is held in between (at 500 Hz: 1, 2, 4, 8, 16 give 500 … 31.25 Hz).
      command_accel: the followed command ramps from the initial velocity at this rate
        [m/s²] (0: steps). constrained: the QP's friction / unilateral / fz bounds.
      qp_solver: force-QP solver (:data:`vnqp.qp.SOLVERS`; None: the QP's default).
      mu: friction coefficient the QP assumes (default: the ground's,
        :data:`vnqp.robot.FRICTION`). psd_floor: eigenvalue floor of the PSD projection.
      kp_swing … apex_height, bias_compensation, rolling_anchor: :class:`ControllerParams`;
        the gains and apex None: the robot's (:attr:`vnqp.robot.RobotSpec.gains`).
      latency_buffer: delay-line length in control steps (the largest latency a scenario
        may ask for without recompiling).
      friction_faces: faces of the QP's friction pyramid (:attr:`vnqp.qp.ForceQPParams.
        faces`; 4: the paper's ``|F_x|, |F_y| ≤ μ F_z``, which lets a diagonal force reach
        √2 μ F_z; more faces: closer to the cone ``‖F_xy‖ ≤ μ F_z``; default 8).
      plan_feedback: rate [1/s] at which the pattern generator's planned CoM velocity
        ``ċ_plan`` (which places the footholds, DESIGN §2) is pulled towards the measured
        velocity every control step, before it relaxes towards the command (0: off, the
        dataset's open-loop ``ċ_plan``, the paper's controller): a push or a drift then
        moves the next footholds with the velocity it caused (Raibert's feedback), where
        the open-loop plan places them for the velocity planned. Default 500 (at 500 Hz:
        the measured velocity itself).

    The defaults of the last two are the robust settings of docs/robustness.md; the paper's
    controller is ``friction_faces=4, plan_feedback=0``.
    """

    control_hz: float = 500.0
    value_divisor: int = 1
    command_accel: float = 1.5
    constrained: bool = True
    qp_solver: str | None = None
    mu: float = FRICTION
    psd_floor: float = 1e-6
    kp_swing: float | None = None
    kd_swing: float | None = None
    kp_stance: float | None = None
    kd_stance: float | None = None
    apex_height: float | None = None
    bias_compensation: bool = True
    rolling_anchor: bool = True
    latency_buffer: int = 0
    friction_faces: int = 8
    plan_feedback: float = 500.0

    def gains(self, robot: str) -> dict:
        """``kp_swing, kd_swing, kp_stance, kd_stance, apex_height``: these settings where
        given, else ``robot``'s defaults (:attr:`vnqp.robot.RobotSpec.gains`)."""
        from vnqp.robot import robot_spec

        own = robot_spec(robot).gains
        return {k: own[k] if getattr(self, k) is None else getattr(self, k) for k in GAIN_FIELDS}

    @property
    def control_dt(self) -> float:
        return 1.0 / self.control_hz

    def validate(self, prefix: str = "") -> "ControllerConfig":
        """Raise ValueError naming the first bad field (``<prefix><name>``; the Hydra apps
        pass ``eval.controller.``)."""
        from vnqp.qp import SOLVERS
        from vnqp.qp.force_qp import check_solver

        def bad(name, want):
            return ValueError(f"{prefix}{name} must be {want}, got {getattr(self, name)!r}")

        for name in ("control_hz", "mu", "psd_floor"):
            if not getattr(self, name) > 0:
                raise bad(name, "> 0")
        if self.value_divisor < 1:
            raise bad("value_divisor", ">= 1")
        if not self.command_accel >= 0:
            raise bad("command_accel", ">= 0 (0: steps)")
        if self.latency_buffer < 0:
            raise bad("latency_buffer", ">= 0")
        if self.friction_faces < 4 or self.friction_faces % 2:
            raise bad("friction_faces", "an even integer >= 4")
        if not self.plan_feedback >= 0:
            raise bad("plan_feedback", ">= 0 [1/s] (0: off)")
        if self.qp_solver is not None and self.qp_solver not in SOLVERS:
            raise bad("qp_solver", f"one of {SOLVERS} or None")
        if self.qp_solver is not None:
            try:
                check_solver(self.qp_solver, self.friction_faces if self.constrained else None)
            except ValueError as e:
                raise ValueError(f"{prefix}qp_solver={self.qp_solver} with {prefix}"
                                 f"friction_faces={self.friction_faces}: {e}") from None
        for name in GAIN_FIELDS:
            if getattr(self, name) is not None and not getattr(self, name) >= 0:
                raise bad(name, ">= 0 or None (the robot's)")
        return self


def controller_params(cfg: ControllerConfig, gait: Gait, ocp, robot) -> ControllerParams:
    """Runtime parameters from the controller's settings, the gait, the OCP settings
    (:class:`vnqp.ocp.OCPConfig`: the knot interval, force bound and weight the value was
    learned with) and the robot constants (:class:`vnqp.robot.RobotConstants`; its gains
    where ``cfg`` leaves them None)."""
    import numpy as np

    cfg.validate()
    qp_kw = {} if cfg.qp_solver is None else {"solver": cfg.qp_solver}
    qp = ForceQPParams(mass=robot.mass, inertia=jnp.asarray(np.asarray(robot.inertia)),
                       dt=ocp.dt, mu=cfg.mu, fz_max=ocp.fz_max, r=ocp.r,
                       psd_floor=cfg.psd_floor, constrained=cfg.constrained,
                       faces=int(cfg.friction_faces), **qp_kw)
    gait = gait._replace(offsets=tuple(float(o) for o in np.asarray(gait.offsets)))
    return ControllerParams(
        gait=gait, qp=qp, shoulders=jnp.asarray(np.asarray(robot.nominal_feet)),
        foot_radius=float(robot.foot_radius), **cfg.gains(robot.name),
        torque_limit=jnp.asarray(np.asarray(robot.torque_limit)),
        bias_compensation=cfg.bias_compensation,
        rolling_anchor=cfg.rolling_anchor, command_accel=cfg.command_accel,
        control_dt=cfg.control_dt, latency_buffer=cfg.latency_buffer, knot_dt=ocp.dt,
        plan_feedback=float(cfg.plan_feedback))


class Estimate(NamedTuple):
    """What a plant tells the controller at one instant (one robot).

    Attributes:
      x: [12] centroidal state [c, rpy, ċ, ω] (rpy ZYX; ω world frame).
      foot_pos: [4, 3] foot centres, world.
      foot_vel: [4, 3] their velocities; sole_vel: [4, 3] velocity of the foot sphere's
        material point at its bottom (the slip velocity on flat ground).
      leg_jac: [4, 3, 3] ∂foot_pos_i / ∂q_leg_i (HAA, HFE, KFE columns), or None (a plant
        that takes forces, not torques).
      leg_bias: [12] leg-joint bias forces (gravity + Coriolis) at this state, or None.
    """

    x: jax.Array
    foot_pos: jax.Array
    foot_vel: jax.Array
    sole_vel: jax.Array
    leg_jac: jax.Array | None = None
    leg_bias: jax.Array | None = None


class SensorModel(NamedTuple):
    """Per-robot estimate corruption: noise_std [12] (additive Gaussian, state units);
    delay [] int32 control steps (at most ``ControllerParams.latency_buffer``)."""

    noise_std: jax.Array
    delay: jax.Array


class ControllerState(NamedTuple):
    """Controller state of one robot.

    Attributes:
      t: [] gait clock [s]. vel_plan: [3] planned CoM velocity. feet: [4, 3] footholds
        (stance) or next footholds (swing) of the last step. contact: [4] bool, last step.
      v_cmd: [2] the command followed (ramped). aux: the value source's state.
      liftoff: [4, 3] foot centre at the last liftoff. anchor: [4, 3] stance target: the
        centre at the last touchdown, moved by the foot's rolling since.
      history: [latency_buffer + 1, 12] past estimates, newest first. yaw: [] unwrapped yaw.
      key: PRNG key (noise). sensor: :class:`SensorModel`.
    """

    t: jax.Array
    vel_plan: jax.Array
    feet: jax.Array
    contact: jax.Array
    v_cmd: jax.Array
    aux: object
    liftoff: jax.Array
    anchor: jax.Array
    history: jax.Array
    yaw: jax.Array
    key: jax.Array
    sensor: SensorModel


class Output(NamedTuple):
    """One control step's outputs (one robot).

    tau [12] joint torques (zeros without leg kinematics), saturated [12]; forces [4, 3]
    QP ground-reaction forces; qp_status [] (:class:`vnqp.qp.QPStatus`); contact [4];
    foot_des [4, 3] impedance targets; g [6], Vvv [6, 6] the value used; x [12] the
    estimate used (noisy, delayed); and what the value source saw besides x: phi [F],
    clock [] (gait time), vel_plan [3], plan_feet [4, 3] (stance contact points / next
    footholds), v_follow [2] (the command followed).
    """

    tau: jax.Array
    saturated: jax.Array
    forces: jax.Array
    qp_status: jax.Array
    contact: jax.Array
    foot_des: jax.Array
    g: jax.Array
    Vvv: jax.Array
    x: jax.Array
    phi: jax.Array
    clock: jax.Array
    vel_plan: jax.Array
    plan_feet: jax.Array
    v_follow: jax.Array


def ramp_command(prev, target, accel: float, dt: float):
    """The command a controller follows: ``prev`` [2] moved towards ``target`` [2] by at most
    ``accel · dt`` (norm of the change) [m/s², s]; ``accel = 0``: ``target`` (a step)."""
    if not accel:
        return target
    dv = target - prev
    norm = jnp.sqrt(jnp.sum(dv * dv) + 1e-18)  # smooth at dv = 0 (gradients stay finite)
    scale = jnp.minimum(1.0, accel * dt / norm)
    return prev + scale * dv


def initial_command(x0, v_cmd, accel: float):
    """The followed command at t = 0: the measured velocity ``x0[6:8]`` when ramping
    (``accel > 0``, :func:`ramp_command`), else ``v_cmd``."""
    return x0[6:8] if accel else jnp.asarray(v_cmd, x0.dtype)


def no_sensor_error(dtype=jnp.float32) -> SensorModel:
    return SensorModel(jnp.zeros(12, dtype), jnp.zeros((), jnp.int32))


def _v3(v, dtype):
    return jnp.zeros(3, dtype).at[:2].set(jnp.asarray(v, dtype)[:2])


def _unwrap(yaw, prev):
    return prev + jnp.mod(yaw - prev + jnp.pi, 2 * jnp.pi) - jnp.pi


def contact_points(params: ControllerParams, foot_pos):
    """[4, 3] contact points (sole) of foot centres ``foot_pos`` [4, 3]."""
    return foot_pos.at[:, 2].add(-params.foot_radius)


def init(params: ControllerParams, source: ValueSource, est: Estimate, v_cmd, key,
         aux0=None, sensor: SensorModel | None = None) -> ControllerState:
    """Controller state at t = 0 (one robot): planned velocity = measured horizontal
    velocity, stance feet at their measured contact points, swing feet at Raibert footholds
    from the initial CoM; ``aux0``: the source's initial state (BoxDDP: a warm start)."""
    x = est.x
    dtype = x.dtype
    v0 = initial_command(x, v_cmd, params.command_accel)
    vel = jnp.zeros(3, dtype).at[:2].set(x[6:8])
    gait = params.gait
    t_stance = gait.stance_fraction * gait.cycle
    shoulders = jnp.asarray(params.shoulders, dtype)
    feet = jax.vmap(lambda s: raibert_foothold(x[:3], vel, _v3(v0, dtype), s, t_stance))(
        shoulders).astype(dtype)
    contact0 = contact_schedule(gait, 0.0, 1, params.knot_dt).contact[0]
    feet = jnp.where(contact0[:, None], contact_points(params, est.foot_pos), feet)
    sensor = no_sensor_error(dtype) if sensor is None else sensor
    return ControllerState(
        t=jnp.zeros((), dtype), vel_plan=vel, feet=feet, contact=contact0,
        v_cmd=jnp.asarray(v0, dtype)[:2], aux=source.init(aux0, dtype),
        liftoff=est.foot_pos, anchor=est.foot_pos,
        history=jnp.broadcast_to(x, (params.latency_buffer + 1, 12)), yaw=x[5], key=key,
        sensor=sensor)


def step(params: ControllerParams, source: ValueSource, cs: ControllerState, est: Estimate,
         v_cmd, step_index) -> tuple[ControllerState, Output]:
    """One control step of one robot (module docstring). ``step_index``: the control-step
    count; keep it unbatched under ``vmap`` so that a held value source is a real branch."""
    dtype = est.x.dtype
    gait = params.gait
    dt = params.control_dt
    v_follow = ramp_command(cs.v_cmd, jnp.asarray(v_cmd, dtype), params.command_accel, dt)

    # Estimate: unwrap yaw, add noise, delay.
    yaw = _unwrap(est.x[5], cs.yaw)
    key, sub = jax.random.split(cs.key)
    x_now = est.x.at[5].set(yaw) + cs.sensor.noise_std.astype(dtype) * jax.random.normal(
        sub, (12,), dtype)
    history = jnp.concatenate([x_now[None], cs.history[:-1]], axis=0)
    x = history[jnp.minimum(cs.sensor.delay, params.latency_buffer)]

    # Gait clock and footholds (stance feet: measured contact points).
    measured = contact_points(params, est.foot_pos)
    shoulders = jnp.asarray(params.shoulders, dtype)
    vel_plan = cs.vel_plan
    if params.plan_feedback > 0:
        a = min(1.0, params.plan_feedback * dt)
        vel_plan = vel_plan + a * (_v3(x[6:8], dtype) - vel_plan)
    ctx = SourceInput(cs.t, vel_plan, measured, cs.contact, v_follow, step_index, cs.aux)
    plan = plan_from(gait, x, ctx, shoulders, 1, params.knot_dt)
    contact, to_switch, feet = plan.contact[0], plan.time_to_switch[0], plan.foot_pos[0]
    phi = features(x, feet, contact, v_follow, to_switch)
    g, Vvv, aux = source.evaluate(x, phi, ctx._replace(feet=feet, contact=contact))
    g, Vvv = g.astype(dtype), Vvv.astype(dtype)
    res = solve_force_qp(g, Vvv, x[6:12], x[:3], feet, contact, params.qp)
    forces = res.forces.reshape(4, 3).astype(dtype)

    # Impedance targets: stance → touchdown position; swing → trajectory to the target.
    liftoff = jnp.where((cs.contact & ~contact)[:, None], est.foot_pos, cs.liftoff)
    anchor = jnp.where((~cs.contact & contact)[:, None], est.foot_pos, cs.anchor)
    t_swing = (1.0 - gait.stance_fraction) * gait.cycle
    s = 1.0 - to_switch / t_swing
    target = feet.at[:, 2].add(params.foot_radius)
    swing_pos, swing_vel = jax.vmap(swing_trajectory, in_axes=(0, 0, 0, None, None))(
        liftoff, target, s, t_swing, params.apex_height)
    c3 = contact[:, None]
    des_pos = jnp.where(c3, anchor, swing_pos)
    # Rolling: the centre's velocity minus the sole's slip velocity.
    rolling = est.foot_vel - est.sole_vel if params.rolling_anchor else jnp.zeros_like(
        est.foot_vel)
    des_vel = jnp.where(c3, rolling, swing_vel)
    if est.leg_jac is None:
        tau = jnp.zeros(12, dtype)
        saturated = jnp.zeros(12, bool)
    else:
        kp = jnp.where(contact, params.kp_stance, params.kp_swing)
        kd = jnp.where(contact, params.kd_stance, params.kd_swing)
        bias = est.leg_bias if params.bias_compensation and est.leg_bias is not None else 0.0
        lt = leg_torques(est.leg_jac, est.foot_pos, est.foot_vel, des_pos, des_vel, forces,
                         kp, kd, params.torque_limit, bias)
        bad = (res.status & int(QPStatus.NONFINITE_INPUT)) != 0
        tau = jnp.where(bad | ~jnp.all(jnp.isfinite(lt.tau)), 0.0, lt.tau)
        saturated = lt.saturated

    # A stance foot's target moves with the rolling, so that the stance impedance resists
    # slip only: a spring to the touchdown centre pushes along the motion by k_p r Δθ.
    new = ControllerState(
        t=cs.t + dt, vel_plan=relax_velocity(vel_plan, _v3(v_follow, dtype), dt),
        feet=feet, contact=contact, v_cmd=v_follow, aux=aux, liftoff=liftoff,
        anchor=anchor + dt * rolling, history=history, yaw=yaw, key=key, sensor=cs.sensor)
    return new, Output(tau, saturated, forces, res.status, contact, des_pos, g, Vvv, x, phi,
                       cs.t, vel_plan, feet, v_follow)
