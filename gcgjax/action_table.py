"""The planner's LSTM inputs W x(a) as an exact lookup table over the scalar action a.

For one action dimension the action branch (Dense + ReLU layers) followed by the LSTM's input
projection W is a continuous piecewise-affine function of a. ``build`` finds its kinks in the
action range, level by level: layer i's pre-activations are affine in a between the kinks of
the layers before it, so each unit has at most one zero per such piece. Every piece between
consecutive kinks then gets its own slope and intercept (f32[4u] each, the ReLU masks read at
the piece's midpoint), and ``apply`` is a binary search plus one multiply-add per (sequence,
step): the same function, without the branch's GEMMs over all K x H actions and without their
[H, B, K, 128] / [H, B, K, 4u] intermediates.

    table = build(params["params"]["action_fc"], params["params"]["lstm"]["W"])
    wx = apply(table, actions)          # f32[..., 1] -> f32[..., 4u]

Sizes are fixed for jit: a branch of widths (w_1, ..., w_L) has at most n_L kinks, n_0 = 0,
n_i = n_{i-1} + (n_{i-1} + 1) * w_i (2192 for the paper's 16, 128); missing ones are padded
with the range's upper end, which never splits a piece that ``apply`` looks up.
"""
from __future__ import annotations

import math
from typing import Mapping, NamedTuple, Sequence

import jax
import jax.numpy as jnp

ACTION_RANGE = (-1.0, 1.0)
"""Where the planner's actions lie (uniform random shooting; CEM clips to it)."""

MAX_BREAKS = 8192
"""Largest table ``supported`` builds (kinks): beyond it the table stops being small (4u floats
twice per piece) and the direct path is used."""

_HI = jax.lax.Precision.HIGHEST  # small products, once per plan: true f32 on every backend


class Table(NamedTuple):
    breaks: jax.Array     # f32[P-1]: sorted kinks inside the range, padded with its upper end
    slope: jax.Array      # f32[P, G]: d wx / d a on piece p (between breaks p-1 and p)
    intercept: jax.Array  # f32[P, G]: wx(0) of piece p's affine map


def num_breaks(widths: Sequence[int]) -> int:
    """The fixed number of (possibly padded) kinks of an action branch of these widths."""
    n = 0
    for w in widths:
        n += (n + 1) * w
    return n


def supported(action_dim: int, widths: Sequence[int]) -> bool:
    """Whether the table applies: a scalar action and at most ``MAX_BREAKS`` kinks."""
    return action_dim == 1 and num_breaks(widths) <= MAX_BREAKS


def pays_off(widths: Sequence[int], num_actions: int) -> bool:
    """Whether a table beats the direct path for one rollout of ``num_actions`` actions (B x K x H
    with one set of params): its build runs the branch and W at each piece's midpoint twice (slope
    and value), the direct path once at every action, so it does fewer products when there are at
    least twice as many actions as pieces."""
    return num_actions >= 2 * (num_breaks(widths) + 1)


def _layers(action_fc: Mapping) -> list[tuple[jax.Array, jax.Array]]:
    """The (kernel f32[d, w], bias f32[w]) of each Dense layer of the branch, in order."""
    names = sorted(action_fc, key=lambda n: int(n.rsplit("_", 1)[1]))  # Dense_0, Dense_1, ...
    f32 = lambda x: jnp.asarray(x, jnp.float32)
    return [(f32(action_fc[n]["kernel"]), f32(action_fc[n]["bias"])) for n in names]


def _midpoints(breaks: jax.Array, lo: float, hi: float):
    """The pieces' (left, right) ends and midpoints f32[P], between lo, the breaks and hi."""
    edges = jnp.concatenate([jnp.full((1,), lo, jnp.float32), breaks,
                             jnp.full((1,), hi, jnp.float32)])
    left, right = edges[:-1], edges[1:]
    return left, right, 0.5 * (left + right)


def _tangent(layers, mid: jax.Array) -> jax.Array:
    """(slope, value) f32[2, P, w] of the layers' output at the midpoints mid f32[P]: the ReLU
    masks read there hold on the whole piece (no unit changes sign strictly inside a piece of a
    complete set of kinks). The value, not an intercept, is carried: it is continuous in the
    masks, so where a piece is a few ulps wide and a unit's sign at its midpoint is rounding,
    either choice gives the piece's map (value + slope * (a - mid)) to a few ulps."""
    m = jnp.stack([jnp.ones_like(mid), mid])[..., None]  # d a / d a = 1, a = mid
    for w, b in layers:
        m = _dense(m, w, b)
        m = jnp.where(m[1] > 0, m, 0.0)
    return m


def _dense(m: jax.Array, w: jax.Array, b: jax.Array) -> jax.Array:
    """(slope, value) of a Dense layer's pre-activation from its input's: (s w, v w + b)."""
    bias = jnp.stack([jnp.zeros_like(b), b])[:, None]  # the slope gets none
    return jnp.einsum("spd,dw->spw", m, w, precision=_HI) + bias


def build(action_fc: Mapping, w: jax.Array, lo: float = ACTION_RANGE[0],
          hi: float = ACTION_RANGE[1]) -> Table:
    """The table of wx(a) = relu(... relu(a w_1 + b_1) ...) @ w on [lo, hi].

    action_fc: the branch's Flax params {"Dense_i": {"kernel": f32[d, w_i], "bias": f32[w_i]}}
    (input width 1); w: f32[w_L, G]. Built in f32 (any params dtype), products at full f32
    precision. Returns slope / intercept f32[P, G] and breaks f32[P - 1], P = num_breaks + 1.
    """
    layers = _layers(action_fc)
    breaks = jnp.zeros((0,), jnp.float32)
    for i, (wi, bi) in enumerate(layers):
        left, right, mid = _midpoints(breaks, lo, hi)
        s, v = _dense(_tangent(layers[:i], mid), wi, bi)  # layer i's pre-activations, [P, w_i]
        nonflat = s != 0
        root = mid[:, None] - v / jnp.where(nonflat, s, 1.0)  # its zero on the piece's line
        inside = nonflat & (root > left[:, None]) & (root < right[:, None])
        # A missing kink is hi: pieces [hi, hi] come after every real one and are never looked up
        # (``apply`` takes the first piece whose right end is >= a).
        breaks = jnp.sort(jnp.concatenate([breaks, jnp.where(inside, root, hi).ravel()]))
    _, _, mid = _midpoints(breaks, lo, hi)
    sv = jnp.einsum("spd,dg->spg", _tangent(layers, mid), jnp.asarray(w, jnp.float32),
                    precision=_HI)
    return Table(breaks, sv[0], sv[1] - mid[:, None] * sv[0])


def apply(table: Table, a: jax.Array, lo: float = ACTION_RANGE[0],
          hi: float = ACTION_RANGE[1]) -> jax.Array:
    """wx of actions a f32[..., 1] -> f32[..., G], from a table built on [lo, hi]."""
    a, p = locate(table, a[..., 0], lo, hi)
    return a[..., None] * table.slope[p] + table.intercept[p]


def locate(table: Table, a: jax.Array, lo: float = ACTION_RANGE[0],
           hi: float = ACTION_RANGE[1]) -> tuple[jax.Array, jax.Array]:
    """Scalar actions a f32[...] -> (a clipped to [lo, hi], their pieces i32[...]): wx(a) is
    ``a * slope[p] + intercept[p]`` (``apply``; the fused planner kernel looks the rows up
    itself)."""
    # The table holds the kinks inside [lo, hi] only, so outside it the last piece's map would be
    # extrapolated past kinks it does not know: clip (a no-op for the planner's actions).
    a = jnp.clip(a.astype(jnp.float32), lo, hi)
    return a, _count_below(table.breaks, a, hi)


def _count_below(breaks: jax.Array, a: jax.Array, hi: float) -> jax.Array:
    """How many breaks are < a, i32 of a's shape (= searchsorted side="left": a's piece), in two
    levels of sums of compares, with the breaks padded with hi (never < a) into ~sqrt(n) blocks
    of ~sqrt(n): the blocks whose last break is < a, then the breaks < a in the first block that
    is not. Two reductions where a binary search is a chain of log2(n) dependent gathers."""
    n = breaks.shape[0]
    if n == 0:
        return jnp.zeros(a.shape, jnp.int32)
    width = math.isqrt(n - 1) + 1          # ceil(sqrt(n))
    rows = -(-n // width)
    padded = jnp.concatenate([breaks, jnp.full((rows * width - n,), hi, breaks.dtype)])
    blocks = padded.reshape(rows, width)
    below = lambda x: jnp.sum(x < a[..., None], axis=-1, dtype=jnp.int32)
    whole = below(blocks[:, -1])            # blocks entirely below a (a prefix: breaks sorted)
    part = below(blocks[jnp.minimum(whole, rows - 1)])
    return whole * width + jnp.where(whole < rows, part, 0)
