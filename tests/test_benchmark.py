"""The benchmark CLI: output schema and invariants, resume after a kill, bad input."""

import json
import threading

import numpy as np

import pytest

from experiments import benchmark

from experiments.runner import checkpoint, presets

ARGS = ["--envs", "pointreach", "--methods", "expert,bc,rnd_dagger", "--seeds", "2", "--preset", "tiny"]


def run(out, *extra):
    return benchmark.main(ARGS + ["--out", str(out), *extra])


STAGES = []  # what ``finished``'s run did, in order: a program's init run, its iterate compiled
DRAWN = []  # ``report.write_plots`` calls of ``finished``'s run: (envs, the sessions it was given)


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """The tiny benchmark, run with each program's iterate compile held until the program's
    init has run: it finishes only if a run starts on its init stage (``benchmark.Stages``)."""
    out = tmp_path_factory.mktemp("bench") / "full"
    timed = benchmark.Program._timed

    def staged(self, name, trace):
        exe = timed(self, name, trace)
        if name == "init":
            self.init_ran = threading.Event()

            def init(*a):
                STAGES.append((self.env_name, "init ran"))
                self.init_ran.set()
                return exe(*a)
            return init
        if name == "iterate":
            if not self.init_ran.wait(120):
                raise AssertionError("the run did not start before its iterate was compiled")
            STAGES.append((self.env_name, "iterate compiled"))
        return exe
    from experiments import report
    write_plots = report.write_plots

    def plots(run_dir, results, envs=None):
        DRAWN.append((envs, sorted(m for _, m in results)))
        return write_plots(run_dir, results, envs)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(benchmark.Program, "_timed", staged)
        mp.setattr(report, "write_plots", plots)
        assert run(out) == 0
    return out


def load(out, method):
    return json.loads((out / "pointreach" / method / "metrics.json").read_text())


@pytest.mark.parametrize("method", ["expert", "bc", "rnd_dagger"])
def test_metrics_schema_and_invariants(finished, method):
    m = load(finished, method)
    assert set(m) >= {"env", "method", "preset", "seeds", "config", "jax_version", "device",
                      "wall_time_s", "iterations"}
    assert (m["env"], m["method"], m["preset"], m["seeds"]) == ("pointreach", method, "tiny", 2)
    assert isinstance(m["config"], dict) and isinstance(m["wall_time_s"], float)
    its = m["iterations"]
    assert [it["iteration"] for it in its] == [0, 1, 2]
    for it in its:
        for f in ("dataset_size", "context_switches", "expert_frames", "total_expert_time"):
            assert len(it[f]) == 2 and all(isinstance(x, int) for x in it[f]), f
        assert len(it["task_performance"]) == 2
        assert all(isinstance(x, float) and 0.0 <= x <= 1.0 for x in it["task_performance"])
        assert all(t >= e for t, e in zip(it["total_expert_time"], it["expert_frames"]))
    for f in ("dataset_size", "context_switches", "expert_frames", "total_expert_time"):
        for a, b in zip(its, its[1:]):
            assert all(y >= x for x, y in zip(a[f], b[f])), f
    if method in ("expert", "bc"):
        assert all(it["context_switches"] == [0, 0] for it in its)
    if method == "rnd_dagger":
        T = m["config"]["samples_per_iteration"]
        for a, b in zip(its, its[1:]):
            assert [y - x for x, y in zip(a["dataset_size"], b["dataset_size"])] == [T, T]
        assert m["config"]["lambda_factor"] == 2.0 and m["config"]["history_length"] == 2
        assert m["config"]["not_table4"] == {}  # pointreach keeps its Table-4-style defaults
        assert m["seed_numbers"] == [0, 1] and m["config"]["seed_numbers"] == [0, 1]


def test_bc_runs_as_a_lane_on_the_cpu(finished):
    """On a CPU (methods mapped) BC is a lane of the program (``--bc-session auto`` = lane):
    it shares RND-DAgger's D0 and first fit, skips the refits, and no derived row is compiled."""
    bc, rnd = load(finished, "bc"), load(finished, "rnd_dagger")
    assert bc["bc_session"] == rnd["bc_session"] == "lane"
    assert "derived_from_initial_state_of" not in bc["config"]
    assert bc["iterations"][0]["task_performance"] == rnd["iterations"][0]["task_performance"]
    assert bc["iterations"][0]["dataset_size"] == rnd["iterations"][0]["dataset_size"]
    assert all(it["dataset_size"] == bc["iterations"][0]["dataset_size"] for it in bc["iterations"])
    assert [p.name for p in (finished / "pointreach").glob("checkpoint_*")] == ["checkpoint_bc+rnd_dagger"]
    assert sorted(rnd["compile_parts_s"]) == ["finish", "init", "iterate", "trace"]


def test_a_program_runs_its_init_while_its_iterate_compiles(finished):
    assert STAGES == [("pointreach", "init ran"), ("pointreach", "iterate compiled")]
    m = load(finished, "rnd_dagger")
    assert m["compile_wait_s"] >= 0.0  # waits for its own compile stages, not in run_time_s
    assert m["wall_time_s"] == pytest.approx(m["compile_time_s"] + m["run_time_s"])


def test_a_failed_compile_stage_fails_the_run(tmp_path, monkeypatch):
    """The run waits for a stage that never compiles: the compile's error ends it (no hang)."""
    timed = benchmark.Program._timed

    def failing(self, name, trace):
        if name == "iterate":
            raise RuntimeError("iterate: out of memory")
        return timed(self, name, trace)
    monkeypatch.setattr(benchmark.Program, "_timed", failing)
    with pytest.raises(RuntimeError, match="^iterate: out of memory$"):
        benchmark.main(["--envs", "pointreach", "--methods", "rnd_dagger", "--seeds", "1", "--preset", "tiny",
                        "--out", str(tmp_path / "run")])
    assert not (tmp_path / "run" / "pointreach" / "rnd_dagger" / "metrics.json").exists()


def test_table_and_plots(finished):
    table = (finished / "table.md").read_text()
    assert "| RND-DAgger |" in table and "## The paper's numbers" in table
    bc = load(finished, "bc")
    assert table.endswith(f"## Ran on\n\n- {bc['device']}, jax {bc['jax_version']}: "
                          "pointreach/expert, pointreach/bc, pointreach/rnd_dagger\n")
    assert (finished / "plots" / "pointreach_curves.png").stat().st_size > 10_000
    # drawn once, when the env's last program had run, from its sessions alone
    assert DRAWN == [(["pointreach"], ["bc", "expert", "rnd_dagger"])]
    # the map's frames: round 1 of seed 0, 2 x eval_steps (40) frames of 4 envs
    trace = np.load(finished / "pointreach" / "rnd_dagger" / "trace.npz")
    assert trace["pos"].shape == (80, 4, 2) and trace["expert"].shape == trace["done"].shape == (80, 4)
    assert 0 < trace["expert"].sum() < trace["expert"].size
    assert not (finished / "pointreach" / "bc" / "trace.npz").exists()


def test_the_maps_of_several_lanes_are_traced_in_one_call(tmp_path):
    """Seed 0 of every pictured lane, stacked and traced at once; a map already written is kept."""
    import collections
    import jax.numpy as jnp
    methods = ["bc", "lazy_dagger", "dagger", "rnd_dagger"]
    hp = {"lr": jnp.arange(4.0)}
    state = {"x": jnp.arange(8.0).reshape(4, 2)}  # [methods, seeds]
    paths, hp_j, s_j = benchmark.trace_inputs(hp, state, methods, tmp_path)
    assert paths == [tmp_path / "lazy_dagger" / "trace.npz", tmp_path / "rnd_dagger" / "trace.npz"]
    assert hp_j["lr"].tolist() == [1.0, 3.0] and s_j["x"].tolist() == [2.0, 6.0]
    Frames = collections.namedtuple("Frames", "pos expert done")
    calls = []

    def trace(hp, s):  # [lanes] -> [lanes, frames, envs, ...]
        calls.append(s["x"].tolist())
        x = s["x"][:, None, None, None] + jnp.zeros((2, 6, 5, 3))
        return Frames(x[..., :2], x[..., 0] > 2.0, x[..., 0] > 5.0)
    (tmp_path / "rnd_dagger").mkdir()
    np.savez_compressed(tmp_path / "rnd_dagger" / "trace.npz", pos=np.zeros(1))
    benchmark.save_traces(trace, (paths, hp_j, s_j), n_envs=4)
    assert calls == [[2.0, 6.0]]
    lazy = np.load(paths[0])
    assert lazy["pos"].shape == (6, 4, 2) and (lazy["pos"] == 2.0).all()
    assert not lazy["expert"].any() and not lazy["done"].any()
    assert np.load(paths[1])["pos"].shape == (1,)  # written before: kept
    assert benchmark.trace_inputs(hp, state, methods, tmp_path) is None  # every map there
    assert benchmark.trace_inputs(hp, state, ["bc", "dagger"], tmp_path) is None  # none to draw


def test_an_envs_programs_are_built_when_the_run_asks_for_them(monkeypatch, tmp_path):
    """``env_programs`` builds one env's programs at a time, so the benchmark compiles an
    env's while it builds the next's; an env's expert row goes into its fresh program's init,
    or a program of its own ahead of the env's where its program resumes."""
    import types
    built = []

    class Fake:
        def __init__(self, env, methods, args, run):
            built.append((env, tuple(methods)))
            self.env_name, self.fresh, self.expert = env, env != "maze", False

        def add_expert_row(self):
            self.expert = True

    class FakeRow:
        def __init__(self, env, args):
            self.env_name = env
    monkeypatch.setattr(benchmark, "Program", Fake)
    monkeypatch.setattr(benchmark, "ExpertRow", FakeRow)
    args = types.SimpleNamespace(methods=["expert", "bc", "dagger"], envs=["racecar", "maze"], out=tmp_path,
                                 program_groups={"racecar": "per-env", "maze": "per-env"})
    programs = benchmark.env_programs(args, {})
    assert built == []
    racecar = next(programs)
    assert built == [("racecar", ("bc", "dagger"))] and len(racecar) == 1 and racecar[0].expert
    maze = next(programs)
    assert built[1:] == [("maze", ("bc", "dagger"))]
    assert [type(p) for p in maze] == [FakeRow, Fake] and not maze[1].expert
    assert next(programs, None) is None


def test_summary_records_times_and_versions(finished):
    s = json.loads((finished / "summary.json").read_text())
    assert s["preset"] == "tiny" and s["seeds"] == 2
    assert 0.0 < s["compile_time_s"] < s["wall_time_s"]
    # the expert row is computed in the init of the env's program: no program of its own
    assert [p["methods"] for p in s["programs"]] == [["expert", "bc", "rnd_dagger"]]
    expert = load(finished, "expert")
    assert expert["computed_in"] == "the init of the program of bc, rnd_dagger"
    assert expert["config"]["method"] == "expert"
    assert 0.0 < expert["compile_time_s"] and 0.0 < expert["run_time_s"]
    assert expert["wall_time_s"] == pytest.approx(expert["compile_time_s"] + expert["run_time_s"])
    assert s["versions"]["jax"] == load(finished, "bc")["versions"]["jax"]
    m = load(finished, "rnd_dagger")
    init = m["compile_parts_s"]["init"]  # the row's compile is the program's up to its init stage
    assert init["lower"] + init["compile"] <= expert["compile_time_s"] < m["compile_time_s"]
    assert m["compile_time_s"] == s["programs"][0]["compile_time_s"]
    assert m["wall_time_s"] == pytest.approx(m["compile_time_s"] + m["run_time_s"])
    assert 0.0 < m["checkpoint_wait_s"] < m["run_time_s"]
    assert s["programs"][0]["checkpoint_wait_s"] == m["checkpoint_wait_s"]
    assert s["compile_workers"] == 1 and 0.0 < s["compile_wall_time_s"] <= s["wall_time_s"]
    assert s["compile_nice"] == 0  # on a CPU the compile threads keep the run's priority
    assert s["switch_interval_s"] == 1e-4
    # benchmark.COMPILER_OPTIONS["cpu"] is -O1, but the tests' XLA_FLAGS (conftest) set -O0,
    # and an option XLA_FLAGS sets is left to it
    assert "--xla_backend_optimization_level=0" in s["versions"]["XLA_FLAGS"].split()
    assert s["compiler_options"] is m["compiler_options"] is expert["compiler_options"] is None
    # the CPU defaults: one program per env, its methods mapped one after another
    assert s["programs_grouping"] == "per-env" and m["method_axis"] == "map"
    assert m["config"]["method_branches"] is True
    assert s["runs"] == "in-turn"
    # the machine's speed: a real compile each time (not a cache read, ~1e-5 s), and a run
    probe = s["machine_probe"]
    assert probe["compile_s"] > 1e-2 and probe["run_s"] > 1e-3
    assert probe["what"].startswith("timing.machine_probe: a lax.scan of 64 steps")


def test_merge_of_runs_made_apart(finished, tmp_path):
    from experiments import report
    out = tmp_path / "merged"
    results = report.merge([finished], out)
    assert sorted(results) == [("pointreach", m) for m in ("bc", "expert", "rnd_dagger")]
    assert load(out, "rnd_dagger") == load(finished, "rnd_dagger")
    assert (out / "table.md").read_text() == (finished / "table.md").read_text()
    run = json.loads((out / "run.json").read_text())
    assert run["envs"] == ["pointreach"] and run["merged_from"] == [str(finished)]
    assert run["jax_version"] == load(finished, "bc")["jax_version"]
    assert run["devices"] == [load(finished, "bc")["device"]]
    summary = json.loads((out / "summary.json").read_text())
    whole = json.loads((finished / "summary.json").read_text())
    assert summary["wall_time_s"] == whole["wall_time_s"] and summary["parts_without_summary"] == []
    with pytest.raises(ValueError, match="repeats sessions of an earlier folder"):
        report.merge([finished, finished], tmp_path / "twice")


def test_resume_after_kill_equals_uninterrupted(finished, tmp_path, monkeypatch):
    out = tmp_path / "killed"
    real_save = checkpoint.SessionCheckpointer.save

    def save_then_die(self, iteration, state, metrics):
        real_save(self, iteration, state, metrics)
        if iteration == 1:
            raise KeyboardInterrupt("simulated kill between iterations")

    monkeypatch.setattr(checkpoint.SessionCheckpointer, "save", save_then_die)
    with pytest.raises(KeyboardInterrupt):
        run(out)
    monkeypatch.setattr(checkpoint.SessionCheckpointer, "save", real_save)
    assert not (out / "pointreach" / "rnd_dagger" / "metrics.json").exists()
    # the expert row, computed in the program's init, was written before its first checkpoint
    assert load(out, "expert")["iterations"] == load(finished, "expert")["iterations"]
    # lost, it cannot come from an init that will not run again: a program of its own
    # (``ExpertRow``) computes it, the same episodes
    (out / "pointreach" / "expert" / "metrics.json").unlink()
    # the picture round (1) wrote its map before its checkpoint: the resumed run cannot replay it
    assert (out / "pointreach" / "rnd_dagger" / "trace.npz").exists()
    assert run(out, "--resume") == 0
    summary = json.loads((out / "summary.json").read_text())
    assert [p["methods"] for p in summary["programs"]] == [["expert"], ["bc", "rnd_dagger"]]
    assert "computed_in" not in load(out, "expert")
    for method in ("expert", "bc", "rnd_dagger"):
        a, b = load(finished, method), load(out, method)
        assert a["iterations"] == b["iterations"], method  # bit for bit, thresholds included
    maps = [np.load(o / "pointreach" / "rnd_dagger" / "trace.npz") for o in (finished, out)]
    assert all(np.array_equal(maps[0][k], maps[1][k]) for k in ("pos", "expert", "done"))


def test_mismatched_and_corrupt_checkpoints_are_refused(finished, tmp_path, monkeypatch, capsys):
    out = tmp_path / "other"
    real_save = checkpoint.SessionCheckpointer.save

    def save_then_die(self, iteration, state, metrics):
        real_save(self, iteration, state, metrics)
        raise KeyboardInterrupt

    monkeypatch.setattr(checkpoint.SessionCheckpointer, "save", save_then_die)
    with pytest.raises(KeyboardInterrupt):
        benchmark.main(["--envs", "pointreach", "--methods", "rnd_dagger", "--seeds", "2",
                        "--preset", "tiny", "--out", str(out)])
    monkeypatch.setattr(checkpoint.SessionCheckpointer, "save", real_save)
    # another version of the run: the checkpoint's fingerprint differs
    ck = checkpoint.SessionCheckpointer(out / "pointreach" / "checkpoint_rnd_dagger",
                                        {"seeds": 3})
    with pytest.raises(checkpoint.CheckpointError, match="belongs to another run"):
        ck.restore(None)
    # a corrupt one
    for f in (out / "pointreach" / "checkpoint_rnd_dagger").rglob("*"):
        if f.is_file() and "meta" in str(f):
            f.write_bytes(b"\x00garbage")
    code = benchmark.main(["--envs", "pointreach", "--methods", "rnd_dagger", "--seeds", "2",
                           "--preset", "tiny", "--out", str(out), "--resume"])
    assert code == 2
    assert "is corrupt or unreadable" in capsys.readouterr().err


def test_programs_take_a_grouping_for_every_env_or_one_for_some_envs_and_another_for_the_rest():
    base = ["--envs", "racecar,maze,halfcheetah", "--out", "unused"]
    groups = lambda spec, gpu=True: benchmark.parse_args(base + ["--programs", spec], gpu_present=gpu)
    a = groups("per-env,racecar=split,maze=split")
    assert a.program_groups == {"racecar": "split", "maze": "split", "halfcheetah": "per-env"}
    assert a.programs == "racecar=split,maze=split,halfcheetah=per-env"  # what the run descriptor records
    # the envs no entry names take the backend's default: per-env, or split on a CPU whose
    # methods run side by side (every lane would fit N policies)
    assert groups("maze=split").program_groups == {"racecar": "per-env", "maze": "split", "halfcheetah": "per-env"}
    cpu_vmap = benchmark.parse_args(base + ["--programs", "halfcheetah=per-env", "--method-axis", "vmap"],
                                    gpu_present=False)
    assert cpu_vmap.program_groups == {"racecar": "split", "maze": "split", "halfcheetah": "per-env"}
    assert groups("split").programs == "split" and groups("auto").programs == "per-env"
    assert [presets.method_groups(["bc", "dagger", "ensemble_dagger"], g) for g in a.program_groups.values()] == [
        [["bc", "dagger"], ["ensemble_dagger"]], [["bc", "dagger"], ["ensemble_dagger"]],
        [["bc", "dagger", "ensemble_dagger"]]]


def test_compile_stages_auto_is_at_once_on_a_gpu_and_in_turn_elsewhere():
    base = ["--envs", "pointreach", "--preset", "tiny", "--out", "unused"]
    assert benchmark.parse_args(base, gpu_present=True).compile_stages == "at-once"
    assert benchmark.parse_args(base, gpu_present=False).compile_stages == "in-turn"
    assert benchmark.parse_args(base + ["--compile-stages", "in-turn"], gpu_present=True).compile_stages == "in-turn"
    assert benchmark.parse_args(base + ["--picture-iteration", "0"]).picture_iteration == 0  # no maps: allowed


def test_evaluation_auto_is_in_collection_on_a_gpu_and_apart_elsewhere():
    base = ["--envs", "pointreach", "--preset", "tiny", "--out", "unused"]
    gpu, cpu = benchmark.parse_args(base, gpu_present=True), benchmark.parse_args(base, gpu_present=False)
    assert (gpu.evaluation, gpu.overrides.get("eval_in_collection")) == ("in-collection", True)
    assert (cpu.evaluation, cpu.overrides.get("eval_in_collection")) == ("apart", None)
    assert benchmark.run_descriptor(gpu)["evaluation"] == "in-collection"
    assert "evaluation" not in benchmark.run_descriptor(cpu)
    explicit = benchmark.parse_args(base + ["--evaluation", "apart"], gpu_present=True)
    assert (explicit.evaluation, explicit.overrides.get("eval_in_collection")) == ("apart", None)


@pytest.mark.parametrize("choice, backend, devices, resolved", [
    ("auto", "gpu", 1, "processes"), ("auto", "tpu", 1, "processes"), ("auto", "cpu", 1, "threads"),
    ("auto", "gpu", 4, "threads"), ("threads", "gpu", 1, "threads"), ("processes", "cpu", 1, "processes")])
def test_compile_in_auto_is_processes_on_one_accelerator_only(choice, backend, devices, resolved):
    assert benchmark.resolve_compile_in(choice, backend, devices) == resolved


@pytest.mark.parametrize("argv, message", [
    (["--envs", "racecar,mars"], "--envs: unknown env 'mars'; allowed: racecar, maze, halfcheetah"),
    (["--methods", "rnd"], "--methods: unknown method 'rnd'; allowed: expert, bc, dagger, lazy_dagger, "
                           "ensemble_dagger, hg_dagger, rnd_dagger"),
    (["--seeds", "0"], "--seeds 0: allowed values are integers >= 1"),
    (["--preset", "huge"], "--preset 'huge': allowed: quick, paper"),
    (["--devices", "2"], "--devices 2: allowed 1..1 (devices visible: 1)"),
    (["--programs", "one"], "--programs 'one': allowed: auto, split, per-env, or ENV=GROUPING entries "
                            "(comma-separated)"),
    (["--programs", "per-env,mars=split"], "--programs 'mars=split': unknown env 'mars'; allowed: racecar, "
                                           "maze, halfcheetah, pointreach"),
    (["--envs", "racecar", "--programs", "per-env,maze=split"],
     "--programs 'maze=split': env 'maze' is not among the run's envs (racecar)"),
    (["--programs", "split,per-env"], "--programs 'split,per-env': at most one grouping without an env (for "
                                      "the envs no entry names)"),
    (["--programs", "maze=split,maze=per-env"], "--programs 'maze=per-env': env 'maze' is named twice"),
    (["--compiler-options", "fast"], "--compiler-options 'fast': allowed: default, deterministic, none"),
    (["--method-axis", "pmap"], "--method-axis 'pmap': allowed: auto, map, vmap"),
    (["--fits", "some"], "--fits 'some': allowed: read, every"),
    (["--method-axis", "map", "--fits", "every"], "--fits every goes with --method-axis vmap (mapped lanes fit "
                                                  "only what their methods read); allowed with --method-axis map: read"),
    (["--first-fit", "once"], "--first-fit 'once': allowed: auto, shared, per-lane"),
    (["--bc-session", "row"], "--bc-session 'row': allowed: auto, derived, lane"),
    (["--compile-stages", "both"], "--compile-stages 'both': allowed: auto, at-once, in-turn"),
    (["--wave-width", "wide"], "--wave-width 'wide': allowed: auto or an int >= 0"),
    (["--evaluation", "later"], "--evaluation 'later': allowed: auto, apart, in-collection"),
    (["--finish", "later"], "--finish 'later': allowed: apart, inline"),
    (["--compile-in", "gpus"], "--compile-in 'gpus': allowed: auto, threads, processes"),
    (["--runs", "parallel"], "--runs 'parallel': allowed: in-turn, at-once"),
    (["--compile-nice", "20"], "--compile-nice 20: allowed values are integers 0-19"),
    (["--compile-nice", "-1"], "--compile-nice -1: allowed values are integers 0-19"),
    (["--switch-interval", "0"], "--switch-interval 0: allowed values are > 0 seconds"),
    (["--envs", "pointreach", "--preset", "tiny", "--wave-width", "4"],
     "--wave-width 4: the tiny preset of env 'pointreach' runs 4 envs at once; allowed there: auto or 0"),
    (["--envs", "pointreach", "--preset", "tiny", "--picture-iteration", "3"],
     "--picture-iteration 3: the tiny preset of env 'pointreach' has 2 rounds; allowed: 0 (no intervention maps) or 1..2"),
    (["--envs", "racecar", "--preset", "quick", "--picture-iteration", "-1"],
     "--picture-iteration -1: the quick preset of env 'racecar' has 3 rounds; allowed: 0 (no intervention maps) or 1..3"),
])
def test_bad_input_exits_2_with_a_message(argv, message, capsys, tmp_path):
    assert benchmark.main(argv + ["--out", str(tmp_path / "x")]) == 2
    assert capsys.readouterr().err.strip() == f"error: {message}"


def test_first_fit_shared_where_lanes_differ_is_refused_before_the_run(monkeypatch, capsys, tmp_path):
    """Lanes that do not fit alike (here: as ``shares_first_fit`` would say of lanes whose
    learning rates differ) cannot share a first fit: refused with nothing written."""
    from rnd_dagger_jax import session
    monkeypatch.setattr(session, "shares_first_fit", lambda hp: False)
    out = tmp_path / "x"
    code = benchmark.main(["--envs", "pointreach", "--methods", "bc,dagger,rnd_dagger", "--preset", "tiny",
                           "--first-fit", "shared", "--out", str(out)])
    assert code == 2 and not out.exists()
    assert capsys.readouterr().err.strip() == (
        "error: --first-fit shared: the lanes bc, dagger, rnd_dagger of pointreach do not fit alike (their bc_lr, "
        "rnd_lr, hindsight_prob differ); allowed here: auto, per-lane")


def test_out_holding_another_run_is_refused(finished, capsys):
    assert run(finished) == 2
    assert "already holds a run" in capsys.readouterr().err
    code = benchmark.main(["--envs", "pointreach", "--methods", "bc", "--seeds", "3", "--preset", "tiny",
                           "--out", str(finished), "--resume"])
    assert code == 2
    assert "holds a different run (differs in: methods, seeds)" in capsys.readouterr().err
    assert run(finished, "--resume", "--programs", "split") == 2  # other programs, other numbers
    assert "holds a different run (differs in: programs)" in capsys.readouterr().err


def test_one_program_per_env_computes_the_ensemble_sessions_of_the_split_programs(tmp_path):
    """``--programs per-env`` (the accelerator default) puts Ensemble-DAgger in the program
    of the single-policy methods (N policies per lane, N = 3 on PointReach; member 0 drives the other methods): its
    sessions are those of its own program in ``split``, whose three programs (the expert's
    too) run at once, one thread each (``--runs at-once``)."""
    argv = ["--envs", "pointreach", "--methods", "expert,bc,rnd_dagger,ensemble_dagger", "--seeds", "2",
            "--preset", "tiny"]
    split, per_env = tmp_path / "split", tmp_path / "per_env"
    assert benchmark.main(argv + ["--out", str(split), "--programs", "split", "--runs", "at-once"]) == 0
    assert benchmark.main(argv + ["--out", str(per_env), "--programs", "per-env"]) == 0
    summary = lambda out: json.loads((out / "summary.json").read_text())
    programs = lambda out: [p["methods"] for p in summary(out)["programs"]]
    assert programs(split) == [["expert", "bc", "rnd_dagger"], ["ensemble_dagger"]]
    assert programs(per_env) == [["expert", "bc", "rnd_dagger", "ensemble_dagger"]]
    assert summary(split)["runs"] == "at-once" and summary(per_env)["runs"] == "in-turn"
    assert load(split, "expert")["iterations"] == load(per_env, "expert")["iterations"]
    # counts and task performance exactly; the thresholds to float32 rounding (the batch
    # differs), all but the RND one, which Ensemble-DAgger's gate does not read (the per-env
    # program's RND sees RND-DAgger's history window, the split one the default)
    for a, b in zip(load(split, "ensemble_dagger")["iterations"], load(per_env, "ensemble_dagger")["iterations"]):
        assert {k: v for k, v in a.items() if k != "thresholds"} == {k: v for k, v in b.items() if k != "thresholds"}
        for k in ("beta_h", "beta_r", "chi", "tau"):
            np.testing.assert_allclose(b["thresholds"][k], a["thresholds"][k], rtol=1e-5)
    rnd, bc = load(per_env, "rnd_dagger"), load(per_env, "bc")
    assert rnd["config"]["ensemble_size"] == 3 and rnd["wall_time_shared_with"] == programs(per_env)[0]
    assert bc["bc_session"] == "lane" and "derived_from_initial_state_of" not in bc["config"]
    assert bc["iterations"][0]["task_performance"] == rnd["iterations"][0]["task_performance"]
    # methods one after another (the CPU default, ``--method-axis map``, where each lane fits
    # only what its method reads: SessionConfig.method_branches) or side by side in one
    # vmap (each fit over the lanes that read it, --fits read: Session.iterate_rows): the same sessions, counts
    # exactly, the thresholds each method reads to float32 rounding; and BC's session, a
    # lane there (skipping the refits), is derived here (``--bc-session auto``): the same;
    # its five stages (init, finish, bc_row, iterate, trace) compiled at once, as on an accelerator
    vmapped = tmp_path / "vmap"
    assert benchmark.main(argv + ["--out", str(vmapped), "--programs", "per-env", "--method-axis", "vmap",
                                  "--compile-stages", "at-once"]) == 0
    assert json.loads((vmapped / "summary.json").read_text())["compile_stages"] == "at-once"
    mapped_cfg, vmapped_cfg = rnd["config"], load(vmapped, "rnd_dagger")["config"]
    assert rnd["method_axis"] == "map" and load(vmapped, "rnd_dagger")["method_axis"] == "vmap"
    assert "fits" not in rnd and load(vmapped, "rnd_dagger")["fits"] == "read"
    assert json.loads((vmapped / "run.json").read_text())["fits"] == "read"
    assert mapped_cfg["method_branches"] is True and vmapped_cfg["method_branches"] is False
    # each seed's D0 and first fit computed once for the program's lanes (Session.init_lanes)
    assert rnd["first_fit"] == load(vmapped, "rnd_dagger")["first_fit"] == "shared by the lanes"
    assert load(vmapped, "bc")["config"]["derived_from_initial_state_of"] == "rnd_dagger"
    reads = {"bc": (), "rnd_dagger": ("lam",), "ensemble_dagger": ("chi", "tau")}
    for method, keys in reads.items():
        for a, b in zip(load(per_env, method)["iterations"], load(vmapped, method)["iterations"]):
            assert {k: v for k, v in a.items() if k != "thresholds"} == {k: v for k, v in b.items() if k != "thresholds"}
            for k in keys:
                np.testing.assert_allclose(b["thresholds"][k], a["thresholds"][k], rtol=1e-5)
    # a lane that does not read the ensemble's doubt runs member 0 alone: doubt 0 (to
    # rounding), where the vmapped lanes' N members (past 0 fresh each round) disagree
    chi = lambda out: np.array([it["thresholds"]["chi"] for it in load(out, "rnd_dagger")["iterations"]])
    assert (chi(per_env) < 1e-12).all() and (chi(vmapped) > 1e-4).all()
    parts = load(vmapped, "rnd_dagger")["compile_parts_s"]
    assert sorted(parts) == ["bc_row", "finish", "init", "iterate", "trace"]
    assert all(v["lower"] > 0 and v["compile"] > 0 and v["lock_wait"] >= 0 for v in parts.values())
    # compiled at once, each stage within the program's compile (their sum may exceed it)
    assert max(v["lower"] + v["compile"] for v in parts.values()) <= load(vmapped, "rnd_dagger")["compile_time_s"]


def test_programs_compiling_in_threads_trace_one_at_a_time_and_compile_at_once():
    """Tracing two programs at once makes their modules (and so their persistent-cache keys)
    differ from run to run (``benchmark.TRACE_LOCK``): ``Program._timed`` traces under the
    lock, one thread at a time, then lowers and compiles outside it, threads overlapping."""
    import threading
    import time
    import types

    spans = {"trace": [], "lower": [], "compile": []}

    def timed_span(kind, result):
        t0 = time.perf_counter()
        time.sleep(0.2)
        spans[kind].append((t0, time.perf_counter()))
        return result

    lowered = types.SimpleNamespace(compile=lambda options: timed_span("compile", "exe"))
    traced = types.SimpleNamespace(lower=lambda: timed_span("lower", lowered))
    programs = [types.SimpleNamespace(args=types.SimpleNamespace(compiler_options="none"), compile_parts_s={})
                for _ in range(3)]
    threads = [threading.Thread(target=benchmark.Program._timed,
                                args=(p, "init", lambda: timed_span("trace", traced))) for p in programs]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    overlaps = lambda spans: sum(a[1] > b[0] and b[1] > a[0] for i, a in enumerate(spans) for b in spans[i + 1:])
    assert [len(v) for v in spans.values()] == [3, 3, 3]
    assert overlaps(spans["trace"]) == 0
    assert overlaps(spans["lower"] + spans["compile"]) >= 1
    waits = sorted(p.compile_parts_s["init"]["lock_wait"] for p in programs)
    assert waits[0] < 0.1 and waits[2] > 0.3  # the last thread waited for two tracings
    parts = programs[0].compile_parts_s["init"]
    assert parts["lower"] >= 0.4 and parts["compile"] >= 0.2  # tracing + lowering, then compiling


@pytest.mark.parametrize("mode", ["at-once", "in-turn"])
def test_compile_stages_at_once_overlap_and_in_turn_wait_to_be_asked(mode):
    """``StageJobs``: at once, every stage's compile starts when it is submitted and a
    failed one raises only where its stage is asked for; in turn, a stage compiles when
    asked, so init is ready first."""
    import threading
    import time
    import types

    started, lock = [], threading.Lock()

    def timed(name, trace):
        with lock:
            started.append(name)
        time.sleep(0.3)
        return trace()

    def broken():
        raise RuntimeError("iterate: out of memory")

    compiled = benchmark.StageJobs(types.SimpleNamespace(_timed=timed), at_once=mode == "at-once")
    for name, job in {"init": lambda: "init exe", "iterate": broken, "trace": lambda: "trace exe"}.items():
        compiled.submit(name, job)
    compiled.close()
    assert "iterate" in compiled and "bc_row" not in compiled
    time.sleep(0.1)
    assert sorted(started) == (["init", "iterate", "trace"] if mode == "at-once" else [])
    t0 = time.perf_counter()
    assert compiled("init") == "init exe"
    with pytest.raises(RuntimeError, match="^iterate: out of memory$"):
        compiled("iterate")
    assert compiled("trace") == "trace exe"
    waited = time.perf_counter() - t0
    assert started[-1] == "trace"
    # at once, the three 0.3 s compiles overlapped; in turn, one after another
    assert waited < 0.5 if mode == "at-once" else waited > 0.85


def test_seeds_split_over_devices_equal_the_one_device_run(finished, tmp_path):
    """--devices 2 with 3 seeds (padded to 4) on 2 forced CPU devices: seeds 0 and 1 equal
    the one-device run's (counts and task performance exactly, thresholds to float32
    rounding: XLA compiles for the per-device batch), and the padding is not in the output."""
    import os
    import pathlib
    import subprocess
    import sys

    import numpy as np

    root = pathlib.Path(__file__).resolve().parents[1]
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "PYTHONPATH": str(root),
           "XLA_FLAGS": "--xla_force_host_platform_device_count=2 --xla_backend_optimization_level=0 "
                         "--xla_cpu_use_fusion_emitters=false"}
    out = tmp_path / "two"
    cmd = [sys.executable, "-m", "experiments.benchmark", "--envs", "pointreach", "--methods",
           "bc,rnd_dagger", "--seeds", "3", "--preset", "tiny", "--devices", "2", "--out", str(out)]
    proc = subprocess.run(cmd, env=env, cwd=root, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert json.loads((out / "summary.json").read_text())["devices"] == 2
    for method in ("bc", "rnd_dagger"):
        one, two = load(finished, method)["iterations"], load(out, method)["iterations"]
        assert len(one) == len(two)
        for a, b in zip(one, two):
            for f in ("dataset_size", "context_switches", "expert_frames", "total_expert_time",
                      "task_performance"):
                assert len(b[f]) == 3, f
                assert b[f][:2] == a[f], (method, f)
            for k, v in a["thresholds"].items():
                np.testing.assert_allclose(b["thresholds"][k][:2], v, rtol=2e-6)


def test_merge_of_one_env_split_over_runs(finished, tmp_path):
    """One env's methods run apart (a part stopped, finished elsewhere) merge into one table."""
    import shutil
    from experiments import report
    parts = []
    for name, methods in (("a", ("expert", "bc")), ("b", ("rnd_dagger",))):
        d = tmp_path / name
        for m in methods:
            shutil.copytree(finished / "pointreach" / m, d / "pointreach" / m)
        shutil.copy2(finished / "run.json", d / "run.json")
        parts.append(d)
    out = tmp_path / "merged"
    results = report.merge(parts, out)
    assert sorted(m for _, m in results) == ["bc", "expert", "rnd_dagger"]
    run = json.loads((out / "run.json").read_text())
    assert run["envs"] == ["pointreach"] and len(run["parts"]) == 2
    summary = json.loads((out / "summary.json").read_text())  # no part kept its summary
    assert "wall_time_s" not in summary and summary["parts_without_summary"] == [str(d) for d in parts]
    again = tmp_path / "again"  # a merged folder merges again as its parts
    report.merge([parts[0]], tmp_path / "first")
    report.merge([tmp_path / "first", parts[1]], again)
    assert (again / "table.md").read_text() == (out / "table.md").read_text()
    assert len(json.loads((again / "run.json").read_text())["parts"]) == 2
    assert json.loads((again / "summary.json").read_text())["parts_without_summary"] == [str(d) for d in parts]
    with pytest.raises(ValueError, match=r"is one of the folders to merge; choose another --out"):
        report.merge([again, parts[0]], again)
    cli = tmp_path / "cli"  # the CLI passes the folders as strings
    assert report.main([str(d) for d in parts] + ["--out", str(cli)]) == 0
    assert (cli / "table.md").read_text() == (out / "table.md").read_text()
    assert (out / "table.md").read_text() == (finished / "table.md").read_text()


@pytest.mark.parametrize("argv, message", [
    (["--methods", "rnd_dagger,ensemble_dagger"],
     "--methods: ['ensemble_dagger'] not allowed; allowed: bc, dagger, lazy_dagger, hg_dagger, rnd_dagger"),
    (["--seeds", "0"], "--seeds: 0 not allowed; allowed: an int >= 1"),
])
def test_refit_ablation_refuses_bad_input(argv, message):
    from experiments.tools import refit_ablation
    with pytest.raises(SystemExit) as e:
        refit_ablation.main(argv)
    assert str(e.value) == message


def test_checkpoint_stores_new_rows_only_and_restores_bit_for_bit(tmp_path):
    """A session state whose dataset is partly filled: rows past ``count`` are zeros, and
    rows below it never change (what the saves rely on). Each step on disk holds only the
    rows from the previous step's smallest count to its largest, and the restore gives back
    every leaf of the state exactly, typed keys included; a missing step is refused."""
    import shutil
    import jax
    import numpy as np
    import orbax.checkpoint as ocp
    from envs.toy import PointReach, make_expert
    from rnd_dagger_jax import make_session, seed_keys
    from rnd_dagger_jax.config import HyperParams, SessionConfig
    from rnd_dagger_jax import spaces

    env = PointReach("box")
    cfg = SessionConfig(method="rnd_dagger", action_space=spaces.Box(2), n_envs=4,
                        samples_per_iteration=30, n_iterations=3, initial_steps=10,
                        policy_hidden=(16,), bc_updates=5, rnd_updates=5, n_eval_episodes=2,
                        eval_steps=10, history_length=2, chunk_steps=8)
    hp = HyperParams.create(min_expert_time=2)
    session = make_session(env, make_expert(env), cfg, hp)
    init = jax.jit(jax.vmap(session.init, in_axes=(None, 0)))
    step = jax.jit(jax.vmap(session.iterate, in_axes=(None, 0)))
    ck = checkpoint.SessionCheckpointer(tmp_path / "ck", {"run": 1})
    states = [init(hp, seed_keys(0, 2))[0]]
    for i in range(3):
        if i:
            states.append(step(hp, states[-1])[0])
        ck.save(i, states[-1], [{"iteration": i}])
    ck.wait()
    counts = [np.asarray(s.buffer.count) for s in states]
    capacity = states[0].buffer.obs.shape[1]  # [seeds, C, ...]
    assert 0 < counts[2].max() < capacity
    for f in checkpoint.ROW_FIELDS:
        x, earlier = np.asarray(getattr(states[2].buffer, f)), np.asarray(getattr(states[1].buffer, f))
        live = np.arange(capacity)[None, :] < counts[2][:, None]
        assert not np.any(x[~live]), f  # never written past count
        for seed in range(2):  # rows below an earlier count never change
            np.testing.assert_array_equal(x[seed, :counts[1][seed]], earlier[seed, :counts[1][seed]])
    for i, lo in ((0, 0), (1, counts[0].min()), (2, counts[1].min())):
        stored = ck.manager.restore(i, args=ocp.args.Composite(rows=ocp.args.StandardRestore()))["rows"]
        assert np.asarray(stored["obs"]).shape == (2, counts[i].max() - lo, 4), i
    assert counts[1].min() > 0  # so step 2 stores fewer rows than its count
    it, back, metrics = checkpoint.SessionCheckpointer(tmp_path / "ck", {"run": 1}).restore(
        jax.eval_shape(lambda s: s, states[2]))
    assert (it, metrics) == (2, [{"iteration": 2}])
    plain = lambda t: jax.tree.map(
        lambda x: jax.random.key_data(x) if checkpoint._is_key(x) else x, t)
    for a, b in zip(jax.tree.leaves(plain(states[2])), jax.tree.leaves(plain(back))):
        assert a.shape == b.shape and a.dtype == b.dtype
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    shutil.rmtree(tmp_path / "ck" / "1")
    with pytest.raises(checkpoint.CheckpointError, match=r"lacks steps of its dataset \(has \[0, 2\], needs 0..2\)"):
        checkpoint.SessionCheckpointer(tmp_path / "ck", {"run": 1}).restore(jax.eval_shape(lambda s: s, states[2]))


def test_a_saves_window_of_rows_holds_the_span_in_few_sizes():
    """``checkpoint._window(lo, hi, capacity)``: a power-of-two size (at least 256, at most the
    capacity) holding ``[lo, hi)``, started where ``lax.dynamic_slice`` leaves it."""
    assert checkpoint._window(0, 0, 24000) == (0, 256)
    assert checkpoint._window(4000, 6000, 24000) == (4000, 2048)
    assert checkpoint._window(4000, 6048, 24000) == (4000, 2048)
    assert checkpoint._window(4000, 6049, 24000) == (4000, 4096)
    assert checkpoint._window(22000, 24000, 24000) == (21952, 2048)  # clamped to the end
    assert checkpoint._window(1000, 21000, 21000) == (0, 21000)  # wider than a power of two fits
    assert checkpoint._window(10, 20, 100) == (0, 100)
    for lo, hi, cap in ((0, 0, 24000), (22000, 24000, 24000), (1000, 21000, 21000), (7, 300, 300)):
        start, size = checkpoint._window(lo, hi, cap)
        assert 0 <= start <= lo and hi <= start + size <= cap


def test_a_failed_background_save_is_raised_by_the_next_call(tmp_path, monkeypatch):
    """``save`` returns before the files are written (a thread of the checkpointer writes
    them); a failure there is raised by the next ``save``, ``wait`` or ``latest``, and a
    save that succeeds is the state of its call, not of what the caller does next."""
    ck = checkpoint.SessionCheckpointer(tmp_path / "ck", {"run": 1})
    state = {"x": np.arange(6.0)}
    metrics = [{"iteration": 0}]
    ck.save(0, state, metrics)
    metrics.append({"iteration": 1})  # the caller's next round: not part of step 0
    ck.wait()
    meta = ck._meta(0)
    assert meta["metrics"] == [{"iteration": 0}] and ck.latest() == 0
    real = ck.manager.save

    def full(*a, **k):
        raise OSError("No space left on device")
    monkeypatch.setattr(ck.manager, "save", full)
    ck.save(1, state, metrics)  # returns: the write fails in the background
    with pytest.raises(OSError, match="No space left on device"):
        ck.wait()
    monkeypatch.setattr(ck.manager, "save", real)
    ck.save(1, state, metrics)
    ck.wait()
    assert ck.latest() == 1


def test_background_threads_are_named_and_lower_in_priority():
    """``runner.threads.background``: the pool's thread gets its OS name and a nice value
    raised by the increment (the caller's is unchanged); a negative increment is refused."""
    import concurrent.futures
    import os
    import sys
    import threading
    from experiments.runner import threads
    if not sys.platform.startswith("linux"):
        pytest.skip("per-thread names and priorities are Linux's")
    mine = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())

    def probe():
        tid = threading.get_native_id()
        return open(f"/proc/self/task/{tid}/comm").read().strip(), os.getpriority(os.PRIO_PROCESS, tid)
    with concurrent.futures.ThreadPoolExecutor(1, initializer=threads.background("rdj-compile", 7)) as pool:
        assert pool.submit(probe).result() == ("rdj-compile", min(19, mine + 7))
    assert os.getpriority(os.PRIO_PROCESS, threading.get_native_id()) == mine
    with pytest.raises(ValueError, match=r"nice -1: allowed values are integers >= 0"):
        threads.lower_priority(-1)


def test_compiler_options_per_backend_and_choice(monkeypatch):
    """``--compiler-options``: the backend's options, those plus XLA's deterministic ops on
    a GPU (the CPU is deterministic already: the same), or XLA's own (None); an option that
    XLA_FLAGS sets is left to it."""
    import jax
    cpu = {"xla_backend_optimization_level": 1}
    monkeypatch.setenv("XLA_FLAGS", "--xla_force_host_platform_device_count=2")
    assert benchmark.compiler_options("default") == benchmark.compiler_options("deterministic") == cpu
    assert benchmark.compiler_options("none") is None
    monkeypatch.setenv("XLA_FLAGS", "--xla_dump_to=/tmp/x  --xla_backend_optimization_level=3")
    assert benchmark.xla_flag_names() == {"xla_dump_to", "xla_backend_optimization_level"}
    assert benchmark.compiler_options("default") is None
    monkeypatch.delenv("XLA_FLAGS")
    assert benchmark.compiler_options("default") == cpu
    monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
    gpu = {"xla_gpu_autotune_level": 0, "xla_gpu_enable_triton_gemm": False,
           "xla_gpu_experimental_enable_fusion_autotuner": False}
    assert benchmark.compiler_options("default") == gpu
    assert benchmark.compiler_options("deterministic") == {**gpu, "xla_gpu_deterministic_ops": True}
    assert benchmark.COMPILER_OPTIONS["gpu"] == gpu  # not changed by the call
    monkeypatch.setattr(jax, "default_backend", lambda: "tpu")
    assert benchmark.compiler_options("default") is None


def test_module_hashes_are_the_same_in_threads(capsys):
    """``experiments.tools.module_hashes``: every executable of the programs (BC's derived row,
    init with the expert row, finish, iterate, the map's trace), hashed without compiling; again in 2 threads
    (in this process, whose jaxpr caches the first call filled), the same lines; bad input
    exits 2; ``Lowered.compile`` is given back afterwards."""
    import jax.stages
    from experiments.tools import module_hashes
    argv = ["--envs", "pointreach", "--methods", "expert,bc,rnd_dagger,lazy_dagger", "--seeds", "2",
            "--preset", "tiny", "--bc-session", "derived"]
    outputs = []
    for workers in ("1", "2"):
        assert module_hashes.main(argv + ["--workers", workers]) == 0
        outputs.append(capsys.readouterr().out.split("\n"))
    names = [line.split()[0] for line in outputs[0] if line]
    assert names == ["jit_bc_row", "jit_finish", "jit_init", "jit_iterate", "jit_trace"]  # no expert program
    assert outputs[0] == outputs[1]
    assert module_hashes.main(["--seeds", "0"]) == 2
    assert "--seeds 0: allowed values are integers >= 1" in capsys.readouterr().err
    assert module_hashes.main(["--workers", "0"]) == 2
    assert "--workers '0': allowed values are integers >= 1" in capsys.readouterr().err
    assert jax.stages.Lowered.compile.__name__ == "compile"


def test_runs_at_once_stop_at_their_next_round_when_interrupted(monkeypatch):
    """``run_at_once``: an interrupt reaching the waiting thread sets every program's
    ``stop``; each run ends at its next round (``Program.run`` raises there), all are waited
    for, and the interrupt is raised again; without one, a run's failure is raised once all
    have ended."""
    import concurrent.futures
    import time
    import types

    rounds = {}

    def run_program(p):
        for i in range(200):
            if p.stop.is_set():
                raise KeyboardInterrupt(f"{p.name}: stopped after iteration {i}")
            rounds[p.name] = i + 1
            time.sleep(0.01)
        if p.name == "broken":
            raise RuntimeError("broken: out of memory")
    real_wait, calls = concurrent.futures.wait, []

    def wait(fs, timeout=None, **kw):  # the second poll of the waiting thread is interrupted
        calls.append(timeout)
        if timeout is not None and len(calls) == 2:
            raise KeyboardInterrupt
        return real_wait(fs, timeout=timeout, **kw)
    monkeypatch.setattr(benchmark.concurrent.futures, "wait", wait)
    programs = [types.SimpleNamespace(name=n) for n in ("a", "b")]
    with pytest.raises(KeyboardInterrupt):
        benchmark.run_at_once(programs, run_program)
    assert all(p.stop.is_set() for p in programs)
    assert 1 <= rounds["a"] < 100 and 1 <= rounds["b"] < 100  # stopped soon after the interrupt, not at the end
    monkeypatch.setattr(benchmark.concurrent.futures, "wait", real_wait)
    rounds.clear()
    with pytest.raises(RuntimeError, match="^broken: out of memory$"):
        benchmark.run_at_once([types.SimpleNamespace(name="broken"), types.SimpleNamespace(name="c")], run_program)
    assert rounds == {"broken": 200, "c": 200}


def test_merge_takes_only_the_envs_named(finished, tmp_path):
    """``DIR:ENV`` brings one env of a folder; its times (which cover the rest) are not added."""
    import shutil
    from experiments import report
    two = tmp_path / "two"
    shutil.copytree(finished, two)
    for m in ("expert", "bc", "rnd_dagger"):  # the same sessions, labelled as a second env
        shutil.copytree(finished / "pointreach" / m, two / "racecar" / m)
        path = two / "racecar" / m / "metrics.json"
        path.write_text(json.dumps({**json.loads(path.read_text()), "env": "racecar"}))
    run = json.loads((two / "run.json").read_text())
    (two / "run.json").write_text(json.dumps({**run, "envs": ["pointreach", "racecar"]}))
    out = tmp_path / "one"
    results = report.merge([f"{two}:pointreach"], out)
    assert sorted(results) == [("pointreach", m) for m in ("bc", "expert", "rnd_dagger")]
    assert not (out / "racecar").exists()
    assert (out / "table.md").read_text() == (finished / "table.md").read_text()
    merged = json.loads((out / "run.json").read_text())
    assert merged["envs"] == ["pointreach"] and merged["parts"][0]["envs"] == ["pointreach"]
    assert merged["parts"][0]["envs_taken_from"] == str(two)
    summary = json.loads((out / "summary.json").read_text())
    assert "wall_time_s" not in summary and summary["parts"] == []
    assert summary["parts_with_envs_left_out"] == [{"folder": str(two), "envs_taken": ["pointreach"]}]
    # every env of the folder named: its times add up as before
    whole = report.merge([f"{finished}:pointreach"], tmp_path / "whole")
    assert sorted(whole) == sorted(results)
    assert json.loads((tmp_path / "whole" / "summary.json").read_text())["wall_time_s"] == \
        json.loads((finished / "summary.json").read_text())["wall_time_s"]
    with pytest.raises(ValueError, match=f"^{two} holds no sessions of 'maze'; it holds: pointreach, racecar$"):
        report.merge([f"{two}:maze"], tmp_path / "none")
    assert report.main([f"{two}:nowhere", "--out", str(tmp_path / "bad")]) == 2
    with pytest.raises(ValueError, match=r"after ':' give envs of racecar, maze, halfcheetah, .* \(got 'nowhere'\)$"):
        report.merge([f"{two}:nowhere"], tmp_path / "bad")


def test_switch_interval_is_set_inside_and_restored_after():
    import sys
    from experiments.runner import threads
    before = sys.getswitchinterval()
    with threads.switch_interval(2e-4) as s:
        assert s == 2e-4 and sys.getswitchinterval() == pytest.approx(2e-4)
    assert sys.getswitchinterval() == before
    with pytest.raises(ValueError, match=r"switch interval 0: allowed values are > 0 seconds"):
        with threads.switch_interval(0):
            pass
