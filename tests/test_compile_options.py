"""train.cuda_graphs and train.dot_merger: the compile options they ask for, that XLA takes them,
and that the driver's chunk, the fleet's learner and cars and offline learning are compiled with
them."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gcgjax import compile_options, fused, presets, variants
from gcgjax.driver import Runner
from experiments.check_graphs import differences

CONCURRENT = {compile_options.SCHEDULING: "CONCURRENT"}
NO_MERGE = {compile_options.DOT_MERGER: "0"}


def _cfg(**train):
    cfg = presets.tiny(variants.get("collision_nobootstrap"))
    return cfg.replace(train=dataclasses.replace(cfg.train, **train))


def test_no_options_off_a_gpu():
    assert compile_options.for_run(_cfg()) == {}  # this CPU: its compiles stay as they were


def test_on_a_gpu_concurrent_unless_xla_or_set_by_hand(monkeypatch):
    monkeypatch.setattr(fused, "on_gpu", lambda: True)
    monkeypatch.delenv("XLA_FLAGS", raising=False)
    assert compile_options.for_run(_cfg()) == CONCURRENT  # the defaults, lanes not known
    assert compile_options.for_run(_cfg(), 3) == {**CONCURRENT, **NO_MERGE}  # a few seeds
    assert compile_options.for_run(_cfg(cuda_graphs="xla"), 3) == NO_MERGE
    assert compile_options.for_run(_cfg(dot_merger="xla"), 3) == CONCURRENT
    assert compile_options.for_run(_cfg(cuda_graphs="xla", dot_merger="xla"), 3) == {}
    monkeypatch.setenv("XLA_FLAGS", "--xla_gpu_command_buffer_scheduling_mode=SERIALIZE")
    assert compile_options.for_run(_cfg(), 3) == NO_MERGE  # the process's own flag wins
    monkeypatch.setenv("XLA_FLAGS", "--xla_gpu_dot_merger_threshold_mb=8")
    assert compile_options.for_run(_cfg(), 3) == CONCURRENT


def test_auto_turns_the_merger_off_up_to_its_lane_count_only():
    n = compile_options.AUTO_OFF_LANES
    auto, off, xla = _cfg(), _cfg(dot_merger="off"), _cfg(dot_merger="xla")
    assert [compile_options.merger_off(auto, k) for k in (1, n, n + 1, None)] == [
        True, True, False, False]
    assert all(compile_options.merger_off(off, k) for k in (1, n + 1, None))
    assert not any(compile_options.merger_off(xla, k) for k in (1, n + 1, None))


def test_auto_plans_with_the_fused_kernel_from_its_lane_count_on_a_gpu(monkeypatch):
    """planner_kernel "auto" (the default): array ops off a GPU and, on one, below
    AUTO_KERNEL_LANES lanes a device or where the lanes are not known; the kernel from there.
    The Trainer (and so the driver's Runner) plans with what its lanes resolve to."""
    from gcgjax.loop import Trainer

    n = compile_options.AUTO_KERNEL_LANES
    full = variants.get("collision_nobootstrap")  # K = 4096: the kernel's shapes
    assert full.model.planner_kernel == "auto"
    fixed = lambda k: full.replace(model=dataclasses.replace(full.model, planner_kernel=k))
    kernel = compile_options.planner_kernel
    assert [kernel(full, k) for k in (1, n, 64, None)] == ["xla"] * 4  # this CPU
    assert not Trainer(full, 64).graph.uses_kernel(4096)
    monkeypatch.setattr(fused, "on_gpu", lambda: True)
    assert [kernel(full, k) for k in (1, n - 1, n, 64, None)] == [
        "xla", "xla", "pallas", "pallas", "xla"]
    # the training cars a device count: n cars on one lane plan as many observations as n lanes
    fleet = lambda cars: full.replace(train=dataclasses.replace(full.train, cars=cars))  # noqa: E731
    assert [kernel(fleet(n), 1), kernel(fleet(n - 1), 1), kernel(fleet(2), n // 2)] == [
        "pallas", "xla", "pallas"]
    assert kernel(fleet(n), None) == "xla"
    for choice in ("xla", "pallas"):
        assert all(kernel(fixed(choice), k) == choice for k in (1, n, None))
    assert compile_options.with_lanes(full, 3) == fixed("xla")
    assert Trainer(full, n).graph.uses_kernel(4096)
    assert not Trainer(full, n - 1).graph.uses_kernel(4096)
    assert not Trainer(full).graph.uses_kernel(4096)
    assert Runner(full, list(range(n))).trainer.cfg.model.planner_kernel == "pallas"
    assert Runner(full, [0, 1, 2]).trainer.cfg.model.planner_kernel == "xla"


def test_the_kernel_changing_passes_hold_for_a_gpu_target_on_any_host(monkeypatch):
    """``passes`` is what a deviceless compile for a GPU (``profile_step --static``) takes."""
    monkeypatch.delenv("XLA_FLAGS", raising=False)
    monkeypatch.setattr(fused, "on_gpu", lambda: False)
    assert compile_options.passes(_cfg(), 3) == NO_MERGE
    assert compile_options.passes(_cfg(), 64) == {}
    assert compile_options.passes(_cfg(dot_merger="off"), 64) == NO_MERGE
    assert compile_options.passes(_cfg(dot_merger="xla"), 3) == {}


def test_xla_takes_the_options_by_name_and_value(monkeypatch):
    """A misspelt option or mode is an error at compile time (checked here, on a CPU)."""
    monkeypatch.setattr(fused, "on_gpu", lambda: True)
    monkeypatch.delenv("XLA_FLAGS", raising=False)
    f = jax.jit(lambda x: 2 * x).lower(jnp.ones(3))
    np.testing.assert_array_equal(f.compile(compile_options.for_run(_cfg()))(jnp.ones(3)), 2.0)
    with pytest.raises(Exception, match="not a valid enum value"):
        f.compile({compile_options.SCHEDULING: "CONCURENT"})
    with pytest.raises(Exception, match="No such compile option"):
        f.compile({compile_options.DOT_MERGER + "s": "0"})


def test_the_driver_compiles_a_chunk_with_the_runs_options(monkeypatch):
    seen = []

    def options(cfg, lanes=None):
        seen.append((cfg.train.cuda_graphs, lanes))
        return {"xla_no_such_option": "1"}  # XLA refuses it: proof that it reached the compile

    monkeypatch.setattr(compile_options, "for_run", options)
    runner = Runner(_cfg(cuda_graphs="xla"), [0, 1])
    with pytest.raises(Exception, match="xla_no_such_option"):
        runner.chunk(runner.init(), 2)
    assert seen == [("xla", 2)]  # with its lanes a device (one CPU device here)


def test_differences_counts_leaves_and_the_largest_gap():
    a = {"x": np.zeros(3, np.float32), "k": jax.random.key_data(jax.random.key(0)),
         "n": np.array([1, 2], np.int32)}
    assert differences(a, a) == (0, 0.0)
    b = dict(a, x=np.array([0.0, 0.5, -0.25], np.float32), n=np.array([1, 5], np.int32))
    assert differences(a, b) == (2, 3.0)
    assert differences({"x": np.array([np.nan])}, {"x": np.array([np.nan])}) == (0, 0.0)


def test_jit_compiles_with_the_runs_options(monkeypatch):
    monkeypatch.setattr(compile_options, "for_run",
                        lambda cfg, lanes=None: {"xla_no_such_option": "1"})
    f = compile_options.jit(_cfg(), lambda x: 2 * x)
    with pytest.raises(Exception, match="xla_no_such_option"):
        f(jnp.ones(3))
    monkeypatch.setattr(compile_options, "for_run", lambda cfg, lanes=None: {})
    np.testing.assert_array_equal(compile_options.jit(_cfg(), lambda x: 2 * x)(jnp.ones(3)), 2.0)


def test_the_fleet_learner_cars_and_offline_jit_with_the_runs_options(monkeypatch):
    """Their programs go through ``compile_options.jit`` with the run's config."""
    from gcgjax import offline
    from gcgjax.fleet.actor import CarCore
    from gcgjax.fleet.learner import FleetSizes, LearnerCore
    seen = []
    real = compile_options.jit

    def jit(cfg, fn, lanes=None, **kw):
        seen.append((cfg.train.cuda_graphs, getattr(fn, "__name__", "")))
        return real(cfg, fn, lanes, **kw)

    monkeypatch.setattr(compile_options, "jit", jit)
    cfg = _cfg(cuda_graphs="xla", env="empty_hallway")
    LearnerCore(cfg, FleetSizes(cars=1, chunk=4, capacity=64), jax.random.key(0))
    CarCore(cfg, actor_id=0, chunk=4, seed=0)
    offline.make_chunk(cfg, None, 2)
    assert seen == [("xla", "_add_chunk"), ("xla", "_run_rounds"), ("xla", "_act_fn"),
                    ("xla", "chunk")]
