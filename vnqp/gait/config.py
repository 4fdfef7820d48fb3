"""The gait stage's settings: one JAX-free dataclass (DESIGN §2).

:meth:`GaitConfig.gait` builds the :class:`vnqp.gait.Gait` every consumer uses (the
pattern generator, the OCP's contact schedule, the controller's clock).
"""

from dataclasses import dataclass


@dataclass
class GaitConfig:
    """A named gait (:data:`vnqp.gait.GAITS`: its phase offsets) with its timing.

    Attributes:
      name: ``trot`` | ``bound`` | ``pace`` | ``pronk``.
      cycle: cycle duration [s] (the bound preset, ``vnqp/conf/gait/bound.yaml``, sets 0.2).
      stance_fraction: fraction of the cycle each leg is in stance, in (0, 1].
    """

    name: str = "trot"
    cycle: float = 0.4
    stance_fraction: float = 0.5

    def gait(self):
        """The :class:`vnqp.gait.Gait` of these settings."""
        from vnqp.gait.gaits import get_gait

        return get_gait(self.name, cycle=self.cycle, stance_fraction=self.stance_fraction)

    def max_speed(self) -> float:
        """Largest commanded speed [m/s] the gait is generated and evaluated at."""
        from vnqp.gait.gaits import MAX_SPEED

        return MAX_SPEED[self.name]

    def validate(self) -> "GaitConfig":
        """Raise ValueError naming the first bad field (``gait.<name>``)."""
        from vnqp.gait.gaits import GAITS

        if self.name not in GAITS:
            raise ValueError(f"gait.name={self.name!r} is not a known gait ({sorted(GAITS)})")
        if not self.cycle > 0:
            raise ValueError(f"gait.cycle must be > 0, got {self.cycle}")
        if not 0 < self.stance_fraction <= 1:
            raise ValueError(f"gait.stance_fraction must be in (0, 1], got "
                             f"{self.stance_fraction}")
        return self
