"""`reboot report`: each claim's verdict from a sweep's rows (synthetic curves whose answer
is known), the figures, and one-line refusals."""

from __future__ import annotations

import json

import numpy as np
import pytest

import sweeps
from analysis import report
from harness import cli

STEPS = np.arange(1, 21) * 6000


def _curve(rate: float, seed: int, noise: float = 0.02):
    """Success rising like 1 - exp(-rate * step / 120K), plus a little noise."""
    rng = np.random.default_rng(seed)
    y = 1 - np.exp(-rate * STEPS / 120_000) + rng.normal(0, noise, len(STEPS))
    return np.clip(y, 0, 1)


def _write(sweep_dir, runs: dict, seeds: int = 4):
    rows = []
    for run, rate in runs.items():
        for s in range(seeds):
            for step, y in zip(STEPS, _curve(rate, 100 * sum(map(ord, run)) + s)):
                rows.append({"run": run, "seed": s, "arm": "scratch", "task": "valve_pose_b",
                             "env_step": int(step), "robot_hours": step / 36_000,
                             "success": float(y), "return": float(10 * y)})
    sweep_dir.mkdir(parents=True, exist_ok=True)
    (sweep_dir / "results.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))


def test_verdicts_follow_the_curves(tmp_path):
    # bootstrapped twice as fast as pose A from scratch; scratch pose B as slow as pose A
    _write(tmp_path / "sw", {"pose_a": 1.0, "pose_b_scratch": 1.0, "pose_b_reboot": 2.0,
                             "pose_b_scratch_utd1": 0.5})
    path = report.report(tmp_path / "sw", tmp_path / "rep", sweeps.SPECS)
    claims = {c["id"]: c for c in json.loads((tmp_path / "rep" / "claims.json").read_text())}
    assert claims["prior_beats_scratch"]["verdict"] == "agrees"
    faster = claims["prior_2x_faster"]
    assert faster["verdict"] == "agrees" and 1.5 < faster["ratio"] < 2.7, faster
    text = path.read_text()
    assert "**agrees**: pose B with pose A's data reaches the target" in text
    for x in ("env_step", "robot_hours"):  # fig. 5a: both axes, PNG and PDF
        for ext in ("png", "pdf"):
            assert (tmp_path / "rep" / f"fig5_pose_b-success-{x}.{ext}").stat().st_size > 0


def test_a_reversed_effect_disagrees_and_no_effect_is_inconclusive(tmp_path):
    _write(tmp_path / "sw", {"pose_a": 1.0, "pose_b_30k": 2.0, "pose_b_60k": 1.0})
    (c,) = [c for c in map(lambda p: report.judge(p, report._rows(tmp_path / "sw")),
                           report.CLAIMS) if c["id"] == "60k_beats_30k"]
    assert c["verdict"] == "disagrees" and c["ci"][1] < 0
    _write(tmp_path / "same", {"pose_a": 1.0, "pose_b_30k": 1.0, "pose_b_60k": 1.0},
           seeds=3)
    claim = next(c for c in report.CLAIMS if c["id"] == "60k_beats_30k")
    c = report.judge(claim, report._rows(tmp_path / "same"))
    assert c["verdict"] == "inconclusive", c
    assert "seeds a run" in c["why"] or "no effect" in c["why"]


def test_missing_runs_say_not_run(tmp_path):
    _write(tmp_path / "sw", {"pose_a": 1.0, "pose_b_scratch": 1.0})
    report.report(tmp_path / "sw", tmp_path / "rep", sweeps.SPECS, spec="fig5_pose_b")
    claims = json.loads((tmp_path / "rep" / "claims.json").read_text())
    assert {c["verdict"] for c in claims} == {"not run"}
    assert "pose_b_reboot" in claims[0]["why"]


def test_seeds_to_decide_shrinks_with_the_effect():
    a, b = np.array([1.0, 1.2, 0.8, 1.1]), np.array([0.9, 1.1, 0.7, 1.0])
    assert report.seeds_to_decide(a, b, 0.1) > report.seeds_to_decide(a, b, 0.5) >= 1
    assert report.seeds_to_decide(a, b, 0.0) is None


def test_cli_refuses_a_directory_without_rows(tmp_path, capsys):
    assert cli.main(["report", str(tmp_path), "--out", str(tmp_path / "rep")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no results.jsonl" in err
    assert not (tmp_path / "rep").exists()


@pytest.mark.parametrize("spec", ["bogus"])
def test_cli_names_the_allowed_specs(tmp_path, capsys, spec):
    with pytest.raises(SystemExit):
        cli.main(["report", str(tmp_path), "--out", str(tmp_path / "r"), "--spec", spec])
    assert "fig5_pose_b" in capsys.readouterr().err


def test_floors_are_drawn_and_another_metric_reported(tmp_path, capsys):
    _write(tmp_path / "sw", {"pose_a": 1.0, "pose_b_reboot": 2.0})
    ref = tmp_path / "ref.json"
    ref.write_text(json.dumps({"task": "valve_pose_b", "policies": {
        "hold": {"success": 0.02, "return": -13.4}, "random": {"success": 0.0,
                                                               "return": -100.7}}}))
    path = report.report(tmp_path / "sw", tmp_path / "rep", sweeps.SPECS, "fig5_pose_b",
                         metric="return", references=[ref])
    text = path.read_text()
    assert "hold (valve_pose_b) -13.4; random (valve_pose_b) -101" in text
    assert (tmp_path / "rep" / "fig5_pose_b-return-env_step.png").stat().st_size > 0
    rc = cli.main(["report", str(tmp_path / "sw"), "--out", str(tmp_path / "rep2"),
                   "--metric", "nope"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err == ("reboot report: metric='nope': not in the rows; allowed "
                               "success, return") and not (tmp_path / "rep2").exists()
    rc = cli.main(["report", str(tmp_path / "sw"), "--out", str(tmp_path / "rep3"),
                   "--reference", str(tmp_path / "missing.json")])
    assert rc == 2 and "missing.json does not exist" in capsys.readouterr().err
    assert not (tmp_path / "rep3").exists()


def test_sweep_report_notebook_runs_headless(tmp_path, monkeypatch):
    """Every code cell of analysis/notebooks/sweep_report.ipynb in order, in one namespace
    (what a kernel would do), on a synthetic sweep directory."""
    import pathlib
    nb = (pathlib.Path(__file__).resolve().parent.parent / "analysis" / "notebooks"
          / "sweep_report.ipynb")
    _write(tmp_path / "sw", {"pose_a": 1.0, "pose_b_scratch": 1.0, "pose_b_reboot": 2.0})
    ref = tmp_path / "ref.json"
    ref.write_text(json.dumps({"task": "valve_pose_b", "policies": {
        "hold": {"success": 0.02, "return": -13.4}}}))
    monkeypatch.setenv("REBOOT_SWEEP", str(tmp_path / "sw"))
    monkeypatch.setenv("REBOOT_REPORT", str(tmp_path / "out"))
    monkeypatch.setenv("REBOOT_REFS", str(ref))
    ns = {}
    for cell in json.loads(nb.read_text())["cells"]:
        if cell["cell_type"] == "code":
            exec(compile("".join(cell["source"]), str(nb), "exec"), ns)
    assert ns["spec"] == "fig5_pose_b"
    verdicts = {c["id"]: c["verdict"] for c in ns["claims"]}
    assert verdicts["prior_beats_scratch"] == "agrees"
    assert ns["fig_path"].read_bytes()[:4] == b"\x89PNG"
    assert (tmp_path / "out" / "report.md").exists()


def test_time_to_target_bars_as_figure_6(tmp_path):
    _write(tmp_path / "sw", {"pose_a": 2.0, "pose_b": 4.0, "tpipe_scratch": 2.0,
                             "tpipe_reboot": 5.0, "football_scratch": 0.2,
                             "football_reboot": 1.0})
    path = report.report(tmp_path / "sw", tmp_path / "rep", sweeps.SPECS, "fig5_new_objects")
    text = path.read_text()
    rows = {line.split(" | ")[0].lstrip("| "): line for line in text.splitlines()
            if line.startswith("| ") and "target" not in line}
    speed = float(rows["3-prong valve"].split(" | ")[-1].rstrip("x |"))  # both reached
    assert 1.5 < speed < 2.7  # twice the rate: about half the time
    assert rows["T-pipe"].count("4/4 seeds reached)") == 2
    # 1 - exp(-0.2 t / 120K) stays below the football's 0.3: a lower bound, said so, and
    # the speed-up with it
    assert "0/4 seeds reached, a lower bound" in rows["football"]
    assert rows["football"].split(" | ")[-1].startswith(">= ")
    for ext in ("png", "pdf"):
        assert (tmp_path / "rep" / f"fig5_new_objects-time-to-target.{ext}").stat().st_size


def test_time_claims_on_runs_that_never_got_there_are_inconclusive(tmp_path):
    """Neither run reaches the target: the times are lower bounds and decide nothing (the
    quickstart's 200-step sweep once read 'disagrees' from them)."""
    _write(tmp_path / "sw", {"pose_a": 0.05, "pose_b_reboot": 0.1})
    faster = next(c for c in map(lambda p: report.judge(p, report._rows(tmp_path / "sw")),
                                 report.CLAIMS) if c["id"] == "prior_2x_faster")
    assert faster["verdict"] == "inconclusive" and faster["reached"] == [[0, 4], [0, 4]]
    assert faster["why"].startswith("not every seed reached 0.5 by env step 120,000 "
                                    "(pose_b_reboot 0 of 4 seeds, pose_a 0 of 4 seeds)")


def test_figure_12_summary_of_the_ablation_sweeps(tmp_path, capsys):
    _write(tmp_path / "size", {"pose_a": 1.0, "pose_b_30k": 1.0, "pose_b_60k": 2.0})
    _write(tmp_path / "init", {"pose_a": 1.0, "pose_a_utd1_long": 1.0,
                               "pose_b_finetune": 0.8, "pose_b_reboot": 2.0})
    out = tmp_path / "rep"
    assert cli.main(["report", str(tmp_path / "size"), str(tmp_path / "init"), "--out",
                     str(out)]) == 0
    text = (out / "summary.md").read_text()
    finals = {line.split(" | ")[1]: float(line.split(" | ")[3].split()[0])
              for line in text.splitlines()
              if line.startswith("| ") and "(" in line and "CI)" not in line}
    assert finals["pose_b_60k"] > finals["pose_b_30k"]  # the faster curve ends higher
    assert finals["pose_b_reboot"] > finals["pose_b_finetune"]
    assert "| data that initialises the buffer |" not in text  # that sweep was not given
    assert "Not among the SWEEP_DIRs: ablation_task_order." in text
    assert (out / "fig12-summary.png").stat().st_size > 0
    for spec in ("ablation_buffer_size", "ablation_finetune"):  # and each sweep's report
        assert (out / spec / "report.md").exists()
    capsys.readouterr()
    rc = cli.main(["report", str(tmp_path / "size"), str(tmp_path / "init"), "--out",
                   str(tmp_path / "x"), "--spec", "fig5_pose_b"])
    assert rc == 2 and "--spec names one SWEEP_DIR's spec" in capsys.readouterr().err


def test_prior_scaling_figure_and_hypotheses(tmp_path):
    """Success rising faster with more earlier tasks: the scaling table lists the runs in
    order of x with rising means, the figure is written, and both hypotheses agree."""
    rates = {"pose_b_scratch": 0.5, "pose_b_prior1": 1.0, "pose_b_prior2": 1.5,
             "pose_b_prior4": 2.0, "pose_b_prior8": 3.0}
    _write(tmp_path / "sw", {**{f"goal_{i}": 1.0 for i in range(8)}, **rates})
    path = report.report(tmp_path / "sw", tmp_path / "rep", sweeps.SPECS)
    text = path.read_text()
    assert text.startswith("# prior_scaling (beyond the paper)")
    table = [line.split(" | ") for line in text.splitlines()
             if line.startswith("| ") and "pose_b_" in line]
    assert [int(r[0].lstrip("| ")) for r in table] == [0, 1, 2, 4, 8]
    means = [float(r[2].split(" ")[0]) for r in table]
    assert means == sorted(means) and means[0] < means[-1] - 0.2, means
    claims = {c["id"]: c for c in json.loads((tmp_path / "rep" / "claims.json").read_text())}
    assert claims["eight_tasks_over_one"]["verdict"] == "agrees"
    assert claims["one_task_over_scratch"]["verdict"] == "agrees"
    for ext in ("png", "pdf"):
        assert (tmp_path / "rep" / f"prior_scaling-scaling.{ext}").stat().st_size > 0
