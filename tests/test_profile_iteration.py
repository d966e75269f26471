"""experiments.tools.profile_iteration: a run on the toy env's tiny preset, and bad input."""

import re

import pytest

from experiments.tools import profile_iteration as prof


def test_tiny_run_prints_every_phase(capsys, tmp_path):
    # the benchmark's accelerator program: the methods vmapped in one program (--programs per-env)
    # with every lane fitting every member (--fits every), as the benchmark's program did
    assert prof.main(["--env", "pointreach", "--preset", "tiny", "--methods", "bc,rnd_dagger,ensemble_dagger",
                      "--programs", "per-env", "--fits", "every", "--seeds", "2", "--floors", "--collect-parts",
                      "--trace", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    # --trace: one Perfetto trace a phase; on the CPU backend their lanes are XLA:CPU's thunks
    for phase in ("iterate", "collect", "evaluate"):
        assert len(list((tmp_path / phase).rglob("perfetto_trace.json.gz"))) == 1, phase
    assert "device lanes: /host:CPU (XLA:CPU thunks)" in out
    for phase in ("iterate (one round)", "collect", "evaluate"):
        row = re.search(rf"^\| {re.escape(phase)} \| [\d.]+ \| [\d.]+ \| \d+% \| (\d+) \| 0 \| ", out, re.M)
        assert row and int(row.group(1)) > 0, phase
    assert "pointreach preset tiny, methods bc,rnd_dagger,ensemble_dagger, 2 seeds, scan unroll 1" in out
    frames = int(re.search(r"per lane \(method x seed, max\): (\d+)", out).group(1))
    # T = 40 samples on 4 envs: at least 10 frames; RND-DAgger labels only the expert's, so
    # it may need more, up to the step cap (100 x ceil(T / B))
    assert 10 <= frames <= 1000
    for phase in ("init (D0, first fit, evaluation)", "iterate (one round)", "collect", "evaluate",
                  "learning (iterate - collect - evaluate)"):
        assert f"| {phase} |" in out, phase
    # each phase against its floor at the same batch: 3 methods x 2 seeds = 6 lanes of 4 envs
    assert f"collection {frames * 6 * 4} env steps executed at batch 24" in out
    # every lane fits Ensemble-DAgger's 3 policies and the RND predictor; their methods read
    # 2 x 1 + 2 x 3 policies (BC never refits) and RND-DAgger's 2 predictors, against which
    # learning is set too
    assert "steps of 18 MLPs" in out and "vmapped, fits: every" in out
    assert "fits a round: BC 18 MLPs, 8 of them read by their methods; RND 6 predictors, 2 read" in out
    row = re.search(r"\| learning against the fits read \| ([\d.e+-]+) \| ([\d.e+-]+) \| ([\d.]+)x \|", out)
    assert row and float(row.group(2)) > 0
    for phase in ("collect", "evaluate", "learning"):
        row = re.search(rf"\| {phase} \| ([\d.e+-]+) \| ([\d.e+-]+) \| ([\d.]+)x \|", out)
        assert row, phase
        got, floor, ratio = map(float, row.groups())
        assert floor > 0 and ratio == pytest.approx(got / floor, abs=0.006 + 0.01 * ratio)
    # learning broken down: Session.learn and each fit alone against its floor, and what is
    # left, which the printed parts add up to
    num = r"(-?[\d.e+-]+)"
    parts = {}
    for name in ("Session.learn (statistics, BC, RND, thresholds)", "BC fit as the session calls it (bc.train)",
                 "RND fit as the session calls it (rnd.train)"):
        row = re.search(rf"\| {re.escape(name)} \| {num} \| {num} \| ([\d.]+)x \|", out)
        assert row, name
        parts[name] = float(row.group(1))
        assert parts[name] > 0 and float(row.group(2)) > 0
    rest = float(re.search(rf"\| statistics and thresholds \(learn - fits\) \| {num} \|", out).group(1))
    book = float(re.search(rf"\| the round's bookkeeping \(learning - learn\) \| {num} \|", out).group(1))
    learn, bc_fit, rnd_fit = parts.values()
    assert rest == pytest.approx(learn - bc_fit - rnd_fit, rel=1e-3, abs=1e-3)
    learning = float(re.search(rf"\| learning \| {num} \|", out).group(1))
    assert book == pytest.approx(learning - learn, rel=1e-3, abs=1e-3)
    # --collect-parts: the collection returning one output at a time, in this order
    table = out[out.index("collection returning one of its outputs"):out.index("where the device time goes")]
    names = [line.split("|")[1].strip() for line in table.splitlines()[3:] if line.startswith("| ")]
    assert names == ["the counts alone", "the counters", "the carry", "D's count", "D's obs", "D's action",
                     "D's rnd_input", "D's episode", "D's t", "everything"]
    collect = float(re.search(r"\| collect \| [\d.]+ \| ([\d.]+) \|", out).group(1))
    everything = float(re.search(r"\| everything \| ([\d.e+-]+) \|", table).group(1))
    assert everything == pytest.approx(collect, abs=0.006)  # the same program's figure


def test_mapped_methods_profile_as_the_cpu_benchmark_runs_them(capsys):
    """``--method-axis map``: the benchmark's CPU program (methods one after another, each
    lane computing what its method reads); its round, collection and evaluation are timed."""
    assert prof.main(["--env", "pointreach", "--preset", "tiny", "--methods", "bc,rnd_dagger",
                      "--seeds", "2", "--method-axis", "map"]) == 0
    out = capsys.readouterr().out
    assert "methods mapped" in out and "floors at the same batch" not in out
    cells = {line.split("|")[1].strip(): [c.strip() for c in line.split("|")[2:-1]]
             for line in out.splitlines() if line.startswith("| ") and not line.startswith("| phase")}
    run = {phase: float(cells[phase][1]) for phase in ("iterate (one round)", "collect", "evaluate")}
    assert run["iterate (one round)"] > 0 and min(run.values()) >= 0  # printed to 0.01 s
    learning = float(cells["learning (iterate - collect - evaluate)"][1])
    assert learning == pytest.approx(run["iterate (one round)"] - run["collect"] - run["evaluate"], abs=0.011)


@pytest.mark.parametrize("argv, message", [
    (["--env", "mars"], "--env: 'mars' not allowed; allowed: racecar, maze, halfcheetah, pointreach"),
    (["--preset", "huge"], "--preset: 'huge' not allowed; allowed: quick, paper, tiny"),
    (["--methods", "dagger,ensemble_dagger"], "--methods: dagger,ensemble_dagger not allowed; allowed: any of "
     "bc, dagger, lazy_dagger, hg_dagger, rnd_dagger, or ensemble_dagger alone (one compiled program), "
     "or any of them with --programs per-env"),
    (["--methods", "expert"], "--methods: expert not allowed; allowed: any of bc, dagger, lazy_dagger, "
     "hg_dagger, rnd_dagger, or ensemble_dagger alone (one compiled program), or any of them with "
     "--programs per-env"),
    (["--seeds", "0"], "--seeds 0: allowed values are integers >= 1"),
    (["--unroll", "0"], "--unroll 0: allowed values are integers >= 1"),
    (["--method-axis", "pmap"], "--method-axis: 'pmap' not allowed; allowed: vmap, map"),
    (["--programs", "one"], "--programs: 'one' not allowed; allowed: split, per-env"),
    (["--method-axis", "map", "--floors"],
     "--floors: allowed with --method-axis vmap only (the floors are the vmapped program's)"),
])
def test_bad_input_exits_2_with_a_message(argv, message, capsys):
    assert prof.main(argv) == 2
    assert capsys.readouterr().err.strip() == f"error: {message}"


def test_fit_counts_of_a_round():
    """A round's fits in the vmapped program of BC, RND- and Ensemble-DAgger (N = 3, 2 seeds):
    every lane fits everything (``every``), or each fit runs over the lanes that read it
    (``read``: RND-DAgger's first member, Ensemble-DAgger's 3, RND-DAgger's predictor)."""
    methods = ("bc", "rnd_dagger", "ensemble_dagger")
    assert prof.fit_counts(methods, 2, 3, True, "every") == (18, 8, 6, 2)
    assert prof.fit_counts(methods, 2, 3, True, "read") == (8, 8, 2, 2)
    assert prof.fit_counts(("dagger", "lazy_dagger"), 8, 5, False, "every") == (80, 16, 0, 0)
