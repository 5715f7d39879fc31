"""Which of the planner kernel's products could be bf16: an emulation on any backend.

    python -m experiments.check_bf16_products [--obs 1024] [--samples 4096]

The fused planner kernel (``gcgjax.fused``) has four kinds of product a sequence-step: the action
branch's hidden layer (16 x 128 MAC), W x (128 x 256), U h (64 x 256) and the head (64 x 16).
Its bf16 form rounds all of their operands and misses the agreement bar (96.9% on 256 frames on
an H100). This check rounds the operands of chosen products only, to bf16 or to TF32 (what the
card's f32 products do), accumulates in f32 and keeps everything elementwise in f32, as the
kernel does. It scores each form against true f32 on frames along a driven path, with the
measures of ``experiments.check_fused`` (same best sequence, J's rank correlation, J lost). An
emulation, not the kernel: it says which forms could pass before one is written for a GPU.
"""
from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

from experiments.check_fused import agreement, frames, noisy_params, tf32
from gcgjax import fused, variants
from gcgjax.graph import FORGET_BIAS, Graph, combine
from gcgjax.targets import objective

PRODUCTS = ("branch", "wx", "uh", "heads")

FORMS = {  # name: the rounding of each product's operands
    "f32": dict.fromkeys(PRODUCTS, "f32"),
    "tf32": dict.fromkeys(PRODUCTS, "tf32"),
    "uh_bf16": dict(branch="tf32", wx="tf32", uh="bf16", heads="tf32"),
    "wx_bf16": dict(branch="tf32", wx="bf16", uh="tf32", heads="tf32"),
    "branch_wx_bf16": dict(branch="bf16", wx="bf16", uh="tf32", heads="tf32"),
    "all_but_heads_bf16": dict(branch="bf16", wx="bf16", uh="bf16", heads="tf32"),
    "all_bf16": dict.fromkeys(PRODUCTS, "bf16"),
}

_ROUND = {"f32": lambda x: x, "tf32": tf32,
          "bf16": lambda x: x.astype(jnp.bfloat16).astype(jnp.float32)}


def _product(rounding: str):
    r = _ROUND[rounding]
    return lambda x, w: jnp.dot(r(x), r(w), precision=jax.lax.Precision.HIGHEST)


def rollout(cfg, params: dict, z: jax.Array, actions: jax.Array, form: dict) -> jax.Array:
    """The graph's planner outputs f32[B, K, H] computed as the fused kernel computes them, each
    product's operands rounded per ``form`` ({product: "f32" | "tf32" | "bf16"}).

    z: f32[B, 2u]; actions: f32[B, K, H, 1]. Collision models with the unsquashed cell (the
    kernel's other options are not emulated)."""
    if cfg.output != "collision" or cfg.model.lstm_squash == "tanh":
        raise ValueError("the emulation covers collision models with the unsquashed cell only")
    (w1, b1, w2, b2, wg, ug, al, be1, be2, bias,
     hw1, hb1, hw2, hb2) = fused._kernel_weights(cfg, params)
    branch, wx_of, uh_of, head = (_product(form[p]) for p in PRODUCTS)
    u = cfg.model.lstm_units
    b, k, horizon, _ = actions.shape
    c = jnp.broadcast_to(z[:, None, :u], (b, k, u))
    h = jnp.broadcast_to(z[:, None, u:], (b, k, u))
    ys = []
    for t in range(horizon):
        x = jnp.maximum(actions[:, :, t, :] * w1 + b1, 0.0)     # one input: no product
        x = jnp.maximum(branch(x, w2) + b2, 0.0)
        gates = []
        for g in range(4):
            wx, uh = wx_of(x, wg[g]), uh_of(h, ug[g])
            gates.append((al[g] * wx + be1[g]) * uh + be2[g] * wx + bias[g])
        i, f, gg, o = gates
        c = jax.nn.sigmoid(f + FORGET_BIAS) * c + jax.nn.sigmoid(i) * jnp.tanh(gg)
        h = jax.nn.sigmoid(o) * jnp.tanh(c)
        ys.append(jnp.sum(jnp.maximum(head(h, hw1) + hb1, 0.0) * hw2, -1) + hb2[0])
    return combine(cfg, jnp.stack(ys, -1), None)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--variant", default="collision_nobootstrap")
    p.add_argument("--obs", type=int, default=1024)
    p.add_argument("--samples", type=int, default=4096)
    p.add_argument("--forms", nargs="*", default=[f for f in FORMS if f != "f32"])
    a = p.parse_args(argv)
    cfg = variants.get(a.variant)
    graph = Graph(cfg)
    params = noisy_params(graph)
    z = jax.jit(graph.encode)(params, frames(a.obs))
    acts = jax.random.uniform(jax.random.key(3), (a.obs, a.samples, cfg.horizon, 1),
                              minval=-1, maxval=1)
    n = 8  # frames a call

    def j_of(form):
        f = jax.jit(lambda zz, aa: objective(cfg, rollout(cfg, params, zz, aa, FORMS[form])))
        return np.concatenate([np.asarray(f(z[i:i + n], acts[i:i + n]))
                               for i in range(0, a.obs, n)])

    t0 = time.perf_counter()
    ref = j_of("f32")
    print(f"{jax.devices()[0].device_kind}: K={a.samples} H={cfg.horizon}, {a.obs} obs along a "
          f"driven path; each form against f32 (f32 in {time.perf_counter() - t0:.0f} s)",
          flush=True)
    for form in a.forms:
        same, rmin, rmean, lost = agreement(j_of(form), ref)
        print(f"{form:<20} same best sequence {100 * same:.1f}%; J rank correlation min "
              f"{rmin:.6f} mean {rmean:.6f}; J lost by its choice at most {lost:.2e} of J's "
              f"spread", flush=True)


if __name__ == "__main__":
    main()
