"""The value network: an MLP from features φ [F] to ``[a (6), vec(V^vv) (36)]`` (DESIGN §5).

``vec`` is row-major (``V.reshape(36)``). The network predicts all 36 entries of V^vv, as the
paper does; :func:`predict` returns the symmetric part ``(A + Aᵀ)/2`` of the predicted
matrix ``A`` in physical units, so the controller always gets a symmetric V^vv.

The first six outputs ``a`` depend on ``ValueNetConfig.targets``:

- ``"g"`` (the paper): ``a = g``, the linear coefficient of the value in ``v_{t+1}``.
- ``"velocity"`` (default): ``a = Δv = −V^vv⁻¹ g − v``, where ``v = φ[PHI.velocity]`` is the
  current CoM and angular velocity (:data:`vnqp.data.features.PHI`), so ``v + Δv`` is the
  next velocity the value prefers, and :func:`predict` returns ``g = −V^vv (v + Δv)``. The
  same information, but ``g ≈ −V^vv v̂₁`` is dominated by a large term the controller does
  not need to learn (``|V^vv|`` ~ 1e2–1e4, so an error of 1 in g moves the QP's velocity
  target by ~1e-3 m/s). docs/deviations.md compares the two.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
from flax import linen as nn
from flax import struct

from vnqp.data.features import PHI
from vnqp.ocp.config import OCPConfig
from vnqp.valuenet.config import ACTIVATION_NAMES, ValueNetConfig
from vnqp.valuenet.normalizer import Normalizer

N_G = 6
N_TARGETS = N_G + N_G * N_G  # 42
TARGET_LAYOUT = "g[6] + V^vv[6,6] row-major (42)"
N_X = 12
N_FULL = N_X + N_X * N_X  # 156
FULL_LAYOUT = "V^x - V^xx x_hat [12] + V^xx[12,12] row-major (156), CoM x/y relative to x0"
# [s] the OCP knot interval the "full" reduction assumes (s_1 = s_0 + dt v_0): the default
# one; training refuses a dataset of another (vnqp.valuenet.data).
FULL_DT = OCPConfig().dt


def n_targets(config: ValueNetConfig) -> int:
    """Network outputs for ``config.targets``: 42, or 156 for "full"."""
    return N_FULL if config.targets == "full" else N_TARGETS


def target_layout(config: ValueNetConfig) -> str:
    return FULL_LAYOUT if config.targets == "full" else TARGET_LAYOUT


def full_targets(Vx1, Vxx1, x1, x0) -> np.ndarray:
    """Targets [N, 156] of ``targets="full"`` (host, float64): a = V^x₁ − V^xx₁ x̂₁ and V^xx₁,
    with the CoM's x/y in x̂₁ taken relative to x₀'s (the value does not see them)."""
    Vx1, Vxx1 = np.asarray(Vx1, np.float64), np.asarray(Vxx1, np.float64)
    x1 = np.array(x1, np.float64)
    x1[..., :2] -= np.asarray(x0, np.float64)[..., :2]
    a = Vx1 - np.einsum("...ij,...j->...i", Vxx1, x1)
    return np.concatenate([a, Vxx1.reshape(*Vxx1.shape[:-2], N_X * N_X)], axis=-1)


def reduce_full(phi, y):
    """(g [..., 6], V^vv [..., 6, 6]) from "full" outputs y [..., 156] at features φ: the QP's
    terms in v₁ of aᵀx₁ + ½ x₁ᵀ V^xx x₁ with s₁ = s₀ + dt v₀ (relative x/y: 0 + dt ċ_xy),
    i.e. g = a_v + V^xx_vs s₁, V^vv = V^xx_vv (DESIGN §5 with the expansion point in a)."""
    a, m = y[..., :N_X], y[..., N_X:].reshape(*y.shape[:-1], N_X, N_X)
    m = 0.5 * (m + jnp.swapaxes(m, -1, -2))
    phi = jnp.asarray(phi, y.dtype)
    z_ang, vel = phi[..., PHI.pose], phi[..., PHI.velocity]  # z, roll, pitch, yaw; ċ, ω
    s0 = jnp.concatenate([jnp.zeros_like(z_ang[..., :2]), z_ang], axis=-1)
    s1 = s0 + FULL_DT * vel
    g = a[..., 6:] + jnp.einsum("...ij,...j->...i", m[..., 6:, :6], s1)
    return g, m[..., 6:, 6:]

ACTIVATIONS = {name: getattr(jax.nn, name) for name in ACTIVATION_NAMES}  # jax.nn.tanh is jnp.tanh


class ValueNetModel(nn.Module):
    """MLP: ``config.depth`` × Dense(``config.width``) + activation, then a linear head of
    :func:`n_targets` outputs (42; 156 for ``targets="full"``).

    Input [..., F] (normalised features), output (normalised targets).
    """

    config: ValueNetConfig
    param_dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, x):
        act = ACTIVATIONS[self.config.activation]
        for i in range(self.config.depth):
            x = act(nn.Dense(self.config.width, param_dtype=self.param_dtype,
                             name=f"hidden_{i}")(x))
        return nn.Dense(n_targets(self.config), param_dtype=self.param_dtype, name="head")(x)


@struct.dataclass
class ValueNetParams:
    """Everything :func:`predict` needs: network variables, both normalisers, architecture.

    ``net``: Flax variables ``{"params": ...}``; ``features``: Normalizer [F]; ``targets``:
    Normalizer [42] (or [156]); ``config`` is a static (non-pytree) field, so a
    ValueNetParams passes through jit/vmap as one argument.
    """

    net: dict
    features: Normalizer
    targets: Normalizer
    config: ValueNetConfig = struct.field(pytree_node=False)

    @property
    def feature_dim(self) -> int:
        return self.features.dim


def input_features(config: ValueNetConfig, phi):
    """φ [..., F] as the network sees it: foot positions zeroed under
    ``config.drop_foot_positions`` (numpy in, numpy out; jax in, jax out)."""
    if not config.drop_foot_positions:
        return phi
    mask = np.ones(phi.shape[-1], np.float64)
    mask[PHI.feet] = 0.0
    return phi * mask.astype(phi.dtype)


def encode_targets(config: ValueNetConfig, phi: np.ndarray, g: np.ndarray,
                   vvv: np.ndarray) -> np.ndarray:
    """Training targets [N, 42] (host, float64) from features φ [N, F] and (g, V^vv).

    Raises ValueError when ``config.targets == "velocity"`` and a V^vv is not positive
    definite (Δv is undefined there) or φ has no velocity entries.
    """
    g, vvv = np.asarray(g, np.float64), np.asarray(vvv, np.float64)
    if config.targets == "velocity":
        phi = np.asarray(phi, np.float64)
        if phi.shape[-1] < PHI.velocity.stop:
            raise ValueError(f"targets='velocity' needs φ[PHI.velocity] = velocities; φ has "
                             f"{phi.shape[-1]} entries")
        sym = 0.5 * (vvv + np.swapaxes(vvv, -1, -2))
        lam_min = np.linalg.eigvalsh(sym)[..., 0]
        if np.any(~(lam_min > 0)):
            bad = np.flatnonzero(~(lam_min > 0))
            raise ValueError(f"targets='velocity' needs positive definite V^vv; {bad.size} "
                             f"samples are not (first: index {bad[0]}, smallest eigenvalue "
                             f"{lam_min[bad[0]]:.3g}); use valuenet.model.targets=g")
        a = -np.linalg.solve(sym, g[..., None])[..., 0] - phi[..., PHI.velocity]
    else:
        a = g
    return np.concatenate([a, vvv.reshape(*vvv.shape[:-2], N_G * N_G)], axis=-1)


def decode_targets(config: ValueNetConfig, phi, y):
    """(g [..., 6], V^vv [..., 6, 6] symmetric) from outputs y [..., 42] (or [..., 156] for
    "full") in physical units."""
    if config.targets == "full":
        return reduce_full(phi, y)
    a, m = unpack_targets(y)
    vvv = 0.5 * (m + jnp.swapaxes(m, -1, -2))
    if config.targets == "velocity":
        v = jnp.asarray(phi, y.dtype)[..., PHI.velocity]
        return -jnp.einsum("...ij,...j->...i", vvv, v + a), vvv
    return a, vvv


def pack_targets(g, vvv):
    """g [..., 6], V^vv [..., 6, 6] → [..., 42] (row-major vec)."""
    return jnp.concatenate([g, vvv.reshape(*vvv.shape[:-2], N_G * N_G)], axis=-1)


def unpack_targets(y):
    """[..., 42] → (g [..., 6], A [..., 6, 6]) with A as predicted (not symmetrised)."""
    return y[..., :N_G], y[..., N_G:].reshape(*y.shape[:-1], N_G, N_G)


def init_net(config: ValueNetConfig, feature_dim: int, key, param_dtype=jnp.float32) -> dict:
    """Flax variables of a fresh network for inputs [F]."""
    model = ValueNetModel(config, param_dtype=param_dtype)
    return model.init(key, jnp.zeros((1, feature_dim), param_dtype))


def apply_normalized(params: ValueNetParams, phi):
    """Raw network output [..., 42] in normalised target units, from physical φ [..., F]."""
    dtype = jax.tree_util.tree_leaves(params.net)[0].dtype
    x = params.features.normalize(input_features(params.config, jnp.asarray(phi, dtype)))
    return ValueNetModel(params.config, param_dtype=dtype).apply(params.net, x)


def predict(params: ValueNetParams, phi):
    """g [..., 6], V^vv [..., 6, 6] (symmetric, physical units) at features φ [..., F].

    Works on one feature vector or any batch shape; jit- and vmap-able (``params`` is a
    pytree with the architecture in its static part).
    """
    z = apply_normalized(params, phi)
    return decode_targets(params.config, phi, params.targets.denormalize(z))


def make_predict(params: ValueNetParams):
    """``predict`` with ``params`` bound, jitted: φ [..., F] → (g [..., 6], V^vv [..., 6, 6]).

    The weights are constants of the compiled function: a call dispatches one array, not
    the parameter pytree (less dispatch work per call, for a controller's step)."""
    return jax.jit(functools.partial(predict, params))
