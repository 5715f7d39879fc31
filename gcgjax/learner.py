"""The train state, one gradient update, and the target-network update.

    state = init(cfg, key)
    state, metrics = update(cfg, state, batch, key)      # jit with cfg static, or close over cfg
    state = maybe_update_target(state, do)              # do: bool[], a select (no lax.cond)

All pure functions of pytrees: jit-able and vmappable over a leading seed axis of
``state``/``batch``/``key`` (``jax.vmap(partial(update, cfg))``).

Optimiser (``cfg.optim``): coupled L2 weight decay (wd * param added to the gradient, i.e.
0.5 * wd * ||param||^2 in the loss, like the TF reference's regulariser) -> clip by global norm ->
Adam(lr, eps). ``metrics["grad_norm"]`` is the norm of the loss gradient before decay and clipping.
The optimiser runs on the parameters raveled into one f32 vector (``opt_state`` holds flat
moments): a handful of fused elementwise ops instead of a few per parameter leaf — faster to
compile and fewer kernels per update. Same arithmetic as per-leaf Adam.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax
from jax.flatten_util import ravel_pytree

from gcgjax import targets as T
from gcgjax.batch import Batch
from gcgjax.config import Config
from gcgjax.graph import Graph


class TrainState(NamedTuple):
    params: dict              # online graph parameters
    target_params: dict       # target network (equal to params at init; used only to bootstrap)
    opt_state: optax.OptState  # of the raveled (flat f32 vector) params
    n_updates: jax.Array      # int32[]: gradient steps taken
    target_ready: jax.Array   # bool[]: a target update has happened (bootstrap enabled)


def optimizer(cfg: Config) -> optax.GradientTransformation:
    o = cfg.optim
    return optax.chain(optax.add_decayed_weights(o.weight_decay),
                       optax.clip_by_global_norm(o.clip_norm),
                       optax.adam(o.lr, eps=o.adam_eps))


def init_opt_state(cfg: Config, params) -> optax.OptState:
    """Optimiser state of ``params`` (over their raveled vector)."""
    return optimizer(cfg).init(ravel_pytree(params)[0])


def init(cfg: Config, key: jax.Array) -> TrainState:
    """A fresh state: Xavier params, target = params, Adam zeros, target_ready False."""
    params = Graph(cfg).init(key)
    return TrainState(params=params, target_params=params,
                      opt_state=init_opt_state(cfg, params),
                      n_updates=jnp.zeros((), jnp.int32), target_ready=jnp.zeros((), bool))


def loss_fn(cfg: Config, params, target_params, target_ready, batch: Batch,
            key: jax.Array) -> tuple[jax.Array, dict]:
    """Loss of the online params on one batch (targets without gradient)."""
    graph = Graph(cfg)
    tg = T.make_targets(cfg, graph, params, target_params, target_ready, batch, key)
    out = graph.apply(params, batch.obs[:, 0], tg.actions[:, None])[:, 0]   # [B, H]
    value = T.loss(cfg, out, tg.labels, tg.mask)
    if cfg.output == "collision":
        pred = jax.nn.sigmoid(out)
    else:
        pred = out
    m = tg.mask
    aux = {"pred_mean": jnp.sum(m * pred) / jnp.maximum(m.sum(), 1.0),
           "label_mean": jnp.sum(m * tg.labels) / jnp.maximum(m.sum(), 1.0),
           "mask_frac": m.mean()}
    return value, aux


def update(cfg: Config, state: TrainState, batch: Batch,
           key: jax.Array) -> tuple[TrainState, dict]:
    """One gradient step. Returns the new state and scalar metrics (loss, grad_norm, ...)."""
    (value, aux), grads = jax.value_and_grad(loss_fn, argnums=1, has_aux=True)(
        cfg, state.params, state.target_params, state.target_ready, batch, key)
    flat_params, unravel = ravel_pytree(state.params)
    flat_grads = ravel_pytree(grads)[0]
    updates, opt_state = optimizer(cfg).update(flat_grads, state.opt_state, flat_params)
    params = unravel(flat_params + updates)
    metrics = {"loss": value, "grad_norm": jnp.sqrt(jnp.sum(jnp.square(flat_grads))), **aux}
    return state._replace(params=params, opt_state=opt_state,
                          n_updates=state.n_updates + 1), metrics


def update_target(state: TrainState) -> TrainState:
    """Copy online -> target params; bootstrapping is enabled from now on."""
    return state._replace(target_params=state.params, target_ready=jnp.ones((), bool))


def maybe_update_target(state: TrainState, do: jax.Array) -> TrainState:
    """``update_target`` where ``do`` (bool[]) else unchanged — an elementwise select, cheap and
    exact under vmap (no batched ``lax.cond`` running both branches)."""
    do = jnp.asarray(do, bool)
    target = jax.tree.map(lambda p, t: jnp.where(do, p, t), state.params, state.target_params)
    return state._replace(target_params=target, target_ready=state.target_ready | do)
