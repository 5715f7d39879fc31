"""Latency of one planning call and one update step, for 1, 8 and 32 vmapped seeds.

    python -m experiments.bench_graph                       # K=4096, H=16, batch 32, seeds 1 8 32
    JAX_PLATFORMS=cpu python -m experiments.bench_graph --seeds 1 2 --samples 256   # quick, CPU

Prints a table: per seed count, the planning call (B observations per seed, K sequences, H
steps) and the update step (batch, H) as (a) one jitted call per call, dispatch included, and
(b) the per-call time of `--scan` calls fused in one lax.scan (what the training loop sees);
the FLOPs of its matrix products per call, counted on the program as traced (``gemm_flops``), and
XLA's count of the compiled program beside it; bytes accessed per call; achieved TFLOP/s and its
fraction of the peak of the pinned precision (H100/H200 SXM dense, same compute: fp32 67, TF32
494, bf16 989 TFLOP/s; n/a elsewhere unless --peak-tflops). A benchmark, not a test.

``--obs`` (default 1) is the observations planned per seed in one call, with one set of params.
The paper's run plans one a call (the training car; the eval car apart, with its episode's
params: ``eval_plan="apart"``); ``--obs N`` plans N cars of a seed together, as
``train.cars=N`` does. The batch can be far slower than its parts: on an H200 (333ee5b),
3 seeds x 2 cars took 2.764 ms a plan in a scan, 3 seeds x 1 car 0.550 ms and 2 seeds x 2
cars 0.545 ms. Before 2026-12-25 the default was 2.

Why two FLOP counts: XLA's cost analysis of the compiled GPU program undercounts vmapped seeds
where it fuses a batched product into a Triton GEMM (jax 0.11.2, the plan with the array ops:
5.34 GFLOP at 1 seed and 5.93 at 8 on an H100 and an H200, 15.16 at 3 and 16.21 at 32 on the
H200, where XLA's CPU count is 5.67 a seed at 1 and 8), and it cannot see into a Pallas kernel
(``--planner-kernel``; "auto" resolves for the seeds as in training, rows marked "k"). The traced
count sees both. Each program compiles with the training loop's options for its seeds
(``compile_options.jit``).
"""
from __future__ import annotations

import argparse
import math
import statistics
import time
from functools import partial

import jax
import jax.extend.core as jex
import jax.numpy as jnp

from gcgjax import compile_options, learner, planner, variants
from gcgjax.batch import Batch
from gcgjax.config import parse_args
from gcgjax.graph import Graph, num_params

H100_PEAK_TFLOPS = {"highest": ("fp32", 67.0), "high": ("TF32", 494.0), "default": ("TF32", 494.0)}


def _jaxprs(v):
    """The jaxprs held by one equation parameter (a jaxpr, a closed one, or a tuple of them)."""
    if isinstance(v, jex.ClosedJaxpr):
        return [v.jaxpr]
    if isinstance(v, jex.Jaxpr):
        return [v]
    if isinstance(v, (tuple, list)):
        return [j for x in v for j in _jaxprs(x)]
    return []


def gemm_flops(jaxpr) -> float:
    """2 x multiply-adds of every dot_general in ``jaxpr``, batch dimensions included: a scan's
    body counts ``length`` times, a Pallas kernel's body once per program of its grid, a cond's
    costliest branch once, a while loop's body once (its trips are not known). Elementwise work
    is left out. Platform-independent, unlike XLA's cost analysis (module docstring)."""
    total = 0.0
    for e in jaxpr.eqns:
        name = e.primitive.name
        if name == "dot_general":
            (lc, _), _ = e.params["dimension_numbers"]
            lhs = e.invars[0].aval.shape
            out = e.outvars[0].aval.shape
            total += 2.0 * math.prod(out) * math.prod(lhs[i] for i in lc)
            continue
        inner = [j for v in e.params.values() for j in _jaxprs(v)]
        if not inner:
            continue
        if name == "cond":
            total += max(gemm_flops(j) for j in inner)
            continue
        times = e.params.get("length", 1) if name == "scan" else 1
        if name == "pallas_call":
            times = math.prod(e.params["grid_mapping"].grid)
        total += times * sum(gemm_flops(j) for j in inner)
    return total


def _cost(compiled) -> dict:
    """XLA's cost analysis of a compiled program as a dict ({} where there is none, as for a
    deviceless GPU compile)."""
    try:
        ca = compiled.cost_analysis()
    except Exception:  # noqa: BLE001 - cost analysis is best effort
        return {}
    if isinstance(ca, (list, tuple)):
        ca = ca[0] if ca else None
    return dict(ca or {})


def compiled_and_cost(fn, *args, jit=jax.jit):
    """(compiled fn, GEMM FLOPs of one call as traced, XLA's FLOPs as compiled, bytes accessed
    as compiled) — compiled once, timed as is. The traced count (``gemm_flops``) scales with
    vmapped seeds and sees into Pallas kernels; the compiled GPU count may do neither (module
    docstring). Bytes accessed is XLA's per-op sum (an upper bound on memory traffic)."""
    compiled = jit(fn).lower(*args).compile()
    built = _cost(compiled)
    nan = float("nan")
    return (compiled, gemm_flops(jax.make_jaxpr(fn)(*args).jaxpr),
            float(built.get("flops", nan)), float(built.get("bytes accessed", nan)))


def time_calls(fn, args, iters: int) -> float:
    """Median seconds of one call of jitted fn (blocking), after warm-up."""
    out = fn(*args)
    jax.block_until_ready(out)
    ts = []
    for _ in range(iters):
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        ts.append(time.perf_counter() - t)
    return statistics.median(ts)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--variant", default="collision_nobootstrap")
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 8, 32])
    ap.add_argument("--samples", type=int, default=4096, help="K sequences per observation")
    ap.add_argument("--horizon", type=int, default=16)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--obs", type=int, default=1,
                    help="observations planned per seed in one call (1: as training's calls)")
    ap.add_argument("--planner", default=None, choices=[None, "random_shooting", "cem"])
    ap.add_argument("--precision", default=None, choices=[None, "default", "high", "highest"])
    ap.add_argument("--conv-impl", default=None, choices=[None, "einsum", "lax", "pallas"])
    ap.add_argument("--lstm-inputs", default=None, choices=[None, "precompute", "per_step"])
    ap.add_argument("--planner-inputs", default=None, choices=[None, "direct", "table"])
    ap.add_argument("--planner-dtype", default=None, choices=[None, "float32", "bfloat16"])
    ap.add_argument("--planner-kernel", default=None, choices=[None, "auto", "pallas", "xla"])
    ap.add_argument("--iters", type=int, default=20, help="timed calls per measurement")
    ap.add_argument("--scan", type=int, default=10, help="calls fused in one lax.scan (0: skip)")
    ap.add_argument("--peak-tflops", type=float, default=None, help="override the peak")
    a = ap.parse_args()

    ov = {"horizon": a.horizon, "planner.num_samples": a.samples, "train.batch_size": a.batch}
    for k, v in (("model.matmul_precision", a.precision), ("model.conv_impl", a.conv_impl),
                 ("model.lstm_inputs", a.lstm_inputs), ("planner.kind", a.planner),
                 ("model.planner_inputs", a.planner_inputs),
                 ("model.planner_dtype", a.planner_dtype),
                 ("model.planner_kernel", a.planner_kernel)):
        if v is not None:
            ov[k] = v
    cfg = parse_args([f"--{k.replace('_', '-')}={v}" for k, v in ov.items()],
                     variants.get(a.variant))
    m = cfg.model
    dev = jax.devices()[0]
    if a.peak_tflops is not None:
        peak_name, peak = "given", a.peak_tflops
    elif "H100" in dev.device_kind or "H200" in dev.device_kind:  # same SMs and clocks
        peak_name, peak = H100_PEAK_TFLOPS[m.matmul_precision]
    else:
        peak_name, peak = "n/a", None
    print(f"device: {dev.platform} {dev.device_kind} | jax {jax.__version__} | "
          f"variant {a.variant} | planner {cfg.planner.kind} K={a.samples} H={a.horizon} "
          f"obs/seed={a.obs} | batch {a.batch}")
    print(f"matmul precision (pinned in cfg.model): {m.matmul_precision} | conv {m.conv_impl} | "
          f"lstm inputs {m.lstm_inputs} | planner inputs {m.planner_inputs} {m.planner_dtype} | "
          f"peak compared to: {peak_name}"
          + (f" {peak:.0f} TFLOP/s" if peak else ""))

    key = jax.random.key(0)
    one = learner.init(cfg, key)
    print(f"params: {num_params(one.params):,}")
    hdr = (f"{'seeds':>5} | {'call':>7} | {'ms/call':>8} | {'ms in scan':>10} | "
           f"{'GFLOP/call':>10} | {'compiled':>8} | {'GB/call':>8} | {'TFLOP/s':>8} | "
           f"{'% peak':>6}")
    print(hdr)
    print("-" * len(hdr))
    h, w, f = m.obs_shape
    for s in a.seeds:
        ks = jax.random.split(jax.random.fold_in(key, s), 4)
        states = jax.jit(jax.vmap(partial(learner.init, cfg)))(jax.random.split(ks[0], s))
        obs = jax.random.randint(ks[1], (s, a.obs, h, w, f), 0, 256).astype(jnp.uint8)
        n, t_obs = cfg.label_steps, cfg.obs_steps
        kb = jax.random.split(ks[2], 3)
        batch = Batch(
            obs=jax.random.randint(kb[0], (s, a.batch, t_obs, h, w, f), 0, 256).astype(jnp.uint8),
            actions=jax.random.uniform(kb[1], (s, a.batch, cfg.horizon, m.action_dim),
                                       minval=-1.0, maxval=1.0),
            rewards=jnp.zeros((s, a.batch, n)),
            crash=(jax.random.uniform(kb[2], (s, a.batch, n)) < 0.02).astype(jnp.float32),
            done=(jax.random.uniform(kb[2], (s, a.batch, n)) < 0.02).astype(jnp.float32))
        keys = jax.random.split(ks[3], s)

        # "auto" resolves for s seeds a device, as the training loop's does.
        cfg_s = compile_options.with_lanes(cfg, s)
        graph_s = Graph(cfg_s)
        kernel = graph_s.uses_kernel(a.samples)
        plan_v = jax.vmap(partial(planner.plan, cfg_s, graph_s))
        jit = partial(compile_options.jit, cfg_s, lanes=s)  # the training loop's options
        update_v = jax.vmap(partial(learner.update, cfg))

        def plan_call(params, obs, keys):
            return plan_v(params, obs, keys).value

        def update_call(states, batch, keys):
            return update_v(states, batch, keys)[0]

        def plan_scan(params, obs, keys):
            def body(k, i):
                k2 = jax.vmap(lambda x: jax.random.split(x)[0])(k)
                # A new observation each call, as in training: a fixed one would let XLA hoist
                # the encoder out of the loop.
                return k2, plan_v(params, obs + i.astype(jnp.uint8), k2).value
            return jax.lax.scan(body, keys, jnp.arange(a.scan))[1]

        def update_scan(states, batch, keys):
            def body(st, i):
                return update_v(st, batch, jax.vmap(lambda x: jax.random.fold_in(x, i))(keys))[0], ()
            return jax.lax.scan(body, states, jnp.arange(a.scan))[0]

        for name, call, scan, args in (
                ("plan k" if kernel else "plan", plan_call, plan_scan, (states.params, obs, keys)),
                ("update", update_call, update_scan, (states, batch, keys))):
            compiled, flops, built, nbytes = compiled_and_cost(call, *args, jit=jit)
            t_call = time_calls(compiled, args, a.iters)
            t_scan = (time_calls(jit(scan), args, max(a.iters // a.scan, 3)) / a.scan
                      if a.scan else float("nan"))
            best = min(t_call, t_scan) if a.scan else t_call
            tflops = flops / best / 1e12
            pk = f"{100 * tflops / peak:6.2f}" if peak else f"{'n/a':>6}"
            print(f"{s:>5} | {name:>7} | {1e3 * t_call:8.3f} | {1e3 * t_scan:10.3f} | "
                  f"{flops / 1e9:10.2f} | {built / 1e9:8.2f} | {nbytes / 1e9:8.2f} | "
                  f"{tflops:8.2f} | {pk}")
    print("GFLOP/call: the traced program's matrix products (the Pallas kernel's too); compiled: "
          "XLA's count of the compiled program (undercounts vmapped GEMMs on a GPU, and 'plan k' "
          "rows' Pallas kernel).")
    print("goal on one H100: plan <= 0.5 ms and update <= 0.5 ms for one seed, near-flat to 8.")


if __name__ == "__main__":
    main()
