"""The gate of each method: who drives this frame, and is the frame labelled?

Each gate is a small pure function ``(gate state, measures, thresholds) -> (gate state,
expert_drives)`` over arrays of any shape (one entry per env). What a method adds to the
dataset and what it costs the expert is fixed per method in ``METHOD_PROPERTIES``.

The four gated methods (Lazy, Ensemble, HG and RND-DAgger) share one mechanism,
``take_over_and_hold``: an intervention starts when the method's trigger fires and ends once
the frames have been "calm" for W consecutive frames (the minimal expert time, which the
paper's Table 3 also gives to the baselines).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from flax import struct

from rnd_dagger_jax.config import ANY, METHODS


@struct.dataclass
class GateState:
    expert_in_control: jax.Array  # [...] bool: the expert drove the previous frame
    calm_frames: jax.Array  # [...] int32: consecutive calm frames inside the intervention
    risky_frames: jax.Array  # [...] int32: consecutive frames the human found alarming (HG)
    alarm: jax.Array  # [...] bool: the method's trigger fired on this frame
    nonfinite: jax.Array  # [...] bool: the measure the gate read was NaN or infinite
    hg_prev_risk: jax.Array  # [...] float32: the risk of the previous frame (HG's trend)
    hg_seen: jax.Array  # [...] bool: hg_prev_risk is of this episode (false on its first frame)
    hg_lost: jax.Array  # [...] bool: the human gave up; no takeover until risk <= threshold


def init_gate(shape=()) -> GateState:
    return GateState(
        expert_in_control=jnp.zeros(shape, bool),
        calm_frames=jnp.zeros(shape, jnp.int32),
        risky_frames=jnp.zeros(shape, jnp.int32),
        alarm=jnp.zeros(shape, bool),
        nonfinite=jnp.zeros(shape, bool),
        hg_prev_risk=jnp.zeros(shape, jnp.float32),
        hg_seen=jnp.zeros(shape, bool),
        hg_lost=jnp.zeros(shape, bool),
    )


def _not_finite(measures, thresholds=()) -> jax.Array:
    """``[...]`` True where a measure is NaN or infinite, or a threshold is NaN (a threshold
    of +inf is a criterion turned off, see ``thresholds.compute``)."""
    bad = jnp.zeros(jnp.shape(measures[0]), bool)
    for m in measures:
        bad |= ~jnp.isfinite(m)
    for t in thresholds:
        bad |= jnp.isnan(t)
    return bad


def take_over_and_hold(gate: GateState, start: jax.Array, calm: jax.Array, w: jax.Array):
    """Interventions with a minimal expert time ``W``.

    The expert drives a frame when ``start`` fires, or when it drove the previous frame and
    fewer than ``W`` consecutive calm frames have passed since the last non-calm one (for
    W = 0: while the frame is not calm, which is Lazy-DAgger's hysteresis). Each calm
    frame the expert drives counts towards ``W``; a non-calm frame resets the count. So
    after an intervention's last non-calm frame the expert drives exactly ``W`` more
    frames, unless ``start`` fires again, and the policy drives the frame after.
    """
    holding = gate.expert_in_control & (~calm | (gate.calm_frames < w))
    expert = start | holding
    calm_frames = jnp.where(expert & calm & ~start, gate.calm_frames + 1, 0)
    return gate.replace(expert_in_control=expert, calm_frames=calm_frames.astype(jnp.int32),
                        alarm=start), expert


def _guarded(gate: GateState, start, calm, w, measures, thresholds=()):
    """``take_over_and_hold`` where a non-finite measure (or a NaN threshold) is an alarm
    (never calm), and is recorded in ``gate.nonfinite``."""
    bad = _not_finite(measures, thresholds)
    gate, expert = take_over_and_hold(gate, start=start | bad, calm=calm & ~bad, w=w)
    return gate.replace(nonfinite=bad), expert


def rnd_dagger_gate(gate: GateState, rnd_error: jax.Array, lam: jax.Array, w: jax.Array):
    """RND-DAgger (Algorithm 3): the expert takes control when ``m_t > lambda`` and keeps it
    until ``m`` has stayed at or under ``lambda`` for ``W`` consecutive frames.

    Reading chosen (the text's, not the pseudo-code's letter): Algorithm 3 resets ``w`` to
    0 whenever the policy drives, which would satisfy ``w < W`` at once and hand control
    straight back to the expert; and it counts a switch whenever ``m_{t-1} <= lambda``,
    also in the middle of an intervention. Here ``w`` counts in-distribution frames *of
    the current intervention* only, and a context switch is a learner-to-expert transition
    (counted by the rollout from ``expert_in_control``).
    """
    ood = rnd_error > lam
    return _guarded(gate, ood, ~ood, w, (rnd_error,), (lam,))


def lazy_dagger_gate(gate, disc, beta_h, beta_r, w):
    """Lazy-DAgger (Alg. "Lazy-DAgger's Condition", the simplified variant with the true
    discrepancy): take over when ``d > beta_H``, hand back once ``d < beta_R`` (hysteresis),
    held for ``W`` calm frames."""
    return _guarded(gate, disc > beta_h, disc < beta_r, w, (disc,), (beta_h, beta_r))


def ensemble_dagger_gate(gate, doubt, disc, chi, tau, w):
    """Ensemble-DAgger: the expert drives while ``doubt > chi or d > tau`` (plus W)."""
    unsafe = (doubt > chi) | (disc > tau)
    return _guarded(gate, unsafe, ~unsafe, w, (doubt, disc), (chi, tau))


def hg_dagger_gate(gate, risk, risk_threshold, reaction_delay, w,
                   horizon=0, lost_risk=jnp.inf):
    """HG-DAgger with a simulated human who watches every frame.

    Model: the env's privileged ``risk`` signal (``[...]``, > 1 = "a human would take
    over") stands for what a human sees. The human

    * is alarmed when the risk is above ``risk_threshold``, or when its trend (this frame's
      risk minus the previous frame's, 0 on an episode's first frame) extrapolated over
      ``horizon`` frames would cross it: ``risk + horizon x trend > threshold``. So it sees
      a worsening trend coming before the failure (``horizon = 0``: it reacts to the level
      only);
    * reacts once the alarm has lasted more than ``reaction_delay`` consecutive frames
      (0: at once), takes control, and hands it back after ``W`` consecutive calm frames
      (no alarm);
    * gives up once the situation is lost (``risk > lost_risk``): it hands back at once
      and does not take over again until the risk is back at or under the threshold (or
      the episode ends, when the rollout re-inits the gate). ``lost_risk = inf``: never.

    With ``horizon = 0`` and ``lost_risk = inf`` this is the level-only human of before.
    """
    risk = risk.astype(jnp.float32)
    trend = jnp.where(gate.hg_seen, risk - gate.hg_prev_risk, 0.0)
    alarm = (risk > risk_threshold) | (risk + horizon * trend > risk_threshold)
    lost = (risk > lost_risk) | (gate.hg_lost & (risk > risk_threshold))
    risky_frames = jnp.where(alarm & ~lost, gate.risky_frames + 1, 0).astype(jnp.int32)
    gate = gate.replace(
        risky_frames=risky_frames,
        expert_in_control=gate.expert_in_control & ~lost,  # giving up ends the hold
        hg_prev_risk=risk,
        hg_seen=jnp.ones_like(gate.hg_seen),
        hg_lost=lost,
    )
    return _guarded(gate, risky_frames > reaction_delay, ~alarm, w, (risk,))


def dagger_gate(gate, key, beta):
    """DAgger: the expert drives each frame with probability ``beta_i`` (per-frame mixing
    of Alg. 1, line 8); every visited frame is labelled."""
    expert = jax.random.bernoulli(key, beta, gate.expert_in_control.shape)
    none = jnp.zeros_like(expert)
    return gate.replace(expert_in_control=expert, alarm=none, nonfinite=none), expert


def expert_gate(gate):
    """The expert drives every frame (the initial dataset, the expert reference row)."""
    expert = jnp.ones_like(gate.expert_in_control)
    none = jnp.zeros_like(expert)
    return gate.replace(expert_in_control=expert, alarm=none, nonfinite=none), expert


@dataclasses.dataclass(frozen=True)
class MethodProperties:
    collects: bool  # adds samples after the initial dataset
    labels_all_frames: bool  # every visited frame is labelled (DAgger) vs expert-driven only
    queries_every_frame: bool  # needs the expert's action at every frame (total expert time)
    watched_every_frame: bool  # a human would have to watch every frame
    uses_rnd: bool
    uses_ensemble_doubt: bool


METHOD_PROPERTIES = {
    "bc": MethodProperties(False, False, False, False, False, False),
    "dagger": MethodProperties(True, True, True, True, False, False),
    "lazy_dagger": MethodProperties(True, False, True, True, False, False),
    "ensemble_dagger": MethodProperties(True, False, True, True, False, True),
    "hg_dagger": MethodProperties(True, False, False, True, False, False),
    "rnd_dagger": MethodProperties(True, False, False, False, True, False),
    "expert": MethodProperties(True, False, True, True, False, False),  # D0 and reference row
}


@struct.dataclass
class Measures:
    """Per-env measures of one frame, ``[B]`` each."""

    rnd_error: jax.Array  # RND-DAgger's OOD measure
    discrepancy: jax.Array  # ||a_exp - pi(s)||^2 (Lazy, Ensemble)
    doubt: jax.Array  # ensemble variance (Ensemble)
    risk: jax.Array  # the env's privileged risk signal (HG's simulated human)


def lane_methods(cfg) -> tuple:
    """The methods a session's lanes can run: its own, or under ANY ``cfg.any_methods``
    (every method when None)."""
    if cfg.method != ANY:
        return (cfg.method,)
    return tuple(cfg.any_methods) if cfg.any_methods is not None else METHODS


def computes_rnd(cfg) -> bool:
    """Whether a session needs the RND predictor (its training, its measure, the history
    window in the dataset): only if one of its lanes' methods reads it."""
    return any(METHOD_PROPERTIES[m].uses_rnd for m in lane_methods(cfg))


def prop(method: str, name: str, hp):
    """A method's property: a Python bool for a static method; for ANY, the value for
    ``hp.method``, traced."""
    if method != ANY:
        return getattr(METHOD_PROPERTIES[method], name)
    return jnp.array([getattr(METHOD_PROPERTIES[m], name) for m in METHODS])[hp.method]


def apply_gate(method: str, gate: GateState, m: Measures, th, hp, beta, key):
    """Dispatch on the method name: ``-> (gate state, expert_drives [B])``. For ANY every
    gate runs (they are cheap) and ``hp.method`` picks one."""
    if method == ANY:
        outs = [apply_gate(name, gate, m, th, hp, beta, key) for name in METHODS]
        stacked = jax.tree.map(lambda *xs: jnp.stack(xs), *outs)
        return jax.tree.map(lambda x: x[hp.method], stacked)
    w = hp.min_expert_time
    if method == "rnd_dagger":
        return rnd_dagger_gate(gate, m.rnd_error, th.lam, w)
    if method == "lazy_dagger":
        return lazy_dagger_gate(gate, m.discrepancy, th.beta_h, th.beta_r, w)
    if method == "ensemble_dagger":
        return ensemble_dagger_gate(gate, m.doubt, m.discrepancy, th.chi, th.tau, w)
    if method == "hg_dagger":
        return hg_dagger_gate(gate, m.risk, hp.hg_risk_threshold, hp.hg_reaction_delay, w,
                              hp.hg_trend_horizon, hp.hg_lost_risk)
    if method == "dagger":
        return dagger_gate(gate, key, beta)
    if method == "expert":
        return expert_gate(gate)
    if method == "bc":  # the policy drives (BC never collects; this serves pictures only)
        expert = jnp.zeros_like(gate.expert_in_control)
        return gate.replace(expert_in_control=expert, alarm=expert, nonfinite=expert), expert
    raise ValueError(f"no gate for method {method!r}")
