"""Action spaces: how a policy's raw output becomes an action, a BC loss and the measures.

An action is always a flat float32 vector ``[size]``. A policy network emits ``[out_size]``
raw outputs ("logits"). Each space defines, for one sample (vmap or broadcast for more):

* ``loss(out, target)``         BC loss (negative log-likelihood or squared error) ``[]``;
* ``mean_action(out)``          the expected action: key probabilities, squashed values;
* ``act(mean)``                 the deterministic action from an expected action
  (keys pressed when p > 0.5), so an ensemble acts on the mean of its members;
* ``discrepancy(a_exp, mean)``  ``||a_exp - mean||^2``, the Lazy/Ensemble-DAgger measure;
* ``doubt(means)``              ensemble variance: per-dimension variance over the ``N``
  members of ``means [N, size]``, summed over dimensions;
* ``in_bounds(space, action)``  whether an (expert's) action lies in the space: labels
  outside it cannot be reached by the policy and are counted by the rollout.

``for_env(env)`` builds the space an env declares (``action_low``/``action_high``, or
``discrete_actions``: ``envs.protocol`` documents them).

Spaces are frozen dataclasses: hashable, so they are static configuration.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Tuple, Union

import jax
import jax.numpy as jnp
import optax


Bound = Union[float, Tuple[float, ...]]


@dataclasses.dataclass(frozen=True)
class Box:
    """Continuous actions in ``[low, high]`` (default [-1, 1]^size, HalfCheetah). Outputs are
    squashed by tanh onto the bounds: ``mid + half * tanh(out)``. ``low``/``high`` are floats
    or tuples of ``size`` floats (hashable: a space is static configuration), e.g.
    ``Box(1, -2.0, 2.0)`` for gymnax's Pendulum torque."""

    size: int
    low: Bound = -1.0
    high: Bound = 1.0

    @property
    def out_size(self) -> int:
        return self.size

    def __repr__(self) -> str:  # the bounds only where they are not the default [-1, 1]
        if self.low == -1.0 and self.high == 1.0:
            return f"Box(size={self.size})"
        return f"Box(size={self.size}, low={self.low!r}, high={self.high!r})"

    @property
    def unit(self) -> bool:
        """Bounds [-1, 1] everywhere: plain tanh (bit for bit the unbounded-form squash)."""
        lo, hi = _as_tuple(self.low, self.size), _as_tuple(self.high, self.size)
        return all(v == -1.0 for v in lo) and all(v == 1.0 for v in hi)

    def bounds(self) -> Tuple[jax.Array, jax.Array]:
        """``(low [size], high [size])`` float32."""
        return (jnp.asarray(_as_tuple(self.low, self.size), jnp.float32),
                jnp.asarray(_as_tuple(self.high, self.size), jnp.float32))

    def mean_action(self, out: jax.Array) -> jax.Array:
        if self.unit:
            return jnp.tanh(out)
        lo, hi = self.bounds()
        return (hi + lo) / 2 + (hi - lo) / 2 * jnp.tanh(out)

    def act(self, mean: jax.Array) -> jax.Array:
        return mean

    def loss(self, out: jax.Array, target: jax.Array) -> jax.Array:
        return jnp.sum(jnp.square(self.mean_action(out) - target), axis=-1)

    def in_bounds(self, action: jax.Array) -> jax.Array:
        lo, hi = self.bounds()
        return jnp.all((action >= lo) & (action <= hi), axis=-1)


def _as_tuple(v: Bound, size: int) -> Tuple[float, ...]:
    return tuple(float(x) for x in v) if isinstance(v, tuple) else (float(v),) * size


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

    def in_bounds(self, action: jax.Array) -> jax.Array:
        return jnp.all((action >= 0.0) & (action <= 1.0), axis=-1)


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

    def in_bounds(self, action: jax.Array) -> jax.Array:
        parts = self._split(action, "size")
        return jnp.all(jnp.stack([p.in_bounds(a) for p, a in zip(self.parts, parts)]), axis=0)


ActionSpace = Union[Box, Keys, Composite]


def discrepancy(a_exp: jax.Array, mean: jax.Array) -> jax.Array:
    """``||a_exp - pi(s)||^2`` with ``pi(s)`` the (ensemble) expected action. ``[..., size] -> [...]``"""
    return jnp.sum(jnp.square(a_exp - mean), axis=-1)


def doubt(member_means: jax.Array) -> jax.Array:
    """Ensemble variance: ``[N, ..., size] -> [...]`` (zero for a single member)."""
    return jnp.sum(jnp.var(member_means, axis=0), axis=-1)


def in_bounds(space: ActionSpace, action: jax.Array) -> jax.Array:
    """``action [..., size] -> [...]`` bool: every entry inside the space (Box bounds, keys
    in [0, 1])."""
    return space.in_bounds(action)


def parts_of(space: ActionSpace) -> Tuple[Part, ...]:
    return space.parts if isinstance(space, Composite) else (space,)


def for_env(env) -> ActionSpace:
    """The action space an env declares: ``Keys(action_size)`` for ``discrete_actions``
    (one key per choice, ``GymnaxAdapter``'s Discrete), else ``Box`` with the env's
    ``action_low``/``action_high`` (default [-1, 1], Brax's convention)."""
    size = int(env.action_size)
    if getattr(env, "discrete_actions", False):
        return Keys(size)
    low, high = getattr(env, "action_low", -1.0), getattr(env, "action_high", 1.0)
    fix = lambda v: v if isinstance(v, float) else tuple(float(x) for x in jnp.broadcast_to(jnp.asarray(v), (size,)))
    return Box(size, fix(low), fix(high))


def validate_space(space) -> None:
    if not isinstance(space, (Box, Keys, Composite)):
        raise ValueError(
            f"action_space = {space!r} is not an action space; allowed: "
            "Box(size, low, high), Keys(size), Composite((Keys(n), Box(m), ...))"
        )
    for p in parts_of(space):
        if not isinstance(p, (Box, Keys)) or not isinstance(p.size, int) or p.size <= 0:
            raise ValueError(
                f"action_space part {p!r}: size must be a positive int; parts must be Box or Keys"
            )
        if isinstance(p, Box):
            for name in ("low", "high"):
                v = getattr(p, name)
                ok = (isinstance(v, (int, float)) and not isinstance(v, bool)) or (
                    isinstance(v, tuple) and len(v) == p.size
                    and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v))
                if not ok:
                    raise ValueError(
                        f"action_space part {p!r}: Box.{name} = {v!r} is invalid; allowed: a float "
                        f"or a tuple of {p.size} floats")
            lo, hi = _as_tuple(p.low, p.size), _as_tuple(p.high, p.size)
            if not all(math.isfinite(a) and math.isfinite(b) and a < b for a, b in zip(lo, hi)):
                raise ValueError(
                    f"action_space part {p!r}: bounds low = {lo} and high = {hi} are invalid; "
                    "allowed: finite values with low < high in every dimension")
