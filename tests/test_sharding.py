"""Seeds sharded over devices give the per-seed results of the unsharded run (4 CPU devices)."""
import os
import subprocess
import sys
import textwrap

SCRIPT = textwrap.dedent("""
    import dataclasses, jax, numpy as np
    from gcgjax import presets, variants
    from gcgjax.driver import Runner
    assert jax.device_count() == 4, jax.devices()
    cfg = presets.tiny(variants.get("collision_nobootstrap"))
    cfg = dataclasses.replace(cfg, train=dataclasses.replace(
        cfg.train, env="empty_hallway", learning_starts=10, replay_capacity=64, chunk_steps=30))
    seeds = [0, 1, 2, 3]
    sharded = Runner(cfg, seeds)
    single = Runner(cfg, seeds, devices=jax.devices()[:1])
    assert sharded.mesh is not None and sharded.mesh.size == 4 and single.mesh is None
    a, la = sharded.chunk(sharded.init(), 30)
    b, lb = single.chunk(single.init(), 30)
    leaf = jax.tree.leaves(a.train.params)[0]
    assert len(leaf.sharding.device_set) == 4, leaf.sharding  # really spread over 4 devices
    assert bool(np.asarray(la.updated).any())
    for x, y in zip(jax.tree.leaves((a, la)), jax.tree.leaves((b, lb))):
        x, y = np.asarray(jax.device_get(x)), np.asarray(jax.device_get(y))
        if np.issubdtype(x.dtype, np.floating):
            np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-6)
        else:
            np.testing.assert_array_equal(x, y)
    print("SHARDED_OK")
""")


def test_sharded_seeds_equal_unsharded():
    flags = os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=4"
    env = dict(os.environ, XLA_FLAGS=flags.strip(), JAX_PLATFORMS="cpu")
    r = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, env=env,
                       timeout=600)
    assert r.returncode == 0 and "SHARDED_OK" in r.stdout, r.stderr[-4000:]
