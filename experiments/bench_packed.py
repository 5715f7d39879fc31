"""Cost of packing: a group of grid cells as one program (``sweep --packed``) against one cell
with as many seeds (the same lane count, no per-lane decisions).

    python -m experiments.bench_packed                          # D-G (16 cells) x 3 seeds, GPU
    python -m experiments.bench_packed --preset tiny --cells D0 G3 --seeds 1 --chunk 20   # CPU

Prints one row per program (lanes, ms per fused env step, step-lanes/s, compile s) and a JSON
line (prefix ``json:``) each. Timing as ``experiments.bench_step``: median of ``--repeats`` chunk
calls after a compile-and-warm-up call, the carry donated. A benchmark, not a test.
"""
from __future__ import annotations

import argparse
import json
import statistics
import time

import jax
import numpy as np

from gcgjax import compile_options, lanes, presets, variants
from gcgjax.loop import Trainer, seed_keys
from experiments.bench_step import sized

GROUP_DG = [r + c for r in "DEFG" for c in "0123"]


def measure(cfgs, seeds: int, chunk: int, repeats: int) -> dict:
    """ms per env step of ``len(cfgs) * seeds`` lanes in one program (packed when > 1 config)."""
    member_of_lane = [i for i in range(len(cfgs)) for _ in range(seeds)]
    values = lanes.stack(cfgs, member_of_lane) if len(cfgs) > 1 else {}
    tr = Trainer(cfgs[0], len(member_of_lane))
    carry = jax.jit(jax.vmap(tr.init))(seed_keys(list(range(seeds)) * len(cfgs)))
    fn = compile_options.jit(cfgs[0], lambda c, v: tr.run_lanes(c, chunk, v), len(member_of_lane),
                             donate_argnums=0)
    t0 = time.perf_counter()
    compiled = fn.lower(carry, values).compile()
    t_compile = time.perf_counter() - t0
    carry, logs = compiled(carry, values)  # fills the replay; then skip the learning-starts phase
    carry = carry._replace(step=carry.step + cfgs[0].train.learning_starts)
    carry, logs = compiled(carry, values)
    jax.block_until_ready(logs)
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        carry, logs = compiled(carry, values)
        jax.block_until_ready((carry, logs))
        ts.append(time.perf_counter() - t0)
    step_s = statistics.median(ts) / chunk
    n = len(member_of_lane)
    return dict(lanes=n, cells=len(cfgs), traced=list(values), chunk=chunk,
                step_ms=1e3 * step_s, spread_ms=1e3 * (max(ts) - min(ts)) / chunk,
                sps_lane=1.0 / step_s, sps_total=n / step_s, compile_s=t_compile,
                finite=bool(np.isfinite(np.asarray(logs.loss)).all()))


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--cells", nargs="+", default=GROUP_DG, help="one packable group")
    p.add_argument("--seeds", type=int, default=3, help="seeds per cell")
    p.add_argument("--baseline", default="F1", help="the cell run unpacked with as many lanes")
    p.add_argument("--preset", default="full")
    p.add_argument("--env", default="cluttered_hallway")
    p.add_argument("--chunk", type=int, default=100)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--tag", default="")
    a = p.parse_args(argv)

    def cfg_of(name):
        return sized(presets.apply(a.preset, variants.get(name)), a.env, a.chunk)

    dev = jax.devices()[0]
    print(f"device: {dev.device_kind} ({jax.default_backend()}), jax {jax.__version__}, "
          f"cells {' '.join(a.cells)} x {a.seeds} seeds vs {a.baseline} x "
          f"{len(a.cells) * a.seeds} seeds", flush=True)
    print(f"{'program':>10} {'lanes':>6} {'step ms':>9} {'±':>7} {'step-lanes/s':>13} "
          f"{'compile s':>10}", flush=True)
    for label, cfgs, seeds in (("packed", [cfg_of(c) for c in a.cells], a.seeds),
                               ("plain", [cfg_of(a.baseline)], len(a.cells) * a.seeds)):
        r = measure(cfgs, seeds, a.chunk, a.repeats)
        r.update(tag=a.tag, program=label, device=dev.device_kind)
        print(f"{label:>10} {r['lanes']:>6} {r['step_ms']:>9.3f} {r['spread_ms']:>7.3f} "
              f"{r['sps_total']:>13.1f} {r['compile_s']:>10.1f}", flush=True)
        print("json: " + json.dumps(r), flush=True)


if __name__ == "__main__":
    main()
