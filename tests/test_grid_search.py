"""experiments.grid_search: outputs, one trace per static combination, a vmapped point equal
to the point alone, the choice reaching the benchmark, disjoint seeds, resume, bad input."""

import json

import jax
import numpy as np
import pytest

from experiments import benchmark, grid_search

from experiments.runner import grid_runner
from rnd_dagger_jax import grid, seed_keys

# RND-DAgger's small grid on the test env: two static combinations (history 0 and 2) of two
# lambda factors each; --max-lanes 2 with 2 seeds: one point per chunk, two chunks a program
ARGS = ["--env", "pointreach", "--method", "rnd_dagger", "--grid", "small", "--preset", "tiny",
        "--seeds", "2", "--max-lanes", "2"]


def run(out, *extra, lanes=2):
    args = list(ARGS)
    args[args.index("--max-lanes") + 1] = str(lanes)
    return grid_search.main(args + ["--out", str(out), "--choices", str(out / "choices.json"), *extra])


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    out = tmp_path_factory.mktemp("grid") / "full"
    assert run(out) == 0
    return out


def method_grid(out, method="rnd_dagger", *extra):
    """The MethodGrid of ``method`` under ARGS (``extra`` overrides), without running it."""
    args = list(ARGS)
    args[args.index("--method") + 1] = method
    args = grid_search.parse_args(args + ["--out", str(out), "--choices", str(out / "choices.json"), *extra])
    return grid_runner.MethodGrid("pointreach", method, args)


def load(out):
    return json.loads((out / "pointreach" / "rnd_dagger" / "grid.json").read_text())


def test_outputs_schema(finished):
    g = load(finished)
    assert (g["env"], g["method"], g["grid"], g["preset"]) == ("pointreach", "rnd_dagger", "small", "tiny")
    assert g["seed_numbers"] == [1000, 1001]
    assert g["axes"] == {"history_length": [0, 2], "lambda_factor": [2.0, 4.0], "min_expert_time": [5]}
    assert g["n_points"] == 4 and g["skipped"] == []
    assert [p["values"] for p in g["points"]] == grid.expand(g["axes"])
    T = g["samples_per_iteration"]
    for p in g["points"]:
        cv = p["curves"]
        for f in grid_runner.CURVE_FIELDS:
            assert np.asarray(cv[f]).shape == (3, 2), f  # [K+1 rounds, seeds]
        assert p["final"]["task_performance"] == cv["task_performance"][-1]
        assert np.asarray(cv["labels_added"])[1:].tolist() == [[T, T], [T, T]]
        assert p["short_rounds"] == 0
        assert p["device"] == g["device"]  # its chunk's: the grid ran on one device
        assert np.all(np.diff(np.asarray(cv["dataset_size"]), axis=0) == T)
    c = g["choice"]
    assert g["points"][c["point"]]["values"] == c["values"]
    assert c["table4"] == {"history_length": 2, "lambda_factor": 2.0, "min_expert_time": 5}
    table = (finished / "table.md").read_text()
    assert "| pointreach | RND-DAgger | 4 (0) |" in table
    perf = np.asarray(g["points"][c["point"]]["final"]["task_performance"])  # the row: mean ± std over seeds
    assert "| task performance (mean ± std over seeds) |" in table
    assert f"| {perf.mean():.3f} ± {perf.std():.3f} |" in table
    for name in ("heat_task_performance.png", "heat_context_switches.png"):
        assert (finished / "pointreach" / "rnd_dagger" / name).stat().st_size > 1000
    choices = json.loads((finished / "choices.json").read_text())
    entry = choices["pointreach"]["tiny"]["rnd_dagger"]
    assert entry["values"] == c["values"] and entry["selection_seeds"] == [1000, 1001]
    assert entry["grid"] == "small" and entry["zero_factors"] == "off"


def test_heat_maps_follow_the_axes_the_grid_varies(tmp_path):
    """The ``met`` grid varies W alone, not Lazy-DAgger's two main axes: its map is over W
    (2026-12-23: the map asked for beta_H and the grid stopped after its first method); a grid
    of one point draws none."""
    def result(axes):
        points = [{"values": {"min_expert_time": w}, "final": {"task_performance": [w, w + 1.0],
                                                               "context_switches": [10.0 / w] * 2}}
                  for w in axes.get("min_expert_time", [5])]
        return {"env": "pointreach", "method": "lazy_dagger", "axes": axes, "points": points,
                "choice": {"values": points[-1]["values"]}}
    paths = grid_runner.heat_maps(result({"min_expert_time": [1, 5, 50]}), tmp_path)
    assert [p.name for p in paths] == ["heat_task_performance.png", "heat_context_switches.png"]
    assert all(p.stat().st_size > 1000 for p in paths)
    assert grid_runner.heat_maps(result({"min_expert_time": [5]}), tmp_path / "none") == []


def test_the_choice_follows_the_rule_on_the_recorded_values(finished):
    g = load(finished)
    perf = np.asarray([p["final"]["task_performance"] for p in g["points"]])
    time_ = np.asarray([p["final"]["total_expert_time"] for p in g["points"]])
    assert g["choice"]["point"] == grid.select(perf, time_).index


def test_ties_go_to_the_lower_expert_time_then_to_the_better_performance():
    # point 1 is the best (0.95 ± 0.005); points 0 and 2 are within its standard error
    perf = np.array([[0.94, 0.95], [0.945, 0.955], [0.948, 0.949], [0.5, 0.6]])
    # equal expert times (full quotas of a DAgger-like method): the best of the tied
    same = np.full((4, 2), 20000.0)
    c = grid.select(perf, same)
    assert (c.index, c.tied) == (1, (0, 1, 2))
    # a cheaper tied point wins over a better one
    cheaper = same.copy()
    cheaper[2] = 15000.0
    assert grid.select(perf, cheaper).index == 2
    # two tied points of equal, lowest time: the better of them, not the first
    cheaper[0] = 15000.0
    assert grid.select(perf, cheaper).index == 2


def test_one_trace_per_static_combination(finished):
    g = load(finished)
    combos = g["combinations"]
    assert [c["static"] for c in combos] == [{"history_length": 0}, {"history_length": 2}]
    assert [c["timing"]["traces"] for c in combos] == [1, 1]
    assert [(c["timing"]["compiles"], c["timing"]["compiles_complete"]) for c in combos] == [(1, True), (1, True)]
    assert [(c["points"], c["chunk_points"], c["chunks"]) for c in combos] == [(2, 1, 2), (2, 1, 2)]
    assert "| pointreach | RND-DAgger | 2 | 2 | " in (finished / "table.md").read_text()


def test_every_chunk_records_its_device_and_jax(finished):
    device = benchmark.device_name()
    for f in sorted((finished / "pointreach" / "rnd_dagger" / "chunks").glob("*-*.json")):
        rec = json.loads(f.read_text())
        assert (rec["device"], rec["jax_version"]) == (device, jax.__version__), f.name
        assert rec["machine_probe"]["what"].startswith("timing.machine_probe: "), f.name
    g = load(finished)
    assert (g["device"], g["chunk_devices"], g["chunk_jax_versions"]) == (device, {device: 4}, {jax.__version__: 4})
    probes = g["chunk_machine_probes"]  # the machine's speed beside each chunk's run_s: one probe a call
    assert sorted(probes) == [f"pointreach/rnd_dagger/00{i}-00{j}" for i in (0, 1) for j in (0, 1)]
    assert len({(p["compile_s"], p["run_s"]) for p in probes.values()}) == 1
    assert all(0 < p["compile_s"] < 30 and 0 < p["run_s"] < 30 for p in probes.values())
    assert f"Chunks ran on: {device}; jax {jax.__version__}." in (finished / "table.md").read_text()
    assert grid_runner.describe_counts({"gpu: A": 3, "gpu: B": 1}) == "gpu: A (3 chunks); gpu: B (1 chunk)"


def test_a_vmapped_point_equals_the_point_run_alone(finished, tmp_path):
    args = grid_search.parse_args(ARGS + ["--out", str(tmp_path / "x"), "--choices", str(tmp_path / "c.json")])
    mg = grid_runner.MethodGrid("pointreach", "rnd_dagger", args)
    combo = mg.combinations[1]
    combo.build()
    pid = combo.point_ids[1]
    hp = jax.tree.map(lambda x: x[0], grid.stack([mg.points[pid]], mg.base_dynamic))
    _, m = jax.jit(combo.session.run)(hp, seed_keys(0, 2, first=1000)[1])
    want = load(finished)["points"][pid]["curves"]
    for f in ("dataset_size", "context_switches", "expert_frames", "total_expert_time"):
        assert np.asarray(getattr(m, f)).tolist() == np.asarray(want[f])[:, 1].tolist(), f
    np.testing.assert_allclose(np.asarray(m.task_performance), np.asarray(want["task_performance"])[:, 1], rtol=1e-6)


def test_evaluation_in_collection_and_first_fits_per_point_give_the_same_grid(finished, tmp_path):
    """``--evaluation in-collection`` (as the benchmark's) and ``--first-fit per-point`` (each
    point's own D0 and first fit, where ``finished`` computed them once a seed for the
    points: ``grid.points_run_shared``), in one run of one static combination: the same
    points as ``finished``'s; the records say how each was run, and a resume under other
    settings is refused."""
    out = tmp_path / "evalin"
    assert run(out, "--evaluation", "in-collection", "--first-fit", "per-point", "--axis", "history_length=0") == 0
    g, want = load(out), load(finished)
    assert g["evaluation"] == "in-collection" and "evaluation" not in want
    assert [c["first_fit"] for c in g["combinations"]] == ["per point"]
    assert [c["first_fit"] for c in want["combinations"]] == ["shared by the points"] * 2
    recorded = json.loads((out / "grid_run.json").read_text())
    assert recorded["evaluation"] == "in-collection" and "first_fit" not in recorded
    assert [p["values"] for p in g["points"]] == [p["values"] for p in want["points"][:2]]
    for got, ref in zip(g["points"], want["points"][:2]):
        for f in ("dataset_size", "context_switches", "expert_frames", "total_expert_time", "labels_added"):
            assert got["curves"][f] == ref["curves"][f], f
        np.testing.assert_allclose(got["curves"]["task_performance"], ref["curves"]["task_performance"], rtol=1e-5)
    mg = method_grid(out, "rnd_dagger", "--evaluation", "in-collection")
    assert mg.base_static["eval_in_collection"] is True
    assert "eval_in_collection" not in method_grid(tmp_path / "y").base_static
    other = grid_search.parse_args(ARGS + ["--axis", "history_length=0", "--out", str(out), "--resume"])
    with pytest.raises(ValueError, match=r"holds a different grid search \(differs in: evaluation, first_fit\)"):
        grid_search.check_out(other, grid_runner.run_descriptor(other))


def test_first_fit_shared_where_the_points_fit_differently_is_refused(tmp_path, capsys):
    argv = ARGS + ["--axis", "bc_lr=0.001,0.002", "--out", str(tmp_path / "lr"), "--choices", str(tmp_path / "c.json")]
    assert grid_search.main(argv + ["--first-fit", "shared"]) == 2
    assert capsys.readouterr().err.strip() == (
        "error: --first-fit shared: the points of pointreach/rnd_dagger/000 differ in bc_lr, which their "
        "first fit depends on; allowed: auto or per-point")
    assert not (tmp_path / "lr").exists()
    auto = grid_search.parse_args(argv)  # auto: each point fits its own where they differ
    assert [c.shared_fit for c in grid_runner.MethodGrid("pointreach", "rnd_dagger", auto).combinations] == [False, False]


def test_the_choice_reaches_the_benchmark_and_seeds_must_be_disjoint(finished, tmp_path, capsys):
    choice = load(finished)["choice"]["values"]
    bench = ["--envs", "pointreach", "--methods", "rnd_dagger", "--preset", "tiny", "--seeds", "2",
             "--choices", str(finished / "choices.json")]
    # the grid chose on seeds 1000-1001: reporting on 1001-1002 is refused before compiling
    assert benchmark.main(bench + ["--seed", "1001", "--out", str(tmp_path / "overlap")]) == 2
    assert ("seeds 1001..1001 are seeds the grid search chose pointreach/rnd_dagger on"
            in capsys.readouterr().err)
    assert not (tmp_path / "overlap").exists()
    assert benchmark.main(bench + ["--out", str(tmp_path / "b")]) == 0
    cfg = json.loads((tmp_path / "b" / "pointreach" / "rnd_dagger" / "metrics.json").read_text())["config"]
    for k, v in choice.items():
        assert cfg[k] == v, k
        assert cfg["not_table4"][k].startswith("grid search 'small' in ") and "seeds 1000-1001" in cfg["not_table4"][k]
    run_json = json.loads((tmp_path / "b" / "run.json").read_text())
    assert run_json["defaults"] == "grid" and run_json["grid_choices"] == {"pointreach": {"rnd_dagger": choice}}
    # --defaults table4 ignores the file
    args = benchmark.parse_args(bench + ["--defaults", "table4", "--out", str(tmp_path / "t")])
    assert args.applied == {}


def test_a_choice_for_some_of_an_envs_methods_is_withheld_from_all(finished, tmp_path, capsys):
    """The grid chose rnd_dagger only: a run with dagger beside it tunes neither (the same
    tuning for every method), says so, and records it; rnd_dagger alone gets its choice."""
    from experiments.runner import presets
    path = finished / "choices.json"
    bench = ["--envs", "pointreach", "--preset", "tiny", "--seeds", "2", "--choices", str(path),
             "--out", str(tmp_path / "b")]
    args = benchmark.parse_args(bench + ["--methods", "rnd_dagger,dagger"])
    assert args.applied == {} and args.withheld == {
        "pointreach": {"chosen": ["rnd_dagger"], "not_chosen": ["dagger"]}}
    assert capsys.readouterr().err.strip() == (
        f"note: {path} has the grid's choices for pointreach/rnd_dagger but none for pointreach/dagger at "
        "the tiny preset: every method of pointreach runs with Table 4's values, so that all get the same "
        "tuning (run the grid search for the others, or pass --methods with only the chosen ones)")
    table4 = presets.method_settings("pointreach", "rnd_dagger", "tiny", args.overrides, None)
    assert presets.method_settings("pointreach", "rnd_dagger", "tiny", args.overrides, args.choices) == table4
    assert benchmark.withheld_lines(args) == (  # under table.md's tables
        "\nThe grid's choices for pointreach/rnd_dagger were not applied: it has none for pointreach/dagger "
        "yet, and every method gets the same tuning (Table 4's values).\n")
    alone = benchmark.parse_args(bench + ["--methods", "rnd_dagger"])
    assert benchmark.withheld_lines(alone) == ""
    assert alone.withheld == {} and alone.applied == {"pointreach": {"rnd_dagger": load(finished)["choice"]["values"]}}
    assert presets.method_settings("pointreach", "rnd_dagger", "tiny", alone.overrides, alone.choices) != table4


def test_kill_and_resume_gives_the_same_grid(finished, tmp_path, monkeypatch):
    out = tmp_path / "killed"
    seen = []

    def stop(name):
        seen.append(name)
        if len(seen) == 1:
            raise KeyboardInterrupt

    monkeypatch.setattr(grid_runner, "after_chunk", stop)
    with pytest.raises(KeyboardInterrupt):
        run(out)
    assert not (out / "pointreach" / "rnd_dagger" / "grid.json").exists()
    assert len(list((out / "pointreach" / "rnd_dagger" / "chunks").glob("*-*.json"))) == 1
    assert run(out) == 2  # without --resume: refused
    assert run(out, "--resume") == 0
    assert len(seen) == 4  # the three missing chunks ran, the finished one did not
    assert grid_runner.strip_timing(load(out)) == grid_runner.strip_timing(load(finished))
    assert [c["timing"]["traces"] for c in load(out)["combinations"]] == [1, 1]
    # both programs compiled in the killed run (the second while the first ran) and again now
    assert [c["timing"]["compiles"] for c in load(out)["combinations"]] == [2, 2]
    # a resume with other settings is refused
    assert run(out, "--resume", "--seed", "7") == 2


def test_stop_after_starts_no_chunk_that_would_not_finish(finished, tmp_path, monkeypatch, capsys):
    # once a chunk has run, every chunk "would take" a day: with --stop-after 3600 the first
    # chunk (no estimate yet) runs, and the other three are left for --resume
    real = grid_runner.Combination.estimate_s
    monkeypatch.setattr(grid_runner.Combination, "estimate_s",
                        lambda self, *peers: None if real(self) is None and not any(
                            c.finished_run_s() for c in self.mg.combinations) else 86400.0)
    out = tmp_path / "stopped"
    assert run(out, "--stop-after", "3600") == grid_search.EXIT_STOPPED == 3
    printed = capsys.readouterr().out
    assert ("3 chunks not started (pointreach/rnd_dagger/000-001, pointreach/rnd_dagger/001-000, "
            "pointreach/rnd_dagger/001-001); the finished ones are kept: rerun with --resume") in printed
    assert len(list((out / "pointreach" / "rnd_dagger" / "chunks").glob("*-*.json"))) == 1
    assert not (out / "pointreach" / "rnd_dagger" / "grid.json").exists()
    assert "(no finished grid)" in (out / "table.md").read_text()
    monkeypatch.setattr(grid_runner.Combination, "estimate_s", real)
    assert run(out, "--resume", "--stop-after", "3600") == 0
    assert grid_runner.strip_timing(load(out)) == grid_runner.strip_timing(load(finished))


def test_stop_after_that_passes_while_compiling_runs_nothing(tmp_path, capsys):
    import threading
    out = tmp_path / "late"
    assert run(out, "--stop-after", "0.001") == 3
    assert "4 chunks not started" in capsys.readouterr().out
    assert not list((out / "pointreach" / "rnd_dagger").glob("chunks/*-*.json"))
    for t in threading.enumerate():  # the abandoned compilation, before the next test
        if t is not threading.current_thread() and t.name.startswith("ThreadPoolExecutor"):
            t.join()


def test_stop_after_counts_from_the_process_start_under_python_m():
    """A command started with ``python -m`` counts --stop-after from the process's start, its
    imports included: a process that slept 1.5 s before asking is 1.5 s old."""
    import subprocess
    import sys
    code = ("import time; time.sleep(1.5); from experiments.runner.grid_runner import process_started; "
            "print(time.monotonic() - process_started())")
    age = float(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout)
    assert 1.5 <= age < 30.0
    assert grid_runner.command_started() == pytest.approx(__import__("time").monotonic(), abs=0.5)  # in-process


def test_an_interrupt_leaves_at_once_saying_what_is_kept(monkeypatch, capsys):
    exits = []
    monkeypatch.setattr(grid_runner, "_COMMAND_STARTED", None)

    def leave(code):  # os._exit, which would end pytest too
        exits.append(code)
        raise SystemExit(code)

    monkeypatch.setattr(grid_runner.os, "_exit", leave)

    def interrupted():
        assert grid_runner.command_started() == grid_runner._COMMAND_STARTED
        raise KeyboardInterrupt

    with pytest.raises(SystemExit):
        grid_runner.run_main(interrupted)
    assert exits == [grid_runner.EXIT_INTERRUPTED] == [130]
    assert capsys.readouterr().err == (
        "interrupted: every finished chunk is kept; rerun with --resume for the rest\n")


def test_a_resume_may_add_envs_and_methods_but_nothing_else(tmp_path):
    out = tmp_path / "grown"
    out.mkdir()
    first = grid_search.parse_args(ARGS + ["--out", str(out)])
    grid_runner.write_json(out / "grid_run.json", grid_search.check_out(first, grid_runner.run_descriptor(first)))
    more = grid_search.parse_args(ARGS[:2] + ["--method", "lazy_dagger,rnd_dagger"] + ARGS[4:] +
                                  ["--out", str(out), "--resume"])
    merged = grid_search.check_out(more, grid_runner.run_descriptor(more))
    assert merged["methods"] == ["rnd_dagger", "lazy_dagger"] and merged["envs"] == ["pointreach"]
    other = grid_search.parse_args(ARGS + ["--out", str(out), "--resume", "--seed", "7"])
    with pytest.raises(ValueError, match=r"holds a different grid search \(differs in: first_seed\)"):
        grid_search.check_out(other, grid_runner.run_descriptor(other))


@pytest.mark.parametrize("extra, message", [
    (["--grid", "huge"], "--grid 'huge': allowed: paper, vmappable, small, met"),
    (["--method", "rnd_daggr"], "--method: unknown method 'rnd_daggr'; allowed: dagger, lazy_dagger, "
                                "ensemble_dagger, rnd_dagger"),
    (["--method", "hg_dagger"], "--method hg_dagger: no grid: HG-DAgger's gate is the simulated human"),
    (["--axis", "lambda_factor="], "grid axis 'lambda_factor' is empty; allowed: a non-empty list of values"),
    (["--axis", "lambda_factor"], "--axis 'lambda_factor': allowed: NAME=v1,v2,..."),
    (["--seeds", "1"], "--seeds 1: allowed values are integers >= 2"),
    (["--stop-after", "0"], "--stop-after 0: allowed values are numbers of seconds > 0"),
    (["--evaluation", "inline"], "--evaluation 'inline': allowed: apart, in-collection"),
    (["--first-fit", "once"], "--first-fit 'once': allowed: auto, shared, per-point"),
])
def test_bad_input_exits_2_before_compiling(tmp_path, capsys, extra, message):
    out = tmp_path / "bad"
    assert grid_search.main(ARGS + extra + ["--out", str(out), "--choices", str(tmp_path / "c.json")]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists() and not (tmp_path / "c.json").exists()


def test_zero_factor_points_are_listed_as_skipped(tmp_path):
    args = grid_search.parse_args(["--env", "pointreach", "--method", "lazy_dagger", "--grid", "small",
                                   "--preset", "tiny", "--out", str(tmp_path / "x")])
    mg = grid_runner.MethodGrid("pointreach", "lazy_dagger", args)
    assert [s["values"] for s in mg.skipped] == [{"lazy_beta_h_factor": 0.0, "lazy_divider": 2.0}]
    assert "turns every trigger of 'lazy_dagger' off" in mg.skipped[0]["reason"]
    assert len(mg.points) == 2
    literal = grid_search.parse_args(["--env", "pointreach", "--method", "lazy_dagger", "--grid", "small",
                                      "--preset", "tiny", "--zero-factors", "literal", "--out", str(tmp_path / "y")])
    assert grid_runner.MethodGrid("pointreach", "lazy_dagger", literal).skipped == []


def test_a_round_short_of_its_quota_is_printed_and_recorded(tmp_path, capsys):
    # a threshold factor so high that RND-DAgger never hands over: no label in any round
    choices = {"pointreach": {"tiny": {"rnd_dagger": {
        "values": {"lambda_factor": 1e6}, "grid": "hand-made", "source": "this test",
        "selection_seeds": [1000, 1001], "zero_factors": "off", "threshold_rows": "heldout"}}}}
    (tmp_path / "c.json").write_text(json.dumps(choices))
    out = tmp_path / "b"
    assert benchmark.main(["--envs", "pointreach", "--methods", "rnd_dagger", "--preset", "tiny", "--seeds", "2",
                           "--choices", str(tmp_path / "c.json"), "--out", str(out)]) == 0
    m = json.loads((out / "pointreach" / "rnd_dagger" / "metrics.json").read_text())
    cap = m["config"]["max_steps_per_iteration"] or 100 * -(-m["config"]["samples_per_iteration"] // m["config"]["n_envs"])
    want = [f"round {i}: 2 of 2 seeds stopped at the step cap ({cap} steps per env, "
            f"SessionConfig.max_steps_per_iteration) with 0/{m['config']['samples_per_iteration']} labels"
            for i in (1, 2)]
    assert m["warnings"] == want
    printed = capsys.readouterr().out
    for w in want:
        assert f"pointreach/rnd_dagger: {w}" in printed
    assert [it["labels_added"] for it in m["iterations"][1:]] == [[0, 0], [0, 0]]


def test_a_chunk_too_big_for_the_device_is_split_and_compiled_again(finished, tmp_path, monkeypatch, capsys):
    # two points a chunk by the estimate; the first compiled program of each combination
    # "needs" 1.2x the allowed memory, so each is split into one-point chunks and compiled again
    calls = []

    def fake_need(exe):
        calls.append(exe)
        allowed = grid_runner.MEMORY_FRACTION * grid_runner.device_memory()
        return int(1.2 * allowed) if len(calls) % 2 == 1 else 1

    monkeypatch.setattr(grid_runner, "program_bytes", fake_need)
    out = tmp_path / "replanned"
    assert run(out, lanes=4) == 0
    assert "pointreach/rnd_dagger/000: a chunk of 2 points x 2 seeds needs" in capsys.readouterr().out
    combos = load(out)["combinations"]
    assert [(c["chunk_points"], c["chunks"], c["timing"]["memory_replans"], c["timing"]["traces"]) for c in combos] \
        == [(1, 2, 1, 2), (1, 2, 1, 2)]
    for a, b in zip(load(out)["points"], load(finished)["points"]):
        assert a["curves"] == b["curves"]


def test_a_point_too_big_for_the_device_is_an_error(tmp_path, monkeypatch):
    monkeypatch.setattr(grid_runner, "program_bytes", lambda exe: 10 * grid_runner.device_memory())
    with pytest.raises(MemoryError, match=r"pointreach/rnd_dagger/000: one point a device \(2 seeds\) needs .* GiB "
                                          r"per device of .* GiB; allowed: fewer --seeds, or more --devices"):
        run(tmp_path / "huge")


def test_each_program_records_what_it_needs(finished):
    # XLA's memory analysis on the CPU: at least the session state of 1 point x 2 seeds
    for c in load(finished)["combinations"]:
        assert c["timing"]["memory_replans"] == 0
        assert c["timing"]["program_bytes"] > 10_000


def test_a_chunk_far_below_the_device_grows_once_within_max_lanes(finished, tmp_path, monkeypatch, capsys):
    # the estimate allows one lane (one point a chunk, two chunks a combination); the compiled
    # program needs far less than the device holds, so each combination grows to --max-lanes
    # 4 / 2 seeds = 2 points, one chunk, and is compiled again, once
    monkeypatch.setattr(grid_runner, "GROW_ON_CPU", True)
    monkeypatch.setattr(grid_runner.Combination, "lane_bytes", lambda self: grid_runner.device_memory())
    out = tmp_path / "grown"
    assert run(out, lanes=4) == 0
    assert "pointreach/rnd_dagger/001: a chunk of 1 points x 2 seeds needs" in capsys.readouterr().out
    combos = load(out)["combinations"]
    assert [(c["chunk_points"], c["chunks"], c["timing"]["memory_replans"], c["timing"]["traces"]) for c in combos] \
        == [(2, 1, 1, 2), (2, 1, 1, 2)]
    for a, b in zip(load(out)["points"], load(finished)["points"]):
        for f in ("dataset_size", "context_switches", "total_expert_time"):
            assert a["curves"][f] == b["curves"][f], f
        np.testing.assert_allclose(a["curves"]["task_performance"], b["curves"]["task_performance"], atol=1e-6)


def test_a_chunk_is_estimated_from_its_combination_then_its_method_then_its_env(finished, tmp_path):
    def grid_of(method):
        mg = method_grid(finished, method)
        for c in mg.combinations:
            if c.meta_path().exists():
                c.plan(2, 1)  # the finished run's split, from its meta files
        return mg
    rnd = grid_of("rnd_dagger")
    times = [c.finished_run_s() for c in rnd.combinations]
    assert [len(t) for t in times] == [2, 2] and all(x > 0 for t in times for x in t)
    assert rnd.combinations[0].estimate_s() == max(times[0])
    lazy = grid_of("lazy_dagger").combinations[0]  # never run: no chunk of its own method
    lazy.chunks = [lazy.point_ids]
    assert lazy.estimate_s() is None
    assert lazy.estimate_s(rnd.combinations) == min(min(t) for t in times)


def test_a_chunk_started_on_another_methods_time_says_so(finished, tmp_path, capsys):
    import collections
    import time
    rnd = method_grid(finished, "rnd_dagger")
    for c in rnd.combinations:
        c.plan(2, 1)
    lazy = method_grid(tmp_path / "l", "lazy_dagger").combinations[0]
    lazy.chunks, lazy.chunk_points, lazy.mesh, lazy.keys = [lazy.point_ids[:1]], 1, None, None
    metrics = collections.namedtuple("Metrics", grid_runner.CURVE_FIELDS)  # a pytree, as the program's
    lazy.exe = lambda hp, keys: (None, metrics(*[np.zeros((1, 2, 3))] * len(grid_runner.CURVE_FIELDS)))
    est = min(min(c.finished_run_s()) for c in rnd.combinations)
    assert lazy.run("cpu", time.monotonic() + 3600, rnd.combinations) == []
    assert capsys.readouterr().out == (
        f"  pointreach/lazy_dagger/000-000: starts on another method's chunk time ({est:.0f} s, the "
        "shortest of pointreach's); it may run longer, past --stop-after\n")
    assert lazy.chunk_path(0).exists()
    capsys.readouterr()
    lazy.chunks.append(lazy.point_ids[1:2])  # its own chunk has run now: said no more
    assert lazy.run("cpu", time.monotonic() + 3600, rnd.combinations) == [] and capsys.readouterr().out == ""


def test_a_planned_split_that_has_not_run_follows_a_lower_max_lanes(tmp_path, capsys):
    def planned(lanes):
        c = method_grid(tmp_path / "p", "rnd_dagger", "--max-lanes", str(lanes)).combinations[0]
        c.plan(lanes, 1)
        return c
    assert planned(4).chunk_points == 2  # 2 points x 2 seeds a chunk
    assert planned(8).chunk_points == 2  # a higher limit keeps the split
    c = planned(2)
    assert c.chunk_points == 1 and len(c.chunks) == 2
    assert ("pointreach/rnd_dagger/000: planned 2 points x 2 seeds a chunk, more than --max-lanes 2 a device; "
            "none has run: planned again") in capsys.readouterr().out
    # once a chunk has run, the split stays
    grid_runner.write_json(c.chunk_path(0), {"points": c.chunks[0], "curves": {}, "run_s": 1.0})
    assert planned(1).chunk_points == 1
    c.chunk_path(0).unlink()
    c.split(2, 1)
    grid_runner.write_json(c.chunk_path(0), {"points": c.chunks[0], "curves": {}, "run_s": 1.0})
    assert planned(2).chunk_points == 2


def test_the_command_exits_3_when_stopped_without_waiting_for_compiles(tmp_path):
    import subprocess
    import sys
    r = subprocess.run([sys.executable, "-m", "experiments.grid_search", *ARGS, "--out", str(tmp_path / "o"),
                        "--choices", str(tmp_path / "c.json"), "--stop-after", "0.5"],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 3, r.stderr[-2000:]
    assert "4 chunks not started (" in r.stdout, r.stdout[-2000:]
    for name in ("000-000", "000-001", "001-000", "001-001"):
        assert f"pointreach/rnd_dagger/{name}" in r.stdout
    assert not (tmp_path / "c.json").exists()
