"""Typed configuration of the pipeline's stages (plain dataclasses; no Hydra here).

The Hydra entry points (:mod:`vnqp.cli`) register these as structured-config schemas, so a
wrong key or type fails at start naming the key, and turn the composed config back into
these dataclasses before calling library code. :meth:`Config.validate` checks values.
"""

from dataclasses import dataclass, field

from vnqp.data import DataConfig, Problem
from vnqp.gait import GAITS
from vnqp.valuenet.config import TrainConfig


@dataclass
class GaitConfig:
    name: str = "trot"
    cycle: float = 0.4  # [s]
    stance_fraction: float = 0.5


@dataclass
class OCPConfig:
    dt: float = 0.004  # knot interval [s]
    horizon_cycles: float = 2.5  # horizon in gait cycles
    q: list[float] = field(default_factory=lambda: [0.0, 0.0, 1e4, 1e2, 1e2, 1e2, 1e1, 1e1,
                                                    1e2, 1.0, 1.0, 1.0])
    q_final_factor: float = 10.0
    r: float = 1e-3
    fz_max: float = 30.0  # [N]
    f_xy_max: float = 18.0  # [N], mu * fz_max
    com_height: float = 0.21  # [m]
    max_iterations: int = 150
    tolerance: float | None = None  # None: 1e-4 (float32) / 1e-9 (float64)
    hessian: str = "gauss_newton"


@dataclass
class Config:
    gait: GaitConfig = field(default_factory=GaitConfig)
    ocp: OCPConfig = field(default_factory=OCPConfig)
    data: DataConfig = field(default_factory=DataConfig)
    valuenet: TrainConfig = field(default_factory=TrainConfig)
    train_data: str | None = None  # dataset directory read by vnqp-train
    # Closed loop on the centroidal model after training, one robot per command:
    eval_seconds: float = 2.0  # ValueNet-fed QP at 500 Hz
    eval_exact_seconds: float = 1.0  # BoxDDP-fed QP (the reference) at 250 Hz; 0: skip
    seed: int = 0
    # Commanded velocities [m/s] of the demo solves, one [vx, vy] each.
    commands: list[list[float]] = field(default_factory=lambda: [[0.3, 0.0], [0.6, 0.0],
                                                                  [-0.3, 0.0], [0.0, 0.3]])
    x64: bool = False
    out_dir: str = "."

    def validate(self) -> "Config":
        """Raise ValueError naming the first bad field."""
        g, o = self.gait, self.ocp
        if g.name not in GAITS:
            raise ValueError(f"gait.name={g.name!r} is not a known gait ({sorted(GAITS)})")
        if not g.cycle > 0:
            raise ValueError(f"gait.cycle must be > 0, got {g.cycle}")
        if not 0 < g.stance_fraction <= 1:
            raise ValueError(f"gait.stance_fraction must be in (0, 1], got {g.stance_fraction}")
        for name in ("dt", "horizon_cycles", "r", "fz_max", "com_height", "q_final_factor"):
            if not getattr(o, name) > 0:
                raise ValueError(f"ocp.{name} must be > 0, got {getattr(o, name)}")
        if o.f_xy_max < 0:
            raise ValueError(f"ocp.f_xy_max must be >= 0, got {o.f_xy_max}")
        if len(o.q) != 12 or min(o.q) < 0:
            raise ValueError(f"ocp.q must be 12 non-negative weights, got {o.q}")
        if o.max_iterations < 1:
            raise ValueError(f"ocp.max_iterations must be >= 1, got {o.max_iterations}")
        if o.hessian not in ("gauss_newton", "full"):
            raise ValueError(f"ocp.hessian must be 'gauss_newton' or 'full', got {o.hessian!r}")
        for i, c in enumerate(self.commands):
            if len(c) != 2:
                raise ValueError(f"commands[{i}] must be [vx, vy], got {c}")
            if (c[0] ** 2 + c[1] ** 2) ** 0.5 > 0.6 + 1e-9:
                raise ValueError(f"commands[{i}]={c}: |v_cmd| must be <= 0.6 m/s")
        self.data.validate()
        if self.eval_seconds < 0 or self.eval_exact_seconds < 0:
            raise ValueError("eval_seconds and eval_exact_seconds must be >= 0, got "
                             f"{self.eval_seconds}, {self.eval_exact_seconds}")
        try:
            self.valuenet.validate()
        except ValueError as e:
            raise ValueError(f"valuenet: {e}") from e
        return self

    def problem(self) -> Problem:
        """The gait and OCP settings dataset generation needs."""
        g, o = self.gait, self.ocp
        return Problem(gait_name=g.name, cycle=g.cycle, stance_fraction=g.stance_fraction,
                       dt=o.dt, q=tuple(o.q), q_final_factor=o.q_final_factor, r=o.r,
                       fz_max=o.fz_max, f_xy_max=o.f_xy_max, com_height=o.com_height)

    def horizon(self) -> int:
        """Horizon in knots."""
        return int(round(self.ocp.horizon_cycles * self.gait.cycle / self.ocp.dt))
