"""Compile the fused planner kernel for an H100 on this CPU, dumping its PTX (argv[1]: dump dir)."""
import sys
import jax
import jax.numpy as jnp
from experiments import gpu_targets
dev = gpu_targets.device("h100")
from gcgjax import fused, variants
from gcgjax.graph import Graph

cfg = variants.get("collision_nobootstrap")
params = Graph(cfg).init(jax.random.key(0))
f = jax.jit(lambda p, z, a: fused.rollout_heads(cfg, p, z, a, interpret=False))
shapes = (jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype), params),
          jax.ShapeDtypeStruct((2, 128), jnp.float32),
          jax.ShapeDtypeStruct((2, 4096, 16, 1), jnp.float32))
with gpu_targets.compiling_for(dev):
    f.lower(*gpu_targets.placed(shapes, dev)).compile()
print("compiled")
