"""experiments.tools.kernel_trace: a Perfetto trace's device lanes (or XLA:CPU thunks) summarised."""

import gzip
import json

import pytest

from experiments.tools import kernel_trace


def write_trace(path, events):
    meta = [
        {"ph": "M", "pid": 1, "name": "process_name", "args": {"name": "/host:CPU"}},
        {"ph": "M", "pid": 7, "name": "process_name", "args": {"name": "/device:GPU:0"}},
        {"ph": "M", "pid": 7, "tid": 1, "name": "thread_name", "args": {"name": "Stream #13(Compute)"}},
        {"ph": "M", "pid": 7, "tid": 2, "name": "thread_name", "args": {"name": "Stream #14(MemcpyD2H)"}},
        {"ph": "M", "pid": 7, "tid": 3, "name": "thread_name", "args": {"name": "XLA Ops"}},
    ]
    with gzip.open(path, "wt") as fh:
        json.dump({"traceEvents": meta + events}, fh)


def x(pid, tid, name, ts, dur):
    return {"ph": "X", "pid": pid, "tid": tid, "name": name, "ts": ts, "dur": dur}


def test_summary_counts_the_streams_once_and_splits_copies(tmp_path):
    path = tmp_path / "perfetto_trace.json.gz"
    write_trace(path, [
        x(7, 1, "loop_fusion_1", 0, 10), x(7, 1, "loop_fusion_1", 30, 10),
        x(7, 1, "gemm_fusion", 12, 6),
        x(7, 2, "MemcpyD2H", 35, 10),  # overlaps the second loop_fusion_1: 5 us more busy
        x(7, 3, "fusion.3", 0, 100),  # a derived line, not a stream: not counted
        x(1, 9, "PjitFunction", 0, 500),  # host
    ])
    s = kernel_trace.summarize(str(tmp_path))  # the folder: its newest trace
    assert s.device == "/device:GPU:0"
    assert s.kernels == 3 and s.copies == 1
    assert s.busy_us == pytest.approx(10 + 6 + 10 + 5)
    assert s.span_us == pytest.approx(45)
    assert s.top == [("loop_fusion_1", 2, 20.0), ("gemm_fusion", 1, 6.0)]
    assert s.threads == [("Stream #13(Compute)", 3), ("Stream #14(MemcpyD2H)", 1), ("XLA Ops", 1)]
    lines = []
    kernel_trace.print_summaries([("collect", 0.0001, 3, s)], out=lines.append)
    assert lines[0] == "device lanes: /device:GPU:0"
    assert lines[3] == "| collect | 0.1 | 0.0 | 31% | 3 | 1 | 1.0 |"
    assert "| loop_fusion_1 | 2 | 0.02 | 10.0 |" in lines


def test_a_cpu_trace_counts_xla_thunks_on_the_host_threads(tmp_path):
    """Without a device process, the host events that carry an ``hlo_op`` are the lanes: the
    thunks of both executor threads (overlaps counted once), not their ``end:`` marks or the
    Python events."""
    path = tmp_path / "perfetto_trace.json.gz"
    op = lambda name: {"hlo_op": name, "hlo_module": "jit_run"}
    with gzip.open(path, "wt") as fh:
        json.dump([{"ph": "M", "pid": 1, "name": "process_name", "args": {"name": "/host:CPU"}},
                   {"ph": "M", "pid": 1, "tid": 4, "name": "thread_name", "args": {"name": "tf_XLAPjRtCpuClient/1"}},
                   {"ph": "M", "pid": 1, "tid": 5, "name": "thread_name", "args": {"name": "XLAEigen/2"}},
                   dict(x(1, 4, "concatenate_select_fusion.1", 0, 40), args=op("concatenate_select_fusion.1")),
                   dict(x(1, 4, "end: concatenate_select_fusion.1", 40, 1), args={}),
                   dict(x(1, 5, "ynn_fusion.28", 30, 20), args=op("ynn_fusion.28")),
                   dict(x(1, 4, "concatenate_select_fusion.1", 60, 40), args=op("concatenate_select_fusion.1")),
                   x(1, 3, "PjitFunction", 0, 500)], fh)
    s = kernel_trace.summarize(str(path))
    assert s.device == "/host:CPU (XLA:CPU thunks)"
    assert s.kernels == 3 and s.copies == 0
    assert s.busy_us == pytest.approx(50 + 40) and s.span_us == pytest.approx(100)
    assert s.top == [("concatenate_select_fusion.1", 2, 80.0), ("ynn_fusion.28", 1, 20.0)]
    assert s.threads == [("XLAEigen/2", 1), ("tf_XLAPjRtCpuClient/1", 2)]


def test_a_trace_without_device_lanes_or_thunks_says_so(tmp_path):
    path = tmp_path / "perfetto_trace.json.gz"
    with gzip.open(path, "wt") as fh:
        json.dump([{"ph": "M", "pid": 1, "name": "process_name", "args": {"name": "/host:CPU"}},
                   x(1, 1, "PjitFunction", 0, 5)], fh)
    s = kernel_trace.summarize(str(path))
    assert s.device is None and s.kernels == 0
    lines = []
    kernel_trace.print_summaries([("collect", 1.0, 3, s)], out=lines.append)
    assert lines == ["no device lanes and no XLA:CPU thunks in the traces (backend cpu): host events only"]


def test_a_folder_without_a_trace_is_an_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="no perfetto_trace.json.gz under"):
        kernel_trace.summarize(str(tmp_path))
