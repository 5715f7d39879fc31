"""The profile summary's bookkeeping (experiments/profile_step.py) on hand-made traces."""
from experiments.profile_step import busy_us, part_of, scope_map, summarize


def test_busy_time_counts_overlapping_kernels_once():
    ev = [dict(ts=0.0, dur=10.0), dict(ts=5.0, dur=10.0), dict(ts=30.0, dur=5.0),
          dict(ts=31.0, dur=1.0)]
    assert busy_us(ev) == 20.0  # [0, 15) and [30, 35)


def test_part_is_the_outermost_step_scope():
    assert part_of("jit(f)/vmap()/while/body/closed_call/learn/transpose(jvp(GCGNet.encode))") \
        == "learn"
    assert part_of("jit(f)/while/body/plan/learn_rate/dot") == "plan"  # "learn" only as a segment
    assert part_of("jit(f)/while/body/env") == "env"
    assert part_of("jit(f)/while/body/add") == "other"


def test_summary_sums_device_kernels_by_part():
    hlo = "\n".join([
        '  %fusion.1 = f32[4] fusion(%p), kind=kLoop, metadata={op_name="jit(f)/while/body/plan/dot"}',
        '  ROOT %fusion.2 = f32[4] fusion(%q), metadata={op_name="jit(f)/while/body/learn/mul"}',
    ])
    scopes = scope_map(hlo)
    assert scopes == {"fusion.1": "jit(f)/while/body/plan/dot",
                      "fusion.2": "jit(f)/while/body/learn/mul"}
    gpu, host = 1, 2
    trace = {"traceEvents": [
        {"ph": "M", "pid": gpu, "name": "process_name", "args": {"name": "/device:GPU:0"}},
        {"ph": "M", "pid": host, "name": "process_name", "args": {"name": "/host:CPU"}},
        {"ph": "X", "pid": gpu, "ts": 0, "dur": 30, "name": "k1", "args": {"hlo_op": "fusion.1"}},
        {"ph": "X", "pid": gpu, "ts": 40, "dur": 10, "name": "k2", "args": {"hlo_op": "fusion.2"}},
        {"ph": "X", "pid": host, "ts": 0, "dur": 999, "name": "h", "args": {"hlo_op": "fusion.2"}},
    ]}
    text = summarize(trace, scopes, steps=2, wall_s=1e-4)
    head = text.splitlines()[0]
    assert "device busy 20.0 µs" in head and "span 25.0 µs" in head and "1 kernels" in head
    rows = {l.split()[0]: float(l.split()[1]) for l in text.splitlines()[2:4]}
    assert rows == {"plan": 15.0, "learn": 5.0}  # the host event is not device time
