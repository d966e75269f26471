"""A compact pure-JAX PPO for continuous actions, in the style of PureJaxRL.

``make_train(config, env) -> train(key) -> (params, metrics)``: the whole run (env
resets, rollouts, GAE, epochs of minibatch SGD, observation statistics) is one pure
function of a PRNG key, so ``jax.jit(train)`` compiles it once and
``jax.vmap(train)(keys)`` runs seeds side by side.

It works on any env of the project's protocol (``reset(key)``, ``step(state, action)``,
``observation_size``, ``action_size``, float32 ``done``, no auto-reset): the rollout
resets finished envs itself. When the env marks time-limit ends with
``info["truncation"] == 1.0`` the value of the last observation is bootstrapped there
instead of being cut to zero.

The policy is a tanh-squashed Gaussian (as in Brax's PPO): the network gives a mean and
a softplus scale for a pre-tanh sample ``u``, the action is ``tanh(u)`` in (-1, 1), and
the deterministic action is ``tanh(mean)``. Ratios use the log-density of ``u`` (the
tanh Jacobian cancels). Observations are normalised with running statistics of every
observation the rollouts have seen (updated after each update's epochs).

This module knows nothing of any particular env.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, NamedTuple, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax
from flax import struct

_ACTIVATIONS = {"swish": nn.swish, "tanh": nn.tanh, "relu": nn.relu, "elu": nn.elu}
_MIN_SCALE = 1e-3
OBS_CLIP = 10.0
VAR_EPS = 1e-6


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """Static hyperparameters (all Python numbers: they shape the compiled program).

    One update collects ``num_envs x num_steps`` transitions, then runs
    ``update_epochs`` passes of ``num_minibatches`` SGD steps over them.
    """

    total_timesteps: int = 1_000_000
    num_envs: int = 64
    num_steps: int = 20  # sequential env steps per update (the unroll)
    update_epochs: int = 4
    num_minibatches: int = 8
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_eps: float = 0.3
    ent_coef: float = 1e-3
    vf_coef: float = 0.5
    max_grad_norm: float = 1.0
    lr: float = 3e-4
    anneal_lr: bool = False
    reward_scale: float = 1.0
    normalize_obs: bool = True
    normalize_advantages: bool = True
    policy_hidden: tuple[int, ...] = (64, 64)
    value_hidden: tuple[int, ...] = (256, 256)
    activation: str = "swish"
    # True: a finished env gets a fresh ``env.reset`` (new random start every episode).
    # False: it goes back to its own first start state (Brax's AutoResetWrapper),
    # which saves a reset per step: enough diversity with many envs.
    fresh_resets: bool = True

    def __post_init__(self):
        for name in ("total_timesteps", "num_envs", "num_steps", "update_epochs", "num_minibatches"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"PPOConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.batch_size % self.num_minibatches:
            raise ValueError(
                f"PPOConfig: num_envs * num_steps = {self.batch_size} is not divisible by "
                f"num_minibatches = {self.num_minibatches}"
            )
        if self.num_updates < 1:
            raise ValueError(
                f"PPOConfig: total_timesteps = {self.total_timesteps} is less than one update "
                f"(num_envs * num_steps = {self.batch_size})"
            )
        if self.activation not in _ACTIVATIONS:
            raise ValueError(f"PPOConfig.activation must be one of {sorted(_ACTIVATIONS)}, got {self.activation!r}")
        object.__setattr__(self, "policy_hidden", tuple(int(h) for h in self.policy_hidden))
        object.__setattr__(self, "value_hidden", tuple(int(h) for h in self.value_hidden))

    @property
    def batch_size(self) -> int:
        return self.num_envs * self.num_steps

    @property
    def minibatch_size(self) -> int:
        return self.batch_size // self.num_minibatches

    @property
    def num_updates(self) -> int:
        return self.total_timesteps // self.batch_size


# ----------------------------------------------------------------------------- networks


class MLP(nn.Module):
    """``hidden`` dense layers with ``activation``, then a linear output of ``out``."""

    hidden: Sequence[int]
    out: int
    activation: str = "swish"
    out_scale: float = 1.0  # scales the init of the last layer (small for policy heads)

    @nn.compact
    def __call__(self, x):
        act = _ACTIVATIONS[self.activation]
        for h in self.hidden:
            x = act(nn.Dense(h)(x))
        init = nn.initializers.variance_scaling(self.out_scale, "fan_in", "truncated_normal")
        return nn.Dense(self.out, kernel_init=init)(x)


def policy_network(config: PPOConfig, action_size: int) -> MLP:
    """Outputs ``[..., 2 * action_size]``: pre-tanh mean, then raw (pre-softplus) scale."""
    return MLP(config.policy_hidden, 2 * action_size, config.activation, out_scale=0.01)


def value_network(config: PPOConfig) -> MLP:
    return MLP(config.value_hidden, 1, config.activation)


def split_policy_output(out: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``out: [..., 2A] -> (mean [..., A], scale [..., A])``."""
    mean, raw = jnp.split(out, 2, axis=-1)
    return mean, jax.nn.softplus(raw) + _MIN_SCALE


def gaussian_log_prob(u: jax.Array, mean: jax.Array, scale: jax.Array) -> jax.Array:
    """Log-density of ``u`` under a diagonal Gaussian, summed over the last axis."""
    z = (u - mean) / scale
    return jnp.sum(-0.5 * z * z - jnp.log(scale) - 0.5 * jnp.log(2.0 * jnp.pi), axis=-1)


def tanh_gaussian_entropy(mean: jax.Array, scale: jax.Array, key: jax.Array) -> jax.Array:
    """One-sample estimate of the entropy of ``tanh(u)``, ``u ~ N(mean, scale)``: ``[...]``."""
    u = mean + scale * jax.random.normal(key, mean.shape)
    base = jnp.sum(0.5 + 0.5 * jnp.log(2.0 * jnp.pi) + jnp.log(scale), axis=-1)
    # log|d tanh(u)/du| = 2 (log 2 - u - softplus(-2u)), the numerically stable form.
    log_det = jnp.sum(2.0 * (jnp.log(2.0) - u - jax.nn.softplus(-2.0 * u)), axis=-1)
    return base + log_det


# ------------------------------------------------------------------ observation statistics


@struct.dataclass
class RunningStats:
    """Running mean and variance of observations (parallel Welford update)."""

    mean: jax.Array  # [obs_dim]
    var: jax.Array  # [obs_dim]
    count: jax.Array  # [] float32

    @classmethod
    def create(cls, obs_size: int) -> "RunningStats":
        return cls(
            mean=jnp.zeros((obs_size,), jnp.float32),
            var=jnp.ones((obs_size,), jnp.float32),
            count=jnp.zeros((), jnp.float32),
        )


def update_stats(stats: RunningStats, obs: jax.Array) -> RunningStats:
    """Fold a batch ``obs: [N, obs_dim]`` into the statistics."""
    n = jnp.asarray(obs.shape[0], jnp.float32)
    b_mean = jnp.mean(obs, axis=0)
    b_var = jnp.var(obs, axis=0)
    total = stats.count + n
    delta = b_mean - stats.mean
    mean = stats.mean + delta * (n / total)
    # Pooled sum of squares; with count == 0 the old (unit) variance gets zero weight.
    m2 = stats.var * stats.count + b_var * n + delta * delta * stats.count * n / total
    return RunningStats(mean=mean, var=m2 / total, count=total)


def normalize(stats: RunningStats, obs: jax.Array) -> jax.Array:
    """``obs: [..., obs_dim]`` standardised and clipped to +-10."""
    z = (obs - stats.mean) / jnp.sqrt(stats.var + VAR_EPS)
    return jnp.clip(z, -OBS_CLIP, OBS_CLIP)


# ------------------------------------------------------------------------- acting helpers


def make_policy(config: PPOConfig, action_size: int) -> Callable:
    """``policy(params, obs, key, deterministic=False) -> action in (-1, 1)``, pure.

    ``params`` is what ``train`` returns; ``obs: [..., obs_dim]`` raw observations.
    """
    pi = policy_network(config, action_size)

    def policy(params: dict, obs: jax.Array, key: jax.Array | None = None, deterministic: bool = False):
        x = normalize(params["obs_stats"], obs) if config.normalize_obs else obs
        mean, scale = split_policy_output(pi.apply(params["policy"], x))
        if deterministic:
            return jnp.tanh(mean)
        return jnp.tanh(mean + scale * jax.random.normal(key, mean.shape))

    return policy


# ------------------------------------------------------------------------------- training


class Transition(NamedTuple):
    obs: jax.Array  # [N, obs_dim] raw observation the action was taken in
    u: jax.Array  # [N, A] pre-tanh action sample
    log_prob: jax.Array  # [N]
    value: jax.Array  # [N] V(obs)
    next_value: jax.Array  # [N] V(observation after the step, before any reset)
    reward: jax.Array  # [N] scaled reward
    done: jax.Array  # [N] episode ended at this step
    terminal: jax.Array  # [N] ended without bootstrap (done and not truncated)


def compute_gae(
    value: jax.Array,
    next_value: jax.Array,
    reward: jax.Array,
    done: jax.Array,
    terminal: jax.Array,
    gamma: float,
    lam: float,
) -> tuple[jax.Array, jax.Array]:
    """GAE over time-major ``[T, N]`` arrays -> ``(advantages, returns)``, both ``[T, N]``.

    ``delta_t = r_t + gamma (1 - terminal_t) V(s'_t) - V(s_t)``, and the sum is cut at
    every ``done`` (the next row belongs to a new episode).
    """

    def body(acc, xs):
        v, nv, r, d, term = xs
        delta = r + gamma * (1.0 - term) * nv - v
        acc = delta + gamma * lam * (1.0 - d) * acc
        return acc, acc

    init = jnp.zeros_like(value[0])
    _, adv = jax.lax.scan(body, init, (value, next_value, reward, done, terminal), reverse=True)
    return adv, adv + value


@struct.dataclass
class _Runner:
    params: dict
    opt_state: Any
    env_state: Any  # [num_envs] batched env state
    start_state: Any  # [num_envs] first states, used when fresh_resets is False
    episode_return: jax.Array  # [num_envs] undiscounted return of the running episode
    episode_length: jax.Array  # [num_envs] int32
    key: jax.Array


def make_train(config: PPOConfig, env: Any, progress_fn: Callable | None = None) -> Callable:
    """Build ``train(key) -> (params, metrics)`` for ``env``: ``config.num_updates`` updates.

    ``params``: ``{"policy", "value", "obs_stats"}`` (use with ``make_policy``).
    ``metrics``: dict of ``[num_updates]`` arrays: ``episode_return`` (mean undiscounted
    return of the episodes that ended during the update, NaN if none did),
    ``episodes`` (their count), ``pg_loss``, ``value_loss``, ``entropy``, ``approx_kl``,
    ``clip_frac``, ``mean_scale``.
    The pieces are also exposed for runs cut into chunks (a time budget, checkpoints):
    ``train.init(key) -> runner`` and ``train.updates(runner, indices) -> (runner,
    metrics)``; ``runner.params`` are the current params. ``train(key)`` is
    ``train.updates(train.init(key), arange(num_updates))``.
    ``progress_fn(update_index, metrics_of_that_update)``, if given, is called on the host
    after every update through ``jax.debug.callback`` (for logging only).
    """
    obs_size = int(env.observation_size)
    action_size = int(env.action_size)
    n_env, n_steps = config.num_envs, config.num_steps
    pi_net = policy_network(config, action_size)
    v_net = value_network(config)

    def lr_schedule(count):
        if not config.anneal_lr:
            return config.lr
        steps_per_update = config.update_epochs * config.num_minibatches
        frac = 1.0 - (count // steps_per_update) / config.num_updates
        return config.lr * frac

    # Policy and value gradients are clipped apart: value errors grow with the scale of
    # the returns and would otherwise shrink every policy step through a shared clip.
    def network_optimizer():
        return optax.chain(optax.clip_by_global_norm(config.max_grad_norm), optax.adam(lr_schedule, eps=1e-5))

    optimizer = optax.multi_transform(
        {"policy": network_optimizer(), "value": network_optimizer()},
        {"policy": "policy", "value": "value"},
    )

    def obs_input(stats, obs):
        return normalize(stats, obs) if config.normalize_obs else obs

    def batched_reset(key):
        return jax.vmap(env.reset)(jax.random.split(key, n_env))

    def select_where(done, new, old):
        def sel(a, b):
            mask = jnp.reshape(done > 0.5, done.shape + (1,) * (a.ndim - done.ndim))
            return jnp.where(mask, a, b)

        return jax.tree.map(sel, new, old)

    def env_step(runner: _Runner, _):
        key, k_act, k_reset = jax.random.split(runner.key, 3)
        params, state = runner.params, runner.env_state
        x = obs_input(params["obs_stats"], state.obs)
        mean, scale = split_policy_output(pi_net.apply(params["policy"], x))
        u = mean + scale * jax.random.normal(k_act, mean.shape)
        log_prob = gaussian_log_prob(u, mean, scale)
        value = v_net.apply(params["value"], x)[..., 0]

        nxt = jax.vmap(env.step)(state, jnp.tanh(u))
        done = nxt.done.astype(jnp.float32)
        trunc = nxt.info.get("truncation", jnp.zeros_like(done)).astype(jnp.float32)
        next_value = v_net.apply(params["value"], obs_input(params["obs_stats"], nxt.obs))[..., 0]
        reward = nxt.reward.astype(jnp.float32)

        ep_ret = runner.episode_return + reward
        ep_len = runner.episode_length + 1
        restart = batched_reset(k_reset) if config.fresh_resets else runner.start_state
        new_state = select_where(done, restart, nxt)

        tr = Transition(
            obs=state.obs,
            u=u,
            log_prob=log_prob,
            value=value,
            next_value=next_value,
            reward=reward * config.reward_scale,
            done=done,
            terminal=done * (1.0 - trunc),
        )
        finished = (done * ep_ret, done)
        runner = runner.replace(
            env_state=new_state,
            episode_return=jnp.where(done > 0.5, 0.0, ep_ret),
            episode_length=jnp.where(done > 0.5, 0, ep_len),
            key=key,
        )
        return runner, (tr, finished)

    def loss_fn(params, stats, batch: Transition, adv, targets, key):
        x = obs_input(stats, batch.obs)
        mean, scale = split_policy_output(pi_net.apply(params["policy"], x))
        log_prob = gaussian_log_prob(batch.u, mean, scale)
        log_ratio = log_prob - batch.log_prob
        ratio = jnp.exp(log_ratio)
        if config.normalize_advantages:
            adv = (adv - adv.mean()) / (adv.std() + 1e-8)
        pg1 = ratio * adv
        pg2 = jnp.clip(ratio, 1.0 - config.clip_eps, 1.0 + config.clip_eps) * adv
        pg_loss = -jnp.mean(jnp.minimum(pg1, pg2))
        value = v_net.apply(params["value"], x)[..., 0]
        value_loss = 0.5 * jnp.mean(jnp.square(value - targets))
        entropy = jnp.mean(tanh_gaussian_entropy(mean, scale, key))
        total = pg_loss + config.vf_coef * value_loss - config.ent_coef * entropy
        aux = {
            "pg_loss": pg_loss,
            "value_loss": value_loss,
            "entropy": entropy,
            "approx_kl": jnp.mean((ratio - 1.0) - log_ratio),
            "clip_frac": jnp.mean((jnp.abs(ratio - 1.0) > config.clip_eps).astype(jnp.float32)),
            "mean_scale": jnp.mean(scale),
        }
        return total, aux

    grad_fn = jax.value_and_grad(loss_fn, has_aux=True)

    def update_step(runner: _Runner, index):
        runner, (traj, (ret_sum, n_done)) = jax.lax.scan(env_step, runner, None, n_steps)
        # traj fields: [T, N, ...]
        adv, targets = compute_gae(
            traj.value, traj.next_value, traj.reward, traj.done, traj.terminal,
            config.gamma, config.gae_lambda,
        )
        params = runner.params
        stats = params["obs_stats"]  # the statistics the rollout acted with

        flat = jax.tree.map(lambda a: jnp.reshape(a, (config.batch_size,) + a.shape[2:]), (traj, adv, targets))

        def epoch(carry, key):
            params, opt_state = carry
            k_perm, k_ent = jax.random.split(key)
            perm = jax.random.permutation(k_perm, config.batch_size)
            mbs = jax.tree.map(
                lambda a: jnp.reshape(a[perm], (config.num_minibatches, config.minibatch_size) + a.shape[1:]),
                flat,
            )

            def minibatch(carry, xs):
                params, opt_state = carry
                (batch, mb_adv, mb_targets), key = xs
                (_, aux), grads = grad_fn(params, stats, batch, mb_adv, mb_targets, key)
                updates, opt_state = optimizer.update(grads, opt_state, params)
                params = optax.apply_updates(params, updates)
                return (params, opt_state), aux

            keys = jax.random.split(k_ent, config.num_minibatches)
            (params, opt_state), aux = jax.lax.scan(minibatch, (params, opt_state), (mbs, keys))
            return (params, opt_state), aux

        key, k_epochs = jax.random.split(runner.key)
        net = {"policy": params["policy"], "value": params["value"]}
        (net, opt_state), aux = jax.lax.scan(
            epoch, (net, runner.opt_state), jax.random.split(k_epochs, config.update_epochs)
        )
        # New statistics only after the epochs, so that the losses see the inputs the
        # behaviour policy saw (ratios start at exactly 1).
        if config.normalize_obs:
            stats = update_stats(stats, jnp.reshape(traj.obs, (-1, obs_size)))
        params = {**net, "obs_stats": stats}
        runner = runner.replace(params=params, opt_state=opt_state, key=key)

        episodes = jnp.sum(n_done)
        metrics = {k: jnp.mean(v) for k, v in aux.items()}
        metrics["episodes"] = episodes
        metrics["episode_return"] = jnp.where(episodes > 0, jnp.sum(ret_sum) / jnp.maximum(episodes, 1.0), jnp.nan)
        if progress_fn is not None:
            jax.debug.callback(progress_fn, index, metrics)
        return runner, metrics

    def init(key: jax.Array) -> _Runner:
        k_pi, k_v, k_env, k_run = jax.random.split(key, 4)
        dummy = jnp.zeros((obs_size,), jnp.float32)
        net = {"policy": pi_net.init(k_pi, dummy), "value": v_net.init(k_v, dummy)}
        opt_state = optimizer.init(net)
        env_state = batched_reset(k_env)
        stats = RunningStats.create(obs_size)
        if config.normalize_obs:
            # Start from the statistics of the first observations, not from (0, 1).
            stats = update_stats(stats, env_state.obs)
        runner = _Runner(
            params={**net, "obs_stats": stats},
            opt_state=opt_state,
            env_state=env_state,
            start_state=env_state,
            episode_return=jnp.zeros((n_env,), jnp.float32),
            episode_length=jnp.zeros((n_env,), jnp.int32),
            key=k_run,
        )
        return runner

    def updates(runner: _Runner, indices: jax.Array):
        """Run one update per entry of ``indices: [K] int32`` (their numbers, for logging)."""
        return jax.lax.scan(update_step, runner, indices)

    def train(key: jax.Array):
        runner = init(key)
        runner, metrics = updates(runner, jnp.arange(config.num_updates, dtype=jnp.int32))
        return runner.params, metrics

    train.init = init
    train.updates = updates
    return train


__all__ = [
    "PPOConfig",
    "MLP",
    "RunningStats",
    "Transition",
    "compute_gae",
    "gaussian_log_prob",
    "make_policy",
    "make_train",
    "normalize",
    "policy_network",
    "split_policy_output",
    "tanh_gaussian_entropy",
    "update_stats",
    "value_network",
]
