"""Random Network Distillation: the out-of-distribution measure of RND-DAgger.

``m = ||f_targ(x) - f_pred(x)||^2`` (mean over output features) where ``x`` is the
normalised observation stacked with the ``H`` previous ones of the same episode (the
"historic context"). The predictor is trained on exactly the stacked inputs it is scored on.

What the networks see of each frame of the window is ``features(spec, stats, window)``, the
one transform that collection (``rollout.gated_step``), the thresholds
(``session.dataset_means``) and the predictor's fit (``train``) all call: each frame
standardised (with the std floor of ``spec.floor``), then either whole (``groups = None``)
or as groups of features, each pooled or not and weighted to count equally whatever its
width, optionally beside the goal-relative position ``goal - achieved``.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Optional, Tuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from rnd_dagger_jax import bc
from rnd_dagger_jax import buffer as buffer_lib
from rnd_dagger_jax import normalize


Group = Tuple[int, int, int]  # (start, stop, bins): features [start, stop), bins 0 keeps them


@dataclasses.dataclass(frozen=True)
class InputSpec:
    """What RND sees of one observation (static, hashable). Defaults: the SessionConfig's."""

    floor: str = "relative"  # std floor, normalize.floored's rule: "absolute" or "relative"
    floor_ratio: float = 0.1  # "relative": the floor is this x the median std
    # None: the whole standardised frame, unweighted. Else only these groups, each scaled
    # so that its features' total variance is the same for every group (a width-w group by
    # sqrt(W / (G w)), W the frame's total width, G the number of groups); bins > 0 pools
    # the group into that many means of contiguous features.
    groups: Optional[Tuple[Group, ...]] = None
    # Both set: ``goal - achieved`` (raw units, over the std of that difference) is appended
    # to each frame, as one more group when ``groups`` is given.
    goal_slice: Optional[Tuple[int, int]] = None
    achieved_slice: Optional[Tuple[int, int]] = None


def input_spec(cfg) -> InputSpec:
    """The ``InputSpec`` of a ``SessionConfig``."""
    rel = cfg.rnd_goal_relative
    return InputSpec(cfg.rnd_std_floor, cfg.rnd_std_floor_ratio, cfg.rnd_groups,
                     cfg.goal_slice if rel else None, cfg.achieved_slice if rel else None)


def validate_input(cfg, obs_dim: int) -> None:
    """``ValueError`` naming the SessionConfig field, its value and what is allowed."""
    if cfg.rnd_std_floor not in normalize.FLOORS:
        raise ValueError(f"SessionConfig.rnd_std_floor = {cfg.rnd_std_floor!r} is invalid; allowed: "
                         + ", ".join(normalize.FLOORS))
    r = cfg.rnd_std_floor_ratio
    if isinstance(r, bool) or not isinstance(r, (int, float)) or not (0 < r <= 1):
        raise ValueError(f"SessionConfig.rnd_std_floor_ratio = {r!r} is invalid; allowed: a number "
                         "with 0 < ratio <= 1")
    if not isinstance(cfg.rnd_goal_relative, bool):
        raise ValueError(f"SessionConfig.rnd_goal_relative = {cfg.rnd_goal_relative!r} is invalid; "
                         "allowed: True or False")
    if cfg.rnd_goal_relative and cfg.goal_slice is None:
        raise ValueError("SessionConfig.rnd_goal_relative = True needs goal_slice and achieved_slice; "
                         "allowed without them: False")
    groups = cfg.rnd_groups
    if groups is None:
        return
    allowed = (f"None or a non-empty tuple of (start, stop, bins) int triples with "
               f"0 <= start < stop <= {obs_dim} (the observation size) and 0 <= bins <= stop - start")
    if not isinstance(groups, tuple) or not groups:
        raise ValueError(f"SessionConfig.rnd_groups = {groups!r} is invalid; allowed: {allowed}")
    for g in groups:
        ok = (isinstance(g, tuple) and len(g) == 3
              and all(isinstance(i, int) and not isinstance(i, bool) for i in g)
              and 0 <= g[0] < g[1] <= obs_dim and 0 <= g[2] <= g[1] - g[0])
        if not ok:
            raise ValueError(f"SessionConfig.rnd_groups = {groups!r} is invalid at {g!r}; allowed: {allowed}")


def _group_widths(spec: InputSpec) -> list:
    widths = [(b or stop - start) for start, stop, b in spec.groups]
    if spec.goal_slice is not None:
        widths.append(spec.goal_slice[1] - spec.goal_slice[0])
    return widths


def frame_width(spec: InputSpec, obs_dim: int) -> int:
    """Width of one frame's features."""
    if spec.groups is not None:
        return sum(_group_widths(spec))
    goal = 0 if spec.goal_slice is None else spec.goal_slice[1] - spec.goal_slice[0]
    return obs_dim + goal


def input_width(spec: InputSpec, obs_dim: int, frames: int) -> int:
    """Width of the RND networks' input: ``frames`` (H + 1) frames of features."""
    return frames * frame_width(spec, obs_dim)


def _pool_matrix(width: int, bins: int) -> np.ndarray:
    """``[width, bins]``: the mean of each of ``bins`` near-equal runs of contiguous features."""
    edges = np.round(np.linspace(0, width, bins + 1)).astype(int)
    m = np.zeros((width, bins), np.float32)
    for j in range(bins):
        m[edges[j]:edges[j + 1], j] = 1.0 / (edges[j + 1] - edges[j])
    return m


def features(spec: InputSpec, stats: normalize.ObsStats, x: jax.Array) -> jax.Array:
    """The RND input of raw (stacked) observations: ``x [..., F d] -> [..., F frame_width]``
    for ``F`` frames of ``d = stats.mean.shape[0]`` features (oldest first), each frame
    transformed alike with the statistics of one observation."""
    d = stats.mean.shape[0]
    frames = x.shape[-1] // d
    x = x.reshape(x.shape[:-1] + (frames, d))
    st = normalize.floored(stats, spec.floor, spec.floor_ratio)
    xn = normalize.normalize(st, x)  # [..., F, d]
    parts = []
    if spec.groups is not None:
        for start, stop, bins in spec.groups:
            g = xn[..., start:stop]
            parts.append(g if bins == 0 else g @ _pool_matrix(stop - start, bins))
    else:
        parts.append(xn)
    if spec.goal_slice is not None:
        (g0, g1), (a0, a1) = spec.goal_slice, spec.achieved_slice
        scale = jnp.sqrt(jnp.square(st.std[g0:g1]) + jnp.square(st.std[a0:a1]))
        parts.append(jnp.clip((x[..., g0:g1] - x[..., a0:a1]) / scale, -normalize.CLIP, normalize.CLIP))
    if spec.groups is not None:
        widths = _group_widths(spec)
        total = sum(widths)
        parts = [p * math.sqrt(total / (len(widths) * w)) for p, w in zip(parts, widths)]
    out = jnp.concatenate(parts, axis=-1) if len(parts) > 1 else parts[0]
    return out.reshape(out.shape[:-2] + (frames * out.shape[-1],))


@struct.dataclass
class RNDState:
    target_params: dict  # fixed at init
    predictor: bc.TrainState  # params without a member axis


def init(target_net, predictor_net, key: jax.Array, in_dim: int, learning_rate) -> RNDState:
    kt, kp = jax.random.split(key)
    x = jnp.zeros((in_dim,), jnp.float32)
    target_params = target_net.init(kt, x)
    pred_params = predictor_net.init(kp, x)
    return RNDState(target_params, bc.TrainState(pred_params, bc.optimizer(learning_rate).init(pred_params)))


def error(target_net, predictor_net, state: RNDState, x_n: jax.Array) -> jax.Array:
    """RND error ``[..., in] -> [...]`` on normalised (stacked) inputs."""
    diff = target_net.apply(state.target_params, x_n) - predictor_net.apply(state.predictor.params, x_n)
    return jnp.mean(jnp.square(diff), axis=-1)


def train_step(target_net, predictor_net, state: RNDState, x_n: jax.Array):
    """One gradient step of the predictor towards the fixed target on ``x_n [M, in]``."""
    def loss_fn(p):
        return jnp.mean(error(target_net, predictor_net, state.replace(predictor=state.predictor.replace(params=p)), x_n))

    loss, grads = jax.value_and_grad(loss_fn)(state.predictor.params)
    updates, opt_state = bc.optimizer(0.0).update(grads, state.predictor.opt_state, state.predictor.params)
    params = optax.apply_updates(state.predictor.params, updates)
    return state.replace(predictor=bc.TrainState(params, opt_state)), loss


def inputs(buf: buffer_lib.Buffer) -> jax.Array:
    """The stored RND inputs ``[C, in]``: the stacked history, or the observation (H = 0)."""
    return buf.obs if buf.rnd_input.shape[1] == 0 else buf.rnd_input


def train(
    target_net, predictor_net, state: RNDState, buf: buffer_lib.Buffer,
    stats: normalize.ObsStats, key: jax.Array, n_updates: int, batch_size: int,
    spec: InputSpec = InputSpec(),
    rows: buffer_lib.Rows | None = None,
) -> tuple[RNDState, jax.Array]:
    """Fit the predictor on minibatches of the valid rows' ``features`` (``stats``: those of
    one observation; ``rows``: the rows to sample, ``buffer.training_rows``, when given);
    returns the final-10% mean loss."""
    x_all = inputs(buf)

    def update(s, k):
        idx = buffer_lib.sample_indices(k, buf, batch_size, rows)
        return train_step(target_net, predictor_net, s, features(spec, stats, x_all[idx]))

    state, losses = jax.lax.scan(update, state, jax.random.split(key, n_updates))
    return state, jnp.mean(losses[-max(1, n_updates // 10):])


# --- historic context: a window of the last H+1 observations of the current episode ---

def history_init(obs: jax.Array, history_length: int) -> jax.Array:
    """``obs [B, d] -> [B, H+1, d]``: an episode's first window repeats its first frame."""
    return jnp.repeat(obs[:, None, :], history_length + 1, axis=1)


def history_push(hist: jax.Array, obs: jax.Array, new_episode: jax.Array) -> jax.Array:
    """Shift ``obs [B, d]`` in (oldest first, newest last); refill where a new episode starts."""
    shifted = jnp.concatenate([hist[:, 1:], obs[:, None]], axis=1)
    fresh = jnp.repeat(obs[:, None, :], hist.shape[1], axis=1)
    return jnp.where(new_episode[:, None, None], fresh, shifted)


def history_flat(hist: jax.Array) -> jax.Array:
    """``[B, H+1, d] -> [B, (H+1) d]`` (oldest first)."""
    return hist.reshape(hist.shape[0], -1)
