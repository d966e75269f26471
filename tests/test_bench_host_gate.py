"""experiments.tools.bench_host_gate: its tiny run writes every method and path's frame
times, and bad flags exit 2 naming the flag and the allowed values."""

import json

from experiments.tools import bench_host_gate


def test_a_tiny_run_times_each_method_and_path(tmp_path, capsys):
    out = tmp_path / "gate.json"
    assert bench_host_gate.main(["--preset", "tiny", "--methods", "dagger,rnd_dagger", "--frames", "40",
                                 "--out", str(out)]) == 0
    res = json.loads(out.read_text())
    assert res["rounds"] == 2 and res["dataset_capacity"] == 200 + 2 * 100  # tiny: D0 200, K = 2, T = 100
    assert res["env"] == "halfcheetah" and res["obs_size"] == 17 and "jax" in res["versions"]
    rows = {(r["method"], r["via"]): r for r in res["rows"]}
    assert set(rows) == {(m, v) for m in ("dagger", "rnd_dagger") for v in ("local", "socket")}
    for (m, v), r in rows.items():
        assert r["frames"] == 40 and 0 < r["median_ms"] <= r["p90_ms"] <= r["p99_ms"]
        assert ("jit_ms" in r) == (v == "local")
        assert len(r["fit_s"]) >= 1  # D0's fit at least
    # DAgger labels every frame; the same stream gives the same decisions on both paths
    assert rows["dagger", "local"]["labels"] == 40
    assert rows["rnd_dagger", "local"]["labels"] == rows["rnd_dagger", "socket"]["labels"]
    assert rows["rnd_dagger", "local"]["expert_frames"] == rows["rnd_dagger", "socket"]["expert_frames"]


def test_bad_flags_exit_2(capsys):
    assert bench_host_gate.main(["--methods", "bc"]) == 2
    assert "--methods: 'bc' not allowed; allowed: dagger, lazy_dagger" in capsys.readouterr().err
    assert bench_host_gate.main(["--via", "pipe"]) == 2
    assert "--via: 'pipe' not allowed; allowed: local, socket" in capsys.readouterr().err
    assert bench_host_gate.main(["--rounds", "0"]) == 2
    assert "--rounds 0: allowed values are integers >= 1" in capsys.readouterr().err
    assert bench_host_gate.main(["--frames", "0"]) == 2
    assert "--frames 0: allowed values are integers >= 1" in capsys.readouterr().err
