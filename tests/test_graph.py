"""The navigation graph: shapes, einsum convs, shared encoder, increasing outputs, value Q_h."""
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gcgjax import learner
from gcgjax.config import Config, ModelConfig
from gcgjax.graph import (GCGNet, Graph, conv_patches_einsum, increasing_logits, increasing_sum,
                          _mi_step)

TINY = ModelConfig(conv_channels=(4, 8, 8), obs_fc=(16,), lstm_units=8, action_fc=(8, 8),
                   head_fc=(8,))


def tiny(**kw) -> Config:
    return Config(model=TINY, horizon=4, **kw)


_PARAMS = {}
_INIT = jax.jit(partial(learner.init, tiny(output="value", loss="mse")))


def init_state(seed: int = 0):
    """``learner.init`` of the tiny value config (its params are a superset of the collision
    model's), compiled once: threefry-heavy inits take seconds to compile on CPU, so tests
    (here and in test_learner) share it."""
    if seed not in _PARAMS:
        _PARAMS[seed] = _INIT(jax.random.key(seed))
    return _PARAMS[seed]


def params_for(seed: int = 0) -> dict:
    """Xavier-initialised tiny params (see ``init_state``)."""
    return init_state(seed).params


def fake_params(cfg: Config, seed: int = 0) -> dict:
    """Deterministic, RNG-free params of the right shapes (cheap: no threefry to compile).

    Weights ~ scaled sines (distinct per seed and leaf), biases small, MI-LSTM gains near their
    init means. Used where a test needs *some* params, not Xavier ones."""
    shapes = jax.eval_shape(Graph(cfg).init, jax.random.key(0))
    leaves, tree = jax.tree.flatten_with_path(shapes)
    out = []
    for i, (path, x) in enumerate(leaves):
        name = str(path[-1])
        t = np.sin(np.arange(x.size, dtype=np.float64) * (0.7 + 0.1 * seed) + i + 3 * seed)
        t = t.reshape(x.shape)
        if "alpha" in name:
            t = 1.0 + 0.1 * t
        elif "beta" in name:
            t = 0.5 + 0.1 * t
        elif "bias" in name:
            t = 0.05 * t
        else:
            t = t * np.sqrt(3.0 / (x.shape[-2] if x.ndim > 1 else 1)) * (
                1.0 if x.ndim == 2 else np.sqrt(1.0 / np.prod(x.shape[:-2])))
        out.append(jnp.asarray(t, jnp.float32))
    return jax.tree.unflatten(tree, out)


def inputs(b=2, k=3, h=4, key=0):
    k1, k2 = jax.random.split(jax.random.key(key))
    obs = jax.random.randint(k1, (b, 36, 64, 4), 0, 256).astype(jnp.uint8)
    act = jax.random.uniform(k2, (b, k, h, 1), minval=-1, maxval=1)
    return obs, act


def test_full_size_shapes():
    p = jax.eval_shape(Graph(Config()).init, jax.random.key(0))["params"]
    assert p["convs_0"]["kernel"].shape == (8, 8, 4, 32)
    assert p["convs_2"]["kernel"].shape == (3, 3, 64, 64)
    assert p["obs_fc"]["Dense_0"]["kernel"].shape == (5 * 8 * 64, 256)   # 5x8x64 after convs
    assert p["obs_fc"]["Dense_1"]["kernel"].shape == (256, 128)
    assert p["lstm"]["U"].shape == (64, 256) and p["lstm"]["W"].shape == (128, 256)
    assert p["head"]["Dense_0"]["kernel"].shape == (64, 16)
    assert p["action_fc"]["Dense_1"]["kernel"].shape == (16, 128)
    assert "value_head" not in p


def test_init_distributions():
    p = params_for(0)["params"]
    np.testing.assert_allclose(p["lstm"]["alpha"].mean(), 1.0, atol=0.08)
    np.testing.assert_allclose(p["lstm"]["beta1"].mean(), 0.5, atol=0.08)
    assert 0.05 < float(p["lstm"]["beta2"].std()) < 0.15
    assert float(jnp.abs(p["obs_fc"]["Dense_0"]["bias"]).max()) == 0.0
    w = p["obs_fc"]["Dense_0"]["kernel"]                 # Xavier uniform: sqrt(6/(fan_in+out))
    lim = np.sqrt(6 / (w.shape[0] + w.shape[1]))
    assert float(jnp.abs(w).max()) <= lim and float(jnp.abs(w).max()) > 0.9 * lim


# conv1 and conv2 of the real graph (space-to-depth path), and the generic strided path; conv3
# (3x3 s1) is covered by test_lax_and_einsum_graphs_agree.
@pytest.mark.parametrize("k, s, hw, c", [(8, 4, (36, 64), 4), (4, 2, (9, 16), 3), (3, 2, (7, 9), 2)])
def test_einsum_conv_equals_lax_conv(k, s, hw, c):
    x = jax.random.normal(jax.random.key(1), (2,) + hw + (c,))
    w = jax.random.normal(jax.random.key(2), (k, k, c, 5))
    hi = jax.lax.Precision.HIGHEST
    ref = jax.lax.conv_general_dilated(x, w, (s, s), "SAME",
                                       dimension_numbers=("NHWC", "HWIO", "NHWC"), precision=hi)
    got = jax.jit(conv_patches_einsum, static_argnums=(2, 3))(x, w, s, hi)
    assert got.shape == ref.shape
    np.testing.assert_allclose(got, ref, rtol=1e-5, atol=1e-4)


def test_einsum_conv_of_bf16_patches_equals_f32():
    """The encoder's first conv takes its image as bf16 (obs - 127.5, exact): the same conv as the
    f32 image's, the patches converted inside the GEMM."""
    obs = jax.random.randint(jax.random.key(3), (2, 36, 64, 4), 0, 256).astype(jnp.uint8)
    x16 = obs.astype(jnp.bfloat16) - jnp.bfloat16(127.5)
    x32 = obs.astype(jnp.float32) - 127.5
    assert np.array_equal(np.asarray(x16, np.float32), np.asarray(x32))   # exact in bf16
    w = jax.random.normal(jax.random.key(4), (8, 8, 4, 5))
    hi = jax.lax.Precision.HIGHEST
    got = jax.jit(conv_patches_einsum, static_argnums=(2, 3))(x16, w, 4, hi)
    ref = jax.lax.conv_general_dilated(x32, w, (4, 4), "SAME",
                                       dimension_numbers=("NHWC", "HWIO", "NHWC"), precision=hi)
    assert got.dtype == jnp.float32
    np.testing.assert_allclose(got, ref, rtol=1e-5, atol=1e-3)


def test_lax_and_einsum_graphs_agree():
    obs, act = inputs()
    g1 = Graph(tiny())
    g2 = Graph(tiny().replace(model=ModelConfig(**{**TINY.__dict__, "conv_impl": "lax"})))
    p = params_for(0)
    np.testing.assert_allclose(jax.jit(g1.apply)(p, obs, act), jax.jit(g2.apply)(p, obs, act),
                               atol=1e-5)


def test_encoder_runs_once_per_observation():
    cfg = tiny()
    g = Graph(cfg)
    p = params_for(0)
    obs, act = inputs(b=2, k=5)
    out, state = jax.jit(lambda p, o, a: GCGNet(cfg).apply(
        p, o, a, capture_intermediates=True, mutable=["intermediates"]))(p, obs, act)
    conv_calls = state["intermediates"]["convs_0"]["__call__"]
    assert len(conv_calls) == 1 and conv_calls[0].shape[0] == 2        # B, not B*K
    assert out.shape == (2, 5, 4)
    # the K sequences sharing one encoding equal K separate single-sequence calls
    apply = jax.jit(g.apply)
    for k in range(5):
        np.testing.assert_allclose(out[:, k], apply(p, obs, act[:, k:k + 1])[:, 0],
                                   rtol=1e-5, atol=1e-6)


def test_increasing_logits_match_numpy_cumulative_hazard():
    l = np.array([[-3.0, 0.5, -1.0, 2.0], [-40.0, -90.0, -200.0, 30.0]], np.float32)
    p = 1 / (1 + np.exp(-l.astype(np.float64)))
    cum = -np.expm1(np.cumsum(np.log1p(-p), axis=-1))
    got = np.asarray(jax.nn.sigmoid(increasing_logits(jnp.asarray(l))))
    np.testing.assert_allclose(got[0], cum[0], rtol=1e-5)
    np.testing.assert_allclose(got[1], cum[1], rtol=1e-4)
    assert np.all(np.isfinite(np.asarray(increasing_logits(jnp.asarray(l)))))


def test_increasing_sum_is_the_reference_relu_sum():
    l = jnp.asarray([[-3.0, 0.5, -1.0, 2.0], [0.2, -0.1, 0.3, -4.0]])
    # out_h = l_0 + sum_{1<=i<=h} relu(l_i), by hand
    want = [[-3.0, -2.5, -2.5, -0.5], [0.2, 0.2, 0.5, 0.5]]
    np.testing.assert_allclose(increasing_sum(l), want, rtol=1e-6)


def test_increasing_form_selects_the_transform():
    cfg = tiny(increasing=True)
    p = fake_params(cfg)
    obs, act = inputs()
    raw = np.asarray(jax.jit(Graph(tiny()).apply)(p, obs, act))
    np.testing.assert_allclose(jax.jit(Graph(cfg).apply)(p, obs, act),
                               increasing_sum(jnp.asarray(raw)), rtol=1e-5, atol=1e-6)
    haz = Graph(cfg.replace(increasing_form="hazard"))
    np.testing.assert_allclose(jax.jit(haz.apply)(p, obs, act),
                               increasing_logits(jnp.asarray(raw)), rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("seed,form", [(0, "relu_sum"), (1, "hazard")])
def test_increasing_outputs_hold_for_random_params(seed, form):
    g = Graph(tiny(increasing=True, increasing_form=form))
    p = params_for(seed)
    p = jax.tree.map(lambda x: x * 3.0, p)  # push the heads into saturation too
    obs, act = inputs(b=2, k=16, key=seed)
    out = np.asarray(jax.jit(g.apply)(p, obs, act))
    assert np.all(np.isfinite(out)) and np.all(np.diff(out, axis=-1) >= 0)
    plain = np.asarray(jax.jit(Graph(tiny()).apply)(p, obs, act))
    assert np.any(np.diff(plain, axis=-1) < 0)  # the constraint is what makes them increasing


def test_value_output_is_discounted_q():
    cfg = tiny(output="value", loss="mse", gamma=0.9)
    p = params_for(1)
    obs, act = inputs()
    q, st = jax.jit(lambda p, o, a: GCGNet(cfg).apply(
        p, o, a, capture_intermediates=True, mutable=["intermediates"]))(p, obs, act)
    r = np.asarray(st["intermediates"]["head"]["__call__"][0])[..., 0]        # [H, B, K]
    v = np.asarray(st["intermediates"]["value_head"]["__call__"][0])[..., 0]
    r, v = np.moveaxis(r, 0, -1), np.moveaxis(v, 0, -1)
    ref = np.stack([sum(0.9 ** i * r[..., i] for i in range(h + 1)) + 0.9 ** (h + 1) * v[..., h]
                    for h in range(4)], -1)
    np.testing.assert_allclose(q, ref, rtol=1e-5, atol=1e-6)


def test_vmapped_seeds_equal_one_by_one():
    g = Graph(tiny())
    cfg = tiny()
    ps = jax.tree.map(lambda *x: jnp.stack(x), fake_params(cfg, 0), fake_params(cfg, 1),
                      fake_params(cfg, 2))
    obs, act = inputs()
    obs3 = jnp.stack([obs, obs[::-1], obs])
    out = jax.jit(jax.vmap(g.apply))(ps, obs3, jnp.stack([act] * 3))
    apply = jax.jit(g.apply)
    for s in range(3):
        p = jax.tree.map(lambda x: x[s], ps)
        np.testing.assert_allclose(out[s], apply(p, obs3[s], act), rtol=1e-5, atol=1e-6)
    assert not np.allclose(out[0], out[1])  # seeds differ


def test_lstm_input_modes_agree():
    obs, act = inputs()
    a = tiny()
    b = a.replace(model=ModelConfig(**{**TINY.__dict__, "lstm_inputs": "per_step"}))
    p = fake_params(a)
    np.testing.assert_allclose(jax.jit(Graph(a).apply)(p, obs, act),
                               jax.jit(Graph(b).apply)(p, obs, act), rtol=1e-5, atol=1e-6)


def test_mi_step_squashed_gates_by_hand():
    """One step in numpy: the reference cell squashes pre by tanh, then f = sigmoid(s_f + 1)."""
    rng = np.random.default_rng(0)
    u = 3
    c, h = rng.normal(size=(2, u)), rng.normal(size=(2, u))
    wx, uu = rng.normal(size=(2, 4 * u)) * 3, rng.normal(size=(u, 4 * u))
    alpha, b1, b2, bias = (rng.normal(size=4 * u) for _ in range(4))
    sig = lambda x: 1 / (1 + np.exp(-x))  # noqa: E731
    pre = alpha * wx * (h @ uu) + b1 * (h @ uu) + b2 * wx + bias
    for squash in (True, False):
        s = np.tanh(pre) if squash else pre
        i, f, g, o = np.split(s, 4, axis=-1)
        f = sig(f + 1.0)
        c_ref = f * c + sig(i) * np.tanh(g)
        h_ref = sig(o) * np.tanh(c_ref)
        args = [jnp.asarray(x, jnp.float32) for x in (c, h, wx, uu, alpha, b1, b2, bias)]
        c_got, h_got, _, _ = _mi_step(*args, jax.lax.Precision.HIGHEST, squash)
        np.testing.assert_allclose(c_got, c_ref, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(h_got, h_ref, rtol=1e-5, atol=1e-6)
        if squash:
            assert f.min() >= sig(0.0) - 1e-9 and f.max() <= sig(2.0) + 1e-9  # [0.5, 0.88]


@pytest.mark.parametrize("squash", [False, True])
def test_custom_lstm_backward_equals_autodiff(squash):
    from gcgjax.graph import mi_lstm_unroll, mi_lstm_unroll_reference
    hi = jax.lax.Precision.HIGHEST
    ks = jax.random.split(jax.random.key(5), 9)
    t, b, k, u = 3, 2, 3, 4
    args = (jax.random.normal(ks[0], (b, k, u)), jax.random.normal(ks[1], (b, k, u)),
            jax.random.normal(ks[2], (t, b, k, 4 * u)), 0.5 * jax.random.normal(ks[3], (u, 4 * u)),
            1 + 0.1 * jax.random.normal(ks[4], (4 * u,)), 0.5 + 0.1 * jax.random.normal(ks[5], (4 * u,)),
            0.5 + 0.1 * jax.random.normal(ks[6], (4 * u,)), 0.1 * jax.random.normal(ks[7], (4 * u,)))
    w = jax.random.normal(ks[8], (t, b, k, u))

    def scalar(fn):
        return jax.jit(jax.value_and_grad(lambda *a: jnp.sum(w * fn(*a, hi, squash) ** 2),
                                          argnums=tuple(range(8))))

    (v1, g1), (v2, g2) = scalar(mi_lstm_unroll)(*args), scalar(mi_lstm_unroll_reference)(*args)
    np.testing.assert_allclose(v1, v2, rtol=1e-6)
    for a, r in zip(g1, g2):
        np.testing.assert_allclose(a, r, rtol=1e-4, atol=1e-5)


def test_pallas_conv_encoder_equals_einsum_values_and_gradients():
    """conv_impl="pallas" (each conv one Pallas kernel gathering its patches from the layer
    before's rows; interpret mode on CPU) gives the einsum path's encoding and gradients, at the
    paper's conv sizes (the kernel wants widths >= 16): SAME padding, the first conv's s x s
    blocks, the rows' zero padding and the backward's gathers all in play."""
    m = ModelConfig(obs_fc=(16,), lstm_units=8, action_fc=(8, 8), head_fc=(8,),
                    matmul_precision="highest", conv_impl="einsum")
    g_e = Graph(Config(model=m, horizon=4))
    g_p = Graph(Config(model=ModelConfig(**{**m.__dict__, "conv_impl": "pallas"}), horizon=4))
    params = g_e.init(jax.random.key(5))
    obs = jax.random.randint(jax.random.key(6), (3, 36, 64, 4), 0, 256).astype(jnp.uint8)
    z_e, z_p = jax.jit(g_e.encode)(params, obs), jax.jit(g_p.encode)(params, obs)
    np.testing.assert_allclose(z_p, z_e, rtol=1e-5, atol=1e-6)

    def grads(g):
        return jax.jit(jax.grad(lambda p: jnp.sum(jnp.sin(20.0 * g.encode(p, obs)))))(params)
    d_e, d_p = grads(g_e), grads(g_p)
    for k in ("convs_0", "convs_1", "convs_2", "obs_fc"):
        for a, b in zip(jax.tree.leaves(d_p["params"][k]), jax.tree.leaves(d_e["params"][k])):
            assert float(jnp.abs(b).max()) > 0.0
            np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5 * float(jnp.abs(b).max()))


def test_pallas_conv_impl_falls_back_to_einsum_where_widths_do_not_suit_triton():
    """The tiny model's 4- and 8-channel convs are below Triton's 16: "pallas" computes them as
    the einsum path does, to the bit."""
    obs, act = inputs()
    g_p = Graph(tiny().replace(model=ModelConfig(**{**TINY.__dict__, "conv_impl": "pallas"})))
    p = params_for(0)
    np.testing.assert_array_equal(jax.jit(g_p.apply)(p, obs, act),
                                  jax.jit(Graph(tiny()).apply)(p, obs, act))
