"""The planner's action table (gcgjax/action_table.py) is the action branch + W x: against the
ReLU chain in float64 numpy, and inside the rollout and the planner against the direct path."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gcgjax import action_table, presets, variants
from gcgjax.graph import Graph
from plan_checks import assert_same_plans, perturbed_params


def _branch(widths, out, seed):
    """Random Dense params with many kinks in [-1, 1]: layer 1's at uniform points, and each
    later unit's bias set so that its pre-activation is 0 at a random action."""
    rng = np.random.default_rng(seed)
    params, x_at, d = {}, None, 1
    a_zero = rng.uniform(-1, 1, size=max(widths))
    for i, w in enumerate(widths):
        k = rng.normal(size=(d, w)) * 3.0 / np.sqrt(d)
        if i == 0:
            b = -k[0] * rng.uniform(-1, 1, size=w)
        else:
            b = -np.einsum("jd,dj->j", x_at[:w], k)  # unit j crosses 0 at a_zero[j]
        params[f"Dense_{i}"] = {"kernel": k.astype(np.float32), "bias": b.astype(np.float32)}
        x_at = _chain(params, a_zero)
        d = w
    return params, (rng.normal(size=(d, out)) / np.sqrt(d)).astype(np.float32)


def _chain(params, a, w=None):
    """relu(... relu(a w_1 + b_1) ...) [@ w] in float64, a f64[N] -> f64[N, .]."""
    x = np.asarray(a, np.float64)[:, None]
    for i in range(len(params)):
        p = params[f"Dense_{i}"]
        x = np.maximum(x @ p["kernel"].astype(np.float64) + p["bias"].astype(np.float64), 0.0)
    return x if w is None else x @ w.astype(np.float64)


@pytest.mark.parametrize("widths,out", [((16, 128), 256), ((8,), 32), ((3, 5, 4), 8)])
def test_table_equals_the_relu_chain_in_float64(widths, out):
    params, w = _branch(widths, out, seed=len(widths))
    table = jax.jit(action_table.build)(params, w)
    breaks = np.asarray(table.breaks)
    assert breaks.shape == (action_table.num_breaks(widths),)
    assert table.slope.shape == table.intercept.shape == (breaks.size + 1, out)
    assert np.all(np.diff(breaks) >= 0) and np.all((breaks > -1) & (breaks <= 1))
    kinks = breaks[breaks < 1]
    assert kinks.size >= sum(widths)  # many pieces: the comparison below crosses them all
    # a dense grid, every kink, and the floats right beside each kink
    f = np.float32
    a = np.concatenate([np.linspace(-1, 1, 20001, dtype=f), [-1, 1], kinks,
                        np.nextafter(kinks, f(2)), np.nextafter(kinks, f(-2))]).astype(f)
    got = np.asarray(jax.jit(action_table.apply)(table, jnp.asarray(a)[:, None]))
    want = _chain(params, a, w)
    scale = np.abs(want).max()
    assert scale > 0
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5 * scale)
    # and outside [-1, 1] the table reads the clipped action
    far = np.asarray(action_table.apply(table, jnp.asarray([[-3.0], [5.0]])))
    np.testing.assert_allclose(far, _chain(params, [-1.0, 1.0], w), rtol=1e-5, atol=1e-5 * scale)


def test_kinks_found_are_the_chains_kinks():
    """None missed: between consecutive tabulated kinks the float64 chain is affine (its second
    difference vanishes), whatever the table's slopes say."""
    params, w = _branch((4, 6), 1, seed=3)
    table = action_table.build(params, w)
    kinks = np.unique(np.asarray(table.breaks))
    kinks = kinks[kinks < 1]
    edges = np.concatenate([[-1.0], kinks, [1.0]])
    for lo, hi in zip(edges[:-1], edges[1:]):
        if hi - lo < 1e-6:
            continue
        x = np.linspace(lo, hi, 7)[1:-1]
        y = _chain(params, x, w)[:, 0]
        np.testing.assert_allclose(np.diff(y, 2), 0, atol=1e-9 * (1 + np.abs(y).max()))


def _cfg(name, inputs, dtype="float32", kind=None):
    cfg = presets.tiny(variants.get(name))
    p = cfg.planner if kind is None else dataclasses.replace(cfg.planner, kind=kind, cem_iters=1)
    return dataclasses.replace(cfg, planner=p, model=dataclasses.replace(
        cfg.model, planner_inputs=inputs, planner_dtype=dtype, matmul_precision="highest"))




@pytest.mark.parametrize("name", ["collision_nobootstrap", "maql5"])
def test_rollout_with_the_table_equals_the_direct_path(name):
    table, direct = _cfg(name, "table"), _cfg(name, "direct")
    assert table.model.action_fc == (16, 128)  # the paper's branch
    g = Graph(table)
    assert g.uses_table(2 * 32 * table.horizon) and not Graph(direct).uses_table(10 ** 6)
    params = perturbed_params(table)
    kinks = action_table.build(params["params"]["action_fc"], params["params"]["lstm"]["W"]).breaks
    assert int(jnp.sum(kinks < 1)) > 16  # level-2 kinks inside the range too
    z = jax.random.normal(jax.random.key(3), (2, 2 * table.model.lstm_units))
    acts = jax.random.uniform(jax.random.key(4), (2, 32, table.horizon, 1), minval=-1, maxval=1)
    acts = acts.at[:, 0, :3, 0].set(jnp.array([-1.0, 1.0, 0.0]))  # the range's ends
    acts = acts.at[:, 1, :4, 0].set(kinks[:4])                    # and some kinks
    got = jax.jit(g.rollout)(params, z, acts)
    want = jax.jit(Graph(direct).rollout)(params, z, acts)
    assert got.shape == want.shape == (2, 32, table.horizon)
    np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("kind", ["random_shooting", "cem"])
def test_planner_picks_the_same_sequence_with_the_table(kind):
    fast, plain = _cfg("collision_nobootstrap", "table", kind=kind), \
        _cfg("collision_nobootstrap", "direct", kind=kind)
    assert_same_plans(fast, plain, "sequence")


def test_bf16_planning_with_the_table_stays_closer_to_f32_than_direct_bf16():
    """With the table, bf16 planning rounds only U h's operands (W x, z, hidden states and heads
    stay f32): it is off f32 by bf16's amount, yet well less than the direct path's bf16, which
    rounds everything."""
    f32 = _cfg("collision_nobootstrap", "direct")
    low = _cfg("collision_nobootstrap", "table", dtype="bfloat16")
    everything = _cfg("collision_nobootstrap", "direct", dtype="bfloat16")
    params = perturbed_params(f32)
    z = jax.random.normal(jax.random.key(3), (2, 2 * f32.model.lstm_units))
    acts = jax.random.uniform(jax.random.key(4), (2, 32, f32.horizon, 1), minval=-1, maxval=1)
    run = lambda cfg: jax.jit(Graph(cfg).rollout)(params, z, acts)
    want = np.asarray(run(f32))
    got = run(low)
    assert got.dtype == jnp.float32
    scale = np.abs(want).max()
    err = np.abs(np.asarray(got) - want).max() / scale
    err_all = np.abs(np.asarray(run(everything)) - want).max() / scale
    assert 1e-5 < err < 0.5 * err_all < 0.05


def test_other_action_branches_use_the_direct_path():
    cfg = _cfg("collision_nobootstrap", "table")
    two = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, action_dim=2))
    deep = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, action_fc=(16, 128, 64)))
    assert Graph(cfg).uses_table(1)
    assert not Graph(two).uses_table(10 ** 6) and not Graph(deep).uses_table(10 ** 6)
    assert action_table.num_breaks((16, 128)) == 16 + 17 * 128


def test_auto_takes_the_table_where_its_build_costs_less_than_the_gemms():
    """"auto" (the default): the table for the paper's plan of one car (K=4096, H=16: 65,536
    actions against 2,193 pieces), the direct path for the tiny preset's (K=32: 512 actions), where
    the rollout then is the direct one exactly."""
    full = variants.get("collision_nobootstrap")
    assert full.model.planner_inputs == "auto"
    k, h = full.planner.num_samples, full.horizon
    assert Graph(full).uses_table(k * h) and k * h == 65536
    pieces = action_table.num_breaks(full.model.action_fc) + 1
    assert Graph(full).uses_table(2 * pieces) and not Graph(full).uses_table(2 * pieces - 1)
    tiny = presets.tiny(full)
    acts = jax.random.uniform(jax.random.key(4), (2, tiny.planner.num_samples, h, 1),
                              minval=-1, maxval=1)
    assert not Graph(tiny).uses_table(acts.size)
    direct = dataclasses.replace(tiny, model=dataclasses.replace(tiny.model,
                                                                 planner_inputs="direct"))
    params = perturbed_params(tiny)
    z = jax.random.normal(jax.random.key(3), (2, 2 * tiny.model.lstm_units))
    run = lambda cfg: np.asarray(jax.jit(Graph(cfg).rollout)(params, z, acts))
    np.testing.assert_array_equal(run(tiny), run(direct))


@pytest.mark.parametrize("n", [0, 1, 7, 8, 100])
def test_piece_search_counts_like_numpy(n):
    """The branchless search equals np.searchsorted(side='left') on sorted breaks padded with hi,
    duplicates included, for actions on and between them."""
    rng = np.random.default_rng(n)
    breaks = np.sort(np.concatenate([rng.uniform(-1, 1, n // 2),
                                     np.full(n - n // 2, 1.0)])).astype(np.float32)
    if n > 4:
        breaks[1] = breaks[2]  # a zero-width piece
    a = np.concatenate([rng.uniform(-1, 1, 500), breaks, [-1.0, 1.0]]).astype(np.float32)
    got = np.asarray(action_table._count_below(jnp.asarray(breaks), jnp.asarray(a), 1.0))
    np.testing.assert_array_equal(got, np.searchsorted(breaks, a, side="left"))
