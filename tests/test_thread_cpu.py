import subprocess
import sys

import pytest

from experiments.tools import thread_cpu

CHILD = """
import threading, time
from experiments.runner import threads
def spin():
    threads.set_os_name("rdj-spin")
    t = time.time()
    while time.time() - t < 2.0:
        pass
th = threading.Thread(target=spin); th.start(); th.join()
"""

PARENT = """
import subprocess, sys, time
time.sleep(1.0)  # the sampler's first reading, before the child
child = subprocess.Popen([sys.executable, "-c", sys.argv[1]])
child.wait()
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc is Linux's")
def test_thread_cpu_attributes_a_busy_thread_by_its_name(capsys):
    child = subprocess.Popen([sys.executable, "-c", CHILD])
    try:
        assert thread_cpu.main(["--pid", str(child.pid), "--every", "0.5"]) == 0
    finally:
        child.wait(timeout=30)
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith(f"thread_cpu: pid {child.pid} and its child processes, ")
    spin = [float(l.split("rdj-spin x1: ")[1].split(",")[0]) for l in lines[1:] if "rdj-spin x1: " in l]
    # a spinning thread uses about a core: half a second of CPU a half-second interval
    assert len(spin) >= 2 and max(spin) >= 0.3, lines
    assert not any("child/" in line for line in lines), lines
    with pytest.raises(SystemExit, match="no process matching 'no-such-command-line' within 0 s"):
        thread_cpu.find("no-such-command-line", timeout=0.0)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc is Linux's")
def test_thread_cpu_counts_a_child_process_threads_under_child(capsys):
    """A child process's busy thread (as a ``--compile-in processes`` compile process's) is
    counted, under ``child/<name>``, and not as the parent's."""
    parent = subprocess.Popen([sys.executable, "-c", PARENT, CHILD])
    try:
        assert thread_cpu.main(["--pid", str(parent.pid), "--every", "0.5"]) == 0
    finally:
        parent.wait(timeout=30)
    lines = capsys.readouterr().out.splitlines()
    spin = [float(l.split("child/rdj-spin x1: ")[1].split(",")[0]) for l in lines[1:] if "child/rdj-spin x1: " in l]
    assert len(spin) >= 2 and max(spin) >= 0.3, lines
    assert not any(" rdj-spin x1" in line for line in lines), lines
