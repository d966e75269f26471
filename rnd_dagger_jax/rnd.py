"""Random Network Distillation: the out-of-distribution measure of RND-DAgger.

``m = ||f_targ(x) - f_pred(x)||^2`` (mean over output features) where ``x`` is the
normalised observation stacked with the ``H`` previous ones of the same episode (the
"historic context"). The predictor is trained on exactly the stacked inputs it is scored on.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax
from flax import struct

from rnd_dagger_jax import bc
from rnd_dagger_jax import buffer as buffer_lib
from rnd_dagger_jax import normalize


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
    rows: buffer_lib.Rows | None = None,
) -> tuple[RNDState, jax.Array]:
    """Fit the predictor on minibatches of the valid rows (of ``rows`` when given); returns
    the final-10% mean loss."""
    x_all = inputs(buf)

    def update(s, k):
        idx = buffer_lib.sample_indices(k, buf, batch_size, rows)
        return train_step(target_net, predictor_net, s, normalize.normalize(stats, x_all[idx]))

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
