"""The paper pipeline: short-budget figures end to end, the results page, the statistics."""
import csv
import shutil
from pathlib import Path

import numpy as np
import pytest

from experiments import paper


def _md_with_other_section(path):
    paper.replace_section(path, "table", "## table\nkeep me")
    return path


@pytest.fixture(scope="module")
def comparisons(tmp_path_factory):
    """``paper comparisons --budget short``, run once: its folder and its PAPER.md."""
    tmp = tmp_path_factory.mktemp("paper")
    md = _md_with_other_section(tmp / "PAPER.md")
    out = tmp / "p"
    assert paper.main(["comparisons", "--out", str(out), "--budget", "short",
                       "--paper-md", str(md)]) == 0
    return out, md


def test_comparisons_short_budget_writes_png_csv_and_its_section(comparisons):
    out, md = comparisons
    fig = out / "comparisons"
    assert (fig / "comparisons.png").stat().st_size > 5000
    rows = list(csv.DictReader(open(fig / "comparisons.csv")))
    assert [(r["setting"], r["method"]) for r in rows] == [("empty_lifelong", "ours"),
                                                            ("empty_lifelong", "dql")]
    # the final value is the last eval_steps of the run's own progress.csv (window 1, one seed,
    # carried forward over rows without an eval episode)
    for r in rows:
        prog = list(csv.DictReader(open(fig / "empty_lifelong" / r["method"] / "seed_0" /
                                        "progress.csv")))
        last = [float(p["eval_steps"]) for p in prog if p["eval_steps"]][-1]
        assert float(r["steps_mean"]) == pytest.approx(last, abs=1e-3)
        assert float(r["steps_std"]) == 0.0
    text = md.read_text()
    assert "keep me" in text  # the other section stays
    sec = text[text.index("<!-- BEGIN comparisons -->"):text.index("<!-- END comparisons -->")]
    assert "short budget, CPU smoke" in sec and "NOT the paper's budget" in sec
    assert "200/200 env steps × 1 seeds" in sec and "K=32" in sec
    assert "ours vs best baseline dql" in sec and "**Verdict:" in sec
    assert "python -m experiments.paper comparisons" in sec and "commit" in sec
    # run again: nothing retrains, the section is replaced, not duplicated
    assert paper.main(["comparisons", "--out", str(out), "--budget", "short",
                       "--paper-md", str(md)]) == 0
    assert md.read_text().count("<!-- BEGIN comparisons -->") == 1


def test_design_short_budget_subset_of_cells(tmp_path):
    md = tmp_path / "PAPER.md"
    out = tmp_path / "p"
    assert paper.main(["design", "--out", str(out), "--budget", "short", "--cells", "F1",
                       "--paper-md", str(md)]) == 0
    fig = out / "design"
    assert (fig / "design_empty_lifelong.png").stat().st_size > 5000
    rows = list(csv.DictReader(open(fig / "design_empty_lifelong.csv")))
    assert [r["cell"] for r in rows] == ["F1"]
    prog = list(csv.DictReader(open(fig / "empty_lifelong" / "F1" / "seed_0" / "progress.csv")))
    steps = [float(p["eval_steps"]) for p in prog if p["eval_steps"]]
    assert float(rows[0]["final"]) == pytest.approx(steps[-1], abs=1e-3)
    # a tiny run survives far fewer than 250 steps, so no threshold is reached
    assert max(steps) < 250 and rows[0]["hours_to_250"] == "nan"
    sec = md.read_text()
    assert "## design — short budget, CPU smoke" in sec
    assert "reference bug" in sec
    # conclusions that need missing cells say so
    assert "collision outputs beat value outputs (rows D–G vs A–C): **not run**" in sec


def test_replace_section_keeps_the_others(tmp_path):
    md = tmp_path / "P.md"
    paper.replace_section(md, "a", "A1")
    paper.replace_section(md, "b", "B1")
    paper.replace_section(md, "a", "A2")
    text = md.read_text()
    assert text.startswith("# The paper's simulation results")
    assert "A2" in text and "A1" not in text and "B1" in text
    assert text.index("A2") < text.index("B1")


def test_stats_by_hand():
    s = paper.stats([1.0, 2.0, 3.0, 10.0])
    assert s["mean"] == 4.0 and s["std"] == pytest.approx(np.sqrt(((9 + 4 + 1 + 36) / 4)))
    # quartiles 1.75 and 4.75: the values inside are 2 and 3
    assert s["iqm"] == 2.5
    assert 1.0 <= s["ci_lo"] <= s["mean"] <= s["ci_hi"] <= 10.0


def test_compare_verdicts():
    assert paper.compare([10, 11, 12], [1, 2, 3])[0] == "holds"
    assert paper.compare([1, 2, 3], [10, 11, 12])[0] == "does not hold"
    assert paper.compare([0, 10, 5.5], [5, 5, 5])[0] == "partly"  # mean higher, interval spans 0
    assert paper.compare([], [1])[0] == "not run"
    assert paper.compare([9], [1])[0] == "partly"  # one seed never "holds"
    assert paper._overall(["holds", "not run"]) == "holds"
    assert paper._overall(["holds", "does not hold"]) == "partly"


def test_pictures_calls_the_video_command_on_ours(tmp_path, monkeypatch):
    """pictures trains (here: skipped) then runs experiments.video on ours' run dir."""
    import subprocess
    import json
    from dataclasses import asdict

    from gcgjax import presets, variants
    calls, real = [], subprocess.run

    def fake_ensure(run, *a):
        run.mkdir(parents=True, exist_ok=True)
        cfg = asdict(presets.tiny(variants.get("collision_nobootstrap")))
        (run / "config.json").write_text(json.dumps(dict(config=cfg, seeds=1)))

    monkeypatch.setattr(paper, "ensure_run", fake_ensure)

    def fake_run(cmd, *a, **k):
        if "experiments.video" not in cmd:
            return real(cmd, *a, **k)
        calls.append(cmd)
        out = Path(cmd[cmd.index("--out") + 1])
        out.write_bytes(b"mp4")
        return subprocess.CompletedProcess(cmd, 0)

    monkeypatch.setattr(paper.subprocess, "run", fake_run)
    md = tmp_path / "P.md"
    assert paper.main(["pictures", "--out", str(tmp_path / "p"), "--budget", "short",
                       "--paper-md", str(md)]) == 0
    (cmd,) = calls
    assert cmd[1:3] == ["-m", "experiments.video"]
    assert cmd[3] == str(tmp_path / "p" / "table" / "ours")
    assert cmd[cmd.index("--gif") + 1].endswith("policy.gif")
    assert "policy.mp4" in md.read_text()


def test_table_with_an_unknown_world_fails_before_training(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(paper, "ensure_run", lambda *a: pytest.fail("trained"))
    assert paper.main(["table", "--out", str(tmp_path / "p"), "--budget", "short",
                       "--eval-env", "moon_base", "--paper-md", str(tmp_path / "P.md")]) == 2
    assert "moon_base" in capsys.readouterr().err


def test_the_results_page_claims_nothing_yet():
    text = paper.RESULTS_MD.read_text()
    for f in paper.FIGURES:
        sec = text[text.index(f"<!-- BEGIN {f} -->"):text.index(f"<!-- END {f} -->")]
        assert "**Verdict: not run**" in sec and f"python -m experiments.paper {f} " in sec
        assert "±" not in sec  # no numbers of ours before a run made them


def test_table_short_budget_offline_dql_and_three_policies(comparisons, tmp_path, capsys):
    md = tmp_path / "PAPER.md"
    out = tmp_path / "p"
    # The table's `ours` is the comparisons' `ours` (same budget, world and flags), copied rather
    # than trained again; the table finds it finished and uses it.
    ours = comparisons[0] / "comparisons" / "empty_lifelong" / "ours"
    shutil.copytree(ours, out / "table" / "ours")
    capsys.readouterr()
    assert paper.main(["table", "--out", str(out), "--budget", "short", "--eval-env",
                       "empty_hallway", "--paper-md", str(md)]) == 0
    assert "finished already, skipped" in capsys.readouterr().out
    fig = out / "table"
    assert (fig / "table.png").stat().st_size > 5000
    assert (fig / "dql_offline" / "offline.json").is_file()
    rows = {r["policy"]: r for r in csv.DictReader(open(fig / "table.csv"))}
    assert list(rows) == ["random", "dql_offline", "ours"]
    for name, r in rows.items():
        ep = list(csv.DictReader(open(fig / f"episodes_{name}.csv")))
        metres = np.array([float(e["metres"]) for e in ep])
        assert len(ep) == int(r["episodes"]) == 50
        assert ((metres >= 0) & (metres <= 0.5 * 60 + 1e-3)).all()  # short budget: 60-step cap
        assert float(r["mean_m"]) == pytest.approx(metres.mean(), abs=1e-3)
        assert float(r["max_m"]) == pytest.approx(metres.max(), abs=1e-3)
    assert [float(rows[p]["paper_mean_m"]) for p in rows] == [3.4, 7.2, 52.4]
    sec = md.read_text()
    assert "## table — short budget, CPU smoke" in sec and "real RC car" in sec
    assert "simulation, in the world `empty_hallway`" in sec


def test_ensure_run_skips_finished_resumes_interrupted_with_the_time_limit(tmp_path, monkeypatch):
    import json
    calls = []
    monkeypatch.setattr(paper, "train_main", lambda args: calls.append(args) or 0)
    done, half = tmp_path / "done", tmp_path / "half"
    for run in (done, half):
        run.mkdir()
        (run / "config.json").write_text(json.dumps({"config": {"train": {"total_steps": 100}}}))
    (done / "checkpoints" / "100").mkdir(parents=True)
    flags = ["--preset=tiny", "--max-minutes", "3"]
    paper.ensure_run(done, "dql", flags)
    paper.ensure_run(half, "dql", flags)
    paper.ensure_run(tmp_path / "new", "dql", flags)
    assert calls == [["--resume", f"--out={half}", "--no-progress", "--max-minutes", "3"],
                     ["--variant=dql", f"--out={tmp_path / 'new'}", *flags]]
    monkeypatch.setattr(paper, "train_main", lambda args: 3)
    with pytest.raises(SystemExit, match="failed with status 3"):
        paper.ensure_run(tmp_path / "new2", "dql", flags)
