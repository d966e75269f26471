"""Action spaces: how a policy's raw output becomes an action, a BC loss and the measures.

An action is always a flat float32 vector ``[size]``. A policy network emits ``[out_size]``
raw outputs ("logits"). Each space defines, for one sample (vmap or broadcast for more):

* ``loss(out, target)``         BC loss (negative log-likelihood or squared error) ``[]``;
* ``mean_action(out)``          the expected action: key probabilities, squashed values;
* ``act(mean)``                 the deterministic action from an expected action
  (keys pressed when p > 0.5), so an ensemble acts on the mean of its members;
* ``discrepancy(a_exp, mean)``  ``||a_exp - mean||^2``, the Lazy/Ensemble-DAgger measure;
* ``doubt(means)``              ensemble variance: per-dimension variance over the ``N``
  members of ``means [N, size]``, summed over dimensions.

Spaces are frozen dataclasses: hashable, so they are static configuration.
"""

from __future__ import annotations

import dataclasses
from typing import Tuple, Union

import jax
import jax.numpy as jnp
import optax


@dataclasses.dataclass(frozen=True)
class Box:
    """Continuous actions in [-1, 1]^size (HalfCheetah). Outputs are squashed by tanh."""

    size: int

    @property
    def out_size(self) -> int:
        return self.size

    def mean_action(self, out: jax.Array) -> jax.Array:
        return jnp.tanh(out)

    def act(self, mean: jax.Array) -> jax.Array:
        return mean

    def loss(self, out: jax.Array, target: jax.Array) -> jax.Array:
        return jnp.sum(jnp.square(jnp.tanh(out) - target), axis=-1)


@dataclasses.dataclass(frozen=True)
class Keys:
    """``size`` independent keys, each pressed (1.0) or not (0.0), several at once (RaceCar).

    One Bernoulli per key: BC is the sigmoid cross-entropy, the deterministic action
    presses the keys whose probability exceeds one half.
    """

    size: int

    @property
    def out_size(self) -> int:
        return self.size

    def mean_action(self, out: jax.Array) -> jax.Array:
        return jax.nn.sigmoid(out)

    def act(self, mean: jax.Array) -> jax.Array:
        return (mean > 0.5).astype(jnp.float32)

    def loss(self, out: jax.Array, target: jax.Array) -> jax.Array:
        return jnp.sum(optax.sigmoid_binary_cross_entropy(out, target), axis=-1)


Part = Union[Box, Keys]


@dataclasses.dataclass(frozen=True)
class Composite:
    """Concatenation of parts, e.g. ``Composite((Keys(4), Box(1)))``: Maze's four movement
    keys plus a rotation. The action vector is the parts' vectors end to end."""

    parts: Tuple[Part, ...]

    @property
    def size(self) -> int:
        return sum(p.size for p in self.parts)

    @property
    def out_size(self) -> int:
        return sum(p.out_size for p in self.parts)

    def _split(self, x: jax.Array, attr: str):
        sizes = [getattr(p, attr) for p in self.parts]
        bounds = [sum(sizes[:i]) for i in range(1, len(sizes))]
        return jnp.split(x, bounds, axis=-1)

    def mean_action(self, out: jax.Array) -> jax.Array:
        outs = self._split(out, "out_size")
        return jnp.concatenate([p.mean_action(o) for p, o in zip(self.parts, outs)], axis=-1)

    def act(self, mean: jax.Array) -> jax.Array:
        means = self._split(mean, "size")
        return jnp.concatenate([p.act(m) for p, m in zip(self.parts, means)], axis=-1)

    def loss(self, out: jax.Array, target: jax.Array) -> jax.Array:
        outs = self._split(out, "out_size")
        targets = self._split(target, "size")
        return sum(p.loss(o, t) for p, o, t in zip(self.parts, outs, targets))


ActionSpace = Union[Box, Keys, Composite]


def discrepancy(a_exp: jax.Array, mean: jax.Array) -> jax.Array:
    """``||a_exp - pi(s)||^2`` with ``pi(s)`` the (ensemble) expected action. ``[..., size] -> [...]``"""
    return jnp.sum(jnp.square(a_exp - mean), axis=-1)


def doubt(member_means: jax.Array) -> jax.Array:
    """Ensemble variance: ``[N, ..., size] -> [...]`` (zero for a single member)."""
    return jnp.sum(jnp.var(member_means, axis=0), axis=-1)


def validate_space(space) -> None:
    if not isinstance(space, (Box, Keys, Composite)):
        raise ValueError(
            f"action_space = {space!r} is not an action space; allowed: "
            "Box(size), Keys(size), Composite((Keys(n), Box(m), ...))"
        )
    parts = space.parts if isinstance(space, Composite) else (space,)
    for p in parts:
        if not isinstance(p, (Box, Keys)) or not isinstance(p.size, int) or p.size <= 0:
            raise ValueError(
                f"action_space part {p!r}: size must be a positive int; parts must be Box or Keys"
            )
