"""Test-wide settings: CPU only, and one persistent XLA cache so repeated runs compile once.

Every compiled program is cached, however quick its compile (JAX's default keeps only those over
1 s): the suite compiles hundreds of small programs, and re-tracing is all a warm run then pays.
Subprocesses (the CLI tests, Ray workers) inherit these variables and share the cache.
"""
import os
import tempfile
from pathlib import Path

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR",
                      str(Path(tempfile.gettempdir()) / "gcgjax-test-xla-cache"))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
