"""Where a training step's time goes: the full scanned Alg. 1 step vs its parts, for S seeds.

    python -m experiments.bench_train --seeds 1 3 8 [--variant collision_nobootstrap] [--samples 4096]
    python -m experiments.bench_train --preset tiny --seeds 1 2        # quick, on CPU

Prints, per seed count: ms per env step of the whole chunk (plan + explore + 2 env steps + store +
``updates_per_step`` updates, scanned) and of each part alone (vmapped over seeds, one jit call
each, so the parts include per-call overhead the fused chunk does not pay), and env-steps/s per
seed and in total. Numbers are medians of ``--repeats`` timed calls after a warm-up.
"""
from __future__ import annotations

import argparse
import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np

from gcgjax import learner, planner, presets, variants
from gcgjax.loop import Trainer, seed_keys


def _time(fn, *args, repeats: int) -> float:
    jax.block_until_ready(fn(*args))  # compile + warm up
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def bench(cfg, num_seeds: int, chunk: int, repeats: int) -> dict:
    tr = Trainer(cfg)
    carry = jax.jit(jax.vmap(tr.init))(seed_keys(range(num_seeds)))
    # Fill the replay with a first chunk so that updates run on real windows.
    run = jax.jit(jax.vmap(lambda c: tr.run_chunk(c, chunk)))
    carry = run(carry)[0]
    carry = carry._replace(step=carry.step + cfg.train.learning_starts)
    t_chunk = _time(lambda c: run(c), carry, repeats=repeats) / chunk

    obs = jnp.stack([carry.car.obs, carry.eval_car.obs], axis=1)  # [S, 2, h, w, F]
    keys = jax.vmap(jax.random.fold_in, (0, None))(carry.key, 1)
    plan = jax.jit(jax.vmap(lambda p, o, k, prev: planner.plan(cfg, tr.graph, p, o, k, prev).action))
    t_plan = _time(plan, carry.train.params, obs, keys, carry.plan, repeats=repeats)

    batch = jax.vmap(lambda b, k: tr.replay.sample(b, k, cfg.train.batch_size, cfg.obs_steps,
                                                   cfg.prioritized))(carry.replay, keys)
    # Whole outputs returned: a jit that returned one counter would let XLA drop the work.
    upd = jax.jit(jax.vmap(lambda s, b, k: learner.update(cfg, s, b, k)))
    t_upd = _time(upd, carry.train, batch, keys, repeats=repeats)

    envstep = jax.jit(jax.vmap(lambda a, b, u: (tr.env.step(a, u), tr.eval_env.step(b, u))))
    act = jnp.zeros((num_seeds, cfg.model.action_dim))
    t_env = _time(envstep, carry.car, carry.eval_car, act, repeats=repeats)
    return dict(seeds=num_seeds, step_ms=1e3 * t_chunk, plan_ms=1e3 * t_plan,
                update_ms=1e3 * t_upd, updates=cfg.train.updates_per_step,
                env_ms=1e3 * t_env, sps_seed=1 / t_chunk, sps_total=num_seeds / t_chunk)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--variant", default="collision_nobootstrap")
    p.add_argument("--preset", default="full")
    p.add_argument("--env", default="cluttered_hallway")
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 3, 8])
    p.add_argument("--samples", type=int, default=None, help="planner K (default: the variant's)")
    p.add_argument("--chunk", type=int, default=100)
    p.add_argument("--repeats", type=int, default=3)
    a = p.parse_args(argv)
    cfg = presets.apply(a.preset, variants.get(a.variant))
    cfg = dataclasses.replace(cfg, train=dataclasses.replace(
        cfg.train, env=a.env, replay_capacity=4 * a.chunk, chunk_steps=a.chunk))
    if a.samples:
        cfg = dataclasses.replace(cfg, planner=dataclasses.replace(cfg.planner,
                                                                   num_samples=a.samples))
    dev = jax.devices()[0]
    print(f"device: {dev.device_kind} ({jax.default_backend()}), jax {jax.__version__}, "
          f"variant {a.variant}, K={cfg.planner.num_samples}, H={cfg.horizon}, "
          f"batch {cfg.train.batch_size}, {cfg.train.updates_per_step} updates/step, "
          f"precision {cfg.model.matmul_precision}")
    print(f"{'seeds':>5} {'step ms':>9} {'plan ms':>9} {'update ms':>10} {'env ms':>8} "
          f"{'steps/s/seed':>13} {'steps/s total':>14}")
    for s in a.seeds:
        r = bench(cfg, s, a.chunk, a.repeats)
        print(f"{r['seeds']:>5} {r['step_ms']:>9.3f} {r['plan_ms']:>9.3f} {r['update_ms']:>10.3f} "
              f"{r['env_ms']:>8.3f} {r['sps_seed']:>13.1f} {r['sps_total']:>14.1f}", flush=True)


if __name__ == "__main__":
    main()
