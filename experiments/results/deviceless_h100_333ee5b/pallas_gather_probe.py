import functools, jax, jax.numpy as jnp, numpy as np
from jax.experimental import pallas as pl
from experiments import gpu_targets
# conv1 im2col of one image inside a kernel: a0 [144(pad 256), 32] -> patches [64, 16 taps, 32]
idx = np.zeros((64, 16), np.int32)  # out position x tap -> input position (255 = zero row)
idx[:] = 255
def kern(idx_ref, a_ref, w_ref, o_ref):
    acc = jnp.zeros((64, 64), jnp.float32)
    for t in range(16):
        rows = idx_ref[:, t]                       # [64] int32
        x = a_ref[rows, :]                          # gather rows: [64, 32]
        acc += jnp.dot(x, w_ref[t], preferred_element_type=jnp.float32)
    o_ref[...] = acc
def f(idx, a, w):
    from jax.experimental.pallas import triton as pltriton
    return pl.pallas_call(kern, out_shape=jax.ShapeDtypeStruct((64, 64), jnp.float32), compiler_params=pltriton.CompilerParams(num_warps=4, num_stages=1))(idx, a, w)
dev = gpu_targets.device("h100")
args = gpu_targets.placed((jax.ShapeDtypeStruct((64,16), jnp.int32), jax.ShapeDtypeStruct((256,32), jnp.float32), jax.ShapeDtypeStruct((16,32,64), jnp.float32)), dev)
with gpu_targets.compiling_for(dev):
    try:
        c = jax.jit(f).lower(*args).compile()
        print("lowered and compiled:", "triton" in c.as_text().lower())
    except Exception as e:
        print("FAILED:", type(e).__name__, str(e)[:600])
