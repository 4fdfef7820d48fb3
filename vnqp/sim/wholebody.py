"""Whole-body controller of Solo12 on MJX (DESIGN §7, paper §"Integration of QP in whole
body control"): state estimate, swing trajectories, impedance law, one control step.

Every control step (``control_dt``, 500 Hz by default) from the simulator's data:

    estimate x = [c, rpy, ċ, ω] (whole-body CoM, base roll/pitch/yaw, CoM velocity,
    world-frame base angular velocity), optionally noisy and delayed →
    gait clock → contact, time to switch, footholds (``centroidal_loop.plan_from``: the
    dataset's pattern generator; stance feet at their measured contact points) →
    φ(x) → (g, V^vv) from a value source (every ``value_every`` steps, held between) →
    force QP (knot interval ``qp.dt`` = 0.004 s) → F [4, 3] → joint torques:

    τ_leg = J_legᵀ (P (ê − e) + D (ė̂ − ė) − F_leg)                              (1)

``e, ė`` the foot centre's world position and velocity, ``J_leg`` [3, 3] its translational
Jacobian w.r.t. the leg's three joints. ``τ = J_legᵀ f`` makes the leg push on whatever holds
the foot with ``f``; the ground then pushes back on the foot with ``−f``, so the force term
is ``−F`` for the QP's ground-reaction force ``F`` (checked against MuJoCo's contact forces
in ``tests/test_wholebody.py``). Stance legs: ``ê`` = the foot's touchdown position (light
gains); swing legs: ``ê, ė̂`` from :func:`swing_trajectory` (liftoff position → Raibert
target, 5th-order polynomial in x/y, two cubics in z through an apex).

The foot contact point used by the centroidal model (QP, φ) is the foot centre minus the
sphere radius in z, so that a standing foot sits at z = 0 as in the dataset's plans.
"""

import copy
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from mujoco import mjx

from vnqp.data.features import features
from vnqp.gait import Gait
from vnqp.gait.pattern import relax_velocity
from vnqp.qp import ForceQPParams, QPStatus, solve_force_qp
from vnqp.robot import FOOT_NAMES, FOOT_SITES, TORQUE_LIMIT, load_model, solo12_constants
from vnqp.sim.centroidal_loop import (
    ControllerState,
    ValueSource,
    init_controller,
    initial_command,
    plan_from,
    ramp_command,
)

# --- model ---------------------------------------------------------------------------------

@struct.dataclass
class SimModel:
    """The MJX model and the indices the controller needs (static fields are plain ints).

    Attributes:
      mx: ``mjx.Model``. mj: the ``mujoco.MjModel`` it was put from (static).
      base_body: base body id. foot_bodies: [4] body ids holding the foot sites.
      foot_sites: [4] site ids. foot_contacts: per foot, the (index in MJX's contact list,
        sign) of every contact between that foot and the terrain (the floor, and any
        obstacle boxes); sign +1 where the foot is the contact's geom2 (MuJoCo's force acts
        on geom2), −1 where it is geom1. foot_radius: foot sphere radius [m]. substeps: none
        here; the physics step is ``mj.opt.timestep``.
    """

    mx: mjx.Model
    mj: mujoco.MjModel = struct.field(pytree_node=False)
    base_body: int = struct.field(pytree_node=False)
    foot_bodies: tuple = struct.field(pytree_node=False)
    foot_sites: tuple = struct.field(pytree_node=False)
    foot_contacts: tuple = struct.field(pytree_node=False)
    foot_radius: float = struct.field(pytree_node=False)

    @property
    def timestep(self) -> float:
        return float(self.mj.opt.timestep)


def load_mjx_model(mj: mujoco.MjModel | None = None, *, iterations: int | None = None,
                   ls_iterations: int | None = None) -> SimModel:
    """The committed Solo12 model on MJX (its solver options unless overridden).

    Floating point follows JAX's default (float32; float64 under ``jax_enable_x64``).
    """
    mj = load_model() if mj is None else copy.copy(mj)  # the caller's options stay as they are
    if iterations is not None:
        mj.opt.iterations = iterations
    if ls_iterations is not None:
        mj.opt.ls_iterations = ls_iterations
    mx = mjx.put_model(mj)
    # MJX's contact list has a fixed layout (constants: only they survive compilation).
    geom = np.asarray(jax.jit(lambda d: mjx.collision(mx, d)._impl.contact.geom)(
        mjx.make_data(mx)))
    contacts = []
    terrain = {int(g) for g in range(mj.ngeom) if mj.geom_bodyid[g] == 0}  # static geoms
    for leg in FOOT_NAMES:
        gid = mj.geom(f"{leg}_foot").id
        rows = np.nonzero((geom == gid).any(axis=1))[0]
        pairs = []
        for r in rows:
            other = int(geom[r, 0] if geom[r, 1] == gid else geom[r, 1])
            if other not in terrain:
                raise ValueError(f"{leg}_foot has a contact with geom {other} "
                                 f"({mj.geom(other).name!r}), which is not terrain")
            pairs.append((int(r), 1.0 if geom[r, 1] == gid else -1.0))
        if mj.geom("floor").id not in {int(geom[r].sum() - gid) for r in rows}:
            raise ValueError(f"no contact between the floor and {leg}_foot in the model")
        contacts.append(tuple(pairs))
    sites = tuple(mj.site(s).id for s in FOOT_SITES)
    return SimModel(
        mx=mx, mj=mj, base_body=mj.body("base_link").id,
        foot_bodies=tuple(int(mj.site_bodyid[s]) for s in sites), foot_sites=sites,
        foot_contacts=tuple(contacts),
        foot_radius=float(mj.geom_size[mj.geom(f"{FOOT_NAMES[0]}_foot").id, 0]))


# --- state estimate ------------------------------------------------------------------------

class Kinematics(NamedTuple):
    """What the controller reads from the simulator at one instant.

    Attributes:
      x: [12] centroidal state [c, rpy, ċ, ω] (rpy ZYX: R = Rz(yaw) Ry(pitch) Rx(roll),
        yaw in (−π, π]; ω world frame).
      foot_pos: [4, 3] foot centres (sites), world. foot_vel: [4, 3] their velocities.
      sole_vel: [4, 3] velocity of the foot sphere's material point at its bottom
        (centre − r ẑ): the slip velocity of a foot on flat ground (a rolling foot has
        sole_vel = 0 while its centre moves).
      leg_jac: [4, 3, 3] ∂foot_pos_i / ∂q_leg_i (world rows, the leg's HAA/HFE/KFE columns).
      base_vel: [3] base-origin linear velocity, world.
      leg_bias: [12] ``qfrc_bias`` of the leg joints (gravity + Coriolis) as left by the
        last physics step (one physics step old; zero before the first).
    """

    x: jax.Array
    foot_pos: jax.Array
    foot_vel: jax.Array
    sole_vel: jax.Array
    leg_jac: jax.Array
    base_vel: jax.Array
    leg_bias: jax.Array


def refresh(sim: SimModel, d: mjx.Data) -> mjx.Data:
    """Position/velocity kinematics of ``d.qpos, d.qvel`` (``mjx.step`` leaves them one step
    stale): kinematics, CoM positions, CoM velocities."""
    d = mjx.kinematics(sim.mx, d)
    d = mjx.com_pos(sim.mx, d)
    return mjx.com_vel(sim.mx, d)


def quat_to_rpy(q):
    """Roll, pitch, yaw [3] (ZYX) of a unit quaternion [4] (w, x, y, z)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    roll = jnp.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = jnp.arcsin(jnp.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = jnp.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return jnp.stack([roll, pitch, yaw])


def estimate(sim: SimModel, d: mjx.Data) -> Kinematics:
    """State estimate from refreshed data (:func:`refresh`), exact (no noise)."""
    mx, b = sim.mx, sim.base_body
    mass = mx.body_mass
    com = d.subtree_com[b]
    # cvel[k] = [ω_k; v_k at subtree_com[root]] (world); velocity of body k's CoM point:
    vel = d.cvel[:, 3:] + jnp.cross(d.cvel[:, :3], d.xipos - com)
    com_vel = jnp.sum(mass[:, None] * vel, axis=0) / jnp.sum(mass)
    omega = d.cvel[b, :3]
    x = jnp.concatenate([com, quat_to_rpy(d.xquat[b]), com_vel, omega])
    pos, vels, soles, jacs = [], [], [], []
    down = jnp.zeros(3, x.dtype).at[2].set(-sim.foot_radius)
    for i, (site, body) in enumerate(zip(sim.foot_sites, sim.foot_bodies, strict=True)):
        p = d.site_xpos[site]
        jacp, _ = mjx.jac(mx, d, p, body)  # [nv, 3]
        pos.append(p)
        vels.append(d.qvel @ jacp)
        soles.append(vels[-1] + jnp.cross(d.cvel[body, :3], down))
        jacs.append(jacp[6 + 3 * i: 9 + 3 * i].T)
    return Kinematics(x, jnp.stack(pos), jnp.stack(vels), jnp.stack(soles), jnp.stack(jacs),
                      d.qvel[:3], d.qfrc_bias[6:])


# --- swing trajectory ----------------------------------------------------------------------

def _quintic(s):
    """10s³ − 15s⁴ + 6s⁵ and its derivative w.r.t. s (zero vel/acc at s = 0, 1)."""
    s2 = s * s
    return s2 * s * (10 - 15 * s + 6 * s2), 30 * s2 * (1 - 2 * s + s2)


def _cubic(u):
    """3u² − 2u³ and its derivative (zero slope at u = 0, 1)."""
    return u * u * (3 - 2 * u), 6 * u * (1 - u)


def swing_trajectory(p0, pf, s, duration, apex_height):
    """Swing-foot position and velocity [3] at normalised time ``s`` ∈ [0, 1].

    p0 [3] liftoff position, pf [3] touchdown target, duration [s] of the swing.
    x/y: ``p0 + (pf − p0)(10s³ − 15s⁴ + 6s⁵)``; z: a cubic from ``p0_z`` to the apex
    ``max(p0_z, pf_z) + apex_height`` over s ∈ [0, ½], another from the apex to ``pf_z``
    over [½, 1], each with zero vertical velocity at its ends.
    """
    s = jnp.clip(s, 0.0, 1.0)
    b, db = _quintic(s)
    xy = p0[:2] + (pf[:2] - p0[:2]) * b
    vxy = (pf[:2] - p0[:2]) * db / duration
    apex = jnp.maximum(p0[2], pf[2]) + apex_height
    first = s < 0.5
    u = jnp.where(first, 2 * s, 2 * s - 1)
    c, dc = _cubic(u)
    z_from = jnp.where(first, p0[2], apex)
    z_to = jnp.where(first, apex, pf[2])
    z = z_from + (z_to - z_from) * c
    vz = (z_to - z_from) * dc * 2 / duration
    return jnp.append(xy, z), jnp.append(vxy, vz)


# --- impedance law -------------------------------------------------------------------------

class LegTorques(NamedTuple):
    """tau [12] clipped joint torques; saturated [12] bool (|τ| was above the limit)."""

    tau: jax.Array
    saturated: jax.Array


def leg_torques(leg_jac, foot_pos, foot_vel, des_pos, des_vel, forces, kp, kd,
                torque_limit, bias=0.0) -> LegTorques:
    """Eq. (1) for the four legs, plus ``bias`` [12] (or 0). leg_jac [4, 3, 3]; foot_pos,
    foot_vel, des_pos, des_vel, forces (ground on foot) [4, 3]; kp, kd scalars or [4]."""
    kp = jnp.broadcast_to(kp, (4,))[:, None]
    kd = jnp.broadcast_to(kd, (4,))[:, None]
    f = kp * (des_pos - foot_pos) + kd * (des_vel - foot_vel) - forces
    tau = jnp.einsum("lij,li->lj", leg_jac, f).reshape(12) + bias
    return LegTorques(jnp.clip(tau, -torque_limit, torque_limit),
                      jnp.abs(tau) > torque_limit)


# --- controller ----------------------------------------------------------------------------

@struct.dataclass
class WholeBodyParams:
    """Controller hyperparameters (a pytree; the shape-setting ones are static).

    Attributes:
      qp: force-QP parameters (``qp.constrained = False``: unconstrained closed form).
      kp_swing, kd_swing: swing-foot impedance [N/m], [N s/m] (world frame).
      kp_stance, kd_stance: impedance of a stance foot to its touchdown position.
      rolling_anchor: that position moves with the foot sphere's rolling (the stance
        impedance acts on slip alone); False: a fixed spring to the touchdown centre, which
        pushes the robot along its motion by k_p r Δθ (the lateral overshoot of trot).
      apex_height: swing apex above max(liftoff z, touchdown z) [m].
      torque_limit: joint torque bound [N m]; torques are clipped to it.
      bias_compensation: add the leg joints' ``qfrc_bias`` (gravity + Coriolis) to (1), so
        that a static stance foot's ground force is the commanded one, not that plus the
        leg's own weight.
      command_accel: rate limit of the command the controller follows [m/s²] (static; 0:
        a step): :func:`vnqp.sim.centroidal_loop.ramp_command` from the initial velocity.
      control_dt: control period [s] (static); a multiple of the physics step.
      value_every: the value source runs every k control steps, held between (static).
      noise_std: std of additive Gaussian noise on the estimate, scalar or [12] (static
        zero: no noise). latency: estimate delay in control steps (static).
    """

    qp: ForceQPParams = struct.field(default_factory=ForceQPParams)
    kp_swing: float = 400.0
    kd_swing: float = 8.0
    kp_stance: float = 50.0
    kd_stance: float = 6.0
    apex_height: float = 0.05
    torque_limit: float = TORQUE_LIMIT
    bias_compensation: bool = struct.field(pytree_node=False, default=True)
    rolling_anchor: bool = struct.field(pytree_node=False, default=True)
    command_accel: float = struct.field(pytree_node=False, default=0.0)
    control_dt: float = struct.field(pytree_node=False, default=0.002)
    value_every: int = struct.field(pytree_node=False, default=1)
    noise_std: float | tuple = struct.field(pytree_node=False, default=0.0)
    latency: int = struct.field(pytree_node=False, default=0)


class WholeBodyState(NamedTuple):
    """Controller state of one robot.

    Attributes:
      cl: the centroidal controller's :class:`ControllerState` (time, planned velocity,
        footholds, contact flags, command, value-source aux).
      liftoff: [4, 3] foot centre at the last liftoff. anchor: [4, 3] stance target for the
        next step: the centre at the last touchdown, moved by the foot's rolling since.
      g: [6], Vvv: [6, 6] last value prediction (held between evaluations).
      history: [latency + 1, 12] past estimates, newest first. yaw: [] unwrapped yaw.
      key: PRNG key (noise).
    """

    cl: ControllerState
    liftoff: jax.Array
    anchor: jax.Array
    g: jax.Array
    Vvv: jax.Array
    history: jax.Array
    yaw: jax.Array
    key: jax.Array


class StepInfo(NamedTuple):
    """One control step's outputs: tau [12], saturated [12], forces [4, 3] (QP), qp_status
    [], contact [4], foot_des [4, 3], g [6], Vvv [6, 6], x [12] (the estimate used); and
    what the value source saw besides x: phi [F], clock [] (gait time), vel_plan [3],
    plan_feet [4, 3] (stance contact points / next footholds), v_follow [2] (the command it
    followed: the scenario's, ramped) — enough to re-pose its BoxDDP problem
    (:func:`vnqp.data.dagger.label_states`)."""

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


def _unwrap(yaw, prev):
    return prev + jnp.mod(yaw - prev + jnp.pi, 2 * jnp.pi) - jnp.pi


def _contact_points(foot_pos, radius):
    return foot_pos.at[:, 2].add(-radius)


def init_wholebody(sim: SimModel, gait: Gait, kin: Kinematics, v_cmd, shoulders,
                   params: WholeBodyParams, key, aux=None) -> WholeBodyState:
    """Controller state at t = 0 from the initial kinematics (one robot)."""
    x = kin.x
    cl = init_controller(gait, x, initial_command(x, v_cmd, params.command_accel), shoulders,
                         aux)
    feet = jnp.where(cl.contact[:, None], _contact_points(kin.foot_pos, sim.foot_radius),
                     cl.feet)
    cl = cl._replace(feet=feet)
    return WholeBodyState(cl, kin.foot_pos, kin.foot_pos, jnp.zeros(6, x.dtype),
                          jnp.eye(6, dtype=x.dtype),
                          jnp.broadcast_to(x, (params.latency + 1, 12)), x[5], key)


def controller_step(sim: SimModel, gait: Gait, shoulders, source: ValueSource,
                    params: WholeBodyParams, kin: Kinematics, ws: WholeBodyState, v_cmd,
                    step) -> tuple[WholeBodyState, StepInfo]:
    """One control step of one robot. ``step`` is the control-step index; keep it unbatched
    under ``vmap`` so that the held value source is a real ``lax.cond``."""
    dtype = kin.x.dtype
    v_cmd = ramp_command(ws.cl.v_cmd, jnp.asarray(v_cmd, dtype), params.command_accel,
                         params.control_dt)
    cs = ws.cl._replace(v_cmd=v_cmd)
    # Estimate: unwrap yaw, add noise, delay.
    yaw = _unwrap(kin.x[5], ws.yaw)
    x_now = kin.x.at[5].set(yaw)
    key, sub = jax.random.split(ws.key)
    if np.any(np.asarray(params.noise_std) != 0):
        x_now = x_now + jnp.asarray(params.noise_std, dtype) * jax.random.normal(sub, (12,), dtype)
    history = jnp.concatenate([x_now[None], ws.history[:-1]], axis=0)
    x = history[-1]

    # Gait clock and footholds (stance feet: measured contact points).
    measured = _contact_points(kin.foot_pos, sim.foot_radius)
    plan = plan_from(gait, x, cs._replace(feet=measured), shoulders, 1)
    contact, to_switch, feet = plan.contact[0], plan.time_to_switch[0], plan.foot_pos[0]
    phi = features(x, feet, contact, cs.v_cmd, to_switch)
    cs_src = cs._replace(feet=feet, contact=contact)

    def fresh():
        g, Vvv, aux = source(x, phi, cs_src)
        return g.astype(dtype), Vvv.astype(dtype), aux

    if params.value_every == 1:
        g, Vvv, aux = fresh()
    else:
        g, Vvv, aux = jax.lax.cond(step % params.value_every == 0, fresh,
                                   lambda: (ws.g, ws.Vvv, cs.aux))
    res = solve_force_qp(g, Vvv, x[6:12], x[:3], feet, contact, params.qp)
    forces = res.forces.reshape(4, 3).astype(dtype)

    # Impedance targets: stance → touchdown position; swing → trajectory to the target.
    liftoff = jnp.where((ws.cl.contact & ~contact)[:, None], kin.foot_pos, ws.liftoff)
    anchor = jnp.where((~ws.cl.contact & contact)[:, None], kin.foot_pos, ws.anchor)
    t_swing = (1.0 - gait.stance_fraction) * gait.cycle
    s = 1.0 - to_switch / t_swing
    target = feet.at[:, 2].add(sim.foot_radius)
    swing_pos, swing_vel = jax.vmap(swing_trajectory, in_axes=(0, 0, 0, None, None))(
        liftoff, target, s, t_swing, params.apex_height)
    c3 = contact[:, None]
    des_pos = jnp.where(c3, anchor, swing_pos)
    # Rolling: the centre's velocity minus the sole's slip velocity (0 without rolling_anchor).
    rolling = kin.foot_vel - kin.sole_vel if params.rolling_anchor else jnp.zeros_like(
        kin.foot_vel)
    des_vel = jnp.where(c3, rolling, swing_vel)
    kp = jnp.where(contact, params.kp_stance, params.kp_swing)
    kd = jnp.where(contact, params.kd_stance, params.kd_swing)
    lt = leg_torques(kin.leg_jac, kin.foot_pos, kin.foot_vel, des_pos, des_vel, forces, kp, kd,
                     params.torque_limit, kin.leg_bias if params.bias_compensation else 0.0)
    bad = (res.status & int(QPStatus.NONFINITE_INPUT)) != 0
    tau = jnp.where(bad | ~jnp.all(jnp.isfinite(lt.tau)), 0.0, lt.tau)

    cl = ControllerState(cs.t + params.control_dt,
                         relax_velocity(cs.vel_plan, jnp.zeros(3, dtype).at[:2].set(cs.v_cmd),
                                        params.control_dt),
                         feet, contact, cs.v_cmd, aux)
    # A stance foot's target moves with the rolling, so that the stance impedance resists
    # slip only: a spring to the touchdown centre pushes along the motion by k_p r Δθ.
    anchor = anchor + params.control_dt * rolling
    new = WholeBodyState(cl, liftoff, anchor, g, Vvv, history, yaw, key)
    return new, StepInfo(tau, lt.saturated, forces, res.status, contact, des_pos, g, Vvv, x,
                         phi, cs.t, cs.vel_plan, feet, cs.v_cmd)


# --- a value source that needs no trained net -----------------------------------------------

def tracking_source(*, com_height: float | None = None, kv: float = 5.0, kp_z: float = 100.0,
                    kd_z: float = 20.0, kp_att: float = 100.0, kd_att: float = 20.0,
                    scale: float = 1e5, angular_weight: float = 1.0, dt: float = 0.004,
                    mass=None, inertia=None) -> ValueSource:
    """A hand-made value for debugging and benchmarks: ``V(v') = ½ s (v' − v*)ᵀ W (v' − v*)``
    with ``W = blockdiag(m I₃, w_ang I)`` (the kinetic-energy metric for ``w_ang = 1``) and
    ``v* = v + dt a*``, the velocity after one knot of PD accelerations:
    ``a*_xy = k_v (v_cmd − ċ_xy)``, ``a*_z = k_pz (h − c_z) − k_dz ċ_z``,
    ``α̇* = −k_p,att rpy − k_d,att ω``. Returns ``g = −s W v*``, ``V^vv = s W``; the aux is
    passed through.
    """
    robot = solo12_constants()
    h = 0.21 if com_height is None else com_height
    m = robot.mass if mass is None else mass
    inertia = robot.inertia if inertia is None else inertia
    W = scale * jnp.asarray(np.block([[m * np.eye(3), np.zeros((3, 3))],
                                      [np.zeros((3, 3)), angular_weight * np.asarray(inertia)]]))

    def source(x, phi, cs):
        dtype = x.dtype
        v = x[6:12]
        a_lin = jnp.stack([kv * (cs.v_cmd[0] - x[6]), kv * (cs.v_cmd[1] - x[7]),
                           kp_z * (h - x[2]) - kd_z * x[8]])
        a_ang = -kp_att * x[3:6] - kd_att * x[9:12]
        v_star = v + dt * jnp.concatenate([a_lin, a_ang])
        Wd = W.astype(dtype)
        return -Wd @ v_star, Wd, cs.aux

    return source
