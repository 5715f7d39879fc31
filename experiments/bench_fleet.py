"""Fleet throughput: transitions/s into the learner and parameter staleness for 1, 4, 16 cars.

    PYTHONPATH=$PWD python -m experiments.bench_fleet [--actors 1 4 16] [--seconds 20] [--tiny-graph]

One local Ray instance per fleet size; async learner (one update round per transition at most,
publishing every --publish-every rounds), free-running cars. After every car's first chunk has
arrived (compiles done) it measures for --seconds: transitions/s received, update rounds/s, and
staleness = publishes between the version a chunk was driven with and the learner's newest when
it arrived. Prints a markdown table. A benchmark, not a test: nothing is asserted.
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import time

import numpy as np


def config(tiny_graph: bool):
    from gcgjax import presets, variants
    from gcgjax.config import ModelConfig
    cfg = presets.tiny(variants.get("collision_nobootstrap"))
    cfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, env="empty_hallway",
                                                             replay_capacity=20_000,
                                                             checkpoint_every=10**9))
    if tiny_graph:  # toy widths, H=4: measures the fleet's plumbing, not the graph's FLOPs
        cfg = dataclasses.replace(cfg, horizon=4, model=ModelConfig(
            conv_channels=(4, 4, 4), obs_fc=(16,), action_fc=(8, 8), lstm_units=8, head_fc=(8,)))
    return cfg


def measure(cfg, n: int, seconds: float, chunk: int, publish_every: int) -> dict:
    import ray

    from gcgjax.fleet import cluster
    ray.init(num_cpus=n + 1, include_dashboard=False, log_to_driver=False)
    try:
        learner = cluster.start_learner(cfg, n, chunk, None, publish_every=publish_every,
                                        name="bench-learner")
        cars = [cluster.start_car(cfg, i, chunk, name="bench-learner") for i in range(n)]
        for c in cars:
            c.run.remote()
        while len({a for a, _ in ray.get(learner.stats.remote())["received"]}) < n:
            time.sleep(0.5)
        s0, t0 = ray.get(learner.stats.remote()), time.perf_counter()
        time.sleep(seconds)
        s1, t1 = ray.get(learner.stats.remote()), time.perf_counter()
        new = s1["staleness_n"] - s0["staleness_n"]  # chunks received while measuring
        st = np.asarray(s1["staleness"][len(s1["staleness"]) - new:] if new else [], float)
        for c in cars:
            c.stop.remote()
        return dict(actors=n, transitions_s=(s1["steps"] - s0["steps"]) / (t1 - t0),
                    rounds_s=(s1["rounds"] - s0["rounds"]) / (t1 - t0),
                    stale_mean=st.mean() if st.size else float("nan"),
                    stale_p90=np.percentile(st, 90) if st.size else float("nan"),
                    stale_max=st.max() if st.size else float("nan"), chunks=st.size)
    finally:
        ray.shutdown()


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments.bench_fleet", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--actors", type=int, nargs="+", default=[1, 4, 16])
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("--chunk", type=int, default=25)
    p.add_argument("--publish-every", type=int, default=10)
    p.add_argument("--tiny-graph", action="store_true")
    a = p.parse_args(argv)
    import jax
    cfg = config(a.tiny_graph)
    print(f"fleet benchmark: {os.cpu_count()} CPU core(s), backend {jax.default_backend()}, "
          f"graph {'toy (H=4)' if a.tiny_graph else 'tiny preset (H=16, K=32, B=8)'}, chunk "
          f"{a.chunk}, publish every {a.publish_every} rounds, {a.seconds:.0f} s per size\n")
    print("| cars | transitions/s into learner | update rounds/s | staleness mean | p90 | max "
          "| chunks |")
    print("|---:|---:|---:|---:|---:|---:|---:|")
    for n in a.actors:
        r = measure(cfg, n, a.seconds, a.chunk, a.publish_every)
        print(f"| {r['actors']} | {r['transitions_s']:.1f} | {r['rounds_s']:.1f} | "
              f"{r['stale_mean']:.2f} | {r['stale_p90']:.1f} | {r['stale_max']:.0f} | "
              f"{r['chunks']} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
