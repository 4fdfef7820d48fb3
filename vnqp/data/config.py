"""Dataset generation's settings (one JAX-free dataclass) and a dataset's identity.

A dataset is defined by ``(DataConfig, GaitConfig, OCPConfig)``: the sampling and solve
settings here, the gait (:class:`vnqp.gait.GaitConfig`) and the problem's settings
(:class:`vnqp.ocp.OCPConfig`, its :data:`vnqp.ocp.config.PROBLEM_FIELDS`; the OCP's
receding-horizon solve settings do not enter a dataset, whose solves are set here).
"""

import dataclasses
import hashlib
import json
from dataclasses import dataclass

from vnqp.data.store import UPGRADE_SCRIPT
from vnqp.gait.config import GaitConfig
from vnqp.ocp.config import OCPConfig, problem_record

PERTURB_FIELDS = ("perturb_pos", "perturb_angle", "perturb_vel", "perturb_omega")


@dataclass
class DataConfig:
    """Dataset generation settings (the gait and the problem come from their own configs)."""

    # The defaults are the main job's CPU-sized dataset (96 long trajectories, every 5th knot,
    # off the optimum: the learning curve's best within 15 min on 2 cores, docs/results.md);
    # the paper's sampling is vnqp/conf/sampling/on_optimum.yaml (experiment=paper: 2048).
    num_long: int = 96  # long trajectories (paper: 2048)
    seed: int = 0
    long_cycles: float = 4.0
    short_cycles: float = 2.5
    sample_cycles: float = 1.5  # knots of the long solution that start short problems
    # Every knot_stride-th of those knots starts one (1: all, the paper's). A larger stride
    # spends the same solves on more long trajectories: more commands and initial states.
    knot_stride: int = 5
    # Staggered: long trajectory j starts its every-knot_stride-th knots at knot
    # j mod knot_stride, so that the short problems start at every phase of the gait cycle
    # across the dataset, not at the same few in every trajectory (floor(knots / stride)
    # per trajectory). No effect at knot_stride 1.
    knot_stagger: bool = False
    v_max: float = 0.6  # [m/s] largest commanded speed
    # Commands: "speed" (|v_cmd| uniform in [0, v_max], uniform direction: the paper's) or
    # "disc" (uniform over the disc |v_cmd| <= v_max: more of them near full speed).
    command_sampling: str = "speed"
    init_pos: float = 0.02  # [m] initial CoM offset range (±)
    init_angle: float = 0.1  # [rad]
    init_vel: float = 0.3  # [m/s]
    init_omega: float = 0.5  # [rad/s]
    # Offsets (±, uniform) added to the short problems' start states x_long[t]; 0: on the
    # long optimum. Covers the states a closed loop visits next to it.
    # (Half the init_* ranges; 0 everywhere: on the optimum, the paper's.)
    perturb_pos: float = 0.01  # [m]
    perturb_angle: float = 0.05  # [rad]
    perturb_vel: float = 0.15  # [m/s]
    perturb_omega: float = 0.25  # [rad/s]
    hessian: str = "full"  # value Hessian of the targets: "full" | "gauss_newton"
    # Also store the full expansion at knot 1 (Vx1 [12], Vxx1 [12, 12], x1 [12]): the
    # targets of valuenet.model.targets=full (the learning ablation of (g, V^vv) vs them).
    store_expansion: bool = False
    x64: bool = True  # float64 solves (the targets are differences of large numbers)
    # How a long solve starts: "plan" (the first rollout follows the LQR step linearised along
    # the planned CoM motion, vnqp.ocp.state_guess: a few iterations) or "gravity" (gravity
    # compensation open loop, the rollout drifts far off: ~100 iterations of short steps on
    # trot; the datasets made before this setting).
    long_start: str = "plan"
    max_iterations_long: int = 200
    max_iterations_short: int = 100
    tolerance: float | None = None  # None: the dtype's default (1e-9 in float64)
    shard_long: int = 8  # long trajectories per shard
    batch_long: int = 0  # long problems per solve call; 0: sized to the device memory
    batch_short: int = 0  # short problems per solve call; 0: sized to the device memory
    # Short problems of the last shard also solved cold, to measure what the warm start
    # saves (manifest.json: warm_start); a measurement, off by default (experiment=paper
    # and experiments/bench_datagen.py turn it on): cold solves take ~40 iterations.
    cold_start_probe: int = 0
    # Processes generating on this machine, each a part of the shards (vnqp.data.generate);
    # 0: auto (on a CPU its cores, at most one per two shards; on a GPU one).
    workers: int = 0
    # The solves' small dense algebra (vnqp.ocp.BoxDDPOptions.linalg): "auto" (unrolled on a
    # CPU, where a batch runs one problem after another; library calls on a GPU), "unrolled"
    # or "library" (on a CPU: ~3x slower solves, half the compile time of "auto"). The
    # samples agree to round-off either way.
    linalg: str = "auto"
    # The passes (vnqp.ocp.BoxDDPOptions.kernel): "xla" (lax.scans of XLA kernels) or
    # "fused" (one kernel per pass over a batch, one problem per GPU thread; a GPU's; on a
    # CPU, where a batch runs one problem after another, the XLA passes run). "auto": xla.
    kernel: str = "auto"
    # Straggler compaction: short solves first get this many iterations, long ones
    # compaction_iterations_long; those still unconverged continue in a smaller batch.
    # 0: one pass. A batch runs as long as its slowest problem; warm-started short solves
    # take 2-3 iterations and long ones started from the plan 3-12, so short first passes
    # are faster (docs/data.md, "Straggler compaction"). The committed datasets were made
    # with 15 and 60 (and data.long_start=gravity).
    compaction_iterations: int = 4
    compaction_iterations_long: int = 15

    def validate(self) -> "DataConfig":
        for name in ("num_long", "shard_long", "max_iterations_long", "max_iterations_short",
                     "knot_stride"):
            if getattr(self, name) < 1:
                raise ValueError(f"data.{name} must be >= 1, got {getattr(self, name)}")
        for name in ("batch_long", "batch_short", "cold_start_probe", "workers",
                     "compaction_iterations",
                     "compaction_iterations_long"):
            if getattr(self, name) < 0:
                raise ValueError(f"data.{name} must be >= 0, got {getattr(self, name)}")
        for name in ("long_cycles", "short_cycles", "sample_cycles"):
            if not getattr(self, name) > 0:
                raise ValueError(f"data.{name} must be > 0, got {getattr(self, name)}")
        if self.sample_cycles + self.short_cycles > self.long_cycles + 1e-9:
            raise ValueError(
                f"data.sample_cycles + data.short_cycles ({self.sample_cycles} + "
                f"{self.short_cycles}) must not exceed data.long_cycles ({self.long_cycles}): "
                "short problems reuse the long problem's footholds")
        for name in ("v_max", "init_pos", "init_angle", "init_vel", "init_omega",
                     *PERTURB_FIELDS):
            if getattr(self, name) < 0:
                raise ValueError(f"data.{name} must be >= 0, got {getattr(self, name)}")
        if self.command_sampling not in ("speed", "disc"):
            raise ValueError(f"data.command_sampling must be 'speed' or 'disc', got "
                             f"{self.command_sampling!r}")
        if self.long_start not in ("plan", "gravity"):
            raise ValueError(f"data.long_start must be 'plan' or 'gravity', got "
                             f"{self.long_start!r}")
        if self.linalg not in ("auto", "unrolled", "library"):
            raise ValueError(f"data.linalg must be 'auto', 'unrolled' or 'library', got "
                             f"{self.linalg!r}")
        if self.kernel not in ("auto", "xla", "fused"):
            raise ValueError(f"data.kernel must be 'auto', 'xla' or 'fused', got "
                             f"{self.kernel!r}")
        if self.hessian not in ("full", "gauss_newton"):
            raise ValueError(f"data.hessian must be 'full' or 'gauss_newton', got {self.hessian!r}")
        return self


# How the samples are computed, not what they are: left out of the config hash, and a
# record without one of them takes its default.
RUNTIME_FIELDS = ("batch_long", "batch_short", "cold_start_probe", "workers", "linalg",
                  "kernel")


def check_speed(data: DataConfig, gait: GaitConfig) -> None:
    """|v_cmd| must stay within what the gait supports (raises ValueError)."""
    gait.validate()
    if data.v_max > gait.max_speed() + 1e-12:
        raise ValueError(f"data.v_max={data.v_max} m/s exceeds what gait {gait.name!r} "
                         f"supports ({gait.max_speed()} m/s)")


def data_from_record(record: dict, source: str = "the record") -> DataConfig:
    """The :class:`DataConfig` of a manifest's ``config["data"]`` (``source``: its file, for
    the error). A field it lacks raises ValueError naming it (a manifest of format version
    1: re-save it with :data:`UPGRADE_SCRIPT`); unknown ones are ignored."""
    known = [f.name for f in dataclasses.fields(DataConfig)]
    missing = [k for k in known if k not in record and k not in RUNTIME_FIELDS]
    if missing:
        raise ValueError(f"{source}: config.data lacks {missing}; upgrade it with "
                         f"python {UPGRADE_SCRIPT} DIR")
    return DataConfig(**{k: record[k] for k in known if k in record})


def config_hash(data: DataConfig, gait: GaitConfig, ocp: OCPConfig) -> str:
    """Hash of every setting that changes the generated samples (not batch sizes): the data
    settings and the :func:`vnqp.ocp.problem_record` of (gait, ocp).

    Compaction is included: a continued solve restarts its regularisation, so its result
    differs from a one-pass solve within the solve tolerance."""
    d = dataclasses.asdict(data)
    for k in RUNTIME_FIELDS:
        d.pop(k)
    blob = json.dumps({"data": d, "problem": problem_record(gait, ocp)}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]
