"""Fast paths compute what the plain code computes (issue: the full step ~5x faster, same numbers).

Each test writes the plain version out here, independently of the optimised code, and compares.
"""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from gcgjax import learner, presets, variants
from gcgjax.loop import Trainer, seed_keys


def _tiny(name="collision_nobootstrap", **train):
    cfg = presets.tiny(variants.get(name))
    train = {"learning_starts": 0, **train}
    t = dataclasses.replace(cfg.train, env="empty_hallway", updates_per_step=3,
                            replay_capacity=64, **train)
    return dataclasses.replace(cfg, train=t)


def _plain_learn(tr: Trainer, c, replay, key):
    """The updates of one step as first written: sample, update, select — one at a time."""
    cfg, t = tr.cfg, tr.cfg.train
    gate = (c.step >= t.learning_starts) & tr.replay.can_sample(replay)
    train, losses = c.train, []
    for k in jax.random.split(key, t.updates_per_step):
        k_sample, k_update = jax.random.split(k)
        batch = tr.replay.sample(replay, k_sample, t.batch_size, cfg.obs_steps, cfg.prioritized)
        new, m = learner.update(cfg, train, batch, k_update)
        train = jax.tree.map(lambda a, b: jnp.where(gate, a, b), new, train)
        losses.append(m["loss"])
    train = learner.follow_target(cfg, train, (c.step + 1) % t.target_update_every == 0)
    return train, jnp.where(gate, jnp.mean(jnp.stack(losses)), 0.0)


def _filled_carry(tr: Trainer, steps: int):
    """A carry of ``tr``'s config whose replay holds ``steps`` transitions, driven by the random
    policy: the same carry (the policy adds no state), without compiling the planner and the
    learner into the fill. What is compared below only reads the replay and the train state."""
    filler = Trainer(tr.cfg.replace(policy="random"))
    carry = jax.jit(filler.init)(seed_keys([3])[0])
    carry, _ = jax.jit(lambda c: filler.run_chunk(c, steps))(carry)
    assert int(tr.replay.can_sample(carry.replay)) and int(carry.replay.crash.sum()) > 0
    return carry


def test_batched_sampling_and_unrolled_updates_equal_one_at_a_time():
    for name in ("collision_nobootstrap", "dql"):
        tr = Trainer(_tiny(name))
        c = _filled_carry(tr, 40)
        key = jax.random.PRNGKey(7)
        fast, gate, ms = jax.jit(tr.learn)(c, c.replay, key)
        loss = ms["loss"]
        plain, plain_loss = jax.jit(lambda c, r, k: _plain_learn(tr, c, r, k))(c, c.replay, key)
        assert bool(gate)
        np.testing.assert_allclose(float(loss), float(plain_loss), rtol=1e-5)
        for a, b in zip(jax.tree.leaves(fast.params), jax.tree.leaves(plain.params)):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-7)
        # and the updates did something (the comparison is not between two no-ops)
        moved = max(float(jnp.max(jnp.abs(a - b))) for a, b in
                    zip(jax.tree.leaves(fast.params), jax.tree.leaves(c.train.params)))
        assert moved > 0


def test_gate_closed_leaves_the_state_unchanged():
    tr = Trainer(_tiny(learning_starts=10**6))
    c = _filled_carry(tr, 40)
    fast, gate, ms = jax.jit(tr.learn)(c, c.replay, jax.random.PRNGKey(1))
    assert not bool(gate) and float(ms["loss"]) == 0.0
    for a, b in zip(jax.tree.leaves(fast.params), jax.tree.leaves(c.train.params)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_updates_through_the_lstm_kernels_equal_the_array_ops():
    """model.lstm_kernel="pallas" (the training unroll as two fused kernels; interpret mode here):
    one step's updates give the array ops' parameters and loss to rounding."""
    cfg = _tiny("collision_nobootstrap")
    trs = [Trainer(cfg.replace(model=dataclasses.replace(cfg.model, lstm_kernel=k)))
           for k in ("xla", "pallas")]
    c = _filled_carry(trs[0], 40)
    key = jax.random.PRNGKey(11)
    uses = [str(jax.make_jaxpr(tr.learn)(c, c.replay, key)).count("pallas_call") for tr in trs]
    assert uses[0] == 0 and uses[1] >= 2, uses  # the kernels' forward and backward
    (a, _, ma), (b, _, mb) = (jax.jit(tr.learn)(c, c.replay, key) for tr in trs)
    np.testing.assert_allclose(float(ma["loss"]), float(mb["loss"]), rtol=1e-5)
    for x, y in zip(jax.tree.leaves(a.params), jax.tree.leaves(b.params)):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-5, atol=1e-6)
