"""Typed configuration of the value network and its training (plain dataclasses, no Hydra).

Kept free of JAX imports so :mod:`vnqp.apps.config` can nest these as Hydra structured-config
schemas without pulling in Flax/optax/orbax.
"""

from dataclasses import asdict, dataclass, field

ACTIVATION_NAMES = ("tanh", "relu", "gelu", "silu", "elu", "softplus")
TARGET_KINDS = ("g", "velocity", "full")


@dataclass(unsafe_hash=True)
class ValueNetConfig:
    """Architecture: ``depth`` hidden Dense layers of ``width`` units, then a linear head.

    Paper defaults: 3 × 256, tanh. φ is standardised with statistics of the training split
    (the paper is silent on input scaling). ``normalize_targets``: regress standardised
    targets (the paper's choice; ``False`` regresses them in physical units, an ablation of
    ``experiment=learning_ablations_train``). ``drop_foot_positions``: zero φ's foot
    positions (``φ[PHI.feet]``, :data:`vnqp.data.features.PHI`) in training and prediction
    (the same preset's ablation of φ).
    Hashable (``unsafe_hash``) because it is a static field of :class:`ValueNetParams`;
    do not mutate an instance that is in use.
    """

    width: int = 256
    depth: int = 3
    activation: str = "tanh"
    # What the net regresses: "g" (the paper's linear coefficient) or "velocity"
    # (Δv = −V^vv⁻¹ g − v, the value's preferred next velocity minus the current one;
    # predict() turns it back into g = −V^vv (v + Δv)), both with V^vv (42 outputs); or
    # "full": the paper's unreduced QP coefficients, V^x − V^xx x̂ [12] and V^xx [12, 12]
    # at knot 1 (156 outputs; needs a dataset made with data.store_expansion=true), reduced
    # to (g, V^vv) at the current state by predict(). See vnqp.valuenet.model.
    targets: str = "velocity"
    normalize_targets: bool = True
    drop_foot_positions: bool = False

    def validate(self) -> "ValueNetConfig":
        if self.targets not in TARGET_KINDS:
            raise ValueError(f"model.targets={self.targets!r} is not one of {TARGET_KINDS}")
        if self.width < 1 or self.depth < 0:
            raise ValueError(f"model width must be >= 1 and depth >= 0, got {self}")
        if self.activation not in ACTIVATION_NAMES:
            raise ValueError(f"model.activation={self.activation!r} is not one of "
                             f"{ACTIVATION_NAMES}")
        return self


@dataclass
class TrainConfig:
    """Training hyperparameters (paper: Adam 3e-4, batch 128, 256 epochs, L1 loss).

    ``val_fraction`` of the long trajectories (not samples) form the validation split.
    Each epoch drops its last partial batch (``N_train // batch_size`` steps; the per-epoch
    shuffle makes every sample count across epochs). ``checkpoint_every``: save every that
    many epochs (and always after the last one); ``ckpt_dir=None``: no checkpoints.
    ``restart=True``: delete checkpoints in ``ckpt_dir`` that do not match this config and
    data instead of raising. ``log_every``: progress line period in epochs (0: silent).
    ``scan_unroll``: ``lax.scan`` unroll of the epoch's step loop (a speed knob; it may
    change float rounding, so keep it fixed across a resume for a bit-identical result).
    ``devices``: data-parallel training over the first that many of ``jax.devices()`` (0:
    all; several processes: all of theirs); like ``scan_unroll`` it changes only the float
    rounding (the order of the gradient sums).
    """

    model: ValueNetConfig = field(default_factory=ValueNetConfig)
    learning_rate: float = 3e-4
    batch_size: int = 128
    epochs: int = 256
    val_fraction: float = 0.1
    seed: int = 0
    checkpoint_every: int = 16
    max_to_keep: int = 3
    ckpt_dir: str | None = None
    log_dir: str | None = None
    restart: bool = False
    log_every: int = 16
    scan_unroll: int = 1
    devices: int = 0
    # Fine-tuning: start from this checkpoint's weights and keep its normalisers (a ckpt_dir;
    # its latest epoch), instead of a fresh network with normalisers fitted to this data.
    init_from: str | None = None
    # Symmetries of the robot and gait (vnqp.data.symmetry: "turn", "mirror_y",
    # "mirror_x") whose transformed copies of the training split are trained on as well
    # (no extra solves; validation stays as solved). Named ones must hold for the dataset's
    # gait and robot; ["auto"]: every one that holds (none for a dataset that does not
    # record its gait and robot); []: none (the paper's, and the committed nets'). An epoch
    # is (1 + the number used) times as long (docs/results.md, "Symmetries").
    symmetries: list[str] = field(default_factory=lambda: ["auto"])

    def validate(self) -> "TrainConfig":
        self.model.validate()
        if not self.learning_rate > 0:
            raise ValueError(f"learning_rate must be > 0, got {self.learning_rate}")
        for name in ("batch_size", "checkpoint_every", "max_to_keep", "scan_unroll"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.devices < 0:
            raise ValueError(f"devices must be >= 0 (0: all), got {self.devices}")
        if self.epochs < 0 or self.log_every < 0:
            raise ValueError(f"epochs and log_every must be >= 0, got {self.epochs}, "
                             f"{self.log_every}")
        if not 0 <= self.val_fraction < 1:
            raise ValueError(f"val_fraction must be in [0, 1), got {self.val_fraction}")
        from vnqp.data.symmetry import check_names  # raises naming a bad one

        check_names(self.symmetries)
        return self

    def fingerprint(self) -> dict:
        """The fields that determine the trained result up to a given epoch (for resume).

        ``epochs`` is left out so a run can be extended; paths, logging, checkpoint cadence,
        ``scan_unroll`` and ``devices`` do not change the numbers either (up to rounding).
        """
        d = asdict(self)
        for k in ("epochs", "checkpoint_every", "max_to_keep", "ckpt_dir", "log_dir",
                  "restart", "log_every", "scan_unroll", "devices"):
            d.pop(k)
        d["symmetries"] = list(d["symmetries"])
        return d
