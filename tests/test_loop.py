"""Every named variant (and CEM) builds a Trainer whose Alg. 1 step traces with fixed shapes."""
import dataclasses

import jax
import pytest

from gcgjax import presets, variants
from gcgjax.loop import Trainer, seed_keys

CASES = [(v, "random_shooting") for v in variants.VARIANTS] + [("collision_nobootstrap", "cem")]


@pytest.mark.parametrize("variant,planner", CASES)
def test_step_traces_and_keeps_the_carry_shape(variant, planner):
    cfg = presets.tiny(variants.get(variant))
    cfg = dataclasses.replace(cfg, planner=dataclasses.replace(cfg.planner, kind=planner),
                              train=dataclasses.replace(cfg.train, env="empty_hallway"))
    tr = Trainer(cfg)
    carry = jax.eval_shape(tr.init, seed_keys([0])[0])
    after, log = jax.eval_shape(tr.step, carry)  # traces everything; compiles nothing
    assert jax.tree.structure(after) == jax.tree.structure(carry)
    assert all(a.shape == b.shape and a.dtype == b.dtype
               for a, b in zip(jax.tree.leaves(after), jax.tree.leaves(carry)))
    assert all(x.shape == () for x in log)
