"""J, labels, bootstrapped targets, extend/clip masks and losses (SPEC §3).

Axes: B batch, K sequences, H model horizon, N label horizon (``cfg.label_steps``), A action dim.
Windows come raw from the replay (``gcgjax.batch.Batch``): step n of a window is past its
episode's end when some ``done`` came at an earlier step; everything here derives from that.

Choices (documented where made):
- J: collision -> -mean_h sigmoid(out_h) (the reference's mean, no b̂); value -> Q_{H-1}, the full
  H-step estimate sum_{i<H} gamma^i r̂_i + gamma^H V̂_{H-1} (the reference's "final" estimator).
- Collision labels: y_n = 1 from the crash step onward inside the window's first episode. After a
  crash, "extend" holds y at 1 (and feeds uniform random actions to the model), "clip" masks.
  After a *time-limit* end (done without crash) the future is unknown: masked under both choices.
- Value targets: y_n = sum_{i<=n} gamma^i r_i + [no end in 0..n] gamma^(n+1) V*(s_{n+1}); rewards
  past the end count 0 ("extend": the targets of steps past the end equal the end's; "clip": those
  steps are masked). Time-limit ends count as terminals, as in the reference.
- Bootstrapped collision labels: y_n = max(y_n, p*(s_{n+1})) where the window has not ended at or
  before n; p* = the target net's P(collision within H steps) = sigmoid(out_{H-1}) for a*.
- Double Q: a* = argmax of the online J over ``planner.target_samples`` uniform sequences at
  s_{n+1}; V* / p* = the target net's output for a*. Zero until the first target update.
- Losses: mean over the unmasked (batch, step) entries.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from gcgjax.batch import Batch
from gcgjax.config import Config


def objective(cfg: Config, out: jax.Array) -> jax.Array:
    """J of each sequence. out: f32[..., H] (``Graph.apply``) -> f32[...]; higher is better."""
    if cfg.output == "collision":
        return -jnp.mean(jax.nn.sigmoid(out), axis=-1)
    return out[..., -1]


def ended_before(done: jax.Array) -> jax.Array:
    """f32[B, N]: 1 at step n when the episode ended at some step i < n."""
    before = jnp.cumsum(done, axis=-1) - done
    return (before > 0).astype(jnp.float32)


def ended_by(done: jax.Array) -> jax.Array:
    """f32[B, N]: 1 at step n when the episode ended at some step i <= n."""
    return (jnp.cumsum(done, axis=-1) > 0).astype(jnp.float32)


def _pad_steps(x: jax.Array, horizon: int, value: float = 0.0) -> jax.Array:
    """[B, N] -> [B, H]: cut or pad along the step axis."""
    n = x.shape[-1]
    if n >= horizon:
        return x[..., :horizon]
    return jnp.pad(x, ((0, 0), (0, horizon - n)), constant_values=value)


def collision_labels(cfg: Config, crash: jax.Array, done: jax.Array) -> tuple[jax.Array, jax.Array]:
    """crash, done: f32[B, N] -> (labels, mask) f32[B, H] (steps >= N masked)."""
    e = ended_before(done)
    first_crash = crash * (1.0 - e)                     # crashes of the window's first episode
    y = (jnp.cumsum(first_crash, axis=-1) > 0).astype(jnp.float32)
    if cfg.window_end == "extend":
        mask = (1.0 - e) + e * y                        # past a crash: held at 1; past a timeout: 0
    else:
        mask = 1.0 - e
    return _pad_steps(y, cfg.horizon), _pad_steps(mask, cfg.horizon)


def discounted_returns(rewards: jax.Array, done: jax.Array, gamma: float) -> jax.Array:
    """R_n = sum_{i<=n} gamma^i r_i over the first episode (rewards past its end count 0).

    rewards, done: f32[B, N] -> f32[B, N].
    """
    disc = gamma ** jnp.arange(rewards.shape[-1], dtype=jnp.float32)
    return jnp.cumsum(disc * rewards * (1.0 - ended_before(done)), axis=-1)


def value_targets(cfg: Config, rewards: jax.Array, done: jax.Array,
                  next_values: jax.Array) -> tuple[jax.Array, jax.Array]:
    """N-step targets y_n = R_n + [not ended by n] gamma^(n+1) V*(s_{n+1}) and their loss mask.

    rewards, done: f32[B, N]; next_values: f32[B, N] (V*(s_{n+1}); zeros = no bootstrap)
    -> (targets, mask) f32[B, H]. For H == 1 < N the single output regresses to the average of
    the 1..N-step targets (``nstep_average``; under "clip" over the steps before the end) or to
    the N-step target.
    """
    n = rewards.shape[-1]
    disc_next = cfg.gamma ** jnp.arange(1, n + 1, dtype=jnp.float32)
    y = discounted_returns(rewards, done, cfg.gamma) + (1.0 - ended_by(done)) * disc_next * next_values
    mask = jnp.ones_like(y) if cfg.window_end == "extend" else 1.0 - ended_before(done)
    if n > cfg.horizon:  # N-step Q-learning, H == 1
        if cfg.nstep_average:
            tgt = jnp.sum(mask * y, axis=-1, keepdims=True) / jnp.sum(mask, axis=-1, keepdims=True)
        else:
            tgt = y[:, -1:]  # == the target at the end step when the window ended earlier
        return tgt, jnp.ones_like(tgt)
    return _pad_steps(y, cfg.horizon), _pad_steps(mask, cfg.horizon)


def extend_actions(cfg: Config, actions: jax.Array, done: jax.Array, key: jax.Array) -> jax.Array:
    """D7 "extend": actions past the episode end replaced by uniform random ones.

    actions: f32[B, H, A]; done: f32[B, N] -> f32[B, H, A]. Identity under "clip" (those steps
    are masked, and the LSTM is causal).
    """
    if cfg.window_end != "extend":
        return actions
    horizon = actions.shape[1]
    e = ended_before(done)
    if e.shape[-1] < horizon:  # steps >= N: past the end if the window ended anywhere
        tail = jnp.broadcast_to(ended_by(done)[:, -1:], (e.shape[0], horizon - e.shape[-1]))
        e = jnp.concatenate([e, tail], axis=-1)
    e = e[:, :horizon, None]
    rand = jax.random.uniform(key, actions.shape, minval=-1.0, maxval=1.0)
    return jnp.where(e > 0, rand, actions)


def bootstrap_values(cfg: Config, graph, params, target_params, obs: jax.Array,
                     key: jax.Array) -> jax.Array:
    """Double-Q values at observations obs: uint8[B, M, h, w, F] -> f32[B, M] (no gradient).

    value: Q_target(s, a*) (the full-horizon estimate); collision: the target net's probability
    of a collision within H steps under a*. a* = argmax of the online J over
    ``planner.target_samples`` uniform random sequences.
    """
    b, m = obs.shape[:2]
    flat = obs.reshape((b * m,) + obs.shape[2:])
    k = cfg.planner.target_samples
    seqs = jax.random.uniform(key, (b * m, k, cfg.horizon, cfg.model.action_dim),
                              minval=-1.0, maxval=1.0)
    j_online = objective(cfg, graph.apply(params, flat, seqs))           # [BM, K]
    best = jnp.argmax(j_online, axis=-1)
    a_star = jnp.take_along_axis(seqs, best[:, None, None, None], axis=1)  # [BM, 1, H, A]
    out = graph.apply(target_params, flat, a_star)[:, 0, -1]              # [BM]
    v = jax.nn.sigmoid(out) if cfg.output == "collision" else out
    return jax.lax.stop_gradient(v.reshape(b, m))


class Targets(NamedTuple):
    """What the online net is trained on for one batch (all without gradient)."""

    actions: jax.Array  # f32[B, H, A]: the model's input actions (extended past episode ends)
    labels: jax.Array   # f32[B, H]: labels (collision) / regression targets (value)
    mask: jax.Array     # f32[B, H]: 1 where a step enters the loss


def make_targets(cfg: Config, graph, params, target_params, target_ready: jax.Array,
                 batch: Batch, key: jax.Array) -> Targets:
    """Labels, masks and input actions of a batch, with double-Q bootstrapping per ``cfg``.

    target_ready: bool[] — False before the first target update: the bootstrap term is 0.
    """
    k_ext, k_boot = jax.random.split(key)
    n = cfg.label_steps
    actions = extend_actions(cfg, batch.actions, batch.done, k_ext)
    if cfg.bootstrap:
        nxt = bootstrap_values(cfg, graph, params, target_params, batch.obs[:, 1:n + 1], k_boot)
        nxt = nxt * jnp.asarray(target_ready, jnp.float32)
    else:
        nxt = jnp.zeros_like(batch.rewards)
    if cfg.output == "collision":
        labels, mask = collision_labels(cfg, batch.crash, batch.done)
        if cfg.bootstrap:
            live = (1.0 - ended_by(batch.done)) * jnp.asarray(target_ready, jnp.float32)
            labels = jnp.maximum(labels, _pad_steps(live * nxt, cfg.horizon))
    else:
        labels, mask = value_targets(cfg, batch.rewards, batch.done, nxt)
    return Targets(actions, jax.lax.stop_gradient(labels), jax.lax.stop_gradient(mask))


def sigmoid_cross_entropy(logits: jax.Array, labels: jax.Array) -> jax.Array:
    """Elementwise -y log sigmoid(l) - (1 - y) log sigmoid(-l), stable for large |l|."""
    return -(labels * jax.nn.log_sigmoid(logits) + (1.0 - labels) * jax.nn.log_sigmoid(-logits))


def loss(cfg: Config, out: jax.Array, labels: jax.Array, mask: jax.Array) -> jax.Array:
    """Masked mean loss. out, labels, mask: f32[B, H] -> f32[].

    collision: CE on logits or MSE on probabilities; value: MSE on Q_h.
    """
    if cfg.output == "collision":
        if cfg.loss == "ce":
            per = sigmoid_cross_entropy(out, labels)
        else:
            per = jnp.square(jax.nn.sigmoid(out) - labels)
    else:
        per = jnp.square(out - labels)
    return jnp.sum(mask * per) / jnp.maximum(jnp.sum(mask), 1.0)
