"""Synthetic ValueNet data with known targets, for tests and benchmarks.

Features follow smooth per-trajectory paths (so neighbouring knots are correlated, as in
the real data); targets are fixed smooth functions of φ with the real data's scales:
``g = s_g ⊙ (A φ + sin(B φ))`` (|g| ~ 1e2…1e5) and
``V^vv = D (L Lᵀ / F + I) D`` with ``L = reshape(C φ)`` and ``D = diag(10^1.5 … 10^3)``
(|V^vv| ~ 1e3…1e6), symmetric; row/column 5 of ``L`` is zero, so ``V^vv[5, :]`` is constant
(it exercises the normaliser's std guard).
"""

from typing import NamedTuple

import numpy as np


class SyntheticDataset(NamedTuple):
    """features [N, F], g [N, 6], Vvv [N, 6, 6] (float64), traj_id [N], knot [N]."""

    features: np.ndarray
    g: np.ndarray
    Vvv: np.ndarray
    traj_id: np.ndarray
    knot: np.ndarray
    manifest_hash: str = ""


class TargetFunction(NamedTuple):
    a: np.ndarray  # [6, F]
    b: np.ndarray  # [6, F]
    c: np.ndarray  # [36, F]
    s_g: np.ndarray  # [6]
    d: np.ndarray  # [6]

    def __call__(self, phi):
        """phi [N, F] → g [N, 6], Vvv [N, 6, 6] (float64)."""
        phi = np.asarray(phi, np.float64)
        g = self.s_g * (phi @ self.a.T + np.sin(phi @ self.b.T))
        L = (phi @ self.c.T).reshape(-1, 6, 6)
        L[:, 5, :] = 0.0
        L[:, :, 5] = 0.0
        F = phi.shape[1]
        core = L @ np.swapaxes(L, 1, 2) / F + np.eye(6)
        return g, self.d[:, None] * core * self.d[None, :]


def target_function(feature_dim: int, seed: int = 0) -> TargetFunction:
    rng = np.random.default_rng(seed)
    F = feature_dim
    return TargetFunction(a=rng.normal(size=(6, F)) / np.sqrt(F),
                          b=rng.normal(size=(6, F)) / np.sqrt(F),
                          c=rng.normal(size=(36, F)) / np.sqrt(F),
                          s_g=10.0 ** np.linspace(2, 5, 6),
                          d=10.0 ** np.linspace(1.5, 3, 6))


def synthetic_dataset(n_traj: int, knots: int, feature_dim: int = 32, seed: int = 0,
                      fn_seed: int = 0, dtype=np.float64) -> SyntheticDataset:
    """``n_traj × knots`` samples; φ on a smooth random path per trajectory."""
    rng = np.random.default_rng(seed)
    F = feature_dim
    t = np.arange(knots) / max(knots, 1)
    base = rng.normal(size=(n_traj, 1, F))
    freq = rng.uniform(1.0, 4.0, size=(n_traj, 1, F))
    phase = rng.uniform(0, 2 * np.pi, size=(n_traj, 1, F))
    phi = (base + 0.5 * np.sin(2 * np.pi * freq * t[None, :, None] + phase)).reshape(-1, F)
    g, v = target_function(F, fn_seed)(phi)
    return SyntheticDataset(features=phi.astype(dtype), g=g.astype(dtype), Vvv=v.astype(dtype),
                            traj_id=np.repeat(np.arange(n_traj), knots),
                            knot=np.tile(np.arange(knots), n_traj))
