"""train.cuda_graphs: the compile options it asks for, that XLA takes them, and that the driver's
chunk, the fleet's learner and cars and offline learning are compiled with them."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gcgjax import compile_options, fused, presets, variants
from gcgjax.driver import Runner
from experiments.check_graphs import differences

CONCURRENT = {compile_options.SCHEDULING: "CONCURRENT"}


def _cfg(**train):
    cfg = presets.tiny(variants.get("collision_nobootstrap"))
    return cfg.replace(train=dataclasses.replace(cfg.train, **train))


def test_no_options_off_a_gpu():
    assert compile_options.for_run(_cfg()) == {}  # this CPU: its compiles stay as they were


def test_on_a_gpu_concurrent_unless_xla_or_set_by_hand(monkeypatch):
    monkeypatch.setattr(fused, "on_gpu", lambda: True)
    monkeypatch.delenv("XLA_FLAGS", raising=False)
    assert compile_options.for_run(_cfg()) == CONCURRENT  # the default
    assert compile_options.for_run(_cfg(cuda_graphs="xla")) == {}
    monkeypatch.setenv("XLA_FLAGS", "--xla_gpu_command_buffer_scheduling_mode=SERIALIZE")
    assert compile_options.for_run(_cfg()) == {}  # the process's own flag wins


def test_xla_takes_the_options_by_name_and_value(monkeypatch):
    """A misspelt option or mode is an error at compile time (checked here, on a CPU)."""
    monkeypatch.setattr(fused, "on_gpu", lambda: True)
    monkeypatch.delenv("XLA_FLAGS", raising=False)
    f = jax.jit(lambda x: 2 * x).lower(jnp.ones(3))
    np.testing.assert_array_equal(f.compile(compile_options.for_run(_cfg()))(jnp.ones(3)), 2.0)
    with pytest.raises(Exception, match="not a valid enum value"):
        f.compile({compile_options.SCHEDULING: "CONCURENT"})


def test_the_driver_compiles_a_chunk_with_the_runs_options(monkeypatch):
    seen = []

    def options(cfg):
        seen.append(cfg.train.cuda_graphs)
        return {"xla_no_such_option": "1"}  # XLA refuses it: proof that it reached the compile

    monkeypatch.setattr(compile_options, "for_run", options)
    runner = Runner(_cfg(cuda_graphs="xla"), [0])
    with pytest.raises(Exception, match="xla_no_such_option"):
        runner.chunk(runner.init(), 2)
    assert seen == ["xla"]


def test_differences_counts_leaves_and_the_largest_gap():
    a = {"x": np.zeros(3, np.float32), "k": jax.random.key_data(jax.random.key(0)),
         "n": np.array([1, 2], np.int32)}
    assert differences(a, a) == (0, 0.0)
    b = dict(a, x=np.array([0.0, 0.5, -0.25], np.float32), n=np.array([1, 5], np.int32))
    assert differences(a, b) == (2, 3.0)
    assert differences({"x": np.array([np.nan])}, {"x": np.array([np.nan])}) == (0, 0.0)


def test_jit_compiles_with_the_runs_options(monkeypatch):
    monkeypatch.setattr(compile_options, "for_run", lambda cfg: {"xla_no_such_option": "1"})
    f = compile_options.jit(_cfg(), lambda x: 2 * x)
    with pytest.raises(Exception, match="xla_no_such_option"):
        f(jnp.ones(3))
    monkeypatch.setattr(compile_options, "for_run", lambda cfg: {})
    np.testing.assert_array_equal(compile_options.jit(_cfg(), lambda x: 2 * x)(jnp.ones(3)), 2.0)


def test_the_fleet_learner_cars_and_offline_jit_with_the_runs_options(monkeypatch):
    """Their programs go through ``compile_options.jit`` with the run's config."""
    from gcgjax import offline
    from gcgjax.fleet.actor import CarCore
    from gcgjax.fleet.learner import FleetSizes, LearnerCore
    seen = []
    real = compile_options.jit

    def jit(cfg, fn, **kw):
        seen.append((cfg.train.cuda_graphs, getattr(fn, "__name__", "")))
        return real(cfg, fn, **kw)

    monkeypatch.setattr(compile_options, "jit", jit)
    cfg = _cfg(cuda_graphs="xla", env="empty_hallway")
    LearnerCore(cfg, FleetSizes(cars=1, chunk=4, capacity=64), jax.random.key(0))
    CarCore(cfg, actor_id=0, chunk=4, seed=0)
    offline.make_chunk(cfg, None, 2)
    assert seen == [("xla", "_add_chunk"), ("xla", "_run_rounds"), ("xla", "_act_fn"),
                    ("xla", "chunk")]
