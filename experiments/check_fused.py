"""The fused planner kernel, bf16 planning and the action table against the f32 array-op graph:
agreement and speed.

    python -m experiments.check_fused [--seeds 3] [--samples 4096] [--obs 256]

For ``--obs`` camera frames rendered along a driven path (not zeros) and initial params with noise
added (every term non-zero), prints: max |Δ| of the outputs, the fraction of observations whose chosen first action is the
same with both paths (same key), the Spearman rank correlation of J over the K sequences, how
much of the reference's J a different choice gives up (in standard deviations of J), and ms
per planning call (both cars of every seed, median of repeated jitted calls). A check, not a test.
"""
from __future__ import annotations

import argparse
import dataclasses
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np
from jax.extend import core as jex_core

import envs
from gcgjax import fused, planner, variants
from gcgjax.graph import Graph
from gcgjax.targets import objective


FRAMES_PER_CALL = 32
"""Frames a rollout call takes: K x H x 4u floats of each at once stay small."""


def frames(n: int) -> jax.Array:
    """n observations from a car driving the cluttered hallway with random steering."""
    env = envs.make("cluttered_hallway", mode="reset")
    s = env.reset(jax.random.key(0))
    step = jax.jit(env.step)
    out, key = [], jax.random.key(1)
    while len(out) < n:
        key, k = jax.random.split(key)
        s = step(s, jax.random.uniform(k, (1,), minval=-1, maxval=1))
        out.append(s.obs)
    return jnp.stack(out)


def _ranks(x):
    return np.argsort(np.argsort(x, axis=-1), axis=-1).astype(np.float64)


def tf32(x: jax.Array) -> jax.Array:
    """f32 x rounded (to nearest even) to TF32's 10 mantissa bits; other dtypes unchanged."""
    if x.dtype != jnp.float32:
        return x
    b = jax.lax.bitcast_convert_type(x, jnp.uint32)
    b = (b + jnp.uint32(0xFFF) + ((b >> 13) & 1)) & jnp.uint32(0xFFFFE000)
    return jax.lax.bitcast_convert_type(b, jnp.float32)


def _eval_with_tf32_dots(jaxpr, consts, *args):
    """Evaluate a jaxpr with every dot_general's operands rounded by ``tf32``, inside nested jit
    and custom_jvp/vjp calls too (their forward)."""
    env = dict(zip(jaxpr.constvars, consts)) | dict(zip(jaxpr.invars, args))
    read = lambda v: v.val if isinstance(v, jex_core.Literal) else env[v]
    for e in jaxpr.eqns:
        ins = [read(v) for v in e.invars]
        inner = e.params.get("jaxpr", e.params.get("call_jaxpr"))
        if e.primitive.name == "dot_general":
            ins = [tf32(x) for x in ins]
        if inner is not None and hasattr(inner, "consts"):
            outs = _eval_with_tf32_dots(inner.jaxpr, inner.consts, *ins)
        else:
            outs = e.primitive.bind(*ins, **e.params)
            outs = outs if e.primitive.multiple_results else [outs]
        env.update(zip(e.outvars, outs))
    return [read(v) for v in jaxpr.outvars]


def with_tf32_dots(fn):
    """fn (one array out) with its products' operands in TF32, accumulation f32: what a GPU's
    tensor cores compute at matmul precision "high" (the f32 default), emulated on any backend."""
    def rounded(*args):
        closed = jax.make_jaxpr(fn)(*args)
        return _eval_with_tf32_dots(closed.jaxpr, closed.consts, *jax.tree.leaves(args))[0]
    return rounded


CANDIDATES = {  # name: (planner_kernel, planner_dtype, planner_inputs); "xla" is the reference
    # "xla_tf32": xla with its products' operands rounded to TF32 (``with_tf32_dots``): on a CPU,
    # how far the GPU's own f32 default is from true f32 (on a GPU, the same as xla)
    "xla": ("xla", "float32", "direct"), "xla_tf32": ("xla", "float32", "direct"),
    "pallas": ("pallas", "float32", "direct"),
    "xla_bf16": ("xla", "bfloat16", "direct"), "pallas_bf16": ("pallas", "bfloat16", "direct"),
    "xla_table": ("xla", "float32", "table"), "xla_table_bf16": ("xla", "bfloat16", "table")}


def noisy_params(graph: Graph) -> dict:
    """The graph's initial params (key 0) with N(0, 0.05²) noise added (key 2), so that every
    term of the rollout is non-zero: the params the agreement checks plan with."""
    params = graph.init(jax.random.key(0))
    leaves, tree = jax.tree.flatten(params)
    ks = jax.random.split(jax.random.key(2), len(leaves))
    return jax.tree.unflatten(tree, [x + 0.05 * jax.random.normal(k, x.shape)
                                     for x, k in zip(leaves, ks)])


def agreement(j: np.ndarray, j_ref: np.ndarray) -> tuple[float, float, float, float]:
    """(fraction with the same best sequence, min and mean Spearman rank correlation of J over
    the K sequences, the most reference J lost by the candidate's choice in units of the
    reference J's spread over the K sequences) between two J arrays f32[obs, K]."""
    pick, best = np.argmax(j, -1), np.argmax(j_ref, -1)
    same = float(np.mean(pick == best))
    rows = np.arange(len(j_ref))
    lost = (j_ref[rows, best] - j_ref[rows, pick]) / np.maximum(j_ref.std(-1), 1e-30)
    r, q = _ranks(j), _ranks(j_ref)
    r, q = r - r.mean(-1, keepdims=True), q - q.mean(-1, keepdims=True)
    rho = (r * q).sum(-1) / np.sqrt((r ** 2).sum(-1) * (q ** 2).sum(-1))
    return same, float(rho.min()), float(rho.mean()), float(lost.max())


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--variant", default="collision_nobootstrap")
    p.add_argument("--samples", type=int, default=4096)
    p.add_argument("--obs", type=int, default=256,
                   help="frames compared (the same best sequence of 32 resolves only 3%%)")
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--repeats", type=int, default=20)
    p.add_argument("--candidates", nargs="*", default=list(CANDIDATES),
                   help=f"what to compare with xla (f32 array ops): {', '.join(CANDIDATES)}")
    p.add_argument("--settings", nargs="*", default=[],
                   help="planner kernel launch shapes BLOCK:WARPS to time, e.g. 128:8 256:16")
    a = p.parse_args(argv)
    base = variants.get(a.variant)
    names = ["xla"] + [n for n in a.candidates if n != "xla"]
    cfgs = {n: dataclasses.replace(
        base, model=dataclasses.replace(base.model, planner_kernel=CANDIDATES[n][0],
                                        planner_dtype=CANDIDATES[n][1],
                                        planner_inputs=CANDIDATES[n][2]),
        planner=dataclasses.replace(base.planner, num_samples=a.samples)) for n in names}
    g = {k: Graph(c) for k, c in cfgs.items()}
    params = noisy_params(g["xla"])
    obs = frames(a.obs)
    z = jax.jit(g["xla"].encode)(params, obs)
    acts = jax.random.uniform(jax.random.key(3), (a.obs, a.samples, base.horizon, 1),
                              minval=-1, maxval=1)
    n = FRAMES_PER_CALL

    def rollout(name):
        f = jax.jit(with_tf32_dots(g[name].rollout) if name == "xla_tf32" else g[name].rollout)
        return np.concatenate([np.asarray(f(params, z[i:i + n], acts[i:i + n]))
                               for i in range(0, a.obs, n)])
    out = {k: rollout(k) for k in g}
    j = {k: np.asarray(objective(base, jnp.asarray(o))) for k, o in out.items()}
    print(f"device {jax.devices()[0].device_kind}: K={a.samples} H={base.horizon}, {a.obs} obs "
          f"along a driven path; each candidate against xla (f32 array ops)")
    for k in names[1:]:
        same, rmin, rmean, lost = agreement(j[k], j["xla"])
        table = g[k].uses_table(acts[:n, ..., 0].size)  # the actions of one call
        print(f"{k:<12} uses kernel {g[k].uses_kernel(a.samples)!s:<5} table "
              f"{table!s:<5} max |out - out_xla| = "
              f"{np.abs(out[k] - out['xla']).max():.3e} (max |out| {np.abs(out['xla']).max():.3f});"
              f" same best sequence {100 * same:.1f}%; J rank correlation min {rmin:.6f} mean "
              f"{rmean:.6f}; J lost by its choice at most {lost:.2e} of J's spread", flush=True)

    ps = jax.tree.map(lambda x: jnp.broadcast_to(x, (a.seeds,) + x.shape), params)
    o2 = jnp.broadcast_to(obs[:2], (a.seeds,) + obs[:2].shape)
    keys = jax.random.split(jax.random.key(4), a.seeds)
    def timed(cfg, graph):
        fn = jax.jit(jax.vmap(lambda p_, o_, k_: planner.plan(cfg, graph, p_, o_, k_).value))
        jax.block_until_ready(fn(ps, o2, keys))
        ts = []
        for i in range(a.repeats):
            kk = jax.random.split(jax.random.key(10 + i), a.seeds)
            t0 = time.perf_counter()
            jax.block_until_ready(fn(ps, o2, kk))
            ts.append(time.perf_counter() - t0)
        return 1e3 * statistics.median(ts)

    for k, cfg in cfgs.items():
        if k == "xla_tf32":  # an emulation, not a planner to time
            continue
        print(f"plan ({k}, {a.seeds} seeds x 2 cars, one jitted call): "
              f"{timed(cfg, g[k]):.3f} ms", flush=True)
    for s_ in a.settings:
        fused.BLOCK, fused.WARPS = map(int, s_.split(":"))
        for k in [n for n in names if CANDIDATES[n][0] == "pallas"]:
            try:
                print(f"plan ({k} BLOCK={fused.BLOCK} WARPS={fused.WARPS}): "
                      f"{timed(cfgs[k], Graph(cfgs[k])):.3f} ms", flush=True)
            except Exception as e:  # noqa: BLE001 - a launch shape the compiler refuses
                print(f"plan ({k} {s_}): failed: {type(e).__name__}: {str(e)[:200]}", flush=True)


if __name__ == "__main__":
    main()
