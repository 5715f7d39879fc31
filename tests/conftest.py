"""Test-wide settings: CPU only, and one persistent XLA cache so repeated runs compile once."""
import os
import tempfile
from pathlib import Path

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR",
                      str(Path(tempfile.gettempdir()) / "gcgjax-test-xla-cache"))
