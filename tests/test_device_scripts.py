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
