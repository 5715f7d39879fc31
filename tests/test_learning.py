"""Learning-threshold test: a short run of the paper's method beats the random policy.

Empty hallway, lifelong training, fixed seeds; the metric is the eval car's distance before a crash
(reset-mode world, greedy) per episode over the second half of the run.
"""
import dataclasses

import jax
import numpy as np
import pytest

from gcgjax import presets, variants
from gcgjax.driver import Runner

pytestmark = pytest.mark.slow  # two 1,500-step runs of four seeds (about 2 minutes on 2 cores)

STEPS, CHUNK, SEEDS = 1500, 750, [0, 1, 2, 3]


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
    out = []
    for s in range(len(SEEDS)):  # metres per ended episode; a good car ends few, so the episode
        d = logs.eval_ep_distance[s]  # still running at the end counts with its distance so far
        partial = 0.0 if done[s, -1] else float(d[-1])
        out.append((d[done[s]].sum() + partial) / max(int(done[s].sum()), 1))
    return np.array(out)


def test_collision_nobootstrap_beats_random():
    learned, rand = _eval_distance("collision_nobootstrap"), _eval_distance("random")
    # At 1,500 steps single seeds still vary a lot (a probe of this setting gave 6-59 m a seed
    # for the method, 6-9 m for random), so the test reads the seeds together: the mean at least
    # twice random's, and the median seed better than random's best seed.
    assert learned.mean() > 2.0 * rand.mean(), (learned, rand)
    assert np.median(learned) > rand.max(), (learned, rand)
