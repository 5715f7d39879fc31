"""Test-wide settings: CPU only, one persistent XLA cache, and how pytest-xdist shares the work.

Every compiled program is cached, however quick its compile (JAX's default keeps only those over
1 s): the suite compiles hundreds of small programs, and a warm run then pays only for tracing.
Subprocesses (the CLI tests, Ray workers) inherit these variables and share the cache.

XLA's CPU backend runs LLVM at optimisation level 1, not its default 2: most tests compile far
more than they compute, and level 1 compiles quicker without slowing the arithmetic. Measured on a
2-core host, cold cache: the eval_every loop test 203 s -> 142 s, the learning test's run 202 s ->
161 s (level 0: 114 s and 427 s); experiments/results/README.md, 2026-12-19. Rounding may differ
from level 2's; no test compares against numbers computed in another process without the flag.
"""
import os
import tempfile
from pathlib import Path

import pytest

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR",
                      str(Path(tempfile.gettempdir()) / "gcgjax-test-xla-cache"))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
if "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "")
                               + " --xla_backend_optimization_level=1").strip()


def _rank(item) -> int:
    """pytest-xdist (2 workers, pyproject's addopts) hands out work in collection order: the
    longest pieces go first, so that neither worker is left with one at the end. The learning
    test, then the tests on the local Ray cluster (one group, one worker), then the CLI file (its
    shared trained run); everything else keeps its order."""
    if item.path.name == "test_learning.py":
        return 0
    group = item.get_closest_marker("xdist_group")
    if group and group.args == ("ray",):
        return 1
    return 2 if item.path.name == "test_cli.py" else 3


def pytest_collection_modifyitems(config, items):
    items.sort(key=_rank)  # stable: within a file, and among the rest, the order stays
    for item in items:
        if item.get_closest_marker("xdist_group"):
            continue
        # Tests sharing a module-scoped fixture of their own file (a trained run, a compiled
        # world) go to one worker, so that the fixture is built once.
        module = item.nodeid.split("::")[0]
        if any(d.scope != "function" and d.baseid == module
               for defs in item._fixtureinfo.name2fixturedefs.values() for d in defs):
            item.add_marker(pytest.mark.xdist_group(module))
