"""The threshold rule of the paper's appendix ("Computing thresholds").

Before every iteration each measure is run over the training set D and a threshold is set to
``factor x mean(measure over D)``: lambda (RND-DAgger), beta_H (Lazy-DAgger), chi and tau
(Ensemble-DAgger). Lazy-DAgger's switch-back threshold is ``beta_R = beta_H / divider``.
A factor of 0 gives a threshold of 0: the literal rule, under which a strictly positive
measure always fires.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class Thresholds:
    lam: jax.Array  # RND-DAgger
    beta_h: jax.Array  # Lazy-DAgger take-over
    beta_r: jax.Array  # Lazy-DAgger hand-back
    chi: jax.Array  # Ensemble-DAgger doubt
    tau: jax.Array  # Ensemble-DAgger discrepancy


@struct.dataclass
class DatasetMeans:
    """Mean of each measure over the valid rows of D."""

    rnd_error: jax.Array
    discrepancy: jax.Array
    doubt: jax.Array


def masked_mean(values: jax.Array, valid: jax.Array) -> jax.Array:
    """Mean of ``values [C]`` over ``valid [C]`` rows (0 when none is valid)."""
    n = jnp.maximum(jnp.sum(valid), 1)
    return jnp.sum(jnp.where(valid, values, 0.0)) / n


def compute(hp, means: DatasetMeans) -> Thresholds:
    beta_h = hp.lazy_beta_h_factor * means.discrepancy
    return Thresholds(
        lam=hp.lambda_factor * means.rnd_error,
        beta_h=beta_h,
        beta_r=beta_h / hp.lazy_divider,
        chi=hp.ensemble_chi_factor * means.doubt,
        tau=hp.ensemble_tau_factor * means.discrepancy,
    )
