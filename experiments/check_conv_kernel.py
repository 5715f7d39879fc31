"""``model.conv_impl="pallas"`` against the einsum convs on this machine's backend: the encoding
and every encoder gradient, on camera frames, at both matmul precisions.

    python -m experiments.check_conv_kernel [--variant collision_nobootstrap] [--obs 96]

On a GPU this runs the Triton kernels themselves (the CPU test, tests/test_graph.py, runs them in
Pallas' interpret mode). Prints, per precision, max |Δ| / max |reference| of the encoding and of
each encoder parameter's gradient, and FAIL where one exceeds its tolerance (1e-4 at "highest",
2e-2 at "high", the variants' TF32 on a GPU); exits 1 on a FAIL. A check, not a test.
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

TOLERANCE = {"highest": 1e-4, "high": 2e-2}


def compare(cfg, obs: jax.Array) -> dict[str, float]:
    """max |Δ| / max |ref| of the encoding and of each encoder gradient: "pallas" against
    "einsum" under ``cfg``'s model (its other fields as they are). obs: uint8[N, h, w, F]."""
    with_impl = lambda impl: dataclasses.replace(cfg, model=dataclasses.replace(cfg.model,
                                                                              conv_impl=impl))
    graphs = {impl: Graph(with_impl(impl)) for impl in ("einsum", "pallas")}
    params = noisy_params(graphs["einsum"])

    def both(g):
        z = jax.jit(g.encode)(params, obs)
        d = jax.jit(jax.grad(lambda p: jnp.sum(jnp.sin(20.0 * g.encode(p, obs)))))(params)
        return z, d["params"]

    (z_e, d_e), (z_p, d_p) = both(graphs["einsum"]), both(graphs["pallas"])
    rel = lambda a, b: float(jnp.abs(a - b).max() / jnp.abs(b).max())
    out = {"encoding": rel(z_p, z_e)}
    encoder = lambda d: {k: v for k, v in d.items() if k.startswith("convs_") or k == "obs_fc"}
    for (path, b), a in zip(jax.tree_util.tree_flatten_with_path(encoder(d_e))[0],
                            jax.tree.leaves(encoder(d_p))):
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
    failed = False
    for prec, tol in TOLERANCE.items():
        cfg = dataclasses.replace(base, model=dataclasses.replace(base.model,
                                                                  matmul_precision=prec))
        for name, err in compare(cfg, obs).items():
            bad = not np.isfinite(err) or err > tol
            failed |= bad
            print(f"{prec:8s} {name:32s} {err:.2e}{'  FAIL' if bad else ''}", flush=True)
    print("FAIL" if failed else "all within tolerance")
    sys.exit(1 if failed else 0)


if __name__ == "__main__":
    main()
