"""Per-component affine normaliser ``z = (y − mean) / std``, fitted in float64 on the host.

The ValueNet targets are differences of large numbers (|g| up to 1e5, |V^vv| up to 1e6) with
per-component scales many decades apart, so the network regresses ``z`` and
:meth:`Normalizer.denormalize` maps predictions back to physical units (paper §IV).
"""

import jax.numpy as jnp
import numpy as np
from flax import struct


@struct.dataclass
class Normalizer:
    """``mean, std``: [D]. Components whose spread is numerically zero have ``std = 1``."""

    mean: jnp.ndarray
    std: jnp.ndarray

    def normalize(self, y):
        """[..., D] physical → [..., D] normalised, in ``y``'s dtype."""
        return (y - self.mean.astype(y.dtype)) / self.std.astype(y.dtype)

    def denormalize(self, z):
        """[..., D] normalised → [..., D] physical, in ``z``'s dtype (inverse of normalize)."""
        return z * self.std.astype(z.dtype) + self.mean.astype(z.dtype)

    @property
    def dim(self) -> int:
        return int(np.shape(self.mean)[-1])

    def to_json(self) -> dict:
        """Exact (float64 ``repr`` round-trips) JSON form."""
        return {"mean": [float(v) for v in np.asarray(self.mean, np.float64)],
                "std": [float(v) for v in np.asarray(self.std, np.float64)]}

    @classmethod
    def from_json(cls, d: dict) -> "Normalizer":
        return cls(mean=np.asarray(d["mean"], np.float64), std=np.asarray(d["std"], np.float64))


def fit_normalizer(y, rel_floor: float = 1e-9) -> Normalizer:
    """Mean and standard deviation of ``y`` [N, D] per component, in float64 (numpy).

    A component with ``std <= rel_floor * max(1, max|y|)`` (constant up to rounding, e.g. a
    V^vv entry that never varies) gets ``std = 1``, so it is only shifted, never divided by
    ~0. Returns numpy float64 arrays; they become device arrays of the compute dtype when
    passed into jitted code.
    """
    y = np.asarray(y, np.float64)
    if y.ndim != 2 or y.shape[0] == 0:
        raise ValueError(f"fit_normalizer expects [N, D] with N >= 1, got shape {y.shape}")
    if not np.isfinite(y).all():
        raise ValueError("fit_normalizer: data contain non-finite values")
    mean = y.mean(axis=0)
    std = y.std(axis=0)
    scale = np.maximum(1.0, np.abs(y).max(axis=0))
    std = np.where(std > rel_floor * scale, std, 1.0)
    return Normalizer(mean=mean, std=std)
