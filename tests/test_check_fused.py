"""The agreement check's tools (experiments/check_fused.py): the TF32 emulation against numpy
rounding by hand, and the agreement measures on J arrays whose answers are known."""
import jax
import jax.numpy as jnp
import numpy as np

from experiments.check_fused import agreement, tf32, with_tf32_dots


def _tf32_numpy(x):
    """Round-to-nearest-even to 10 mantissa bits, by float64 arithmetic on the exponent."""
    x = np.asarray(x, np.float64)
    e = np.floor(np.log2(np.abs(x)))
    step = 2.0 ** (e - 10)
    return np.round(x / step) * step  # np.round: halves to even


def test_tf32_rounds_like_float64_arithmetic():
    x = np.random.default_rng(0).normal(size=10000).astype(np.float32)
    x[:3] = [1 + 2 ** -11, 1 + 3 * 2 ** -11, -(1 + 2 ** -11)]  # ties: to even, both ways
    got = np.asarray(tf32(jnp.asarray(x)))
    np.testing.assert_array_equal(got, _tf32_numpy(x).astype(np.float32))
    assert got[0] == 1.0 and got[1] == 1 + 2 ** -9 and got[2] == -1.0
    assert tf32(jnp.ones(3, jnp.int32)).dtype == jnp.int32


def test_products_inside_jit_and_custom_vjp_get_tf32_operands():
    rng = np.random.default_rng(1)
    a, b, c = (rng.normal(size=s).astype(np.float32) for s in ((8, 16), (16, 4), (4, 5)))

    @jax.custom_vjp
    def inner(x, w):
        return jnp.tanh(x) @ w
    inner.defvjp(lambda x, w: (inner(x, w), (x, w)), lambda r, g: (g, g))

    fn = lambda a, b, c: inner(jax.jit(jnp.matmul)(a, b), c)
    got = np.asarray(jax.jit(with_tf32_dots(fn))(a, b, c))
    ab = _tf32_numpy(a) @ _tf32_numpy(b)
    want = _tf32_numpy(np.tanh(ab.astype(np.float32))) @ _tf32_numpy(c)
    np.testing.assert_allclose(got, want, rtol=2e-5, atol=2e-5)
    assert np.abs(got - np.asarray(fn(a, b, c))).max() > 1e-4  # and it differs from f32


def test_agreement_of_known_j():
    j_ref = np.array([[0.0, 1.0, 2.0, 3.0], [3.0, 2.0, 1.0, 0.0]])
    same, rmin, rmean, lost = agreement(j_ref, j_ref)
    assert (same, rmin, rmean, lost) == (1.0, 1.0, 1.0, 0.0)
    swapped = j_ref[:, [0, 1, 3, 2]]  # row 0's best moves to index 2; row 1's stays at 0
    same, rmin, rmean, lost = agreement(swapped, j_ref)
    assert same == 0.5
    assert np.isclose(rmin, 0.8) and np.isclose(rmean, 0.8)  # 1 - 6 * 2 / (4 * 15): one swap
    assert np.isclose(lost, 1.0 / j_ref[0].std())


def test_bf16_products_emulation_is_the_planner_rollout_in_f32():
    """experiments.check_bf16_products computes the graph's planner outputs (the array-op path,
    f32 on a CPU) when no product is rounded, and rounding one product's operands moves them."""
    import dataclasses

    from experiments.check_bf16_products import FORMS, rollout
    from experiments.check_fused import noisy_params
    from gcgjax import variants
    from gcgjax.graph import Graph

    base = variants.get("collision_nobootstrap")
    cfg = dataclasses.replace(base, model=dataclasses.replace(
        base.model, planner_kernel="xla", planner_inputs="direct", matmul_precision="highest"))
    graph = Graph(cfg)
    params = noisy_params(graph)  # every term non-zero
    z = jax.random.normal(jax.random.key(1), (2, 2 * cfg.model.lstm_units))
    acts = jax.random.uniform(jax.random.key(2), (2, 64, cfg.horizon, 1), minval=-1, maxval=1)
    want = np.asarray(graph.rollout(params, z, acts))
    got = np.asarray(rollout(cfg, params, z, acts, FORMS["f32"]))
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
    low = np.asarray(rollout(cfg, params, z, acts, FORMS["wx_bf16"]))
    assert np.abs(low - want).max() > 1e-5
