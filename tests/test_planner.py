"""Random shooting and CEM on a known synthetic J; schedules; exploration; seeds under vmap."""
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from gcgjax import planner as P
from gcgjax.config import Config, ExploreConfig, PlannerConfig
from gcgjax.graph import Graph
from gcgjax.targets import objective
from test_graph import fake_params, tiny


class Quadratic:
    """Synthetic graph: obs = the optimum sequence f32[B, H*A]; J(A) = -||A - obs||^2 (value
    output, J = out[..., -1])."""

    def encode(self, params, obs):
        return obs

    def predict(self, params, z, actions):
        d = actions.reshape(actions.shape[:2] + (-1,)) - z[:, None]
        w = 1.0 if params is None else params       # optional per-dimension weights
        j = -jnp.sum(w * d * d, axis=-1)
        return jnp.repeat(j[..., None], actions.shape[2], axis=-1)

    rollout = predict


def qcfg(h, **planner):
    return Config(output="value", loss="mse", horizon=h, planner=PlannerConfig(**planner))


def optima(b, h, key=0):
    return jax.random.uniform(jax.random.key(key), (b, h), minval=-0.8, maxval=0.8)


def test_random_shooting_finds_optimum():
    cfg = qcfg(2, num_samples=4096)
    z = optima(8, 2)
    res = jax.jit(partial(P.plan, cfg, Quadratic(), None))(z, jax.random.key(1))
    assert res.sequence.shape == (8, 2, 1) and res.action.shape == (8, 1)
    np.testing.assert_array_equal(res.action, res.sequence[:, 0])
    np.testing.assert_allclose(res.sequence[..., 0], z, atol=0.1)
    np.testing.assert_allclose(res.value, -jnp.sum((res.sequence[..., 0] - z) ** 2, -1), rtol=1e-5)


def test_cem_at_least_as_good_as_random_shooting_with_smaller_budget():
    h = 4
    z = optima(16, h, key=3)
    rs = qcfg(h, num_samples=4096)
    cem = qcfg(h, kind="cem", cem_init_samples=2048, cem_samples=256, cem_elites=16, cem_iters=3)
    assert 2048 + 3 * 256 <= 4096
    j_rs = jax.jit(partial(P.plan, rs, Quadratic(), None))(z, jax.random.key(4)).value
    r_cem = jax.jit(partial(P.plan, cem, Quadratic(), None))(z, jax.random.key(4))
    assert float(r_cem.value.mean()) >= float(j_rs.mean())
    assert float(r_cem.value.min()) > -0.01                      # CEM converges near the optimum
    np.testing.assert_allclose(r_cem.sequence[..., 0], z, atol=0.1)


def test_cem_warm_start_uses_shifted_previous_plan():
    h = 4
    z = optima(3, h, key=5)
    prev = jnp.concatenate([jnp.zeros((3, 1)), z[:, :-1]], axis=1)[..., None]  # shifted -> optimum
    cfg = qcfg(h, kind="cem", cem_init_samples=16, cem_samples=16, cem_elites=4, cem_iters=0)
    w = jnp.array([1.0, 1.0, 1.0, 0.0])  # the appended random last step does not matter
    res = P.plan(cfg, Quadratic(), w, z, jax.random.key(6), prev_plan=prev)
    np.testing.assert_allclose(res.sequence[:, :-1, 0], z[:, :-1])
    np.testing.assert_allclose(res.value, 0.0, atol=1e-6)
    cold = P.plan(cfg, Quadratic(), w, z, jax.random.key(6))
    assert float(res.value.mean()) > float(cold.value.mean())


def test_shift_plan():
    prev = jnp.arange(6.0).reshape(1, 3, 2) / 10
    out = P.shift_plan(prev, jax.random.key(0))
    np.testing.assert_allclose(out[:, :2], prev[:, 1:])
    assert np.all(np.abs(out[:, 2]) <= 1)


def test_schedule_piecewise_linear():
    pts = ((0, 1.0), (8e4, 0.1), (1.6e5, 0.01))
    got = [float(P.schedule(pts, s)) for s in (0, 4e4, 8e4, 1.2e5, 1.6e5, 1e6, -5)]
    np.testing.assert_allclose(got, [1.0, 0.55, 0.1, 0.055, 0.01, 0.01, 1.0], rtol=1e-6)
    # traced step works too
    np.testing.assert_allclose(jax.jit(lambda s: P.schedule(pts, s))(4e4), 0.55, rtol=1e-6)


def test_schedule_is_jnp_interp_bit_for_bit_without_a_loop():
    """Compiled, the branchless schedule equals compiled jnp.interp exactly (on and between the
    points, outside them, one point, steps as an array) and has no while loop."""
    pts = ((0, 0.25), (8e4, 0.05), (2.4e5, 0.005))
    xs, ys = (jnp.asarray([float(p[k]) for p in pts], jnp.float32) for k in (0, 1))
    steps = jnp.concatenate([jnp.linspace(-1e4, 3e5, 4001), xs, jnp.nextafter(xs, 1e9),
                             jnp.nextafter(xs, -1e9)]).astype(jnp.float32)
    np.testing.assert_array_equal(np.asarray(jax.jit(lambda s: P.schedule(pts, s))(steps)),
                                  np.asarray(jax.jit(lambda s: jnp.interp(s, xs, ys))(steps)))
    np.testing.assert_array_equal(np.asarray(P.schedule(((5, 0.3),), steps)),
                                  np.full(steps.shape, np.float32(0.3)))
    hlo = jax.jit(lambda s: P.schedule(pts, s)).lower(jnp.float32(3.0)).as_text()
    assert "while" not in hlo   # (jnp.interp's searchsorted lowers to one, in jax 0.10)
    # On the host (the driver's logs), numpy gives jax's op-by-op f32 values bit for bit (what
    # the logs read before), and the compiled ones to f32 rounding (XLA fuses the arithmetic).
    host = np.stack([P.schedule(pts, s, np) for s in np.asarray(steps)])
    assert host.dtype == np.float32
    np.testing.assert_array_equal(host, np.asarray(P.schedule(pts, steps)))
    np.testing.assert_allclose(host, np.asarray(jax.jit(lambda s: P.schedule(pts, s))(steps)),
                               rtol=1e-6)
    assert P.schedule(((5, 0.3),), 7, np) == np.float32(0.3)


def test_explore():
    a = jnp.full((4000, 1), 0.9)
    greedy = Config(explore=ExploreConfig(gaussian_sigma=((0, 0.0),), epsilon=((0, 0.0),)))
    np.testing.assert_array_equal(P.explore(greedy, a, 10, jax.random.key(0)), a)
    c = Config()  # at step 0: sigma 0.25, epsilon 1 -> all uniform
    out = np.asarray(P.explore(c, a, 0, jax.random.key(1)))
    assert np.all(np.abs(out) <= 1) and abs(out.mean()) < 0.05 and out.std() > 0.5
    out = np.asarray(P.explore(c, a, 10 ** 6, jax.random.key(2)))   # sigma .005, epsilon .01
    frac_random = np.mean(np.abs(out - 0.9) > 0.05)
    assert 0.0 < frac_random < 0.03 and np.all(out <= 1.0)
    noisy = Config(explore=ExploreConfig(gaussian_sigma=((0, 0.25),), epsilon=((0, 0.0),)))
    out = np.asarray(P.explore(noisy, a, 0, jax.random.key(3)))
    assert out.max() == 1.0 and 0.1 < out.std() < 0.25           # clipped Gaussian around 0.9


def test_plan_real_graph_and_vmapped_seeds_equal_one_by_one():
    # CEM runs random shooting's evaluation as its first round; H=2 keeps the compiles short
    for kind in ("cem",):
        cfg = tiny(output="value", loss="mse", planner=PlannerConfig(
            kind=kind, num_samples=32, cem_init_samples=32, cem_samples=16, cem_elites=4,
            cem_iters=2)).replace(horizon=2)
        g = Graph(cfg)
        ps = jax.tree.map(lambda *x: jnp.stack(x), *[fake_params(cfg, s) for s in range(3)])
        obs = jax.random.randint(jax.random.key(0), (3, 2, 36, 64, 4), 0, 256).astype(jnp.uint8)
        keys = jax.random.split(jax.random.key(1), 3)
        prev = jnp.zeros((3, 2, 2, 1))
        fn = jax.jit(partial(P.plan, cfg, g))
        res = jax.jit(jax.vmap(partial(P.plan, cfg, g)))(ps, obs, keys, prev)
        for s in range(3):
            p = jax.tree.map(lambda x: x[s], ps)
            one = fn(p, obs[s], keys[s], prev[s])
            np.testing.assert_allclose(res.sequence[s], one.sequence, rtol=1e-5, atol=1e-6)
            np.testing.assert_allclose(res.value[s], one.value, rtol=1e-5, atol=1e-6)
        # the reported J is the J of the returned sequence
        p0 = jax.tree.map(lambda x: x[0], ps)
        j = objective(cfg, jax.jit(g.apply)(p0, obs[0], res.sequence[0][:, None]))[:, 0]
        np.testing.assert_allclose(res.value[0], j, rtol=1e-4, atol=1e-5)
        assert not np.allclose(res.sequence[0], res.sequence[1])      # seeds differ


def test_random_policy():
    cfg = Config(horizon=3, policy="random")
    r = P.random_plan(cfg, 2, jax.random.key(0))
    assert r.sequence.shape == (2, 3, 1) and np.all(np.abs(r.action) <= 1)
    assert float(jnp.std(r.sequence)) > 0.2
