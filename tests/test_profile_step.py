"""The profile summary's bookkeeping (experiments/profile_step.py) on hand-made traces."""
import re

from experiments.profile_step import (async_overlap, busy_us, main, part_of, scope_map,
                                      static_counts, summarize)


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


def test_static_count_skips_what_runs_inside_another_instruction():
    hlo = "\n".join([
        "%fused_computation.3 (p: f32[4]) -> f32[4] {",
        '  %m = f32[4] multiply(%p, %p), metadata={op_name="jit(f)/while/body/learn/mul"}',
        "}",
        "%region_0.1 (a: f32[], b: f32[]) -> f32[] {",
        '  ROOT %add.1 = f32[] add(%a, %b), metadata={op_name="jit(f)/while/body/learn/add"}',
        "}",
        "%body.7 (c: (f32[4], s32[])) -> (f32[4], s32[]) {",
        "  %c = (f32[4], s32[]) parameter(0)",
        '  %g = f32[4] get-tuple-element(%c), index=0',
        '  %fusion.1 = (f32[4], f32[4]) fusion(%g), kind=kLoop, calls=%fused_computation.3, '
        'metadata={op_name="jit(f)/while/body/learn/mul"}',
        '  %r = f32[] reduce(%g, %z), to_apply=%region_0.1, metadata={op_name="jit(f)/while/body/plan/reduce_sum"}',
        '  %d = f32[4,4] dot(%g, %g), metadata={op_name="jit(f)/while/body/env/dot"}',
        "  ROOT %t = (f32[4], s32[]) tuple(%g, %i)",
        "}",
        "ENTRY %main.9 (x: f32[4]) -> f32[4] {",
        '  %w = (f32[4], s32[]) while(%x), condition=%cond.2, body=%body.7',
        "}",
    ])
    n = static_counts(hlo)
    # The tuple-shaped fusion counts once; its insides, the reducer's add, tuples and
    # parameters do not; the while itself has no op_name.
    assert n == {"learn": 1, "plan": 1, "env": 1, "other": 1}
    # Per step: the loop body's kernels; per call: the entry's (the while).
    assert static_counts(hlo, "loop") == {"learn": 1, "plan": 1, "env": 1}
    assert static_counts(hlo, "entry") == {"other": 1}


def test_an_async_calls_kernels_count_and_its_overlap_is_what_runs_between_start_and_done():
    def body(between):
        return "\n".join([
            "%fused.1 (p: f32[4]) -> f32[4] {",
            '  ROOT %m = f32[4] multiply(%p, %p), metadata={op_name="jit(f)/while/body/plan/mul"}',
            "}",
            "%plan_call.2 (p: f32[4]) -> f32[4] {",   # runs on stream 1: its own kernels
            '  %f = f32[4] fusion(%p), kind=kLoop, calls=%fused.1, '
            'metadata={op_name="jit(f)/while/body/plan/mul"}',
            '  ROOT %d = f32[4,4] dot(%f, %f), metadata={op_name="jit(f)/while/body/plan/dot"}',
            "}",
            "%body.7 (c: f32[4]) -> f32[4] {",
            "  %c = f32[4] parameter(0)",
            '  %call-start = ((f32[4]), f32[4]) call-start(%c), to_apply=%plan_call.2, '
            'frontend_attributes={_xla_stream_annotation="1"}',
            *['  %%k%d = f32[4] fusion(%%c), kind=kLoop, calls=%%fused.1, '
              'metadata={op_name="jit(f)/while/body/learn/mul"}' % i for i in range(between)],
            "  %call-done = f32[4] call-done(%call-start)",
            '  ROOT %e = f32[4] fusion(%call-done), kind=kLoop, calls=%fused.1, '
            'metadata={op_name="jit(f)/while/body/env/mul"}',
            "}",
            "ENTRY %main.9 (x: f32[4]) -> f32[4] {",
            '  ROOT %w = f32[4] while(%x), condition=%cond.2, body=%body.7',
            "}",
        ])

    # The call's two kernels count (as plan), the start and done themselves are launches too.
    assert static_counts(body(2), "loop") == {"plan": 2, "learn": 2, "env": 1, "other": 2}
    assert async_overlap(body(2)) == [(2, 2)] and async_overlap(body(0)) == [(2, 0)]
    # A call that launches nothing (a forward of the call's results) is left out.
    forward = body(2).replace("to_apply=%plan_call.2", "to_apply=%pass.3") + "\n".join([
        "", "%pass.3 (p: f32[4]) -> f32[4] {", "  ROOT %p = f32[4] parameter(0)", "}"])
    assert async_overlap(forward) == []
    plain = body(0).replace("  %call-done = f32[4] call-done(%call-start)\n", "")
    assert async_overlap(plain.replace("call-start", "call")) == []   # a plain call: none


def test_static_count_of_a_compiled_step_has_every_part(capsys):
    main(["--static", "--preset", "tiny", "--seeds", "1", "--chunk", "2"])
    out = capsys.readouterr().out.split("kernels per chunk call")[0]   # the per-step line
    counts = dict(re.findall(r"(plan|env|learn|replay) (\d+)", out))
    assert set(counts) >= {"plan", "env", "learn", "replay"} and int(counts["learn"]) > 10


def test_compiling_for_a_gpu_without_one_gives_its_kernels_or_names_the_missing_plugin():
    """With the CUDA plugin: a jitted function compiled for an H100 on this machine has GPU
    fusions (a Triton GEMM); without it: one clear error naming what to install."""
    import jax
    import jax.numpy as jnp
    import pytest

    from experiments import gpu_targets
    with pytest.raises(ValueError, match="unknown card"):
        gpu_targets.device("h999")
    try:
        dev = gpu_targets.device("h100")
    except gpu_targets.NoPlugin as e:
        assert "jax[cuda12]" in str(e)
        return
    x = gpu_targets.placed(jax.ShapeDtypeStruct((256, 256), jnp.float32), dev)
    text = jax.jit(lambda a: jnp.tanh(a @ a)).lower(x).compile().as_text()
    assert "gemm_fusion" in text and "H100" in dev.device_kind
    # A Pallas kernel compiles as a Triton kernel for that card (jax 0.11 needs the card's kind).
    from gcgjax import fused
    n, t, u = 32, 16, 64
    shapes = [(n, u), (n, u), (t, n, 4 * u), (u, 4 * u)] + [(4 * u,)] * 4
    args = gpu_targets.placed([jax.ShapeDtypeStruct(s, jnp.float32) for s in shapes], dev)
    fwd = lambda *a: fused.lstm_forward(*a, squash=True, forget_bias=1.0, tf32=True)
    with gpu_targets.compiling_for(dev):
        text = jax.jit(fwd).lower(*args).compile().as_text()
    assert "_lstm_fwd_kernel" in text
