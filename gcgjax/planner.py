"""Acting: argmax_A J(s, A) by random shooting or CEM, and exploration (docs/design.md).

    res = plan(cfg, graph, params, obs, key, prev_plan=None)   # obs uint8[B, h, w, F]
    res.action f32[B, A], res.sequence f32[B, H, A], res.value f32[B] (J of the sequence)
    a = explore(cfg, res.action, env_step, key)

Everything is jit-able and vmappable over a leading seed axis of params/obs/key/prev_plan. The
encoder runs once per observation; CEM reuses its output over all iterations.

CEM (probcoll): ``cem_init_samples`` uniform sequences (with ``cem_warm_start`` the previous plan
shifted by one step, its last step drawn uniformly, replaces one of them), then ``cem_iters``
rounds of ``cem_samples`` draws from a diagonal Gaussian fitted to the ``cem_elites`` best,
clipped to [-1, 1]. Returns the best sequence evaluated over all rounds (never worse than the
initial round).
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from gcgjax.config import Config
from gcgjax.targets import objective


class PlanResult(NamedTuple):
    action: jax.Array    # f32[B, A]: first action of the best sequence
    sequence: jax.Array  # f32[B, H, A]: the best sequence (warm start for the next CEM call)
    value: jax.Array     # f32[B]: its J


def _uniform(key: jax.Array, shape: tuple[int, ...]) -> jax.Array:
    return jax.random.uniform(key, shape, minval=-1.0, maxval=1.0)


def _best(seqs: jax.Array, j: jax.Array) -> tuple[jax.Array, jax.Array]:
    """seqs f32[B, K, H, A], j f32[B, K] -> (best sequence f32[B, H, A], its J f32[B])."""
    i = jnp.argmax(j, axis=-1)
    seq = jnp.take_along_axis(seqs, i[:, None, None, None], axis=1)[:, 0]
    return seq, jnp.take_along_axis(j, i[:, None], axis=1)[:, 0]


def shift_plan(prev_plan: jax.Array, key: jax.Array) -> jax.Array:
    """prev f32[B, H, A] -> the plan one step later: drop step 0, append a uniform random step."""
    last = _uniform(key, prev_plan[:, :1].shape)
    return jnp.concatenate([prev_plan[:, 1:], last], axis=1)


def plan(cfg: Config, graph, params, obs: jax.Array, key: jax.Array,
         prev_plan: jax.Array | None = None) -> PlanResult:
    """Best action sequence for each of B observations under J (``gcgjax.targets.objective``).

    graph: anything with ``encode(params, obs)`` and ``rollout(params, z, actions[B,K,H,A])``
    (``Graph.rollout``: the graph's outputs, no gradient).
    prev_plan: f32[B, H, A] or None (CEM warm start; ignored by random shooting).
    """
    p = cfg.planner
    b = obs.shape[0]
    seq_shape = (cfg.horizon, cfg.model.action_dim)
    z = graph.encode(params, obs)

    def evaluate(seqs):
        return objective(cfg, graph.rollout(params, z, seqs))

    if p.kind == "random_shooting":
        seqs = _uniform(key, (b, p.num_samples) + seq_shape)
        best, val = _best(seqs, evaluate(seqs))
        return PlanResult(best[:, 0], best, val)

    keys = jax.random.split(key, p.cem_iters + 2)
    seqs = _uniform(keys[0], (b, p.cem_init_samples) + seq_shape)
    if p.cem_warm_start and prev_plan is not None:
        seqs = seqs.at[:, 0].set(shift_plan(prev_plan, keys[1]))
    j = evaluate(seqs)
    best, val = _best(seqs, j)
    for it in range(p.cem_iters):
        _, idx = jax.lax.top_k(j, p.cem_elites)
        elites = jnp.take_along_axis(seqs, idx[:, :, None, None], axis=1)  # [B, E, H, A]
        mean = elites.mean(axis=1, keepdims=True)
        std = elites.std(axis=1, keepdims=True)
        noise = jax.random.normal(keys[it + 2], (b, p.cem_samples) + seq_shape)
        seqs = jnp.clip(mean + std * noise, -1.0, 1.0)
        j = evaluate(seqs)
        cand, cval = _best(seqs, j)
        better = cval > val
        best = jnp.where(better[:, None, None], cand, best)
        val = jnp.where(better, cval, val)
    return PlanResult(best[:, 0], best, val)


def random_plan(cfg: Config, batch: int, key: jax.Array) -> PlanResult:
    """The `random` policy: uniform sequences, J = 0 (no graph evaluated)."""
    seq = _uniform(key, (batch, cfg.horizon, cfg.model.action_dim))
    return PlanResult(seq[:, 0], seq, jnp.zeros((batch,)))


def schedule(points, step, xp=jnp) -> jax.Array:
    """Piecewise-linear in ``step`` through ``points`` = ((step, value), ...), constant outside.

    ``jnp.interp``'s arithmetic (compiled, bit for bit), with the segment found by comparing the
    step with the handful of static points: ``jnp.interp``'s search is a device while loop in the
    compiled step (two a step, with the loop's own launches and, on a GPU, outside CUDA graphs
    unless XLA captures while loops). ``xp=np``: the same f32 arithmetic on the host, for the
    driver's logs (an eager device op there would queue behind the running chunk)."""
    xs = np.asarray([float(s) for s, _ in points], np.float32)
    ys = np.asarray([float(v) for _, v in points], np.float32)
    x = xp.asarray(step, xp.float32)
    if len(xs) == 1:
        return xp.broadcast_to(xp.asarray(ys[0]), x.shape)
    i = xp.clip(xp.sum(x[..., None] >= xs, axis=-1), 1, len(xs) - 1)  # searchsorted, "right"
    xs, ys = xp.asarray(xs), xp.asarray(ys)
    dx, df, delta = xs[i] - xs[i - 1], ys[i] - ys[i - 1], x - xs[i - 1]
    flat = xp.abs(dx) <= np.spacing(np.finfo(np.float32).eps)
    one = xp.asarray(1.0, xp.float32)  # an f32 where on numpy < 2 too (no widening to f64)
    f = xp.where(flat, ys[i - 1], ys[i - 1] + (delta / xp.where(flat, one, dx)) * df)
    return xp.where(x < xs[0], ys[0], xp.where(x > xs[-1], ys[-1], f))


def explore(cfg: Config, action: jax.Array, env_step, key: jax.Array) -> jax.Array:
    """Exploratory action: Gaussian noise (sigma schedule) clipped to [-1, 1], then with prob
    epsilon (schedule) replaced by a uniform random action. action f32[..., A] -> f32[..., A];
    one epsilon draw per action vector. env_step: int[] (may be traced)."""
    k_noise, k_eps, k_rand = jax.random.split(key, 3)
    sigma = schedule(cfg.explore.gaussian_sigma, env_step)
    eps = schedule(cfg.explore.epsilon, env_step)
    noisy = jnp.clip(action + sigma * jax.random.normal(k_noise, action.shape), -1.0, 1.0)
    take_random = jax.random.uniform(k_eps, action.shape[:-1] + (1,)) < eps
    return jnp.where(take_random, _uniform(k_rand, action.shape), noisy)
