"""Train state, update step, target updates; seeds under vmap equal seeds one by one."""
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from gcgjax import learner as L
from gcgjax.batch import Batch
from gcgjax.config import OptimConfig, PlannerConfig
from test_graph import fake_params, init_state, tiny


def state_for(cfg, seed=0):
    p = fake_params(cfg, seed)
    return L.TrainState(params=p, target_params=p, opt_state=L.init_opt_state(cfg, p),
                        n_updates=jnp.zeros((), jnp.int32), target_ready=jnp.zeros((), bool))


def batch_for(cfg, b=4, key=0):
    n, t = cfg.label_steps, cfg.obs_steps
    k = jax.random.split(jax.random.key(key), 3)
    done = jnp.zeros((b, n)).at[0, n // 2].set(1.0).at[1, 1].set(1.0)
    crash = jnp.zeros((b, n)).at[0, n // 2].set(1.0)
    return Batch(obs=jax.random.randint(k[0], (b, t, 36, 64, 4), 0, 256).astype(jnp.uint8),
                 actions=jax.random.uniform(k[1], (b, cfg.horizon, 1), minval=-1, maxval=1),
                 rewards=jnp.where(crash > 0, 0.0, 2.0), crash=crash, done=done)


def stack(*trees):
    return jax.tree.map(lambda *x: jnp.stack(x), *trees)


def test_init():
    s = init_state(0)  # jit(L.init) of a tiny config, shared with test_graph
    assert int(s.n_updates) == 0 and not bool(s.target_ready)
    assert jax.tree.leaves(s.opt_state)[1].shape == (sum(x.size for x in jax.tree.leaves(s.params)),)
    jax.tree.map(np.testing.assert_array_equal, s.params, s.target_params)


def test_update_reduces_loss_on_a_fixed_batch():
    cfg = tiny(optim=OptimConfig(lr=3e-3))
    state, batch = state_for(cfg), batch_for(cfg)
    step = jax.jit(partial(L.update, cfg))
    losses = []
    for i in range(15):
        state, m = step(state, batch, jax.random.key(i))
        losses.append(float(m["loss"]))
        assert np.isfinite(m["grad_norm"]) and float(m["grad_norm"]) > 0
    assert int(state.n_updates) == 15
    assert losses[-1] < 0.7 * losses[0], losses
    # the target network did not move
    jax.tree.map(np.testing.assert_array_equal, state.target_params, state_for(cfg).params)


def test_vmapped_update_equals_one_by_one():
    cfg = tiny(output="value", loss="mse", bootstrap=True,
               planner=PlannerConfig(target_samples=4)).replace(horizon=2)
    states = stack(*[L.update_target(state_for(cfg, s)) for s in range(3)])
    batches = stack(*[batch_for(cfg, key=s) for s in range(3)])
    keys = jax.random.split(jax.random.key(7), 3)
    new, m = jax.jit(jax.vmap(partial(L.update, cfg)))(states, batches, keys)
    one = jax.jit(partial(L.update, cfg))
    for s in range(3):
        pick = lambda t: jax.tree.map(lambda x: x[s], t)  # noqa: E731
        st, ms = one(pick(states), pick(batches), keys[s])
        np.testing.assert_allclose(m["loss"][s], ms["loss"], rtol=1e-5)
        jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6),
                     pick(new.params), st.params)
    assert len(set(np.asarray(m["loss"]).round(6).tolist())) == 3   # seeds differ


def test_target_updates_select_per_seed():
    cfg = tiny()
    s0 = state_for(cfg, 0)
    moved = s0._replace(params=fake_params(cfg, 1))
    u = L.update_target(moved)
    assert bool(u.target_ready)
    jax.tree.map(np.testing.assert_array_equal, u.target_params, moved.params)
    states = stack(moved, moved, moved)
    out = jax.jit(jax.vmap(L.maybe_update_target))(states, jnp.array([True, False, True]))
    np.testing.assert_array_equal(out.target_ready, [True, False, True])
    for s, want in ((0, moved.params), (1, s0.params), (2, moved.params)):
        jax.tree.map(np.testing.assert_array_equal,
                     jax.tree.map(lambda x: x[s], out.target_params), want)
    # once ready, a later "no" keeps it ready
    again = L.maybe_update_target(u, jnp.array(False))
    assert bool(again.target_ready)


def test_the_target_follows_only_where_the_config_bootstraps():
    cfg = tiny()
    moved = state_for(cfg, 0)._replace(params=fake_params(cfg, 1))
    boot, plain = cfg.replace(bootstrap=True), cfg.replace(bootstrap=False)
    u = L.follow_target(boot, moved, jnp.array(True))
    assert bool(u.target_ready)
    jax.tree.map(np.testing.assert_array_equal, u.target_params, moved.params)
    assert L.follow_target(plain, moved, jnp.array(True)) is moved  # nothing reads its target


def _toy_params():
    return {"dense": {"kernel": jnp.array([3.0, 4.0]), "bias": jnp.array([1.0, 1.0])},
            "lstm": {"alpha": jnp.array([2.0])}}


def test_decay_on_kernels_and_per_tensor_clip_by_hand():
    """Reference optimiser: g + wd * W on weight matrices only, then each tensor clipped to norm 10."""
    p = _toy_params()
    flat, unravel = ravel_pytree(p)
    g = {"dense": {"kernel": jnp.array([6.0, 8.0]), "bias": jnp.array([0.3, 0.4])},
         "lstm": {"alpha": jnp.array([20.0])}}
    cfg = tiny(optim=OptimConfig(weight_decay=0.5, clip_norm=10.0))
    tx = L.decay_and_clip(cfg, p)
    out, _ = tx.update(ravel_pytree(g)[0], tx.init(flat), flat)
    out = unravel(out)
    # kernel: [6, 8] + 0.5 * [3, 4] = [7.5, 10], norm 12.5 -> scaled to norm 10: [6, 8]
    np.testing.assert_allclose(out["dense"]["kernel"], [6.0, 8.0], rtol=1e-6)
    # bias: no decay, norm 0.5 < 10 -> unchanged; alpha: no decay, norm 20 -> 10
    np.testing.assert_allclose(out["dense"]["bias"], [0.3, 0.4], rtol=1e-6)
    np.testing.assert_allclose(out["lstm"]["alpha"], [10.0], rtol=1e-6)


def test_decay_on_all_and_global_clip_by_hand():
    p = _toy_params()
    flat, unravel = ravel_pytree(p)
    g = {"dense": {"kernel": jnp.array([6.0, 8.0]), "bias": jnp.array([0.3, 0.4])},
         "lstm": {"alpha": jnp.array([20.0])}}
    cfg = tiny(optim=OptimConfig(weight_decay=0.5, clip_norm=10.0, clip="global", decay_on="all"))
    tx = L.decay_and_clip(cfg, p)
    out = unravel(tx.update(ravel_pytree(g)[0], tx.init(flat), flat)[0])
    d = {"kernel": np.array([7.5, 10.0]), "bias": np.array([0.8, 0.9]), "alpha": np.array([21.0])}
    scale = 10.0 / np.sqrt(sum((v ** 2).sum() for v in d.values()))
    np.testing.assert_allclose(out["dense"]["kernel"], d["kernel"] * scale, rtol=1e-6)
    np.testing.assert_allclose(out["dense"]["bias"], d["bias"] * scale, rtol=1e-6)
    np.testing.assert_allclose(out["lstm"]["alpha"], d["alpha"] * scale, rtol=1e-6)


def test_decay_mask_covers_exactly_the_weight_matrices():
    cfg = tiny()
    p = fake_params(cfg)
    _, mask = L._leaf_layout(p)
    flat = ravel_pytree(jax.tree_util.tree_map_with_path(
        lambda path, x: jnp.full(x.shape, float(path[-1].key in ("kernel", "W", "U"))), p))[0]
    np.testing.assert_array_equal(mask, flat)
    assert 0 < mask.mean() < 1


def test_per_tensor_clip_on_a_real_param_tree_clips_each_leaf_on_its_own():
    """Every leaf of the graph's params: its clipped gradient equals numpy's per-leaf
    g * c / max(||g||, c) (some leaves above the clip norm, some below)."""
    cfg = tiny(optim=OptimConfig(weight_decay=0.0, clip_norm=1.0))
    p = fake_params(cfg)
    leaves, tree = jax.tree.flatten(p)
    ks = jax.random.split(jax.random.key(3), len(leaves))
    g = jax.tree.unflatten(tree, [jax.random.normal(k, x.shape) * (0.01 if i % 2 else 1.0)
                                  for i, (x, k) in enumerate(zip(leaves, ks))])
    flat, unravel = ravel_pytree(p)
    tx = L.decay_and_clip(cfg, p)
    out = unravel(tx.update(ravel_pytree(g)[0], tx.init(flat), flat)[0])
    clipped = 0
    for got, want in zip(jax.tree.leaves(out), jax.tree.leaves(g)):
        w = np.asarray(want, np.float64)
        n = np.sqrt((w ** 2).sum())
        clipped += n > 1.0
        np.testing.assert_allclose(np.asarray(got), w / max(n, 1.0), rtol=1e-5, atol=1e-7)
    assert 0 < clipped < len(leaves)


def test_per_segment_clip_reads_segments_longer_than_a_block_whole():
    """Segments of 1, 5, 7 and 12 elements read as rows of 4 (a segment's last row padded): each
    segment is scaled by c / max(||g_segment||, c) as numpy computes it, and a segment that
    fits the norm is unchanged."""
    sizes = [1, 5, 7, 12]
    ids = np.repeat(np.arange(len(sizes)), sizes).astype(np.int32)
    g = np.random.default_rng(0).normal(size=ids.size).astype(np.float32)
    g[ids == 2] *= 0.01                                    # under the clip norm
    tx = L.clip_per_segment(1.0, ids, block=4)
    got = np.asarray(tx.update(jnp.asarray(g), tx.init(jnp.asarray(g)))[0])
    for s in range(len(sizes)):
        w = g[ids == s].astype(np.float64)
        np.testing.assert_allclose(got[ids == s], w / max(np.linalg.norm(w), 1.0), rtol=1e-6)
    np.testing.assert_array_equal(got[ids == 2], g[ids == 2])


def test_leafwise_step_equals_the_flat_optax_chain_over_steps():
    """The per-tensor path (``update``'s leaf-by-leaf decay, clip and Adam) against the flat
    optax chain of ``optimizer`` on the same gradients: same params and moments to rounding,
    over three steps (Adam's bias corrections move), with a clip that bites."""
    for decay_on in ("kernels", "all"):
        cfg = tiny(optim=OptimConfig(lr=3e-3, clip_norm=0.05, weight_decay=0.1,
                                     decay_on=decay_on))
        assert cfg.optim.clip == "per_tensor"
        state = state_for(cfg)
        flat, unravel = ravel_pytree(state.params)
        opt, opt_state = L.optimizer(cfg, state.params), state.opt_state
        leafwise = jax.jit(partial(L._leafwise_step, cfg))  # one wrapper: traced once
        for i in range(3):
            grads = jax.grad(lambda p, i=i: L.loss_fn(cfg, p, p, state.target_ready,
                                                      batch_for(cfg, key=i),
                                                      jax.random.key(i))[0])(state.params)
            assert max(float(jnp.linalg.norm(g)) for g in jax.tree.leaves(grads)) > 0.05
            upd, opt_state = opt.update(ravel_pytree(grads)[0], opt_state, flat)
            flat = flat + upd
            params, leaf_state = leafwise(state.params, grads, state.opt_state)
            np.testing.assert_allclose(ravel_pytree(params)[0], flat, rtol=1e-6, atol=1e-7)
            jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-9),
                         leaf_state, opt_state)
            state = state._replace(params=unravel(flat), opt_state=opt_state)
