"""Every gate against a plain-Python, frame-by-frame reference of its algorithm."""

import hypothesis.strategies as st
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings

from rnd_dagger_jax import HyperParams, gates
from rnd_dagger_jax.config import validate_hyperparams


def run_gate(fn, *seqs):
    """Run a gate over sequences ``[T]`` with lax.scan; returns (expert [T], switches)."""
    def body(g, xs):
        prev = g.expert_in_control
        g, expert = fn(g, *xs)
        return g, (expert, expert & ~prev)
    _, (expert, switch) = jax.lax.scan(body, gates.init_gate(()), tuple(jnp.asarray(s, jnp.float32) for s in seqs))
    return np.asarray(expert).tolist(), int(np.sum(np.asarray(switch)))


def ref_rnd(ms, lam, W):
    """Algorithm 3 as its text reads: take over when m > lambda, keep control until m has
    stayed <= lambda for W consecutive frames."""
    in_control, w, switches, out = False, 0, 0, []
    for m in ms:
        if m > lam:
            expert, w = True, 0
        elif in_control and w < W:
            expert, w = True, w + 1
        else:
            expert, w = False, 0
        switches += expert and not in_control
        in_control = expert
        out.append(expert)
    return out, switches


def ref_lazy(ds, bh, br, W):
    in_control, w, switches, out = False, 0, 0, []
    for d in ds:
        if d > bh:
            expert, w = True, 0
        elif not in_control:
            expert, w = False, 0
        elif d < br:  # calm: count towards W, then hand back
            if w < W:
                expert, w = True, w + 1
            else:
                expert, w = False, 0
        else:  # inside the hysteresis band: keep control
            expert, w = True, 0
        switches += expert and not in_control
        in_control = expert
        out.append(expert)
    return out, switches


def ref_hg(risks, thr, delay, W, horizon=0, lost_risk=np.inf):
    """The simulated human: alarmed by the level or by the trend extrapolated over
    ``horizon`` frames, reacts after ``delay`` alarmed frames, holds for W calm frames,
    gives up above ``lost_risk`` until the risk is back at or under ``thr``."""
    in_control, w, alarm_run, lost, prev, switches, out = False, 0, 0, False, None, 0, []
    for r in risks:
        trend = np.float32(0) if prev is None else r - prev
        alarm = r > thr or r + horizon * trend > thr
        lost = r > lost_risk or (lost and r > thr)
        alarm_run = alarm_run + 1 if alarm and not lost else 0
        if lost:
            expert, w = False, 0
        elif alarm_run > delay:
            expert, w = True, 0
        elif in_control and alarm:
            expert, w = True, 0
        elif in_control and w < W:
            expert, w = True, w + 1
        else:
            expert, w = False, 0
        switches += expert and not in_control
        in_control, prev = expert, r
        out.append(expert)
    return out, switches


seqs = st.lists(st.floats(0.0, 3.0, width=32), min_size=1, max_size=80)
Ws = st.integers(0, 12)


@settings(max_examples=60, deadline=None)
@given(ms=seqs, lam=st.floats(0.25, 2.5, width=32), W=Ws)
def test_rnd_gate_matches_reference(ms, lam, W):
    got = run_gate(lambda g, m: gates.rnd_dagger_gate(g, m, jnp.float32(lam), jnp.int32(W)), ms)
    assert got == ref_rnd(np.float32(ms), np.float32(lam), W)


@settings(max_examples=60, deadline=None)
@given(ds=seqs, bh=st.floats(0.5, 2.5, width=32), div=st.floats(1.0, 4.0, width=32), W=Ws)
def test_lazy_gate_matches_reference(ds, bh, div, W):
    br = np.float32(bh) / np.float32(div)
    got = run_gate(lambda g, d: gates.lazy_dagger_gate(g, d, jnp.float32(bh), jnp.float32(br), jnp.int32(W)), ds)
    assert got == ref_lazy(np.float32(ds), np.float32(bh), br, W)


@settings(max_examples=60, deadline=None)
@given(data=st.data(), chi=st.floats(0.25, 2.5, width=32), tau=st.floats(0.25, 2.5, width=32), W=Ws)
def test_ensemble_gate_matches_reference(data, chi, tau, W):
    doubt = data.draw(seqs)
    disc = data.draw(st.lists(st.floats(0.0, 3.0, width=32), min_size=len(doubt), max_size=len(doubt)))
    got = run_gate(lambda g, a, b: gates.ensemble_dagger_gate(g, a, b, jnp.float32(chi), jnp.float32(tau), jnp.int32(W)), doubt, disc)
    unsafe = [(a > np.float32(chi)) or (b > np.float32(tau)) for a, b in zip(np.float32(doubt), np.float32(disc))]
    # Ensemble-DAgger is RND-DAgger's rule on the indicator "unsafe" (threshold 0.5).
    assert got == ref_rnd([float(u) for u in unsafe], 0.5, W)


@settings(max_examples=60, deadline=None)
@given(rs=seqs, thr=st.floats(0.25, 2.0, width=32), delay=st.integers(0, 5), W=Ws)
def test_hg_gate_matches_reference(rs, thr, delay, W):
    got = run_gate(lambda g, r: gates.hg_dagger_gate(g, r, jnp.float32(thr), jnp.int32(delay), jnp.int32(W)), rs)
    assert got == ref_hg(np.float32(rs), np.float32(thr), delay, W)


@settings(max_examples=60, deadline=None)
@given(rs=seqs, thr=st.floats(0.25, 2.0, width=32), delay=st.integers(0, 5), W=Ws,
       horizon=st.integers(0, 6), lost_gap=st.one_of(st.just(np.inf), st.floats(0.125, 1.5, width=32)))
def test_anticipating_hg_gate_matches_reference(rs, thr, delay, W, horizon, lost_gap):
    lost = np.float32(np.float32(thr) + np.float32(lost_gap))
    padded = np.zeros(80, np.float32)  # one compile: the gate is causal, the padding comes after
    padded[:len(rs)] = rs
    expert = _hg_scan(padded, np.float32(thr), np.int32(delay), np.int32(W), np.int32(horizon), lost)
    assert np.asarray(expert)[:len(rs)].tolist() == ref_hg(np.float32(rs), np.float32(thr), delay, W, horizon, lost)[0]


@jax.jit
def _hg_scan(risks, thr, delay, W, horizon, lost):
    return jax.lax.scan(lambda g, r: gates.hg_dagger_gate(g, r, thr, delay, W, horizon, lost),
                        gates.init_gate(()), risks)[1]


def hg(risks, delay=0, W=0, horizon=3, lost=np.inf):
    expert, _ = run_gate(lambda g, r: gates.hg_dagger_gate(
        g, r, jnp.float32(1.0), jnp.int32(delay), jnp.int32(W), jnp.int32(horizon), jnp.float32(lost)), risks)
    return expert


def test_hg_human_anticipates_a_rising_risk():
    rising = [0.2, 0.4, 0.6, 0.8, 0.95, 1.1]  # crosses 1 at frame 5
    # frame 2: 0.6 + 3 x 0.2 = 1.2 > 1, three frames before the risk crosses the threshold
    assert hg(rising) == [False, False, True, True, True, True]
    assert hg(rising, horizon=0) == [False] * 5 + [True]  # the level-only human
    assert hg(rising, delay=2) == [False] * 4 + [True] * 2  # frames 2, 3, 4 alarmed: acts on the 3rd


def test_hg_human_ignores_a_flat_or_falling_risk_below_the_threshold():
    assert not any(hg([0.95] * 20, horizon=10))
    assert not any(hg([0.99, 0.9, 0.8, 0.7, 0.6], horizon=10))


def test_hg_human_gives_up_once_lost_until_the_risk_is_back_under_the_threshold():
    risks = [1.5, 2.0, 3.5, 2.0, 1.5, 1.2, 0.5, 0.5, 1.5]
    # in control at 1.5 and 2.0; lost at 3.5 (> 3): hands back and keeps out while the
    # risk stays above 1; back at 0.5 it may act again, and does at the next 1.5
    assert hg(risks, W=5, horizon=0, lost=3.0) == [True, True, False, False, False, False, False, False, True]
    # the same without a lost level: the expert holds on, then W = 5 calm frames
    assert hg(risks, W=5, horizon=0) == [True] * 9


def test_hg_human_hands_back_after_w_calm_frames():
    risks = [1.5, 0.2, 0.2, 0.2, 0.2, 0.2]
    assert hg(risks, W=3, horizon=2) == [True, True, True, True, False, False]
    assert hg(risks, W=0, horizon=2) == [True, False, False, False, False, False]


def test_hg_gate_state_resets_with_the_episode():
    """On an episode's first frame (a fresh gate) there is no trend yet: a risk of 0.9
    after a previous episode's 0.0 is not a rise."""
    g, e = gates.hg_dagger_gate(gates.init_gate(()), jnp.float32(0.9), 1.0, 0, 0, 5, jnp.inf)
    assert not bool(e) and bool(g.hg_seen)
    _, e = gates.hg_dagger_gate(g, jnp.float32(0.95), 1.0, 0, 0, 5, jnp.inf)
    assert bool(e)  # 0.95 + 5 x 0.05 = 1.2


def test_hg_gate_through_apply_gate_vmaps_over_the_human():
    """The human's parameters are HyperParams leaves: a vmapped grid of horizons."""
    hps = jax.vmap(lambda h: HyperParams.create(method="hg_dagger", hg_reaction_delay=0).replace(hg_trend_horizon=h))(
        jnp.array([0, 3], jnp.int32))
    m = gates.Measures(*(jnp.zeros((2,)),) * 3, risk=jnp.zeros((2,)))

    def run(hp):
        g = gates.init_gate((2,))
        out = []
        for r in (0.2, 0.6):
            g, e = gates.apply_gate("hg_dagger", g, m.replace(risk=jnp.full((2,), r)), None, hp, 0.0, None)
            out.append(e)
        return jnp.stack(out)

    assert np.asarray(jax.vmap(run)(hps)).tolist() == [[[False] * 2, [False] * 2], [[False] * 2, [True] * 2]]


@pytest.mark.parametrize("kw, msg", [
    (dict(hg_trend_horizon=-1), "HyperParams.hg_trend_horizon = -1 is invalid; allowed: an int >= 0"),
    (dict(hg_lost_risk=1.0), "HyperParams.hg_lost_risk = 1.0 is invalid; allowed: values > "
                             "hg_risk_threshold = 1.0 (inf: the human never gives up)"),
    (dict(hg_lost_risk=float("nan")), "HyperParams.hg_lost_risk = nan is invalid; allowed: values > "
                                      "hg_risk_threshold = 1.0 (inf: the human never gives up)"),
])
def test_hg_human_validation(kw, msg):
    with pytest.raises(ValueError) as e:
        validate_hyperparams(HyperParams.create(**kw))
    assert str(e.value) == msg
    validate_hyperparams(HyperParams.create(hg_trend_horizon=4, hg_lost_risk=2.5))
    validate_hyperparams(HyperParams.create(hg_lost_risk=float("inf")))


@settings(max_examples=40, deadline=None)
@given(ms=seqs, W=Ws)
def test_rnd_gate_holds_exactly_w_calm_frames(ms, W):
    """After an intervention's last OOD frame the expert drives exactly W more frames
    (unless the sequence ends or the measure fires again)."""
    lam = 1.5
    expert, _ = run_gate(lambda g, m: gates.rnd_dagger_gate(g, m, jnp.float32(lam), jnp.int32(W)), ms)
    ood = [m > lam for m in np.float32(ms)]
    for t, (e, o) in enumerate(zip(expert, ood)):
        assert e == (o or any(ood[max(0, t - W):t]))


def test_known_sequence_and_switch_count():
    ms = [0, 2, 0, 0, 0, 0, 2, 2, 0, 0]
    expert, switches = run_gate(lambda g, m: gates.rnd_dagger_gate(g, m, jnp.float32(1.0), jnp.int32(2)), ms)
    assert expert == [False, True, True, True, False, False, True, True, True, True]
    assert switches == 2


def test_dagger_gate_mixing_rate():
    g = gates.init_gate((20000,))
    _, expert = gates.dagger_gate(g, jax.random.key(0), jnp.float32(0.3))
    assert abs(float(jnp.mean(expert)) - 0.3) < 0.02
    _, expert = gates.dagger_gate(g, jax.random.key(0), jnp.float32(1.0))
    assert bool(jnp.all(expert))


def test_gates_vectorise_over_envs():
    m = jnp.array([[0.0, 2.0], [2.0, 0.0], [0.0, 0.0]])  # [T, B]
    def body(g, x):
        g, e = gates.rnd_dagger_gate(g, x, 1.0, 1)
        return g, e
    _, e = jax.lax.scan(body, gates.init_gate((2,)), m)
    assert np.asarray(e).tolist() == [[False, True], [True, True], [True, False]]
