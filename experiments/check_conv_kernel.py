"""``model.conv_impl="pallas"`` against the einsum convs on this machine's backend: the encoding
and every encoder gradient, on camera frames, at both matmul precisions.

    python -m experiments.check_conv_kernel [--variant collision_nobootstrap] [--obs 96]

On a GPU this runs the Triton kernels themselves (the CPU test, tests/test_graph.py, runs them in
Pallas' interpret mode). The reference is the einsum convs at "highest" (f32). Per precision it
prints max |Δ| / max |reference| of the encoding and of each encoder parameter's gradient for
both implementations, and FAIL where "pallas"'s error exceeds twice "einsum"'s at the same
precision or FLOOR, whichever is larger. At "high" (the variants' TF32 on a GPU) both round
products to TF32, so their errors against f32 are of one size; the gradient of sum(sin(20 z))
magnifies them 20-fold. Exits 1 on a FAIL. A check, not a test.
"""
from __future__ import annotations

import argparse
import dataclasses
import sys

import jax
import jax.numpy as jnp
import numpy as np

from experiments.check_fused import frames, noisy_params
from gcgjax import variants
from gcgjax.graph import Graph

PRECISIONS = ("highest", "high")
FLOOR = 1e-4  # f32 rounding of the sums in another order


def with_model(cfg, **changes):
    return dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, **changes))


def encode_and_grad(cfg, params, obs: jax.Array) -> tuple[jax.Array, dict]:
    """The encoding z [N, F] and the gradient of sum(sin(20 z)) for the encoder's parameters."""
    g = Graph(cfg)
    z = jax.jit(g.encode)(params, obs)
    d = jax.jit(jax.grad(lambda p: jnp.sum(jnp.sin(20.0 * g.encode(p, obs)))))(params)
    return z, {k: v for k, v in d["params"].items() if k.startswith("convs_") or k == "obs_fc"}


def errors(got, ref) -> dict[str, float]:
    """max |Δ| / max |ref| of the encoding and of each encoder gradient leaf."""
    rel = lambda a, b: float(jnp.abs(a - b).max() / jnp.abs(b).max())
    out = {"encoding": rel(got[0], ref[0])}
    for (path, b), a in zip(jax.tree_util.tree_flatten_with_path(ref[1])[0],
                            jax.tree.leaves(got[1])):
        out[jax.tree_util.keystr(path)] = rel(a, b)
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variant", default="collision_nobootstrap")
    ap.add_argument("--obs", type=int, default=96, help="frames (3 seeds x 32 windows: 96)")
    a = ap.parse_args(argv)
    base = variants.get(a.variant)
    obs = frames(a.obs)
    print(f"backend {jax.default_backend()}, {jax.devices()[0].device_kind}, {a.variant}, "
          f"{a.obs} frames {tuple(obs.shape[1:])}", flush=True)
    params = noisy_params(Graph(base))
    ref = encode_and_grad(with_model(base, conv_impl="einsum", matmul_precision="highest"),
                          params, obs)
    failed = False
    print(f"{'':8s} {'':32s} {'einsum':>9s} {'pallas':>9s}   (against einsum at highest)")
    for prec in PRECISIONS:
        err = {impl: errors(encode_and_grad(with_model(base, conv_impl=impl,
                                                        matmul_precision=prec), params, obs), ref)
               for impl in ("einsum", "pallas")}
        for name, e in err["einsum"].items():
            p = err["pallas"][name]
            bad = not np.isfinite(p) or p > max(2.0 * e, FLOOR)
            failed |= bad
            print(f"{prec:8s} {name:32s} {e:9.2e} {p:9.2e}{'  FAIL' if bad else ''}", flush=True)
    print("FAIL" if failed else "all within tolerance")
    sys.exit(1 if failed else 0)


if __name__ == "__main__":
    main()
