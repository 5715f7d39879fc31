"""``experiments.sweep --ray`` on a local Ray cluster: the same progress.csv numbers as the
sequential sweep, finished cells skipped."""
import csv

import pytest

ray = pytest.importorskip("ray")
pytestmark = [pytest.mark.xdist_group("ray"),  # with tests/test_fleet.py's Ray tests: one worker
              pytest.mark.slow]

from experiments import sweep  # noqa: E402

CELLS = ["collision_nobootstrap", "random"]
EXTRA = ["--", "--preset=tiny", "--total-steps=100", "--no-progress"]
TIMING = {"wall_s", "steps_per_s"}  # the only columns allowed to differ


@pytest.fixture(scope="module")
def local_ray():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


def _rows(run):
    with open(run / "seed_0" / "progress.csv") as f:
        return [{k: v for k, v in r.items() if k not in TIMING} for r in csv.DictReader(f)]


def test_ray_sweep_matches_sequential_and_skips_finished(local_ray, tmp_path, capsys):
    seq, par = tmp_path / "seq", tmp_path / "ray"
    assert sweep.main(["--cells", *CELLS, "--out", str(seq), *EXTRA]) == 0
    assert sweep.main(["--ray", "--cells", *CELLS, "--out", str(par), *EXTRA]) == 0
    for cell in CELLS:
        assert sweep.finished(par / cell)
        rows = _rows(par / cell)
        assert rows and rows == _rows(seq / cell), cell
    assert any(r["loss"] for r in _rows(par / CELLS[0]))  # the learner really ran updates
    capsys.readouterr()
    assert sweep.main(["--ray", "--cells", *CELLS, "--out", str(par), *EXTRA]) == 0
    out = capsys.readouterr().out
    assert all(f"sweep: {c} finished already, skipped" in out for c in CELLS)
    assert "sent to Ray" not in out
