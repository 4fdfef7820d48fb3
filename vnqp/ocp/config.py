"""The OCP's settings, one JAX-free dataclass (DESIGN §3), and the problem built from them.

Every consumer of the OCP (dataset generation, the BoxDDP value source, the main job's demo
and reference loops, the force QP's knot interval) takes an :class:`OCPConfig` whole and
builds its problem with :func:`problem_from_config`, so no setting is dropped on the way.
"""

from dataclasses import dataclass, field

DEFAULT_Q = (0.0, 0.0, 1e4, 1e2, 1e2, 1e2, 1e1, 1e1, 1e2, 1.0, 1.0, 1.0)
HESSIANS = ("gauss_newton", "full")


@dataclass
class OCPConfig:
    """Centroidal OCP settings.

    Attributes:
      dt: knot interval [s] (the learned value is the value one knot ahead).
      horizon_cycles: horizon of the short problems (and of the BoxDDP source) in gait cycles.
      q: 12 state weights [c, rpy, ċ, ω]; q_final_factor: terminal weights = factor · q.
      r: force weight. fz_max: normal-force bound [N]; f_xy_max: tangential box [N].
      com_height: reference CoM height [m].
      max_iterations, tolerance (None: per dtype): BoxDDP stopping rules of one solve.
      hessian: value Hessian of the solves (``gauss_newton`` | ``full``).
    """

    dt: float = 0.004
    horizon_cycles: float = 2.5
    q: list[float] = field(default_factory=lambda: list(DEFAULT_Q))
    q_final_factor: float = 10.0
    r: float = 1e-3
    fz_max: float = 30.0
    f_xy_max: float = 18.0
    com_height: float = 0.21
    max_iterations: int = 150
    tolerance: float | None = None
    hessian: str = "gauss_newton"

    def horizon(self, gait) -> int:
        """Horizon in knots for ``gait`` (anything with ``cycle`` [s])."""
        return int(round(self.horizon_cycles * float(gait.cycle) / self.dt))

    def validate(self) -> "OCPConfig":
        """Raise ValueError naming the first bad field (``ocp.<name>``)."""
        for name in ("dt", "horizon_cycles", "r", "fz_max", "com_height", "q_final_factor"):
            if not getattr(self, name) > 0:
                raise ValueError(f"ocp.{name} must be > 0, got {getattr(self, name)}")
        if self.f_xy_max < 0:
            raise ValueError(f"ocp.f_xy_max must be >= 0, got {self.f_xy_max}")
        if len(self.q) != 12 or min(self.q) < 0:
            raise ValueError(f"ocp.q must be 12 non-negative weights, got {self.q}")
        if self.max_iterations < 1:
            raise ValueError(f"ocp.max_iterations must be >= 1, got {self.max_iterations}")
        if self.hessian not in HESSIANS:
            raise ValueError(f"ocp.hessian must be one of {HESSIANS}, got {self.hessian!r}")
        return self


def problem_from_config(plan, v_cmd, ocp: OCPConfig, *, robot=None, dtype=None):
    """The centroidal OCP over foothold ``plan`` (:class:`vnqp.gait.FootPlan`) under command
    ``v_cmd`` [2] with every setting of ``ocp``; ``robot``: mass and inertia
    (:class:`vnqp.robot.RobotConstants`; None: Solo12's)."""
    import jax.numpy as jnp

    from vnqp.ocp.centroidal import problem_from_plan

    dtype = dtype or plan.foot_pos.dtype
    q = jnp.asarray(ocp.q, dtype)
    return problem_from_plan(
        plan, v_cmd, mass=None if robot is None else robot.mass,
        inertia=None if robot is None else robot.inertia, dt=ocp.dt, q=q,
        q_final=ocp.q_final_factor * q, r=ocp.r, fz_max=ocp.fz_max, f_xy_max=ocp.f_xy_max,
        com_height=ocp.com_height, dtype=dtype)
