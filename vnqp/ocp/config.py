"""The OCP's settings, one JAX-free dataclass (DESIGN §3), the problem built from them, and
the record of a problem that datasets and checkpoints carry.

Every consumer of the OCP (dataset generation, the BoxDDP value source, the main job's demo
and reference loops, the force QP's knot interval) takes an :class:`OCPConfig` whole and
builds its problem with :func:`vnqp.ocp.problem_from_config` (or :func:`vnqp.ocp.make_problem`,
which plans the footholds first), so no setting is dropped on the way. The defaults here
are the only place the knot interval, the weights and the force bounds are written.

A dataset's manifest (``config.problem``) and a ValueNet checkpoint (``problem``) record the
gait and the problem settings as one flat dict, :func:`problem_record`; read one back with
:func:`configs_from_record`.
"""

import dataclasses
from dataclasses import dataclass, field

from vnqp.gait.config import GaitConfig
from vnqp.robot.constants import DEFAULT_ROBOT, FRICTION, robot_constants, robot_spec

DEFAULT_Q = (0.0, 0.0, 1e4, 1e2, 1e2, 1e2, 1e1, 1e1, 1e2, 1.0, 1.0, 1.0)
HESSIANS = ("gauss_newton", "full")
# The fields that define the centroidal problem (its arrays): recorded with a dataset and a
# checkpoint, and hashed into the dataset's identity.
PROBLEM_FIELDS = ("dt", "q", "q_final_factor", "r", "fz_max", "f_xy_max", "com_height")
# The fields of a receding-horizon solve (the BoxDDP value source, the main job's demo
# solves). Dataset generation has its own (DataConfig: long/short horizons, iteration caps,
# tolerance, Hessian), so these do not enter a dataset.
SOLVE_FIELDS = ("horizon_cycles", "max_iterations", "tolerance", "hessian")
# DESIGN §2-3's Solo12 problem, the reference the robot-dependent numbers scale from: the
# normal-force bound [N] and the force weight.
SOLO12_FZ_MAX = 30.0
SOLO12_R = 1e-3
# The fields a robot's constants determine unless a preset sets them (None: derive).
ROBOT_FIELDS = ("fz_max", "f_xy_max", "r", "com_height")


def robot_problem(robot: str) -> dict:
    """The OCP numbers ``robot``'s constants determine (:data:`ROBOT_FIELDS`): with
    ``s = m / m_Solo12`` the ratio of the robots' weights, ``fz_max = s · 30 N``,
    ``f_xy_max = μ fz_max`` (μ: :data:`vnqp.robot.FRICTION`), ``r = 10⁻³ / s²`` (the same
    cost balance for the same accelerations) and ``com_height`` its model's standing CoM
    height, to the micrometre (the model is built to a round height). Solo12's are
    DESIGN's 30 N, 18 N, 10⁻³ and 0.21 m exactly."""
    s = robot_constants(robot).mass / robot_constants(DEFAULT_ROBOT).mass
    fz_max = SOLO12_FZ_MAX * s
    return {"fz_max": fz_max, "f_xy_max": FRICTION * fz_max, "r": SOLO12_R / s**2,
            "com_height": round(robot_constants(robot).com_height, 6)}


@dataclass
class OCPConfig:
    """Centroidal OCP settings.

    Attributes:
      robot: the robot whose centroidal model this is (:data:`vnqp.robot.ROBOTS`: its mass,
        inertia and nominal feet).
      dt: knot interval [s] (the learned value is the value one knot ahead).
      horizon_cycles: horizon of a receding-horizon solve (the BoxDDP source, the demo
        solves) in gait cycles.
      q: 12 state weights [c, rpy, ċ, ω]; q_final_factor: terminal weights = factor · q.
      r: force weight. fz_max: normal-force bound [N]; f_xy_max: tangential box [N]
        (None: μ · fz_max, μ = :data:`vnqp.robot.FRICTION`).
      com_height: reference CoM height [m].
        These four left None are the robot's (:func:`robot_problem`), filled in when the
        config is made (``dataclasses.replace(ocp, robot=...)`` keeps the old robot's
        unless they are passed as None); a preset that sets them overrides them.
      max_iterations, tolerance (None: per dtype): BoxDDP stopping rules of one solve.
      hessian: value Hessian of the solves (``gauss_newton`` | ``full``).
    """

    robot: str = DEFAULT_ROBOT
    dt: float = 0.004
    horizon_cycles: float = 2.5
    q: list[float] = field(default_factory=lambda: list(DEFAULT_Q))
    q_final_factor: float = 10.0
    r: float | None = None
    fz_max: float | None = None
    f_xy_max: float | None = None
    com_height: float | None = None
    max_iterations: int = 150
    tolerance: float | None = None
    hessian: str = "gauss_newton"

    def __post_init__(self):
        missing = [k for k in ROBOT_FIELDS if getattr(self, k) is None]
        if missing:
            try:
                derived = robot_problem(self.robot)
            except ValueError as e:
                raise ValueError(f"ocp.robot: {e}") from None
            for k in missing:
                setattr(self, k, derived[k])
            if "f_xy_max" in missing:  # μ times this config's normal-force bound
                self.f_xy_max = FRICTION * self.fz_max

    def horizon(self, gait) -> int:
        """Horizon in knots for ``gait`` (anything with ``cycle`` [s])."""
        return self.knots(self.horizon_cycles, gait)

    def knots(self, cycles: float, gait) -> int:
        """``cycles`` gait cycles of ``gait`` (anything with ``cycle`` [s]) in knots."""
        return int(round(cycles * float(gait.cycle) / self.dt))

    def validate(self) -> "OCPConfig":
        """Raise ValueError naming the first bad field (``ocp.<name>``)."""
        try:
            robot_spec(self.robot)
        except ValueError as e:
            raise ValueError(f"ocp.robot: {e}") from None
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


# The record's keys: the gait's (``name`` recorded as ``gait_name``), PROBLEM_FIELDS, then
# ``robot`` (only for a robot other than Solo12: records from before there were robots are
# Solo12's, and their hashes stay as they were).
RECORD_KEYS = ("gait_name", "cycle", "stance_fraction", *PROBLEM_FIELDS, "robot")


def problem_record(gait: GaitConfig, ocp: OCPConfig) -> dict:
    """The flat dict a dataset's manifest (``config.problem``) and a checkpoint (``problem``)
    record: ``gait_name, cycle, stance_fraction``, :data:`PROBLEM_FIELDS` (numbers as
    floats, ``q`` a list) and ``robot``, in the order :data:`RECORD_KEYS`. Its JSON is part
    of the dataset hash (:func:`vnqp.data.config_hash`)."""
    rec = {"gait_name": str(gait.name), "cycle": float(gait.cycle),
           "stance_fraction": float(gait.stance_fraction)}
    for name in PROBLEM_FIELDS:
        v = getattr(ocp, name)
        rec[name] = [float(x) for x in v] if name == "q" else float(v)
    rec["robot"] = str(ocp.robot)
    return rec


def configs_from_record(record: dict, gait: GaitConfig | None = None,
                        ocp: OCPConfig | None = None) -> tuple[GaitConfig, OCPConfig]:
    """``(GaitConfig, OCPConfig)`` of a :func:`problem_record` dict (the inverse:
    ``problem_record(*configs_from_record(r)) == r``). Keys the record lacks, and the OCP's
    :data:`SOLVE_FIELDS` (never recorded), come from ``gait`` / ``ocp`` (None: the
    defaults). An unknown key raises ValueError."""
    unknown = sorted(set(record) - set(RECORD_KEYS))
    if unknown:
        raise ValueError(f"problem record has unknown keys {unknown} (known: {RECORD_KEYS})")
    gait = gait or GaitConfig()
    ocp = ocp or OCPConfig()
    g = dataclasses.replace(
        gait, name=record.get("gait_name", gait.name), cycle=record.get("cycle", gait.cycle),
        stance_fraction=record.get("stance_fraction", gait.stance_fraction))
    o = dataclasses.replace(ocp, **{k: list(record[k]) if k == "q" else record[k]
                                    for k in PROBLEM_FIELDS if k in record},
                            robot=record.get("robot", ocp.robot))
    if "q" not in record:
        o.q = list(ocp.q)  # a copy: the result never shares its list with ``ocp``
    return g, o
