"""Shared pieces of the fast-path tests: parameters with no trivially-zero term, and the plans a
config makes on fixed observations and keys (compare a fast path's with the plain one's)."""
import jax
import jax.numpy as jnp
import numpy as np

from gcgjax import planner
from gcgjax.graph import Graph


def perturbed_params(cfg, key=0):
    """Initial params with every bias / MI coefficient perturbed, so no term is trivially 0 (and
    the action branch's kinks fall inside [-1, 1])."""
    p = Graph(cfg).init(jax.random.key(key))
    leaves, tree = jax.tree.flatten(p)
    keys = jax.random.split(jax.random.key(key + 1), len(leaves))
    return jax.tree.unflatten(tree, [x + 0.2 * jax.random.normal(k, x.shape)
                                     for x, k in zip(leaves, keys)])


def assert_same_plans(fast, plain, what="sequence"):
    """The fast path's config plans what the plain one does on perturbed params: the same best
    ``what`` ("sequence" or "action") exactly, and J to rounding."""
    params = perturbed_params(fast)
    i = {"sequence": 0, "action": 1}[what]
    got, want = plans(fast, params), plans(plain, params)
    np.testing.assert_array_equal(got[i], want[i])
    np.testing.assert_allclose(got[2], want[2], rtol=1e-5)


def plans(cfg, params):
    """(sequence, first action, J) as numpy: 2 keys vmapped, 3 fixed random observations each."""
    obs = jax.random.randint(jax.random.key(5), (3, 36, 64, 4), 0, 256).astype(jnp.uint8)
    seeds = jax.random.split(jax.random.key(6), 2)
    r = jax.jit(jax.vmap(lambda k: planner.plan(cfg, Graph(cfg), params, obs, k)))(seeds)
    return np.asarray(r.sequence), np.asarray(r.action), np.asarray(r.value)
