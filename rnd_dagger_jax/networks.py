"""Networks: the policy MLP and the two networks of Random Network Distillation."""

from __future__ import annotations

from typing import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp


class MLP(nn.Module):
    """``[..., in] -> [..., out]``: ``len(hidden)`` ReLU layers, then a linear layer.

    With ``hidden == ()`` it is a single linear map (the paper's "0 layers" RND network).
    """

    hidden: Sequence[int]
    out: int
    kernel_scale: float = 1.0  # variance scale of the final layer's init

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for width in self.hidden:
            x = nn.relu(nn.Dense(width)(x))
        init = nn.initializers.variance_scaling(self.kernel_scale, "fan_in", "truncated_normal")
        return nn.Dense(self.out, kernel_init=init)(x)


def policy_network(hidden: Sequence[int], out_size: int) -> MLP:
    """The BC policy: normalised observation ``[..., obs]`` to raw action outputs."""
    return MLP(tuple(hidden), out_size, kernel_scale=0.01)


def rnd_networks(hidden_size: int, num_layers: int, out_size: int) -> tuple[MLP, MLP]:
    """RND target and predictor with the paper's knobs (hidden size, number of layers).

    Reading of Table 4: "number of layers" counts the hidden layers added to a base hidden
    layer, so 0 layers is ``in -> hidden -> out`` (the hidden size matters even then).
    Target and predictor share the architecture; the target is fixed at its random init.
    """
    hidden = (hidden_size,) * (num_layers + 1)
    return MLP(hidden, out_size), MLP(hidden, out_size)


def init_ensemble(net: nn.Module, key: jax.Array, in_size: int, n: int):
    """Parameters of ``n`` independently initialised copies, stacked on a leading axis."""
    keys = jax.random.split(key, n)
    return jax.vmap(lambda k: net.init(k, jnp.zeros((in_size,), jnp.float32)))(keys)
