"""Learning-threshold test: a short run of the paper's method beats the random policy.

Empty hallway, lifelong training, fixed seeds; the metric is the eval car's distance before a crash
(reset-mode world, greedy, current params) over the second half of the run.
"""
import dataclasses

import jax
import numpy as np

from gcgjax import presets, variants
from gcgjax.driver import Runner

STEPS, CHUNK, SEEDS = 1500, 750, [0, 1]


def _eval_distance(variant: str) -> np.ndarray:
    cfg = presets.tiny(variants.get(variant))
    cfg = dataclasses.replace(cfg, train=dataclasses.replace(
        cfg.train, env="empty_hallway", total_steps=STEPS, replay_capacity=STEPS + 1,
        chunk_steps=CHUNK))
    runner = Runner(cfg, SEEDS)
    carry = runner.init()
    carry, _ = runner.chunk(carry, CHUNK)  # first half: mostly exploration
    carry, logs = runner.chunk(carry, CHUNK)
    logs = jax.device_get(logs)
    done = logs.eval_done.astype(bool)
    assert done.sum(axis=1).min() >= 3, "too few eval episodes to compare"
    return np.array([logs.eval_ep_distance[s][done[s]].mean() for s in range(len(SEEDS))])


def test_collision_nobootstrap_beats_random():
    learned, rand = _eval_distance("collision_nobootstrap"), _eval_distance("random")
    # A 2,000-step probe of this setting gave 16-27 m a seed for the method, 7-9 m for random.
    assert learned.mean() > 1.5 * rand.mean(), (learned, rand)
    assert learned.min() > rand.max(), (learned, rand)
