"""Typed configuration of the whole pipeline (plain dataclasses; no Hydra here).

Each stage owns its config: :class:`vnqp.gait.GaitConfig`, :class:`vnqp.ocp.OCPConfig`,
:class:`vnqp.data.DataConfig`, :class:`vnqp.valuenet.TrainConfig`,
:class:`vnqp.sim.ControllerConfig` (nested in the evaluation's, which is here).
:class:`Config` nests them. The Hydra entry points (:mod:`vnqp.apps.cli`) register it as the
structured-config schema, so a wrong key or type fails at start naming the key, and turn
the composed config back into these dataclasses before calling library code.
:meth:`Config.validate` checks values. The schema's defaults are the only defaults: the
YAML group files under ``vnqp/conf/`` hold presets and comments (a test composes the default
config and compares it with ``Config()``).
"""

import math
import os
from dataclasses import dataclass, field
from typing import Any

from vnqp.data.config import DataConfig, check_speed
from vnqp.gait.config import GaitConfig
from vnqp.ocp.config import OCPConfig
from vnqp.sim.controller import ControllerConfig
from vnqp.sim.scenario import ScenarioConfig
from vnqp.valuenet.committed import committed_valuenets
from vnqp.valuenet.config import TrainConfig

__all__ = ["Config", "ControllerConfig", "EvalConfig", "GaitConfig", "OCPConfig", "PushConfig",
           "PushGridConfig", "ScenarioConfig"]

# Rows of numbers ([vx, vy], [t, vx, vy]) are typed list[list[Any]], not list[list[float]]:
# OmegaConf's merge rejects an int inside a nested float list (`commands=[[0.3,0]]`).
# validate() checks them and turns them into floats (_command_rows).
Rows = list[list[Any]]


def _command_rows(name: str, rows, form: str, max_speed: float) -> list[list[float]]:
    """``rows`` as lists of floats, each of ``form``'s length and ending in a command
    (e.g. "[vx, vy]", "[t, vx, vy]"); ValueError naming ``name[i]`` for a row of another
    length, with a non-number or non-finite entry, or with |v_cmd| > ``max_speed``."""
    width = form.count(",") + 1
    out = []
    for i, r in enumerate(rows):
        if (not isinstance(r, (list, tuple)) or len(r) != width
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in r)):
            raise ValueError(f"{name}[{i}] must be {form} (numbers), got {r!r}")
        row = [float(v) for v in r]
        if not all(math.isfinite(v) for v in row):
            raise ValueError(f"{name}[{i}]={row} must be finite")
        if math.hypot(row[-2], row[-1]) > max_speed + 1e-9:
            raise ValueError(f"{name}[{i}]={row}: |v_cmd| must be <= {max_speed} m/s")
        out.append(row)
    return out


@dataclass
class PushConfig:
    """An external force [N] (world frame) on the base from ``time`` [s] for ``duration``
    [s]; ``robots``: indices of the robots pushed (empty: all)."""

    time: float = 1.0
    duration: float = 0.1
    force: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    robots: list[int] = field(default_factory=list)


@dataclass
class PushGridConfig:
    """One push per robot on a grid of impulses [N s] × ``directions`` horizontal directions
    (evenly spaced from +x, counter-clockwise): robot ``i`` gets impulse
    ``impulses[i // directions]`` from direction ``i % directions``, as a force of
    ``impulse / duration`` from ``time`` [s] for ``duration`` [s]. Empty ``impulses``: none."""

    impulses: list[float] = field(default_factory=list)
    directions: int = 8
    time: float = 1.0
    duration: float = 0.1

    def robots(self) -> int:
        return len(self.impulses) * self.directions


EVAL_SOURCES = ("valuenet", "boxddp")
NEEDS_CHECKPOINT = ("eval.checkpoint is required with eval.source=valuenet: "
                    "eval.checkpoint=auto runs the gait's committed ValueNet, or give a "
                    "checkpoint directory (<run dir>/checkpoints)")
EVAL_SIMS = ("centroidal", "mjx")


@dataclass
class EvalConfig:
    """A closed-loop scenario for ``vnqp-eval`` (:mod:`vnqp.apps.evaluate`).

    ``checkpoint``: a ValueNet checkpoint directory (``<run dir>/checkpoints``), needed for
    ``source=valuenet``; ``auto``: the committed one of the gait (``vnqp/assets/valuenet/
    <gait>``, :func:`vnqp.apps.evaluate.resolve_checkpoint`); ``checkpoint_step``: its epoch
    (None: latest). ``source``: the value fed to the force QP, the ValueNet or
    receding-horizon BoxDDP (``ddp_iterations`` per solve). ``sim``: ``centroidal`` model
    or the robot (``ocp.robot``) on ``mjx``. ``num_robots``: robots in
    the batch (0: one per command); robot i follows ``commands[i % len]`` unless
    ``command_schedule`` (rows ``[t, vx, vy]``: from time t on; the first t is 0) is given,
    which all robots then follow. ``controller``: the controller's settings, whole
    (:class:`vnqp.sim.ControllerConfig`: control rate, the value source's divisor, command
    ramp, QP solver and bounds, gains, delay-line length; ``eval.controller.<field>`` on
    the command line). ``noise_std``: Gaussian noise on the controller's state estimate,
    [position m, angle rad, velocity m/s, angular velocity rad/s]; ``latency`` [s], rounded
    to control steps (the controller's ``latency_buffer`` is raised to it; set that to a
    sweep's largest latency so the sweep shares one compiled loop). ``settle`` [s]: the
    velocity RMSE is measured after it (against the scenario's command).
    ``obstacle_height`` [m] (0: none): a box across the path at ``obstacle_distance`` [m]
    ahead of the start (MJX only). ``require_gait``: refuse a
    checkpoint that does not record its gait. ``log_every``: decimation of the logs kept for
    plots and rendering (metrics use every step); ``plot_robots``: how many robots' logs.
    ``render``: write ``rollout.gif`` of robot ``render_robot``. ``push_grid``: a batch of
    robots each pushed once (:class:`PushGridConfig`; sets the robot count when
    ``num_robots`` is 0). ``experiment``: the experiment whose metrics and plots are added
    (:data:`vnqp.apps.experiments.ANALYSES`; empty: none). ``timing_repeats``: rerun the compiled
    rollout that many times and record its time per control step (0: not measured).
    ``scenario``: a randomised scenario (:class:`vnqp.sim.scenario.ScenarioConfig`; a config
    group, ``vnqp/conf/eval/scenario/``): with ``scenario.robots`` > 0 every robot draws its
    own plant, latency, push and command from its ranges (its commands, where it draws
    none, are ``commands``; ``noise_std`` applies; ``pushes``, ``push_grid`` and
    ``latency`` must be unset).
    """

    checkpoint: str | None = None
    checkpoint_step: int | None = None
    source: str = "valuenet"
    sim: str = "centroidal"
    num_robots: int = 0
    seconds: float = 2.0
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    commands: Rows = field(default_factory=lambda: [[0.3, 0.0]])
    command_schedule: Rows = field(default_factory=list)
    pushes: list[PushConfig] = field(default_factory=list)
    obstacle_height: float = 0.0
    obstacle_distance: float = 0.3
    noise_std: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0, 0.0])
    latency: float = 0.0
    seed: int = 0
    settle: float = 0.5
    ddp_iterations: int = 30
    require_gait: bool = True
    log_every: int = 1
    plot_robots: int = 4
    render: bool = False
    render_robot: int = 0
    render_fps: int = 25
    push_grid: PushGridConfig = field(default_factory=PushGridConfig)
    experiment: str = ""
    timing_repeats: int = 0
    scenario: ScenarioConfig = field(default_factory=ScenarioConfig)

    def robots(self) -> int:
        """Robots in the batch."""
        return self.num_robots or self.scenario.robots or self.push_grid.robots() or (
            1 if self.command_schedule else len(self.commands))

    def steps(self) -> int:
        """Control steps."""
        return int(round(self.seconds * self.controller.control_hz))

    def latency_steps(self) -> int:
        return int(round(self.latency * self.controller.control_hz))

    def validate(self, *, max_speed: float,
                 require_checkpoint: bool = False) -> "EvalConfig":
        """Raise ValueError naming the first bad field (``eval.<name>``); ``max_speed``: the
        gait's largest command [m/s] (:meth:`vnqp.gait.GaitConfig.max_speed`)."""
        if self.source not in EVAL_SOURCES:
            raise ValueError(f"eval.source={self.source!r} is not one of {EVAL_SOURCES}")
        if self.sim not in EVAL_SIMS:
            raise ValueError(f"eval.sim={self.sim!r} is not one of {EVAL_SIMS}")
        if self.checkpoint and self.checkpoint != "auto" and not os.path.isdir(self.checkpoint):
            raise ValueError(f"eval.checkpoint={self.checkpoint!r}: no such directory")
        if require_checkpoint and not self.checkpoint:
            raise ValueError(NEEDS_CHECKPOINT)
        if self.num_robots < 0:
            raise ValueError(f"eval.num_robots must be >= 0, got {self.num_robots}")
        self.controller.validate("eval.controller.")
        if not self.seconds > 0:
            raise ValueError(f"eval.seconds must be > 0, got {self.seconds}")
        if self.steps() < 1:
            raise ValueError(f"eval.seconds={self.seconds} is shorter than one control step")
        for name in ("ddp_iterations", "log_every", "render_fps"):
            if getattr(self, name) < 1:
                raise ValueError(f"eval.{name} must be >= 1, got {getattr(self, name)}")
        if not self.commands and not self.command_schedule:
            raise ValueError("eval.commands is empty (and no eval.command_schedule)")
        self.commands = _command_rows("eval.commands", self.commands, "[vx, vy]", max_speed)
        self.command_schedule = _command_rows("eval.command_schedule", self.command_schedule,
                                              "[t, vx, vy]", max_speed)
        for i, row in enumerate(self.command_schedule):
            prev = self.command_schedule[i - 1][0] if i else None
            if (i == 0 and row[0] != 0) or (i and not row[0] > prev):
                raise ValueError(f"eval.command_schedule[{i}]: times must start at 0 and "
                                 f"increase, got {row[0]}")
        for i, p in enumerate(self.pushes):
            if p.time < 0 or not p.duration > 0 or len(p.force) != 3:
                raise ValueError(f"eval.pushes[{i}] needs time >= 0, duration > 0 and force "
                                 f"[fx, fy, fz], got {p}")
            if any(not 0 <= r < self.robots() for r in p.robots):
                raise ValueError(f"eval.pushes[{i}].robots={p.robots}: indices must be in "
                                 f"[0, {self.robots()})")
        pg = self.push_grid
        if pg.impulses and (pg.directions < 1 or pg.time < 0 or not pg.duration > 0):
            raise ValueError(f"eval.push_grid needs directions >= 1, time >= 0 and duration "
                             f"> 0, got {pg}")
        if pg.impulses and self.num_robots and self.num_robots != pg.robots():
            raise ValueError(f"eval.num_robots={self.num_robots} but eval.push_grid has "
                             f"{pg.robots()} robots (set num_robots=0)")
        if self.timing_repeats < 0:
            raise ValueError(f"eval.timing_repeats must be >= 0, got {self.timing_repeats}")
        if len(self.noise_std) != 4 or min(self.noise_std) < 0:
            raise ValueError(f"eval.noise_std must be 4 non-negative numbers [position, "
                             f"angle, velocity, angular velocity], got {self.noise_std}")
        if self.latency < 0:
            raise ValueError(f"eval.latency must be >= 0, got {self.latency}")
        self.scenario.validate("eval.scenario.")
        if self.scenario.enabled:
            for name, on in (("pushes", bool(self.pushes)),
                             ("push_grid", bool(self.push_grid.impulses)),
                             ("latency", self.latency > 0), ("command_schedule",
                                                             bool(self.command_schedule))):
                if on:
                    raise ValueError(f"eval.{name} is set, but eval.scenario draws its own "
                                     f"(eval.scenario.robots={self.scenario.robots}): unset one")
            if self.num_robots and self.num_robots != self.scenario.robots:
                raise ValueError(f"eval.num_robots={self.num_robots} but eval.scenario.robots="
                                 f"{self.scenario.robots} (set num_robots=0)")
            if self.scenario.varies_plant() and self.sim != "mjx":
                raise ValueError("eval.scenario randomises the plant's model: it needs "
                                 f"eval.sim=mjx, got eval.sim={self.sim!r}")
        if self.obstacle_height < 0 or self.obstacle_height > 0.1:
            raise ValueError(f"eval.obstacle_height must be in [0, 0.1] m, got "
                             f"{self.obstacle_height}")
        if not 0 <= self.settle < self.seconds:
            raise ValueError(f"eval.settle must be in [0, eval.seconds), got {self.settle}")
        if self.plot_robots < 0 or not 0 <= self.render_robot < self.robots():
            raise ValueError(f"eval.plot_robots must be >= 0 and eval.render_robot in "
                             f"[0, {self.robots()}), got {self.plot_robots}, "
                             f"{self.render_robot}")
        return self


@dataclass
class Config:
    gait: GaitConfig = field(default_factory=GaitConfig)
    ocp: OCPConfig = field(default_factory=OCPConfig)
    data: DataConfig = field(default_factory=DataConfig)
    valuenet: TrainConfig = field(default_factory=TrainConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)  # vnqp-eval's scenario
    train_data: str | None = None  # dataset directory read by vnqp-train
    # Closed loop on the centroidal model after training, one robot per command:
    eval_seconds: float = 2.0  # ValueNet-fed QP at 500 Hz; 0: skip
    eval_exact_seconds: float = 1.0  # BoxDDP-fed QP (the reference) at 250 Hz; 0: skip
    # Closed loop of the robot (ocp.robot) in MJX, one robot per command, at 500 Hz: this
    # run's ValueNet and, as the reference, the robot's committed ValueNets of
    # reference_gaits (Solo12's: vnqp/assets/valuenet/<gait>; []: none); 0: skip.
    mjx_seconds: float = 10.0
    reference_gaits: list[str] = field(default_factory=lambda: ["trot", "bound"])
    seed: int = 0
    # Commanded velocities [m/s] of the demo solves, one [vx, vy] each.
    commands: Rows = field(default_factory=lambda: [[0.3, 0.0], [0.6, 0.0],
                                                     [-0.3, 0.0], [0.0, 0.3]])
    x64: bool = False
    out_dir: str = "."

    def validate(self) -> "Config":
        """Raise ValueError naming the first bad field."""
        self.gait.validate()
        self.ocp.validate()
        self.commands = _command_rows("commands", self.commands, "[vx, vy]",
                                      self.gait.max_speed())
        self.data.validate()
        check_speed(self.data, self.gait)
        for g in self.reference_gaits:
            if g not in committed_valuenets(self.ocp.robot):
                raise ValueError(f"reference_gaits: no committed {self.ocp.robot} ValueNet for "
                                 f"{g!r} (committed: {committed_valuenets(self.ocp.robot)})")
        for name in ("eval_seconds", "eval_exact_seconds", "mjx_seconds"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        self.eval.validate(max_speed=self.gait.max_speed())
        try:
            self.valuenet.validate()
            if self.valuenet.symmetries:
                from vnqp.data.symmetry import resolve

                resolve(self.valuenet.symmetries, self.gait, self.ocp.robot)
        except ValueError as e:
            raise ValueError(f"valuenet: {e}") from e
        return self

    def gait_model(self):
        """The :class:`vnqp.gait.Gait` of ``gait`` (its name, cycle and stance fraction)."""
        return self.gait.gait()

    def horizon(self) -> int:
        """Horizon of the OCP's receding-horizon solves in knots (``ocp.horizon(gait)``)."""
        return self.ocp.horizon(self.gait)
