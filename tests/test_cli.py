"""The CLI as a researcher uses it: smoke run, bad input, kill -9 and resume, signals, seeds."""
import csv
import json
import threading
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

TINY = ["--preset=tiny", "--env=empty_hallway", "--no-progress", "--total-steps=200"]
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
    (["--preset=huge"], "--preset"),
    (["--seed-offset=-1"], "--seed-offset must be >= 0"),
    (["--max-minutes=0"], "--max-minutes must be > 0"),
    (["--max-minutes=-2.5"], "--max-minutes must be > 0"),
    (["--env=cluttered_hallway_reset", "--mode=lifelong"], "fixes the mode to 'reset'"),
    # Past int32: refused up front, not an overflow inside the compiled program.
    (["--preset=tiny", "--planner.num-samples=1000000000000"],
     "`planner.num_samples`: 1,000,000,000,000 is out of range"),
    # Fits int32, not memory: the estimate (2 cars x K x H x F x 4 bytes) is in the message.
    (["--preset=tiny", "--planner.num-samples=100000000"], "GiB of device memory"),
    (["--preset=tiny", "--train.replay-capacity=2000000000", "--total-steps=2000000000"], "replay"),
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
    with_bar = [a for a in TINY if a != "--no-progress"]  # the bar is on: messages stay off it
    r = _cli(*with_bar, "--seeds=2", f"--out={out}")
    assert r.returncode == 0, r.stderr[-3000:]
    return out, r.stdout


def test_smoke_run_writes_config_logs_tensorboard_checkpoints(uninterrupted):
    out, stdout = uninterrupted
    assert (out / "config.json").is_file()
    for s in (0, 1):
        rows = _rows(out / f"seed_{s}" / "progress.csv")
        assert [int(r["step"]) for r in rows] == [100, 200]
        assert any(p.name.startswith("events") for p in (out / f"seed_{s}" / "tb").iterdir())
        assert float(rows[-1]["episodes"]) >= 1 and rows[-1]["loss"] != ""
    assert "no GPU" in stdout and "done" in stdout and "seed 1" in stdout


def test_first_run_explains_itself(uninterrupted):
    _, stdout = uninterrupted
    lines = stdout.split("\n")
    compiling = next(i for i, x in enumerate(lines) if "compiling" in x)
    # The rate comes from a short first call (10 steps), long before the first 100-step row.
    rate = next(i for i, x in enumerate(lines) if "first 10 env steps" in x and "env-steps/s" in x)
    cpu = next(i for i, x in enumerate(lines) if "no GPU found" in x)
    assert compiling < rate < cpu
    for line in (lines[rate], lines[cpu]):  # each on its own line, not on the progress bar's
        assert "\r" not in line and "%|" not in line and line.startswith("gcgjax:")
    assert "--max-minutes" in lines[cpu] and 'pip install -U "jax[cuda12]"' in lines[cpu]
    assert "Failed to import" not in stdout  # mujoco.mjx's optional-warp notice is filtered


def test_cpu_estimate_suggests_the_tiny_preset_unless_already_tiny():
    from gcgjax.driver import _first_rate
    said = []
    _first_rate(lambda *a, **k: said.append(" ".join(a)), "cpu", 10, 2.0, 790, tiny=False)
    assert "5.0 env-steps/s" in said[0] and "~3 min" in said[0]  # 790 steps at 5 steps/s: 158 s
    assert "800,000 steps" in said[1] and "~44.4 h" in said[1]  # 160,000 s
    assert "--preset=tiny" in said[1] and "--max-minutes" in said[1]
    said.clear()
    _first_rate(lambda *a, **k: said.append(" ".join(a)), "cpu", 10, 2.0, 790, tiny=True)
    assert "--preset=tiny" not in said[1]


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
    while not (out / "checkpoints" / "100").is_dir() and time.time() < deadline:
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
    assert step_a == step_b == 200 and len(leaves_a) == len(leaves_b)
    for x, y in zip(leaves_a, leaves_b):
        np.testing.assert_array_equal(x, y)
    # Params of the two seeds differ (their own key streams), beyond the logs.
    assert any(x.ndim and x.shape[0] == 2 and not np.array_equal(x[0], x[1]) for x in leaves_a)


def test_half_written_checkpoint_is_never_the_latest(uninterrupted, tmp_path):
    from gcgjax.driver import checkpoint_manager
    run = tmp_path / "copy"
    shutil.copytree(uninterrupted[0], run)
    # What a kill during a save leaves: orbax's temporary directory, never renamed into place.
    partial = run / "checkpoints" / "300.orbax-checkpoint-tmp-1765000000000000"
    partial.mkdir()
    (partial / "garbage").write_bytes(b"\0" * 10)
    assert checkpoint_manager(run).latest_step() == 200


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


def test_out_must_be_new_empty_or_a_run(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main([*TINY, "--out="]) == 2  # empty: refused, no invented runs/<variant>-<time>
    assert "--out must name a folder" in capsys.readouterr().err
    assert not (tmp_path / "runs").exists()
    other = tmp_path / "photos"
    other.mkdir()
    (other / "cat.jpg").write_bytes(b"meow")
    assert main([*TINY, f"--out={other}"]) == 2
    assert "holds other files" in capsys.readouterr().err
    assert sorted(p.name for p in other.iterdir()) == ["cat.jpg"]
    from gcgjax.run_options import RunOptions
    from gcgjax.train import prepare_out
    empty = tmp_path / "empty"
    empty.mkdir()
    assert prepare_out(RunOptions(out=str(empty))) == empty  # an empty folder is fine
    # Another process of a multi-process run checking the same folder: its probe, in flight,
    # is not "other files", and this process's own probe leaves it in place.
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / ".write-test-999-abcdef12").write_text("ok")
    assert prepare_out(RunOptions(out=str(busy))) == busy
    assert [p.name for p in busy.iterdir()] == [".write-test-999-abcdef12"]
    out = prepare_out(RunOptions(variant="dql"))  # no --out: the default, and it is said
    assert out.parent == Path("runs") and out.name.startswith("dql-")
    assert f"writing to {out}" in capsys.readouterr().out


def test_a_check_failing_on_one_process_stops_every_process(tmp_path, monkeypatch):
    """--distributed: each process checks, then all agree; a process whose own checks passed
    stops too (exit 2) when another's failed, instead of waiting for it in a collective."""
    from gcgjax import driver, train
    from gcgjax.run_options import RunOptions
    monkeypatch.setattr(train, "check_device_memory", lambda opts, cfg: None)
    failed_elsewhere = []
    monkeypatch.setattr(driver, "across_processes",
                        lambda *v: (max([v[0], *failed_elsewhere]),))
    opts = RunOptions(out=str(tmp_path / "run"), distributed=True)
    assert train.prepare_run(opts, None) == tmp_path / "run"
    failed_elsewhere.append(1)
    with pytest.raises(train.UsageError, match="another process"):
        train.prepare_run(opts, None)


def test_processes_without_out_name_one_default_folder(tmp_path, monkeypatch, capsys):
    """--distributed without --out: every process names the run folder from the same clock
    reading (the latest process's), not each from its own, which could straddle a second; only
    process 0 says so."""
    from gcgjax import driver, train
    from gcgjax.run_options import RunOptions
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(train, "check_device_memory", lambda opts, cfg: None)
    later = int(time.time()) + 3600  # another process's clock, an hour on
    monkeypatch.setattr(driver, "across_processes",  # the clock, then the checks' failure flag
                        lambda v: (max(v, later) if v > 1 else v,))
    out = train.prepare_run(RunOptions(variant="dql", distributed=True), None)
    assert out == train.default_out("dql", later) and out.is_dir()
    said = lambda: [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("gcgjax")]
    assert said() == [f"gcgjax: no --out given: writing to {out}"]
    # Another process of the run (not process 0) names the same folder without a word.
    import jax
    monkeypatch.setattr(jax, "process_index", lambda: 1)
    assert train.prepare_run(RunOptions(variant="dql", distributed=True), None) == out
    assert said() == []


def _snapshot(folder):
    return {str(p.relative_to(folder)): (p.read_bytes() if p.is_file() else None,
                                         p.stat().st_mtime_ns) for p in sorted(folder.rglob("*"))}


@pytest.fixture
def saved_run(uninterrupted, tmp_path):
    """The run folder of the 2-seed tiny run (its config.json is all that --resume reads first)."""
    run = tmp_path / "saved"
    run.mkdir()
    shutil.copy(uninterrupted[0] / "config.json", run / "config.json")
    return run


@pytest.mark.parametrize("flag,saved", [
    ("--variant=dql", "'collision_nobootstrap'"),
    ("--preset=full", "'tiny'"),
    ("--seeds=1", "2"),
    ("--seed-offset=3", "0"),
    ("--env=cluttered_hallway", "'empty_hallway'"),
    ("--mode=reset", "'lifelong'"),
    ("--horizon=8", "16"),
    ("--planner.num-samples=64", "32"),
    ("--train.batch-size=16", "8"),
])
def test_resume_refuses_a_changed_setting_naming_flag_and_saved_value(saved_run, capsys, flag,
                                                                       saved):
    before = _snapshot(saved_run)
    assert main(["--resume", f"--out={saved_run}", "--no-progress", flag]) == 2
    err = capsys.readouterr().err
    assert err.count("error:") == 1 and flag in err and f"saved value {saved}" in err, err
    assert _snapshot(saved_run) == before


def test_resume_accepts_equal_values_and_a_new_budget(saved_run):
    from gcgjax.train import resolve
    opts, cfg = resolve(["--resume", f"--out={saved_run}", "--variant=collision_nobootstrap",
                         "--preset=tiny", "--seeds=2", "--seed-offset=0", "--env=empty_hallway",
                         "--mode=lifelong", "--horizon=16", "--total-steps=500",
                         "--max-minutes=1.5"])
    assert (opts.seeds, opts.max_minutes, cfg.train.total_steps) == (2, 1.5, 500)
    assert cfg.train.replay_capacity == 201  # the saved buffer's size: the carry's shape stays
    opts, _ = resolve(["--resume", f"--out={saved_run}", "--env=empty_hallway_lifelong"])
    assert opts.variant == "collision_nobootstrap" and opts.seeds == 2


@pytest.mark.parametrize("content,needle", [
    ("{not json", "not readable JSON"),
    ('{"name": "somebody else\'s tool"}', "not a gcgjax run record"),
    (None, "unknown config field"),  # a gcgjax record with a field this version does not know
    ("[1, 2]", "not a gcgjax run record"),
])
def test_resume_refuses_a_corrupt_or_foreign_config(saved_run, capsys, content, needle):
    path = saved_run / "config.json"
    if content is None:
        meta = json.loads(path.read_text())
        meta["config"]["planner"]["warp_drive"] = True
        content = json.dumps(meta)
    path.write_text(content)
    before = _snapshot(saved_run)
    assert main(["--resume", f"--out={saved_run}", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err
    assert _snapshot(saved_run) == before


def _start(args, out_lines, command=("-m", "gcgjax.train")):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, *command, *args], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, env=env)
    threading.Thread(target=lambda: out_lines.extend(proc.stdout), daemon=True).start()
    return proc


def _wait_for(lines, needle, proc, timeout=240):
    deadline = time.time() + timeout
    while not any(needle in x for x in lines):
        assert proc.poll() is None, "".join(lines)[-3000:]
        assert time.time() < deadline, "".join(lines)[-3000:]
        time.sleep(0.05)


@pytest.mark.parametrize("sig,status", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_signal_stops_after_the_chunk_with_a_checkpoint(tmp_path, sig, status):
    out, lines = tmp_path / "run", []
    proc = _start([*TINY, f"--out={out}"], lines)
    _wait_for(lines, "first 10 env steps", proc)  # inside the first 100-step chunk
    proc.send_signal(sig)
    assert proc.wait(timeout=120) == status
    text = "".join(lines)
    assert "Traceback" not in text
    assert f"--resume --out {out}" in text
    from gcgjax.driver import checkpoint_manager
    assert checkpoint_manager(out).latest_step() == 100  # the chunk it was in, then stop
    assert [int(x["step"]) for x in _rows(out / "seed_0" / "progress.csv")] == [100]


# One process of a two-process run on this CPU (gloo collectives): what ``--distributed`` starts on
# each host, with the coordinator given here instead of by a cluster's environment.
TWO_PROCESS = """
import sys, jax
jax.config.update("jax_cpu_collectives_implementation", "gloo")
pid, port = int(sys.argv[1]), sys.argv[2]
jax.distributed.initialize(f"localhost:{port}", num_processes=2, process_id=pid)
from gcgjax import train
sys.exit(train.main(sys.argv[3:]))
"""


def test_a_signal_to_one_process_stops_every_process_at_the_same_chunk(tmp_path):
    """A job scheduler may signal one host only: every process must still save the same chunk
    and stop, or the others start the next row and wait forever in its collectives."""
    import socket
    with socket.socket() as sock:
        sock.bind(("localhost", 0))
        port = str(sock.getsockname()[1])
    out, lines = tmp_path / "run", [[], []]
    args = [*TINY, "--seeds=2", "--total-steps=300", f"--out={out}"]
    procs = [_start([str(i), port, *args], lines[i], command=("-c", TWO_PROCESS))
             for i in range(2)]
    try:
        _wait_for(lines[0], "first 10 env steps", procs[0])  # the lead process speaks
        procs[1].send_signal(signal.SIGTERM)
        codes = [p.wait(timeout=150) for p in procs]
    finally:
        for p in procs:
            p.kill()
    text = "".join(lines[0] + lines[1])
    assert codes == [143, 143], text[-3000:]
    assert "Traceback" not in text
    assert "stopped by SIGTERM (in another process) at step 100" in "".join(lines[0])
    from gcgjax.driver import checkpoint_manager
    assert checkpoint_manager(out).latest_step() == 100
    for seed in (0, 1):
        assert [int(x["step"]) for x in _rows(out / f"seed_{seed}" / "progress.csv")] == [100]


def test_second_ctrl_c_exits_at_once(tmp_path):
    out, lines = tmp_path / "run", []
    # One long chunk (30 calls of 10 steps in the first row) so the second Ctrl-C lands inside.
    proc = _start([*TINY, "--total-steps=300", "--train.chunk-steps=300", f"--out={out}"], lines)
    _wait_for(lines, "first 10 env steps", proc)
    proc.send_signal(signal.SIGINT)
    _wait_for(lines, "stopping after the current chunk", proc)
    t0 = time.time()
    proc.send_signal(signal.SIGINT)
    code = proc.wait(timeout=60)
    assert code in (-signal.SIGINT, 130) and time.time() - t0 < 10, code
    assert "Traceback" not in "".join(lines)
    assert not (out / "checkpoints").is_dir() or not any(
        p.name.isdigit() for p in (out / "checkpoints").iterdir())


def test_a_seed_keeps_its_keys_and_its_first_chunk_whatever_runs_beside_it():
    """What holds: seed 0 alone and seed 0 next to seed 1 start bit-identical (params, keys, cars)
    and their first chunk agrees to float rounding; vmapped arithmetic rounds differently, so
    over a long run (greedy argmax, crashes) the two may drift apart."""
    import dataclasses

    import jax

    from gcgjax import presets, variants
    from gcgjax.driver import Runner
    cfg = presets.tiny(variants.get("collision_nobootstrap"))
    cfg = dataclasses.replace(cfg, horizon=4, train=dataclasses.replace(  # H=4: a quick compile
        cfg.train, env="empty_hallway", learning_starts=5, replay_capacity=64, chunk_steps=20))
    alone, pair = Runner(cfg, [0]), Runner(cfg, [0, 1])
    a0, b0 = alone.init(), pair.init()
    for x, y in zip(jax.tree.leaves(a0), jax.tree.leaves(b0)):
        np.testing.assert_array_equal(np.asarray(x)[0], np.asarray(y)[0])  # bit-exact
    a, la = alone.chunk(a0, 20)
    b, lb = pair.chunk(b0, 20)
    la, lb = jax.device_get(la), jax.device_get(lb)
    assert la.updated[0].any()
    for name in ("reward", "crash", "done", "ep_steps", "updated"):  # random actions: exact
        np.testing.assert_array_equal(getattr(la, name)[0], getattr(lb, name)[0], err_msg=name)
    for name in ("loss", "grad_norm"):
        np.testing.assert_allclose(getattr(la, name)[0], getattr(lb, name)[0], rtol=1e-4,
                                   atol=1e-6, err_msg=name)
    np.testing.assert_array_equal(np.asarray(a.key)[0], np.asarray(b.key)[0])
    for x, y in zip(jax.tree.leaves(a.train.params), jax.tree.leaves(b.train.params)):
        np.testing.assert_allclose(np.asarray(x)[0], np.asarray(y)[0], rtol=1e-4, atol=1e-6)


def test_help_lists_run_options_and_config_fields_with_choices(capsys):
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    for flag in ("--variant", "--preset", "--env", "--mode", "--seeds", "--seed-offset",
                 "--total-steps", "--out", "--resume", "--max-minutes", "--no-progress",
                 "--distributed", "--horizon", "--planner.num-samples", "--train.batch-size"):
        assert flag in out, flag
    assert "{full,tiny}" in out and "lifelong,reset}" in out and "dql,nstep_dql" in out
    assert "{random_shooting,cem}" in out and "(default: collision)" in out
    assert main(["--variant=dql", "--help"]) == 0  # defaults shown are the variant's
    assert "(default: value)" in capsys.readouterr().out


def test_help_gives_a_multi_line_field_docstring_as_one_paragraph(capsys, monkeypatch):
    """A field docstring over several source lines is one paragraph in --help (wrapped to the
    terminal), not broken where each source line ended."""
    monkeypatch.setenv("COLUMNS", "1000")  # wide enough that neither paragraph below is wrapped
    assert main(["--help"]) == 0
    lines = capsys.readouterr().out.splitlines()
    for paragraph in (  # Config.label_horizon, Config.increasing_form: three source lines each
            "N, the label horizon: window steps with labels. None -> H. N > H only for H == 1 "
            "(N-step Q-learning); N < H leaves steps N..H-1 without labels (masked).",
            'D5\'s form (with ``increasing``): "relu_sum" = out_h = l_0 + sum_{1<=i<=h} relu(l_i) '
            'on the raw outputs (the reference code); "hazard" = the logit of the cumulative '
            "hazard 1 - prod_{i<=h} (1 - sigmoid(l_i)). Read by ``gcgjax.graph``."):
        assert any(paragraph in line for line in lines), paragraph


def test_the_next_row_runs_while_the_host_logs_this_one(tmp_path, monkeypatch):
    """The host writes a row's logs after starting the next row's call (so the device is not idle
    while it logs), except where the row ends in a checkpoint: its carry is saved first."""
    from gcgjax import driver
    events = []
    compiled, write = driver.Runner.compiled, driver.ProgressLog.write

    def spy_compiled(self, carry, k):
        fn = compiled(self, carry, k)

        def call(c):
            events.append(f"start {k}")
            return fn(c)
        return call

    def spy_write(self, step, *a, **kw):
        events.append(f"log {step}")
        return write(self, step, *a, **kw)

    save = driver.save

    def spy_save(mngr, step, carry, wait=True):
        events.append(f"save {step}")
        return save(mngr, step, carry, wait)

    monkeypatch.setattr(driver.Runner, "compiled", spy_compiled)
    monkeypatch.setattr(driver.ProgressLog, "write", spy_write)
    monkeypatch.setattr(driver, "save", spy_save)
    out = tmp_path / "run"
    assert main([*TINY, "--seeds=1", f"--out={out}", "--train.chunk-steps=50",
                 "--train.checkpoint-every=100", "--horizon=4"]) == 0
    # The first row is five short calls (a rate within seconds), then rows of 50 steps.
    assert events == ["start 10"] * 5 + [
        "start 50", "log 50", "log 100", "save 100",
        "start 50", "start 50", "log 150", "log 200", "save 200"]
    from gcgjax.driver import checkpoint_manager
    assert checkpoint_manager(out).latest_step() == 200  # the async save completed before exit


def test_an_async_save_keeps_its_values_when_the_carry_is_donated_next(tmp_path):
    """The loop saves without waiting for the files and then donates the carry to the next
    call: the checkpoint holds the values saved, not what the buffers hold later."""
    import jax
    import jax.numpy as jnp

    from gcgjax import driver
    mngr = driver.checkpoint_manager(tmp_path)
    carry = {"a": jnp.arange(2_000_000, dtype=jnp.float32), "b": jnp.ones((3, 7), jnp.int32)}
    driver.save(mngr, 5, carry, wait=False)
    overwrite = jax.jit(lambda c: jax.tree.map(lambda v: v * 0 - 7, c), donate_argnums=0)
    for _ in range(3):
        carry = overwrite(carry)
    jax.block_until_ready(carry)
    mngr.wait_until_finished()
    back = driver.restore(mngr, 5, carry)
    np.testing.assert_array_equal(np.asarray(back["a"]), np.arange(2_000_000, dtype=np.float32))
    np.testing.assert_array_equal(np.asarray(back["b"]), np.ones((3, 7), np.int32))
    assert np.asarray(carry["a"])[0] == -7
