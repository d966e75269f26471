"""Every gate against a plain-Python, frame-by-frame reference of its algorithm."""

import hypothesis.strategies as st
import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import given, settings

from rnd_dagger_jax import gates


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


def ref_hg(risks, thr, delay, W):
    in_control, w, risky_run, switches, out = False, 0, 0, 0, []
    for r in risks:
        risky_run = risky_run + 1 if r > thr else 0
        if risky_run > delay:
            expert, w = True, 0
        elif in_control and r > thr:
            expert, w = True, 0
        elif in_control and w < W:
            expert, w = True, w + 1
        else:
            expert, w = False, 0
        switches += expert and not in_control
        in_control = expert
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
