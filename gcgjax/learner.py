"""The train state, one gradient update, and the target-network update.

    state = init(cfg, key)
    state, metrics = update(cfg, state, batch, key)      # jit with cfg static, or close over cfg
    state = follow_target(cfg, state, do)               # do: bool[], a select (no lax.cond);
                                                        # nothing where cfg does not bootstrap

All pure functions of pytrees: jit-able and vmappable over a leading seed axis of
``state``/``batch``/``key`` (``jax.vmap(partial(update, cfg))``).

Optimiser (``cfg.optim``; ``docs/design.md``, "Optimiser"): coupled L2 weight decay (wd * param
added to the gradient, i.e. 0.5 * wd * ||param||^2 in the loss, like the TF reference's
regulariser) on the weight matrices only (``decay_on="kernels"``) or on all params ("all") ->
clip each parameter tensor's gradient to norm ``clip_norm`` (``clip="per_tensor"``, the
reference's per-variable clip) or the whole gradient by its global norm ("global") ->
Adam(lr, eps). ``metrics["grad_norm"]`` is the global norm of the loss gradient before decay and
clipping. ``opt_state`` holds Adam's moments as flat f32 vectors (one layout for checkpoints).
With the per-tensor clip (the default), ``update`` runs the step leaf by leaf
(``_leafwise_step``): each tensor's norm and update wait only for its own gradient, which
shortens an update's chain of dependent kernels on a GPU (2.205 against 2.306 ms a step at 3
seeds, H100, 94fa479). With the global clip the optimiser runs on the parameters raveled into
one vector (``optimizer``), a handful of fused elementwise ops; its per-tensor form (static
segment ids, a 0/1 decay mask) builds ``opt_state`` and is the reference the leafwise step is
tested against.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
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


ADAM_B1, ADAM_B2 = 0.9, 0.999  # optax's defaults, named for the leaf-by-leaf step

DECAYED = ("kernel", "W", "U")
"""Parameter names that get weight decay under ``decay_on="kernels"``: Flax conv/dense kernels
and the MI-LSTM's W and U (the reference regularises exactly its weight matrices)."""


def _leaf_name(path) -> str:
    """A parameter leaf's own name ("kernel", "bias", "W", ...) from its tree path."""
    return getattr(path[-1], "key", str(path[-1]))


def _leaf_layout(params) -> tuple[np.ndarray, np.ndarray]:
    """Static (segment id, decay 0/1) per element of the raveled ``params`` (ravel_pytree order)."""
    leaves = jax.tree_util.tree_flatten_with_path(params)[0]
    ids, mask = [], []
    for i, (path, leaf) in enumerate(leaves):
        name = _leaf_name(path)
        ids.append(np.full((int(np.prod(leaf.shape)),), i, np.int32))
        mask.append(np.full((int(np.prod(leaf.shape)),), float(name in DECAYED), np.float32))
    return np.concatenate(ids), np.concatenate(mask)


def clip_per_segment(max_norm: float, segment_ids: np.ndarray,
                     block: int = 1024) -> optax.GradientTransformation:
    """Clip each segment (parameter tensor) of a flat update to norm <= max_norm on its own,
    as TF's per-variable ``clip_by_norm``: g * max_norm / max(||g||, max_norm).

    The squared norms take two kernels whatever the number of segments: the flat vector is read
    as rows of ``block`` elements, each row inside one segment (a segment's last row is padded),
    summed per row in one reduction, then per segment by a small static 0/1 matrix. (A sum per
    segment is one reduction kernel each, ~20 per update; a ``segment_sum`` a scatter-add of every
    element into ~20 addresses.)
    """
    segment_ids = np.asarray(segment_ids)
    n = len(segment_ids)
    starts = np.flatnonzero(np.r_[True, segment_ids[1:] != segment_ids[:-1]])
    bounds = list(zip(starts.tolist(), np.r_[starts[1:], n].tolist()))
    rows = [s for s, (a, b) in enumerate(bounds) for _ in range(a, b, block)]
    row_of = np.zeros((len(rows), len(bounds)), np.float32)
    row_of[np.arange(len(rows)), rows] = 1.0

    def clip(updates, params=None):
        del params
        # Static slices, each segment zero-padded to whole rows. (A gather of the rows was one
        # strided read: under the seeds' vmap XLA put the seed axis innermost, 33 us an update on
        # an H200.)
        sq = jnp.concatenate([jnp.pad(jnp.square(updates[a:b]), (0, -(b - a) % block))
                              .reshape(-1, block) for a, b in bounds])
        norms = jnp.sqrt(jnp.dot(sq.sum(axis=1), row_of, precision=jax.lax.Precision.HIGHEST))
        scale = max_norm / jnp.maximum(norms, max_norm)
        return updates * jnp.concatenate([jnp.broadcast_to(scale[i], (b - a,))
                                          for i, (a, b) in enumerate(bounds)])

    return optax.stateless(clip)


def decay_and_clip(cfg: Config, params) -> optax.GradientTransformation:
    """Weight decay then clipping (``cfg.optim``) on the raveled ``params``' flat gradient."""
    o = cfg.optim
    segment_ids, kernel_mask = _leaf_layout(params)
    if o.decay_on == "kernels":
        decay_mask = jnp.asarray(kernel_mask)
        decay = optax.stateless(lambda g, p: g + o.weight_decay * decay_mask * p)
    else:
        decay = optax.add_decayed_weights(o.weight_decay)
    if o.clip == "per_tensor":
        clip = clip_per_segment(o.clip_norm, segment_ids)
    else:
        clip = optax.clip_by_global_norm(o.clip_norm)
    return optax.chain(decay, clip)


def optimizer(cfg: Config, params) -> optax.GradientTransformation:
    """The optimiser of the raveled ``params`` (any pytree of arrays or of their shapes)."""
    o = cfg.optim
    return optax.chain(decay_and_clip(cfg, params),
                       optax.adam(o.lr, b1=ADAM_B1, b2=ADAM_B2, eps=o.adam_eps))


def init_opt_state(cfg: Config, params) -> optax.OptState:
    """Optimiser state of ``params`` (over their raveled vector)."""
    return optimizer(cfg, params).init(ravel_pytree(params)[0])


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
    pred = T.collision_prob(cfg, out) if cfg.output == "collision" else out
    m = tg.mask
    # Logged per chunk (progress.csv): what the net predicts vs its labels on the trained steps,
    # and the fraction of (window, step) entries in the loss (clip / label-horizon masking).
    aux = {"pred_mean": jnp.sum(m * pred) / jnp.maximum(m.sum(), 1.0),
           "label_mean": jnp.sum(m * tg.labels) / jnp.maximum(m.sum(), 1.0),
           "mask_frac": m.mean()}
    return value, aux


def update(cfg: Config, state: TrainState, batch: Batch,
           key: jax.Array) -> tuple[TrainState, dict]:
    """One gradient step. Returns the new state and scalar metrics (loss, grad_norm, ...)."""
    (value, aux), grads = jax.value_and_grad(loss_fn, argnums=1, has_aux=True)(
        cfg, state.params, state.target_params, state.target_ready, batch, key)
    if cfg.optim.clip == "per_tensor":
        params, opt_state = _leafwise_step(cfg, state.params, grads, state.opt_state)
    else:
        flat_params, unravel = ravel_pytree(state.params)
        flat_grads = ravel_pytree(grads)[0]
        updates, opt_state = optimizer(cfg, state.params).update(flat_grads, state.opt_state,
                                                                 flat_params)
        # Each leaf adds its slice of the update (the same f32 sums), not the flat update to the
        # flat parameters then sliced: fewer kernels, and no flat copy of the new parameters.
        params = jax.tree.map(jnp.add, state.params, unravel(updates))
    metrics = {"loss": value, "grad_norm": optax.tree.norm(grads), **aux}
    return state._replace(params=params, opt_state=opt_state,
                          n_updates=state.n_updates + 1), metrics


def _leafwise_step(cfg: Config, params, grads, opt_state):
    """``optimizer``'s step (decay, per-tensor clip, Adam) leaf by leaf: each tensor's norm and
    update wait only for its own gradient. The moments stay one flat vector each (slices)."""
    o = cfg.optim
    inner, (adam, rest) = opt_state
    count = optax.safe_int32_increment(adam.count)
    b1, b2 = ADAM_B1, ADAM_B2
    c1, c2 = 1 - b1 ** count, 1 - b2 ** count
    leaves, treedef = jax.tree_util.tree_flatten_with_path(params)
    out, mus, nus, off = [], [], [], 0
    for (path, p), g in zip(leaves, jax.tree.leaves(grads)):
        n = p.size
        # The barrier (it computes nothing) gives this update its own name for p, so that XLA
        # cannot fuse it with another reader of p into one kernel: compiled for an H100, the
        # second conv's weight update shared a kernel with the transpose of its weights that
        # the input gradient needs, which then waited for the weights' gradient norm.
        p, g = jax.lax.optimization_barrier((p, g))
        decayed = o.decay_on == "all" or _leaf_name(path) in DECAYED
        decay = (lambda g, p: g + o.weight_decay * p) if decayed else (lambda g, p: g)
        # The norm reads its own copy of (p, g) (a second barrier, computing nothing): with one,
        # XLA fuses the decay into the norm's reduction and writes the decayed gradient out
        # whole for Adam to read back; apart, each kernel recomputes it from p and g.
        norm = jnp.sqrt(jnp.sum(jnp.square(decay(*jax.lax.optimization_barrier((g, p))))))
        g = decay(g, p)
        g = g * (o.clip_norm / jnp.maximum(norm, o.clip_norm))
        mu = (1 - b1) * g + b1 * adam.mu[off:off + n].reshape(p.shape)
        nu = (1 - b2) * jnp.square(g) + b2 * adam.nu[off:off + n].reshape(p.shape)
        out.append(p - o.lr * ((mu / c1) / (jnp.sqrt(nu / c2) + o.adam_eps)))
        mus.append(mu.ravel())
        nus.append(nu.ravel())
        off += n
    adam = adam._replace(count=count, mu=jnp.concatenate(mus), nu=jnp.concatenate(nus))
    return jax.tree_util.tree_unflatten(treedef, out), (inner, (adam, rest))


def update_target(state: TrainState) -> TrainState:
    """Copy online -> target params; bootstrapping is enabled from now on."""
    return state._replace(target_params=state.params, target_ready=jnp.ones((), bool))


def maybe_update_target(state: TrainState, do: jax.Array) -> TrainState:
    """``update_target`` where ``do`` (bool[]) else unchanged — an elementwise select, cheap and
    exact under vmap (no batched ``lax.cond`` running both branches).

    Not ``optax.periodic_update``: that keys on an update count, while the target follows env
    steps (``train.target_update_every``) and must also raise ``target_ready``; the select is the
    same arithmetic with the decision left to the caller (``gcgjax.loop``)."""
    do = jnp.asarray(do, bool)
    target = jax.tree.map(lambda p, t: jnp.where(do, p, t), state.params, state.target_params)
    return state._replace(target_params=target, target_ready=state.target_ready | do)


def follow_target(cfg: Config, state: TrainState, do: jax.Array) -> TrainState:
    """``maybe_update_target`` where ``cfg`` bootstraps; else ``state`` as it is. Without a
    bootstrap nothing reads the target, and its select would read and write a copy of every
    parameter each env step (210 MB a step at 64 seeds, compiled for an H100; H100, f7a0ccc:
    25.739 against 25.915 ms a step at 64 seeds, 1.938 against 1.935 at 3)."""
    return maybe_update_target(state, do) if cfg.bootstrap else state
