"""The README's library examples run as written and show the documented behaviour: the toy
env, a real gymnax env and a Brax env, each with an expert of its own."""

import contextlib
import io
import pathlib
import re
import warnings

import pytest

BLOCKS = re.findall(r"```python\n(.*?)```",
                    (pathlib.Path(__file__).parents[1] / "README.md").read_text(), re.S)


def run_block(i, allow_warnings=False):
    """Printed lines of README's ``i``-th python block, and its warnings (none allowed
    unless ``allow_warnings``)."""
    out = io.StringIO()
    with contextlib.redirect_stdout(out), warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always" if allow_warnings else "error", RuntimeWarning)
        exec(compile(BLOCKS[i], "README.md", "exec"), {"__name__": "readme"})
    lines = out.getvalue().strip().splitlines()
    return (lines, [str(x.message) for x in w]) if allow_warnings else lines


def rounds(lines):
    """``[(iteration, dataset sizes, labels added, mean task performance)]``"""
    return [eval(f"({line.replace('] [', '], [').replace(' [', ', [', 1).replace('] ', '], ')})")
            for line in lines]


def test_readme_has_its_four_examples():
    assert len(BLOCKS) == 4
    assert "gymnax.make" in BLOCKS[1] and "brax" in BLOCKS[2] and "HostGate" in BLOCKS[3]


def test_readme_host_gate_loop_uses_what_both_gates_have():
    """The host loop (a Gymnasium session at the quick preset: minutes, so it is not run
    here; ``tests/test_gym_halfcheetah.py`` runs ``host_loop``, the same loop) compiles, and
    every attribute it reads of ``gate`` exists on a ``HostGate`` and on a ``GateClient``."""
    import ast

    from rnd_dagger_jax.gate_client import GateClient
    from rnd_dagger_jax.host_gate import HostGate
    tree = ast.parse(BLOCKS[3])
    compile(tree, "README.md", "exec")
    used = {n.attr for n in ast.walk(tree)
            if isinstance(n, ast.Attribute) and isinstance(n.value, ast.Name) and n.value.id == "gate"}
    assert used == {"finished", "quota_filled", "observe", "record", "end_episode", "end_round"}
    for name in used:
        assert hasattr(HostGate, name) and hasattr(GateClient, name), name


def test_readme_example_runs():
    lines, warned = run_block(0, allow_warnings=True)
    assert len(lines) == 4  # iteration 0 and K = 3 iterations
    sizes = [eval(line.split(" ", 1)[1].split("]")[0] + "]") for line in lines]
    assert sizes[0] == [80] * 8
    assert all(b[i] - a[i] <= 100 for a, b in zip(sizes, sizes[1:]) for i in range(8))
    # a seed whose round fell short of T = 100 at the step cap is warned, with its count
    short = [(k, [b[i] - a[i] for i in range(8) if b[i] - a[i] < 100])
             for k, (a, b) in enumerate(zip(sizes, sizes[1:]), 1)]
    expected = []
    for k, got in short:
        if got:
            span = f"{min(got)}" if min(got) == max(got) else f"{min(got)}-{max(got)}"
            expected.append(f"round {k}: {len(got)} of 8 seeds stopped at the step cap (1300 steps per env, "
                            f"SessionConfig.max_steps_per_iteration) with {span}/100 labels")
    assert warned == expected


def test_readme_gymnax_example():
    """CartPole with episodes ending at the 50-step limit: the expert's return is 50, and
    every round adds exactly T = 100 labels."""
    pytest.importorskip("gymnax")
    lines = run_block(1)
    assert lines[0] == "expert 50.0"
    r = rounds(lines[1:])
    assert [x[:3] for x in r] == [(0, [200] * 4, [0] * 4), (1, [300] * 4, [100] * 4), (2, [400] * 4, [100] * 4)]
    assert all(0 < x[3] <= 50 for x in r)


def test_readme_brax_example():
    """Inverted pendulum, episodes ending at 30 steps (the return of a 30-step evaluation is
    at most 30): T = 60 labels added."""
    pytest.importorskip("brax")
    r = rounds(run_block(2))
    assert [x[:3] for x in r] == [(0, [60] * 2, [0] * 2), (1, [120] * 2, [60] * 2)]
    assert all(0 < x[3] <= 30 for x in r)
