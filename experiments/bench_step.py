"""End-to-end cost of Alg. 1: ms per fused env step (plan both cars, act, two env steps, store,
``updates_per_step`` updates) for S seeds vmapped in one program, as the CLI runs it.

    python -m experiments.bench_step --seeds 1 3 8                    # paper sizes, on a GPU
    python -m experiments.bench_step --preset tiny --seeds 1 2        # quick, on CPU
    python -m experiments.bench_step --seeds 3 --updates 0 1 4        # the update's share
    python -m experiments.bench_step --seeds 16 --eval-every 1 4      # the eval car's share

Prints one row per (seeds, updates, K, eval_every) and a JSON line (prefix ``json:``) with the
same numbers, so a shell loop over XLA flags can collect them. ``--updates`` / ``--samples`` /
``--eval-every`` override the variant's updates per step, planner K and eval car schedule for
ablations (what a part of the step costs is the difference of two rows). ``--trace DIR`` writes
a jax.profiler trace of one timed chunk. Times: median of ``--repeats`` timed chunk calls after
one compile-and-warm-up call; the carry is donated each call, as in the driver. A benchmark, not
a test.
"""
from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import statistics
import time
import typing

import jax
import numpy as np

from gcgjax import compile_options, presets, variants
from gcgjax.config import ModelConfig, TrainConfig
from gcgjax.loop import Trainer, seed_keys


def sized(cfg, env: str, chunk: int, capacity: int | None = None):
    """cfg in ``env`` with ``chunk``-step calls and a replay of ``capacity`` transitions a car
    (default: just big enough for a benchmark, 4 chunks)."""
    least = 4 * cfg.horizon + 8
    if capacity is not None and capacity < least:
        raise ValueError(f"--replay-capacity {capacity}: at least {least} (4 H + 8) transitions")
    return dataclasses.replace(cfg, train=dataclasses.replace(
        cfg.train, env=env, replay_capacity=capacity or max(4 * chunk, least),
        chunk_steps=chunk))


def _choices(cls, field: str) -> tuple[str, ...]:
    """A config field's choices: its Literal's values (the config's one list of them)."""
    return typing.get_args(typing.get_type_hints(cls)[field])


MODEL_FLAGS = {n: _choices(ModelConfig, n) for n in
               ("lstm_inputs", "planner_kernel", "lstm_kernel", "planner_dtype", "planner_inputs",
                "conv_impl")}
"""The model's speed knobs a benchmark may override (``--planner-kernel`` ...)."""

EVAL_PLANS = _choices(TrainConfig, "eval_plan")
"""``train.eval_plan``'s choices (``--eval-plan``)."""

CUDA_GRAPHS = _choices(TrainConfig, "cuda_graphs")
"""``train.cuda_graphs``' choices (``--cuda-graphs``)."""

DOT_MERGERS = _choices(TrainConfig, "dot_merger")
"""``train.dot_merger``'s choices (``--dot-merger``)."""
LEARN_REPLAYS = _choices(TrainConfig, "learn_replay")
"""``train.learn_replay``'s choices (``--learn-replay``)."""


def add_model_flags(p: argparse.ArgumentParser) -> None:
    for name, choices in MODEL_FLAGS.items():
        p.add_argument("--" + name.replace("_", "-"), default=None, choices=[None, *choices])


def with_model_flags(cfg, a: argparse.Namespace):
    """cfg with the model speed knobs given on the command line (the rest as the variant says)."""
    given = {n: getattr(a, n) for n in MODEL_FLAGS if getattr(a, n)}
    return dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, **given))


def build(cfg, seeds: int, chunk: int, learn: bool = True):
    """(compiled chunk fn, a carry that has left the learning-starts phase, compile seconds).

    learn=False drops the update graph from the step (as the `random` baseline does): the
    step's cost without learning, for ablations."""
    tr = Trainer(cfg, seeds)
    tr.learns = tr.learns and learn
    carry = jax.jit(jax.vmap(tr.init))(seed_keys(range(seeds)))
    fn = compile_options.jit(cfg, lambda c: tr.run_lanes(c, chunk), seeds, donate_argnums=0)
    t0 = time.perf_counter()
    compiled = fn.lower(carry).compile()
    t_compile = time.perf_counter() - t0
    carry, _ = compiled(carry)  # one chunk: fills the replay so updates sample real windows
    carry = carry._replace(step=carry.step + cfg.train.learning_starts)
    return compiled, carry, t_compile


def measure(cfg, seeds: int, chunk: int, repeats: int, trace: str | None = None,
            learn: bool = True) -> dict:
    compiled, carry, t_compile = build(cfg, seeds, chunk, learn)
    carry, logs = compiled(carry)
    jax.block_until_ready(logs)
    ts = []
    for i in range(repeats):
        if trace and i == repeats - 1:
            jax.profiler.start_trace(trace, create_perfetto_trace=True)
        t0 = time.perf_counter()
        carry, logs = compiled(carry)
        jax.block_until_ready((carry, logs))
        ts.append(time.perf_counter() - t0)
        if trace and i == repeats - 1:
            jax.profiler.stop_trace()
    step_s = statistics.median(ts) / chunk
    return dict(seeds=seeds, updates=cfg.train.updates_per_step if learn else 0, samples=cfg.planner.num_samples,
                horizon=cfg.horizon, batch=cfg.train.batch_size, chunk=chunk,
                step_ms=1e3 * step_s, spread_ms=1e3 * (max(ts) - min(ts)) / chunk,
                sps_seed=1.0 / step_s, sps_total=seeds / step_s, compile_s=t_compile,
                finite=bool(np.isfinite(np.asarray(logs.loss)).all()))


def parser(doc: str) -> argparse.ArgumentParser:
    """A benchmark's argument parser, with the config it runs: --variant, --preset, --env."""
    p = argparse.ArgumentParser(description=doc,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--variant", default="collision_nobootstrap")
    p.add_argument("--preset", default="full")
    p.add_argument("--env", default="cluttered_hallway")
    return p


def main(argv=None) -> None:
    p = parser(__doc__)
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 3, 8])
    p.add_argument("--updates", type=int, nargs="+", default=[None],
                   help="updates per step (default: the variant's; 0: no update graph)")
    p.add_argument("--samples", type=int, nargs="+", default=[None],
                   help="planner K (default: the variant's)")
    p.add_argument("--eval-every", type=int, nargs="+", default=[1],
                   help="the eval car drives one step in M (train.eval_every; 1: every step)")
    p.add_argument("--eval-plan", nargs="+", default=[None], choices=EVAL_PLANS,
                   help="how the eval car's plan is launched (train.eval_plan; default: the "
                        "config's)")
    p.add_argument("--cuda-graphs", default=TrainConfig.cuda_graphs, choices=CUDA_GRAPHS,
                   help="how XLA orders a CUDA graph's kernels (train.cuda_graphs)")
    p.add_argument("--dot-merger", default=None, choices=DOT_MERGERS,
                   help="whether XLA joins products sharing an operand (train.dot_merger; "
                        "default: the config's)")
    p.add_argument("--learn-replay", default=None, choices=LEARN_REPLAYS,
                   help="which replay the updates sample (train.learn_replay; default: the "
                        "config's)")
    add_model_flags(p)
    p.add_argument("--chunk", type=int, default=100)
    p.add_argument("--replay-capacity", type=int, default=None,
                   help="transitions the replay holds a car (default: 4 chunks; the CLI's run "
                        "holds the variant's train.replay_capacity)")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--trace", default=None, help="write a profiler trace of one chunk here")
    p.add_argument("--tag", default="", help="label carried into the JSON line")
    a = p.parse_args(argv)
    try:
        base = sized(with_model_flags(presets.apply(a.preset, variants.get(a.variant)), a), a.env,
                     a.chunk, a.replay_capacity)
    except ValueError as e:
        p.error(str(e))  # exit code 2
    dev = jax.devices()[0]
    print(f"device: {dev.device_kind} ({jax.default_backend()}), jax {jax.__version__}, variant "
          f"{a.variant}, H={base.horizon}, batch {base.train.batch_size}, precision "
          f"{base.model.matmul_precision}, lstm_inputs {base.model.lstm_inputs}", flush=True)
    print(f"{'seeds':>5} {'upd':>4} {'K':>6} {'evalM':>5} {'eval plan':>9} {'step ms':>9} "
          f"{'±':>7} {'steps/s/seed':>13} {'step-seeds/s':>13} {'compile s':>10}", flush=True)
    for s, u, k, m, ep in itertools.product(a.seeds, a.updates, a.samples, a.eval_every,
                                            a.eval_plan):
        ep = ep or base.train.eval_plan
        t = dataclasses.replace(base.train, eval_every=m, eval_plan=ep, cuda_graphs=a.cuda_graphs,
                                dot_merger=a.dot_merger or base.train.dot_merger,
                                learn_replay=a.learn_replay or base.train.learn_replay,
                                **({"updates_per_step": u} if u else {}))
        cfg = dataclasses.replace(base, train=t)
        if k is not None:
            cfg = dataclasses.replace(cfg, planner=dataclasses.replace(cfg.planner, num_samples=k))
        r = measure(cfg, s, a.chunk, a.repeats, a.trace, learn=u != 0)
        r.update(tag=a.tag, device=dev.device_kind, variant=a.variant, eval_every=m, eval_plan=ep,
                 cuda_graphs=a.cuda_graphs, dot_merger=cfg.train.dot_merger,
                 learn_replay=cfg.train.learn_replay, replay_capacity=cfg.train.replay_capacity,
                 compile_options=compile_options.for_run(cfg, s),
                 planner_kernel_used=compile_options.planner_kernel(cfg, s),
                 **{n: getattr(cfg.model, n) for n in MODEL_FLAGS})
        print(f"{s:>5} {r['updates']:>4} {r['samples']:>6} {m:>5} {ep:>9} {r['step_ms']:>9.3f} "
              f"{r['spread_ms']:>7.3f} {r['sps_seed']:>13.1f} {r['sps_total']:>13.1f} "
              f"{r['compile_s']:>10.1f}", flush=True)
        print("json: " + json.dumps(r), flush=True)


if __name__ == "__main__":
    main()
