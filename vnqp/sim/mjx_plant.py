"""A robot (:mod:`vnqp.robot`) in MuJoCo MJX as a plant (:mod:`vnqp.sim.plants`): state
estimate from ``mjx.Data``, joint torques through the actuators, pushes through ``xfrc_applied``.

The estimate (:func:`estimate`) is exact (the paper's motion capture): whole-body CoM, base
roll/pitch/yaw, CoM velocity, world-frame base angular velocity, foot centres (sites) and
their Jacobians, and the leg joints' ``qfrc_bias`` (gravity + Coriolis) as left by the last
physics step.
"""

import copy

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from mujoco import mjx
from mujoco.mjx._src.support import contact_force

from vnqp.robot import DEFAULT_ROBOT, FOOT_GEOMS, FOOT_NAMES, FOOT_SITES, load_model
from vnqp.sim.controller import Estimate, Output


@struct.dataclass
class MJXPlant:
    """The MJX model and the indices the plant needs (static fields are plain ints).

    Attributes:
      mx: ``mjx.Model``. mj: the ``mujoco.MjModel`` it was put from (static).
      base_body: base body id. foot_bodies: [4] body ids holding the foot sites.
      foot_sites: [4] site ids. foot_contacts: per foot, the (index in MJX's contact list,
        sign) of every contact between that foot and the terrain (the floor, and any
        obstacle boxes); sign +1 where the foot is the contact's geom2 (MuJoCo's force acts
        on geom2), −1 where it is geom1. foot_radius: foot sphere radius [m].
      known: the model the state estimate uses where ``mx`` is one robot's randomised
        plant (:meth:`with_fields`): the robot's own, so that the estimate knows only what
        the robot knows (its kinematics and nominal masses, not the payload); None: ``mx``.
    """

    mx: mjx.Model
    mj: mujoco.MjModel = struct.field(pytree_node=False)
    base_body: int = struct.field(pytree_node=False)
    foot_bodies: tuple = struct.field(pytree_node=False)
    foot_sites: tuple = struct.field(pytree_node=False)
    foot_contacts: tuple = struct.field(pytree_node=False)
    foot_radius: float = struct.field(pytree_node=False)
    known: mjx.Model | None = None

    @property
    def timestep(self) -> float:
        return float(self.mj.opt.timestep)

    @property
    def mass(self) -> float:
        return float(np.sum(self.mj.body_mass))

    # --- the plant interface ---------------------------------------------------------

    def standing(self, n: int, dtype=jnp.float32):
        """(qpos [n, nq], qvel [n, nv]) at the ``standing`` keyframe, at rest."""
        q = jnp.asarray(self.mj.key("standing").qpos, dtype)
        return (jnp.broadcast_to(q, (n, self.mj.nq)), jnp.zeros((n, self.mj.nv), dtype))

    def init(self, start) -> mjx.Data:
        qpos, qvel = start
        return refresh(self, mjx.make_data(self.mx).replace(qpos=qpos, qvel=qvel))

    def observe(self, d: mjx.Data):
        own = self if self.known is None else self.replace(mx=self.known)
        d = refresh(own, d)
        return d, estimate(own, d)

    def step(self, d: mjx.Data, out: Output, push, dt: float) -> mjx.Data:
        substeps = self.substeps(dt)
        xfrc = jnp.zeros_like(d.xfrc_applied).at[self.base_body, :3].set(push)
        d = d.replace(ctrl=out.tau.astype(d.qpos.dtype), xfrc_applied=xfrc)
        return jax.lax.fori_loop(0, substeps, lambda _, dd: mjx.step(self.mx, dd), d)

    def finite(self, d: mjx.Data):
        return jnp.all(jnp.isfinite(d.qpos)) & jnp.all(jnp.isfinite(d.qvel))

    def contact_forces(self, d: mjx.Data, out: Output = None):
        return measured_foot_forces(self, d)

    def qpos(self, d: mjx.Data):
        return d.qpos

    # --- per-robot plants (vnqp.sim.scenario.ScenarioConfig) ---------------------------

    def randomized(self, draw: dict) -> dict:
        """{``mjx.Model`` field: [N, ...] numpy} of a randomised scenario's draw ({factor:
        [N]}, :meth:`vnqp.sim.scenario.ScenarioConfig.draw`); only the fields a drawn
        factor changes. ``with_fields`` applies one robot's row, :func:`randomized_model`
        the same to a ``mujoco.MjModel`` (MuJoCo C)."""
        return plant_fields(self.mj, self.base_body, draw)

    def with_fields(self, fields: dict) -> "MJXPlant":
        """This plant with one robot's model fields ({name: array}) for the physics; the
        estimate keeps the robot's own model (``known``)."""
        return self.replace(mx=self.mx.replace(**fields), known=self.mx)

    def substeps(self, dt: float) -> int:
        ratio = dt / self.timestep
        n = int(round(ratio))
        if n < 1 or abs(ratio - n) > 1e-6:
            raise ValueError(f"control_dt {dt} must be a multiple of the physics step "
                             f"{self.timestep}")
        return n


def load_mjx_model(mj: mujoco.MjModel | None = None, *, robot: str = DEFAULT_ROBOT,
                   iterations: int | None = None, ls_iterations: int | None = None,
                   foot_radius: float | None = None) -> MJXPlant:
    """``robot`` on MJX: its committed model (or ``mj``, a model of it with vnqp's names:
    the ``<leg>_foot`` geoms, ``<leg>_FOOT`` sites, the robot's base body and a ``floor``),
    with its solver options unless overridden. ``foot_radius``: None takes the robot
    constants'.

    Floating point follows JAX's default (float32; float64 under ``jax_enable_x64``).
    """
    from vnqp.robot import robot_constants, robot_spec

    base = robot_spec(robot).base_body
    mj = load_model(robot) if mj is None else copy.copy(mj)  # the caller's options stay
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
    for leg, name in zip(FOOT_NAMES, FOOT_GEOMS, strict=True):
        gid = mj.geom(name).id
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
    return MJXPlant(
        mx=mx, mj=mj, base_body=mj.body(base).id,
        foot_bodies=tuple(int(mj.site_bodyid[s]) for s in sites), foot_sites=sites,
        foot_contacts=tuple(contacts),
        foot_radius=robot_constants(robot).foot_radius if foot_radius is None else foot_radius)


def plant_fields(mj: mujoco.MjModel, base_body: int, draw: dict) -> dict:
    """The model fields of a draw ({factor: [N]}, :class:`vnqp.sim.scenario.ScenarioConfig`)
    on model ``mj`` (numpy, [N, ...] each):

    - friction: every geom's sliding friction (``geom_friction[:, 0]``);
    - payload (fraction of the total mass) at (payload_x, payload_y) from the base's CoM:
      the base's ``body_mass``, its CoM (``body_ipos``) moved to the combined CoM, its
      inertia scaled with its mass plus the two-mass parallel-axis term (in the base's
      inertia frame, taken as the body frame: the models' bases have ``body_iquat`` = 1),
      and ``body_subtreemass`` of the base and its ancestors (MuJoCo's derived constant);
    - strength: a factor on every actuator's gain (``actuator_gainprm[:, 0]``);
    - contact_softness, contact_timeconst: every geom's ``solimp[:3]`` from the model's
      towards :data:`vnqp.sim.scenario.SOFT_SOLIMP`, its ``solref[0]``;
    - damping, armature: the leg joints' ``dof_damping``, a factor on their ``dof_armature``.
    """
    from vnqp.sim.scenario import SOFT_SOLIMP

    n = len(next(iter(draw.values())))
    rep = lambda a: np.repeat(np.asarray(a, np.float64)[None], n, 0)  # noqa: E731
    out = {}
    if "friction" in draw:
        f = rep(mj.geom_friction)
        f[:, :, 0] = draw["friction"][:, None]
        out["geom_friction"] = f
    if "payload" in draw:
        b = base_body
        mb = float(mj.body_mass[b])
        m = draw["payload"] * float(np.sum(mj.body_mass))
        if np.any(mb + m <= 0.1 * mb):
            raise ValueError(f"payload {draw['payload'].min():.3f} of the mass leaves the base "
                             f"({mb:.3f} kg) without mass")
        off = np.stack([draw.get("payload_x", np.zeros(n)), draw.get("payload_y", np.zeros(n)),
                        np.zeros(n)], -1)
        mass, ipos, inertia = rep(mj.body_mass), rep(mj.body_ipos), rep(mj.body_inertia)
        mass[:, b] = mb + m
        ipos[:, b] += off * (m / (mb + m))[:, None]
        mu = mb * m / (mb + m)  # reduced mass of base + payload (negative for a lighter base)
        sq = np.sum(off ** 2, -1, keepdims=True) - off ** 2
        inertia[:, b] = inertia[:, b] * ((mb + m) / mb)[:, None] + mu[:, None] * sq
        sub = rep(mj.body_subtreemass)  # the base and its ancestors carry the payload
        k = b
        while True:
            sub[:, k] += m
            if k == 0:
                break
            k = int(mj.body_parentid[k])
        out.update(body_mass=mass, body_ipos=ipos, body_inertia=np.maximum(inertia, 1e-9),
                   body_subtreemass=sub)
    if "strength" in draw:
        g = rep(mj.actuator_gainprm)
        g[:, :, 0] *= draw["strength"][:, None]
        out["actuator_gainprm"] = g
    if "contact_softness" in draw:
        imp = rep(mj.geom_solimp)
        s = draw["contact_softness"][:, None, None]
        imp[:, :, :3] = (1 - s) * imp[:, :, :3] + s * np.asarray(SOFT_SOLIMP)
        out["geom_solimp"] = imp
    if "contact_timeconst" in draw:
        ref = rep(mj.geom_solref)
        ref[:, :, 0] = draw["contact_timeconst"][:, None]
        out["geom_solref"] = ref
    if "damping" in draw:
        dmp = rep(mj.dof_damping)
        dmp[:, 6:] = draw["damping"][:, None]
        out["dof_damping"] = dmp
    if "armature" in draw:
        arm = rep(mj.dof_armature)
        arm[:, 6:] *= draw["armature"][:, None]
        out["dof_armature"] = arm
    if "damping" in draw and mj.opt.disableflags & int(mujoco.mjtDisableBit.mjDSBL_EULERDAMP):
        # Explicit damping (vnqp's models disable MuJoCo's implicit Euler damping): stable
        # while damping · dt / inertia < 2; the joint's inertia from dof_invweight0 (at
        # qpos0) with the drawn armature. Kept below 1.
        inertia = 1.0 / mj.dof_invweight0[None, 6:] + (
            out.get("dof_armature", rep(mj.dof_armature)) - mj.dof_armature)[:, 6:]
        ratio = out["dof_damping"][:, 6:] * mj.opt.timestep / inertia
        if ratio.max() >= 1.0:
            i, j = np.unravel_index(np.argmax(ratio), ratio.shape)
            raise ValueError(
                f"damping {draw['damping'][i]:.3g} N m s/rad on a joint of inertia "
                f"{inertia[i, j]:.3g} kg m² at time step {mj.opt.timestep:g} s: damping · dt "
                f"/ inertia = {ratio[i, j]:.2f} >= 1, where MuJoCo's explicit damping goes "
                f"unstable (at 2); lower eval.scenario.damping (at most "
                f"{np.min(inertia / mj.opt.timestep):.3g} for this model)")
    return out


def randomized_model(mj: mujoco.MjModel, fields: dict, i: int) -> mujoco.MjModel:
    """A copy of ``mj`` (MuJoCo C) with robot ``i``'s row of ``fields``
    (:meth:`MJXPlant.randomized`)."""
    m = copy.copy(mj)
    for name, value in fields.items():
        getattr(m, name)[...] = np.asarray(value[i])
    return m


def refresh(plant: MJXPlant, d: mjx.Data) -> mjx.Data:
    """Kinematics, CoM positions and velocities of ``d.qpos, d.qvel`` (``mjx.step`` leaves
    them one step stale)."""
    d = mjx.kinematics(plant.mx, d)
    d = mjx.com_pos(plant.mx, d)
    return mjx.com_vel(plant.mx, d)


def quat_to_rpy(q):
    """Roll, pitch, yaw [3] (ZYX) of a unit quaternion [4] (w, x, y, z)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    roll = jnp.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = jnp.arcsin(jnp.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = jnp.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return jnp.stack([roll, pitch, yaw])


def estimate(plant: MJXPlant, d: mjx.Data) -> Estimate:
    """The controller's estimate from refreshed data (:func:`refresh`), exact (no noise).
    ``leg_bias`` is ``qfrc_bias`` of the leg joints as left by the last physics step."""
    mx, b = plant.mx, plant.base_body
    mass = mx.body_mass
    com = d.subtree_com[b]
    # cvel[k] = [ω_k; v_k at subtree_com[root]] (world); velocity of body k's CoM point:
    vel = d.cvel[:, 3:] + jnp.cross(d.cvel[:, :3], d.xipos - com)
    com_vel = jnp.sum(mass[:, None] * vel, axis=0) / jnp.sum(mass)
    omega = d.cvel[b, :3]
    x = jnp.concatenate([com, quat_to_rpy(d.xquat[b]), com_vel, omega])
    pos, vels, soles, jacs = [], [], [], []
    down = jnp.zeros(3, x.dtype).at[2].set(-plant.foot_radius)
    for i, (site, body) in enumerate(zip(plant.foot_sites, plant.foot_bodies, strict=True)):
        p = d.site_xpos[site]
        jacp, _ = mjx.jac(mx, d, p, body)  # [nv, 3]
        pos.append(p)
        vels.append(d.qvel @ jacp)
        soles.append(vels[-1] + jnp.cross(d.cvel[body, :3], down))
        jacs.append(jacp[6 + 3 * i: 9 + 3 * i].T)
    return Estimate(x, jnp.stack(pos), jnp.stack(vels), jnp.stack(soles), jnp.stack(jacs),
                    d.qfrc_bias[6:])


def measured_foot_forces(plant: MJXPlant, d: mjx.Data):
    """[4, 3] world contact force of the terrain (floor and obstacles) on each foot sphere,
    from ``d``'s last constraint solve: the sum over the foot's terrain contacts. MuJoCo's
    contact force acts on geom2 from geom1 (normal from geom1 to geom2), hence the sign
    stored with each contact (:class:`MJXPlant`)."""
    rows = [sum(sign * contact_force(plant.mx, d, i, to_world_frame=True)[:3]
                for i, sign in foot) for foot in plant.foot_contacts]
    return jnp.stack(rows)
