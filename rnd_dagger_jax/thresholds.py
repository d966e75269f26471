"""The threshold rule of the paper's appendix ("Computing thresholds").

Before every iteration each measure is run over the training set D and a threshold is set to
``factor x mean(measure over D)``: lambda (RND-DAgger), beta_H (Lazy-DAgger), chi and tau
(Ensemble-DAgger). Lazy-DAgger's switch-back threshold is ``beta_R = beta_H / divider``.

Two readings the paper leaves open, chosen by static ``SessionConfig`` fields:

* ``zero_factor``: ``"off"`` (default): a factor of 0 turns its criterion off (threshold
  +inf: Ensemble-DAgger with chi factor 0 gates on tau alone), which is what the paper's
  HalfCheetah counts imply (Tables 3 and 7: with a threshold of 0 Lazy- and
  Lazy+MET-DAgger would switch equally often, and Ensemble-DAgger's expert would drive
  every frame); ``"literal"``: threshold 0, under which a strictly positive measure always
  fires (the expert drives every frame).
* ``threshold_rows``: ``"heldout"`` (default): the mean is taken over a held-out slice of D
  (``buffer.heldout``) that the models behind the measures (the policy, the RND predictor)
  are not trained on, so that a fit that memorises D does not shrink its own threshold
  (8,000 predictor steps on one HalfCheetah episode gave lambda ~ 4e-4 and 100% alarms);
  ``"train"``: the paper's letter, the mean over the training rows.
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


def scaled(factor: jax.Array, mean: jax.Array, zero_off: bool) -> jax.Array:
    """``factor x mean``; with ``zero_off`` a factor of 0 gives +inf (the criterion is off)."""
    t = factor * mean
    return jnp.where(factor == 0, jnp.inf, t) if zero_off else t


def compute(hp, means: DatasetMeans, zero_off: bool = True) -> Thresholds:
    beta_h = scaled(hp.lazy_beta_h_factor, means.discrepancy, zero_off)
    return Thresholds(
        lam=scaled(hp.lambda_factor, means.rnd_error, zero_off),
        beta_h=beta_h,
        beta_r=beta_h / hp.lazy_divider,
        chi=scaled(hp.ensemble_chi_factor, means.doubt, zero_off),
        tau=scaled(hp.ensemble_tau_factor, means.discrepancy, zero_off),
    )
