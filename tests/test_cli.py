"""The CLI as a researcher uses it: smoke run, bad input, kill -9 and resume, seeds, checkpoints."""
import csv
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from gcgjax.train import main

TINY = ["--preset=tiny", "--env=empty_hallway", "--no-progress", "--total-steps=300"]
VOLATILE = {"wall_s", "steps_per_s"}  # timing columns: the only ones allowed to differ


def _cli(*args, timeout=240):
    return subprocess.run([sys.executable, "-m", "gcgjax.train", *args], capture_output=True,
                          text=True, timeout=timeout, env=os.environ.copy())


def _rows(path):
    with open(path, newline="") as f:
        return [{k: v for k, v in r.items() if k not in VOLATILE} for r in csv.DictReader(f)]


def _final_arrays(run_dir):
    import orbax.checkpoint as ocp
    ckpts = run_dir / "checkpoints"
    last = max(int(p.name) for p in ckpts.iterdir() if p.name.isdigit())
    tree = ocp.StandardCheckpointer().restore((ckpts / str(last) / "default").resolve())
    import jax
    return last, [np.asarray(x) for x in jax.tree.leaves(tree)]


@pytest.mark.parametrize("argv,needle", [
    (["--variant=no_such_variant"], "unknown variant"),
    (["--env=moon_base"], "unknown env"),
    (["--no-such-field=3"], "Unrecognized options"),
    (["--horizon=0"], "horizon"),
    (["--loss=ce", "--output=value"], "config field `loss`"),
    (["--seeds=0"], "--seeds"),
    (["--preset=huge"], "unknown preset"),
])
def test_bad_input_is_one_message_exit_2_nothing_written(tmp_path, capsys, argv, needle):
    out = tmp_path / "run"
    assert main([*argv, f"--out={out}"]) == 2
    err = capsys.readouterr().err
    assert needle in err
    assert not out.exists()


def test_unusable_out_fails_before_compute(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert main([*TINY, f"--out={blocker}"]) == 2
    assert "not a directory" in capsys.readouterr().err
    if os.geteuid() != 0:  # root can write anywhere: only the non-root case is checkable
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        assert main([*TINY, f"--out={ro / 'run'}"]) == 2
    assert main(["--resume", f"--out={tmp_path / 'nothing_here'}"]) == 2


def test_exit_status_2_from_the_shell(tmp_path):
    r = _cli("--variant=nope", f"--out={tmp_path / 'x'}")
    assert r.returncode == 2 and "unknown variant" in r.stderr
    assert not (tmp_path / "x").exists()


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    out = tmp_path_factory.mktemp("cli") / "full"
    r = _cli(*TINY, "--seeds=2", f"--out={out}")
    assert r.returncode == 0, r.stderr[-3000:]
    return out, r.stdout


def test_smoke_run_writes_config_logs_tensorboard_checkpoints(uninterrupted):
    out, stdout = uninterrupted
    assert (out / "config.json").is_file()
    for s in (0, 1):
        rows = _rows(out / f"seed_{s}" / "progress.csv")
        assert [int(r["step"]) for r in rows] == [100, 200, 300]
        assert any(p.name.startswith("events") for p in (out / f"seed_{s}" / "tb").iterdir())
        assert float(rows[-1]["episodes"]) >= 1 and rows[-1]["loss"] != ""
    assert "no GPU" in stdout and "done" in stdout and "seed 1" in stdout


def test_seeds_differ(uninterrupted):
    out, _ = uninterrupted
    a, b = (_rows(out / f"seed_{s}" / "progress.csv") for s in (0, 1))
    assert a != b


def test_kill_and_resume_equals_uninterrupted_run(uninterrupted, tmp_path):
    full, _ = uninterrupted
    out = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-m", "gcgjax.train", *TINY, "--seeds=2",
                             f"--out={out}"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 240
    while not (out / "checkpoints" / "200").is_dir() and time.time() < deadline:
        assert proc.poll() is None, "the run ended before it could be killed"
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    r = _cli("--resume", f"--out={out}", "--no-progress")
    assert r.returncode == 0, r.stderr[-3000:]
    for s in (0, 1):  # identical logs (same seed, another process: the run repeats exactly)
        assert _rows(out / f"seed_{s}" / "progress.csv") == _rows(full / f"seed_{s}" / "progress.csv")
    step_a, leaves_a = _final_arrays(full)
    step_b, leaves_b = _final_arrays(out)
    assert step_a == step_b == 300 and len(leaves_a) == len(leaves_b)
    for x, y in zip(leaves_a, leaves_b):
        np.testing.assert_array_equal(x, y)
    # Params of the two seeds differ (their own key streams), beyond the logs.
    assert any(x.ndim and x.shape[0] == 2 and not np.array_equal(x[0], x[1]) for x in leaves_a)


def test_half_written_checkpoint_is_never_the_latest(uninterrupted, tmp_path):
    from gcgjax.driver import checkpoint_manager
    run = tmp_path / "copy"
    shutil.copytree(uninterrupted[0], run)
    # What a kill during a save leaves: orbax's temporary directory, never renamed into place.
    partial = run / "checkpoints" / "400.orbax-checkpoint-tmp-1765000000000000"
    partial.mkdir()
    (partial / "garbage").write_bytes(b"\0" * 10)
    assert checkpoint_manager(run).latest_step() == 300


def test_nan_loss_stops_the_run_and_keeps_the_last_good_checkpoint(tmp_path):
    out = tmp_path / "nan"
    # No updates in the first chunk (a good checkpoint at 100), then an absurd step size blows up.
    r = _cli(*TINY, f"--out={out}", "--train.learning-starts=150", "--optim.lr=1e30")
    assert r.returncode == 3, (r.returncode, r.stderr[-2000:])
    assert "non-finite loss" in r.stderr
    from gcgjax.driver import checkpoint_manager
    assert checkpoint_manager(out).latest_step() == 100
    assert [int(x["step"]) for x in _rows(out / "seed_0" / "progress.csv")] == [100]


def test_env_alias_fixes_the_mode_and_is_resolved(tmp_path):
    from gcgjax.train import resolve
    _, cfg = resolve(["--preset=tiny", "--env=empty_hallway_reset"])
    assert (cfg.train.env, cfg.train.env_mode) == ("empty_hallway", "reset")
    _, cfg = resolve(["--preset=tiny", "--env=cluttered_hallway", "--mode=reset"])
    assert (cfg.train.env, cfg.train.env_mode) == ("cluttered_hallway", "reset")
    assert cfg.train.replay_capacity == cfg.train.total_steps + 1  # never more than the run needs
