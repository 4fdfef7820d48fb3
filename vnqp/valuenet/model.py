"""The value network: an MLP from features φ [F] to ``[g (6), vec(V^vv) (36)]`` (DESIGN §5).

``vec`` is row-major (``V.reshape(36)``). The network predicts all 36 entries of V^vv, as the
paper does; :func:`predict` returns the symmetric part ``(A + Aᵀ)/2`` of the predicted
matrix ``A`` in physical units, so the controller always gets a symmetric V^vv.
"""

import jax
import jax.numpy as jnp
from flax import linen as nn
from flax import struct

from vnqp.valuenet.config import ValueNetConfig
from vnqp.valuenet.normalizer import Normalizer

N_G = 6
N_TARGETS = N_G + N_G * N_G  # 42
TARGET_LAYOUT = "g[6] + V^vv[6,6] row-major (42)"

ACTIVATIONS = {
    "tanh": jnp.tanh,
    "relu": jax.nn.relu,
    "gelu": jax.nn.gelu,
    "silu": jax.nn.silu,
    "elu": jax.nn.elu,
    "softplus": jax.nn.softplus,
}


class ValueNetModel(nn.Module):
    """MLP: ``config.depth`` × Dense(``config.width``) + activation, then Dense(42).

    Input [..., F] (normalised features), output [..., 42] (normalised targets).
    """

    config: ValueNetConfig
    n_out: int = N_TARGETS
    param_dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, x):
        act = ACTIVATIONS[self.config.activation]
        for i in range(self.config.depth):
            x = act(nn.Dense(self.config.width, param_dtype=self.param_dtype,
                             name=f"hidden_{i}")(x))
        return nn.Dense(self.n_out, param_dtype=self.param_dtype, name="head")(x)


@struct.dataclass
class ValueNetParams:
    """Everything :func:`predict` needs: network variables, both normalisers, architecture.

    ``net``: Flax variables ``{"params": ...}``; ``features``: Normalizer [F] (identity when
    ``config.normalize_features`` is off); ``targets``: Normalizer [42]; ``config`` is a
    static (non-pytree) field, so a ValueNetParams passes through jit/vmap as one argument.
    """

    net: dict
    features: Normalizer
    targets: Normalizer
    config: ValueNetConfig = struct.field(pytree_node=False)

    @property
    def feature_dim(self) -> int:
        return self.features.dim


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
    x = params.features.normalize(jnp.asarray(phi, dtype))
    return ValueNetModel(params.config, param_dtype=dtype).apply(params.net, x)


def predict(params: ValueNetParams, phi):
    """g [..., 6], V^vv [..., 6, 6] (symmetric, physical units) at features φ [..., F].

    Works on one feature vector or any batch shape; jit- and vmap-able (``params`` is a
    pytree with the architecture in its static part).
    """
    z = apply_normalized(params, phi)
    g, a = unpack_targets(params.targets.denormalize(z))
    return g, 0.5 * (a + jnp.swapaxes(a, -1, -2))


def make_predict(params: ValueNetParams):
    """``predict`` with ``params`` bound, jitted: φ [..., F] → (g [..., 6], V^vv [..., 6, 6])."""
    fn = jax.jit(predict)
    return lambda phi: fn(params, phi)
