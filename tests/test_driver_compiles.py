"""How many training programs a run compiles: one on an accelerator, two on a CPU (a short first
call, for an early rate, then the full chunk)."""
import pytest

from gcgjax import driver, fused
from gcgjax.train import main


@pytest.mark.parametrize("backend,lengths", [("cpu", [10, 50]), ("gpu", [50])])
def test_chunk_lengths_compiled(tmp_path, monkeypatch, backend, lengths):
    seen = []
    real = driver.Runner._compile

    def spy(self, spec, num_steps):
        seen.append(num_steps)
        return real(self, spec, num_steps)

    monkeypatch.setattr(driver.Runner, "_compile", spy)
    monkeypatch.setattr(driver.jax, "default_backend", lambda: backend)
    monkeypatch.setattr(fused, "on_gpu", lambda: False)  # the kernels still compile for this CPU
    code = main(["--variant=collision_nobootstrap", "--preset=tiny", "--seeds=1",
                 "--total-steps=100", "--train.chunk-steps=50", "--no-progress",
                 f"--out={tmp_path / 'run'}"])
    assert code == 0
    assert seen == lengths
