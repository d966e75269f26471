"""experiments.ablations: the rows of Tables 3 and 5 from the chosen values, and a run."""

import json

import pytest

from experiments import ablations


def args_for(tmp_path, *extra, choices=None):
    path = tmp_path / "choices.json"
    path.write_text(json.dumps(choices or {}))
    return ablations.parse_args(["--preset", "paper", "--choices", str(path), "--out", str(tmp_path / "o"), *extra])


def test_rows_vary_the_chosen_values_as_the_paper_does(tmp_path):
    a = args_for(tmp_path)
    hc = ablations.rows("halfcheetah", a)
    # HalfCheetah's Table 4 RND-DAgger: hidden 128, 2 layers, no history, W 5
    assert hc["rnd_dagger"] == [("RND-DAgger", {}), ("RND-DAgger w/o MET", {"min_expert_time": 0}),
                                ("RND-DAgger small network", {"rnd_hidden": 32, "rnd_layers": 0}),
                                ("RND-DAgger history changed", {"history_length": 10})]
    assert hc["lazy_dagger"][1] == ("Lazy-DAgger + MET (W of RND-DAgger: no met grid)", {"min_expert_time": 5})
    assert hc["lazy_dagger"][2][1] == {"min_expert_time": 0, "lazy_beta_h_factor": 0.0, "zero_factor": "literal"}
    assert hc["ensemble_dagger"][2][1]["zero_factor"] == "literal"
    rc = ablations.rows("racecar", a)  # hidden 32, no layer, history 10, W 30
    assert rc["rnd_dagger"][2:] == [("RND-DAgger small network", {"rnd_hidden": 16, "rnd_layers": 0}),
                                    ("RND-DAgger history changed", {"history_length": 0})]
    assert len(rc["lazy_dagger"]) == 2  # the literal rows are HalfCheetah's


def test_met_rows_take_the_met_grids_w(tmp_path):
    met = {"values": {"min_expert_time": 15}, "selection_seeds": [1000, 1001], "grid": "met", "source": "x"}
    a = args_for(tmp_path, choices={"racecar": {"paper": {"lazy_dagger+met": met}}})
    assert ablations.rows("racecar", a)["lazy_dagger"][1] == ("Lazy-DAgger + MET", {"min_expert_time": 15})
    # the table names where that W came from
    table = ablations.table_markdown("racecar", {"lazy_dagger": {"points": []}}, {"lazy_dagger": []}, a)
    assert "lazy_dagger + MET: {'min_expert_time': \"grid search 'met' in x on seeds 1000-1001 (?)\"}" in table
    # a W chosen under another threshold reading is not this run's: RND-DAgger's W, marked
    literal = args_for(tmp_path, choices={"racecar": {"paper": {"lazy_dagger+met": {**met, "zero_factors": "literal"}}}})
    assert ablations.rows("racecar", literal)["lazy_dagger"][1] == (
        "Lazy-DAgger + MET (W of RND-DAgger: no met grid)", {"min_expert_time": 30})


def test_a_choice_for_one_of_the_three_methods_is_withheld_from_all(tmp_path, capsys):
    lazy = {"values": {"lazy_beta_h_factor": 3.0, "lazy_divider": 2.0}, "selection_seeds": [1000, 1001],
            "grid": "small", "source": "x"}
    a = args_for(tmp_path, "--env", "racecar", choices={"racecar": {"paper": {"lazy_dagger": lazy}}})
    assert a.withheld == {"racecar": {"chosen": ["lazy_dagger"], "not_chosen": ["rnd_dagger", "ensemble_dagger"]}}
    assert a.choices_data == {"racecar": {}}
    assert capsys.readouterr().err.strip() == (
        f"note: {tmp_path / 'choices.json'} has the grid's choices for racecar/lazy_dagger but none for "
        "racecar/rnd_dagger, ensemble_dagger at the paper preset: every method of racecar runs with Table 4's "
        "values, so that all get the same tuning (run the grid search for the others)")
    from experiments.runner import presets
    table4 = presets.method_settings("racecar", "lazy_dagger", "paper", a.overrides, None)
    assert presets.method_settings("racecar", "lazy_dagger", "paper", a.overrides, a.choices_data) == table4
    assert table4[1]["lazy_beta_h_factor"] != 3.0
    table = ablations.table_markdown("racecar", {}, {}, a)
    assert ("The grid's choices for lazy_dagger were not applied: it has none for rnd_dagger, ensemble_dagger "
            "on racecar yet, and every method gets the same tuning.") in table
    assert "were not applied" not in ablations.table_markdown("maze", {}, {}, a)


def test_reporting_on_the_selection_seeds_is_refused(tmp_path):
    met = {"values": {"min_expert_time": 15}, "selection_seeds": [3, 4], "grid": "met", "source": "x"}
    with pytest.raises(ValueError, match=r"seeds 3\.\.4 are seeds the grid search chose racecar/lazy_dagger\+met on"):
        args_for(tmp_path, "--env", "racecar", choices={"racecar": {"paper": {"lazy_dagger+met": met}}})
    with pytest.raises(ValueError, match="--choices .*nowhere.json: no such file"):
        ablations.parse_args(["--choices", str(tmp_path / "nowhere.json")])


def test_the_evaluation_flag_reaches_the_sessions_and_is_validated(tmp_path):
    args = args_for(tmp_path, "--env", "racecar", "--evaluation", "in-collection")
    assert args.overrides["eval_in_collection"] is True and "eval_in_collection" not in args_for(tmp_path).overrides
    with pytest.raises(ValueError, match=r"^--evaluation 'inline': allowed: apart, in-collection$"):
        args_for(tmp_path, "--evaluation", "inline")


def test_a_run_writes_the_table_and_curves(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(ablations, "rows", lambda env, args: {
        "rnd_dagger": [("RND-DAgger", {}), ("RND-DAgger w/o MET", {"min_expert_time": 0})]})
    (tmp_path / "c.json").write_text("{}")
    out = tmp_path / "ab"
    # one point per chunk on seeds 0-1: the program of tests/test_grid_search.py's history-2
    # combination (its persistent-cache entry, when that test ran first)
    argv = ["--env", "pointreach", "--preset", "tiny", "--seeds", "2", "--max-lanes", "2",
            "--choices", str(tmp_path / "c.json"), "--out", str(out)]
    assert ablations.main(argv) == 0
    table = (out / "pointreach_ablations.md").read_text()
    g = json.loads((out / "pointreach" / "rnd_dagger" / "grid.json").read_text())
    assert g["labels"] == ["RND-DAgger", "RND-DAgger w/o MET"] and g["seed_numbers"] == [0, 1]
    assert [c["timing"]["traces"] for c in g["combinations"]] == [1]  # both rows: one program
    for p, label in zip(g["points"], g["labels"]):
        sw = p["final"]["context_switches"]
        assert f"| {label} |" in table and f"{sum(sw) / 2:.0f} ± " in table
    assert f"\nWhere the rows ran: RND-DAgger, RND-DAgger w/o MET on {g['device']}.\n" in table
    assert (out / "pointreach_ablations.png").stat().st_size > 1000
    assert ablations.main(argv) == 2 and "already holds a grid search" in capsys.readouterr().err
    # the tables again from the finished grid.json files, running nothing (a run made under
    # another jax version: what --resume refuses); refused where the rows or seeds differ
    (out / "pointreach_ablations.md").unlink()
    marker = json.loads((out / "grid_run.json").read_text())
    (out / "grid_run.json").write_text(json.dumps({**marker, "jax_version": "0.0.1"}))
    assert ablations.main(argv + ["--tables-only"]) == 0
    assert (out / "pointreach_ablations.md").read_text() == table
    capsys.readouterr()
    path = out / "pointreach" / "rnd_dagger" / "grid.json"
    assert ablations.main([a if a != "2" else "3" for a in argv] + ["--tables-only"]) == 2
    assert capsys.readouterr().err.strip() == (
        f"error: --tables-only: {path} differs from these arguments in seed_numbers "
        "(seed_numbers: [0, 1] there, [0, 1, 2] here)")
    assert ablations.main(argv + ["--tables-only", "--evaluation", "in-collection"]) == 2
    assert capsys.readouterr().err.strip() == (
        f"error: --tables-only: {path} differs from these arguments in evaluation "
        "(evaluation: 'apart' there, 'in-collection' here)")
    chosen = {m: {"values": v, "selection_seeds": [1000, 1001], "grid": "small", "source": "x"} for m, v in (
        ("rnd_dagger", {"lambda_factor": 2.0}), ("lazy_dagger", {"lazy_divider": 2.0}),
        ("ensemble_dagger", {"ensemble_tau_factor": 3.0}))}
    (tmp_path / "chosen.json").write_text(json.dumps({"pointreach": {"tiny": chosen}}))
    other = [a if a != str(tmp_path / "c.json") else str(tmp_path / "chosen.json") for a in argv]
    assert ablations.main(other + ["--tables-only"]) == 2
    assert capsys.readouterr().err.strip() == (
        f"error: --tables-only: {out / 'grid_run.json'} ran pointreach with other grid choices than --choices "
        "has now ([] there, ['ensemble_dagger', 'lazy_dagger', 'rnd_dagger'] here); pass the --choices it ran with")
    path.unlink()
    assert ablations.main(argv + ["--tables-only"]) == 2
    assert capsys.readouterr().err.strip() == (
        f"error: --tables-only: {path} is missing; run the ablations (--resume) to finish it")


def test_the_rows_are_read_at_one_dataset_size_by_the_benchmarks_rule():
    """Rows at their own final sizes are not comparable: the table reads every row at the
    smallest final size among those that added one round's T in every seed (here B's 30; C
    added less and is read at its last value, which it says)."""
    def point(sizes, perf, switches):
        return {"curves": {"dataset_size": sizes, "task_performance": perf, "context_switches": switches,
                           "total_expert_time": [[s - 10 for s in r] for r in sizes]}}
    a = point([[10, 10], [30, 30], [50, 50]], [[0, 0], [0.5, 0.5], [1, 1]], [[0, 0], [4, 6], [8, 12]])
    b = point([[10, 10], [30, 25], [35, 30]], [[0, 0], [0.2, 0.4], [0.6, 0.8]], [[0, 0], [2, 2], [3, 4]])
    c = point([[10, 10], [15, 12], [20, 14]], [[0, 0], [0.1, 0.1], [0.3, 0.3]], [[0, 0], [1, 1], [2, 2]])
    results = {"rnd_dagger": {"samples_per_iteration": 20, "points": [a, b]},
               "lazy_dagger": {"samples_per_iteration": 20, "points": [c]}}
    lines = ablations.equal_size_lines("racecar", results, {"rnd_dagger": ["A", "B"], "lazy_dagger": ["C"]})
    assert lines[1].startswith("At equal dataset size, 30 (")
    assert lines[-3:] == ["| A | 0.500 ± 0.000 | 5 ± 1 | 20 ± 0 |",
                          "| B | 0.500 ± 0.300 | 3 ± 1 | 20 ± 0 |",
                          "| C (reached only 14: its last value) | 0.300 ± 0.000 | 2 ± 0 | 7 ± 3 |"]
    assert ablations.equal_size_lines("racecar", {}, {}) == []


def test_the_rows_devices_are_named_per_row_or_per_method():
    """Each row's device where ``grid.json``'s points record it (a resumed run may put a
    method's rows on two cards, which on HalfCheetah's GPU physics changes their numbers),
    else the method's chunks counted (a grid assembled before points recorded it)."""
    rows = {"points": [{"device": "gpu: A"}, {"device": "gpu: B"}, {"device": "gpu: A"}]}
    assert ablations.ran_on(rows, ["x", "y", "z"]) == "x, z on gpu: A; y on gpu: B"
    old = {"points": [{}, {}], "device": "gpu: A (1 chunk); gpu: B (1 chunk)"}
    assert ablations.ran_on(old, ["x", "y"]) == "x, y in chunks on gpu: A (1 chunk); gpu: B (1 chunk)"
