"""Plants: what the controller closes the loop on (:func:`vnqp.sim.rollout.rollout`).

A plant is an object with these pure functions over its own state pytree (one robot)::

    init(start) -> state              # start: one robot's row of Scenario.start
    observe(state) -> (state, Estimate)   # the controller's input at this instant
    step(state, out, push, dt) -> state   # apply Output (forces or torques) and a world
                                          # force push [3] on the base for dt seconds
    finite(state) -> bool              # False: the state left the finite numbers
    contact_forces(state) -> [4, 3]    # ground force on each foot (world)
    qpos(state) -> [nq] or None        # for logs and rendering

and ``standing(n, dtype) -> start`` (n robots at rest, standing), ``timestep`` [s] and
``mass`` [kg]. :class:`CentroidalPlant` is the centroidal model (forces applied directly at
the planned footholds); :class:`vnqp.sim.mjx_plant.MJXPlant` is a robot in MuJoCo MJX
(torques through the legs, soft contacts).
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from vnqp.dynamics import CentroidalParams, centroidal_dynamics
from vnqp.sim.controller import Estimate, Output


class CentroidalState(NamedTuple):
    """x [12] centroidal state; feet [4, 3] contact points of the feet."""

    x: jax.Array
    feet: jax.Array


class CentroidalPlant:
    """The centroidal model itself (DESIGN §1): the QP's forces act at the controller's
    footholds (stance feet stay where they touched down), a push adds ``dt · push / m`` to
    the CoM velocity. No legs, terrain or slip: the estimate has no leg kinematics, foot
    velocities are zero. ``robot``: :class:`vnqp.robot.RobotConstants`."""

    def __init__(self, robot):
        self.robot = robot
        self.mass = float(robot.mass)
        self.timestep = 0.0  # exact for any control period

    def standing(self, n: int, dtype=jnp.float32):
        """[n, 12] at rest at the robot's standing CoM height."""
        x0 = np.zeros((n, 12))
        x0[:, 2] = self.robot.com_height
        return jnp.asarray(x0, dtype)

    def init(self, x0) -> CentroidalState:
        feet = jnp.asarray(self.robot.nominal_feet, x0.dtype).at[:, :2].add(x0[None, :2])
        return CentroidalState(x0, feet.at[:, 2].set(0.0))

    def observe(self, s: CentroidalState):
        centre = s.feet.at[:, 2].add(self.robot.foot_radius)
        zero = jnp.zeros((4, 3), s.x.dtype)
        return s, Estimate(s.x, centre, zero, zero)

    def step(self, s: CentroidalState, out: Output, push, dt: float) -> CentroidalState:
        dtype = s.x.dtype
        p = CentroidalParams(jnp.asarray(self.mass, dtype),
                             jnp.linalg.inv(jnp.asarray(self.robot.inertia, dtype)),
                             out.plan_feet, dt)
        x = centroidal_dynamics(s.x, out.forces.reshape(12).astype(dtype), p)
        x = x.at[6:9].add(dt * push / self.mass)
        return CentroidalState(x, out.plan_feet)

    def finite(self, s: CentroidalState):
        return jnp.all(jnp.isfinite(s.x))

    def contact_forces(self, s: CentroidalState, out: Output):
        return out.forces

    def qpos(self, s: CentroidalState):
        return None
