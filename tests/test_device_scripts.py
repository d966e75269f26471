"""experiments/device/*.sh: each parses as bash, and each module it runs exists here."""

import importlib.util
import pathlib
import re
import subprocess

import pytest

DEVICE = pathlib.Path(__file__).resolve().parents[1] / "experiments" / "device"
SCRIPTS = sorted(DEVICE.glob("*.sh"))


def test_there_are_device_scripts():
    assert {p.name for p in SCRIPTS} >= {"paper.sh", "grid.sh", "ablations.sh", "bench_vs_imitation.sh"}


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: p.name)
def test_the_script_parses_and_its_modules_exist(script):
    r = subprocess.run(["bash", "-n", str(script)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    for module in re.findall(r"python3? -m (experiments[\w.]*)", script.read_text()):
        assert importlib.util.find_spec(module) is not None, f"{script.name}: no module {module}"


def test_the_compilation_cache_comes_back_only_where_the_device_returns_it(tmp_path):
    """``return_cache`` (common.sh) packs ``.xla_cache`` into ``$OUT/xla_cache.tgz`` when the
    file is at most 16 MiB, the most the device returns of one file; a bigger one is removed
    and its size said (2026-12-23: a 29.6 MB cache passed the old 30 MB test and was left out
    of the call's files without a word from the script)."""
    import os
    func = re.search(r"^return_cache\(\) \{.*?^\}", (DEVICE / "common.sh").read_text(), re.S | re.M).group(0)

    def call(size):
        work, out = tmp_path / f"w{size}", tmp_path / f"o{size}"
        (work / ".xla_cache").mkdir(parents=True)
        out.mkdir()
        (work / ".xla_cache" / "entry").write_bytes(os.urandom(size))  # incompressible
        r = subprocess.run(["bash", "-c", f"{func}\nreturn_cache"], cwd=work, env={**os.environ, "OUT": str(out)},
                           capture_output=True, text=True, check=True)
        return r.stdout.strip(), sorted(p.name for p in out.iterdir())

    said, files = call(1 << 20)
    assert files == ["xla_cache.tgz"] and said.startswith("compilation cache returned: ")
    said, files = call(17 << 20)
    assert files == [] and re.fullmatch(r"compilation cache \d+ bytes \(over 16 MiB\), not returned", said)


def test_command_buffers_sets_xla_flags_that_xla_can_read(tmp_path):
    """``command_buffers.sh``'s ``run`` sets XLA_FLAGS to the base flags and the variant's,
    with no stray space: XLA reads a value that does not start with ``--`` as a file name and
    aborts (2026-12-24: the default variant's ``XLA_FLAGS=" "`` cost a device call its baseline)."""
    import os
    text = (DEVICE / "command_buffers.sh").read_text()
    flags = re.search(r"^declare -A FLAGS=\(.*?^\)", text, re.S | re.M).group(0)
    func = re.search(r"^run\(\) \{.*?^\}", text, re.S | re.M).group(0)

    def xla_flags(base, variant):
        prog = (f"{flags}\n{func}\nstart=$(date +%s); budget=100; base_flags='{base}'; variant={variant}\n"
                "run probe bash -c 'printf \"[%s]\" \"$XLA_FLAGS\"'")
        r = subprocess.run(["bash", "-c", prog], env={**os.environ, "OUT": str(tmp_path)},
                           capture_output=True, text=True, check=True)
        return re.match(r"\[(.*?)\]", r.stdout).group(1)

    assert xla_flags("", "default") == ""
    assert xla_flags("", "while") == "--xla_gpu_enable_command_buffer=+WHILE,+CONDITIONAL"
    assert xla_flags("--xla_dump_to=/tmp/d", "while") == \
        "--xla_dump_to=/tmp/d --xla_gpu_enable_command_buffer=+WHILE,+CONDITIONAL"
    assert (tmp_path / "cb-while-probe.txt").exists()
