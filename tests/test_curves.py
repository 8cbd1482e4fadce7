"""analysis.curves against hand-computed values on synthetic run directories (no jax)."""

import json

import numpy as np
import pytest
import yaml

from analysis import curves
from harness import cli


def _run_dir(tmp_path, name, arms_success, task="valve_pose_b", steps=(1000, 2000, 3000)):
    """arms_success: {arm: [[success per eval] per seed]}."""
    d = tmp_path / name
    d.mkdir()
    rows, seed = [], 0
    for arm, per_seed in arms_success.items():
        for s in per_seed:
            for i, (x, v) in enumerate(zip(steps, s)):
                rows.append({"run_id": name, "seed": seed, "arm": arm, "chunk": i,
                             "env_step": x, "robot_hours": x / 36000 * 2, "success": v,
                             "return": 10 * v})
            seed += 1
    rows.sort(key=lambda r: (r["chunk"], r["seed"]))  # as train writes them
    (d / "results.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    (d / "config.yaml").write_text(yaml.safe_dump({"config": {"task": task}}))
    return d


def test_ema_debiased_and_iqm_by_hand():
    np.testing.assert_allclose(curves.ema([1.0, 0.0], 0.5), [1.0, 1 / 3])  # 0.25/0.75
    np.testing.assert_allclose(curves.ema([3.0, 5.0], 0.0), [3.0, 5.0])
    assert curves.iqm([0, 1, 2, 3]) == pytest.approx(1.5)
    assert curves.iqm([0, 0, 1, 1, 100, 100, 100, 100]) == pytest.approx((1 + 1 + 100 + 100) / 4)
    assert curves.iqm([1, 2, 3, 4, 5]) == pytest.approx((0.75 * 2 + 3 + 0.75 * 4) / 2.5)
    with pytest.raises(ValueError, match="ema weight"):
        curves.ema([1.0], 1.0)


def test_aggregate_per_arm_and_time_to_target(tmp_path):
    d = _run_dir(tmp_path, "pose_b", {
        "prior": [[0.2, 0.6, 0.8], [0.4, 0.6, 1.0]],
        "scratch": [[0.0, 0.1, 0.5], [0.0, 0.3, 0.7]]})
    agg = curves.aggregate(curves.load(d))
    prior = agg[agg.arm == "prior"]
    np.testing.assert_allclose(prior["mean"], [0.3, 0.6, 0.9])
    np.testing.assert_allclose(prior["env_step"], [1000, 2000, 3000])
    assert (prior["seeds"] == 2).all() and prior["iqm"].isna().all()
    assert (agg["ci_lo"] <= agg["mean"] + 1e-12).all()
    assert (agg["mean"] <= agg["ci_hi"] + 1e-12).all()
    # both seeds equal at eval 1 of the prior arm: the bootstrap interval is that point
    assert prior["ci_lo"].iloc[1] == pytest.approx(0.6)
    assert prior["ci_hi"].iloc[1] == pytest.approx(0.6)
    hit = curves.time_to(agg, 0.5)
    assert hit == {("pose_b", "prior"): 2000.0, ("pose_b", "scratch"): 3000.0}
    assert curves.time_to(agg, 0.95) == {("pose_b", "prior"): None, ("pose_b", "scratch"): None}
    by_hours = curves.aggregate(curves.load(d), x="robot_hours")
    assert by_hours["robot_hours"].iloc[0] == pytest.approx(2000 / 36000)


def test_aggregate_smooths_each_seed_before_averaging(tmp_path):
    d = _run_dir(tmp_path, "a", {"scratch": [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]},
                 task="valve_pose_a")
    agg = curves.aggregate(curves.load(d), smooth=0.5)
    want = (curves.ema([1, 0, 0], 0.5) + curves.ema([0, 0, 1], 0.5)) / 2
    np.testing.assert_allclose(agg["mean"], want)
    assert agg["task"].iloc[0] == "valve_pose_a"


def test_bad_inputs_name_the_field(tmp_path):
    d = _run_dir(tmp_path, "a", {"scratch": [[0.0, 1.0, 1.0]]})
    with pytest.raises(ValueError, match="x='hours'"):
        curves.aggregate(curves.load(d), x="hours")
    with pytest.raises(ValueError, match="y='succes'"):
        curves.aggregate(curves.load(d), y="succes")
    with pytest.raises(FileNotFoundError, match="no results.jsonl"):
        curves.load(tmp_path / "missing")


def test_plot_cli_writes_png_and_prints_time_to_target(tmp_path, capsys):
    a = _run_dir(tmp_path, "pose_a", {"scratch": [[0.0, 0.2, 0.4]] * 4})
    b = _run_dir(tmp_path, "pose_b", {"prior": [[0.3, 0.5, 0.9]] * 2})
    c = _run_dir(tmp_path, "pose_c", {"prior": [[0.1, 0.2, 0.3]]})
    png = tmp_path / "fig" / "curves.png"
    assert cli.main(["plot", str(a), str(b), str(c), "--out", str(png),
                     "--target", "0.4"]) == 0
    out = capsys.readouterr().out
    assert "pose_a [scratch] 4 seeds: final success 0.400" in out
    assert "pose_c [prior] 1 seed: final" in out
    assert "pose_a [scratch]: success >= 0.4 at env_step 3,000" in out
    assert "pose_b [prior]: success >= 0.4 at env_step 2,000" in out
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert cli.main(["plot", str(tmp_path / "nope"), "--out", str(png)]) == 2
    assert "reboot plot:" in capsys.readouterr().err


def test_sweep_directory_rows_keep_their_run_names(tmp_path):
    d = tmp_path / "fig5"
    d.mkdir()
    rows = [{"run": r, "seed": 0, "arm": a, "env_step": 100, "robot_hours": 0.01,
             "success": v, "task": "valve_pose_b"}
            for r, a, v in (("pose_b_reboot", "prior", 0.5), ("pose_b_scratch", "scratch", 0.1))]
    (d / "results.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    agg = curves.aggregate(curves.load(d))
    assert dict(zip(agg["run"], agg["mean"])) == {"pose_b_reboot": 0.5, "pose_b_scratch": 0.1}


def test_learning_curves_notebook_runs_headless(tmp_path, monkeypatch):
    """Every code cell of analysis/notebooks/learning_curves.ipynb, in order, in one
    namespace (what a kernel would do), on synthetic run directories."""
    import pathlib
    nb_path = (pathlib.Path(__file__).resolve().parent.parent / "analysis" / "notebooks"
               / "learning_curves.ipynb")
    a = _run_dir(tmp_path, "pose_a", {"scratch": [[0.0, 0.2, 0.6]] * 4}, task="valve_pose_a")
    b = _run_dir(tmp_path, "pose_b", {"prior": [[0.3, 0.6, 0.9]] * 4})
    fig = tmp_path / "nb.png"
    monkeypatch.setenv("REBOOT_RUNS", f"{a}:{b}")
    monkeypatch.setenv("REBOOT_FIG", str(fig))
    ns = {}
    for cell in json.loads(nb_path.read_text())["cells"]:
        if cell["cell_type"] == "code":
            exec(compile("".join(cell["source"]), str(nb_path), "exec"), ns)
    assert ns["reach"] == {("pose_a", "scratch"): 3000.0, ("pose_b", "prior"): 2000.0}
    assert fig.read_bytes()[:4] == b"\x89PNG"


def test_reference_levels_drawn_beside_the_curves(tmp_path, capsys):
    a = _run_dir(tmp_path, "pose_a", {"scratch": [[0.0, 0.2, 0.4]] * 2}, task="valve_pose_a")
    rows = [{**json.loads(r), "vice_accuracy": 0.9}
            for r in (a / "results.jsonl").read_text().splitlines()]
    (a / "results.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    ref = tmp_path / "valve_pose_a.json"
    ref.write_text(json.dumps({"task": "valve_pose_a", "policies": {
        "hold": {"success": 0.0833, "success_stderr": 0.01, "return": -8.8},
        "random": {"success": 0.0, "success_stderr": 0.0, "return": -26.2}}}))
    assert curves.reference_lines([ref], "return") == {"hold (valve_pose_a)": -8.8,
                                                       "random (valve_pose_a)": -26.2}
    # delta actions have floors of their own, drawn beside the absolute ones
    delta = tmp_path / "valve_pose_a-delta.json"
    delta.write_text(json.dumps({"task": "valve_pose_a", "env_config": {"action_mode": "delta"},
                                 "policies": {"hold": {"return": -15.1}}}))
    assert curves.reference_lines([ref, delta], "return")["hold (valve_pose_a, delta)"] == -15.1
    png = tmp_path / "curves.png"
    assert cli.main(["plot", str(a), "--out", str(png), "--reference", str(ref)]) == 0
    out = capsys.readouterr().out
    assert "reference hold (valve_pose_a): success 0.083" in out
    assert "reference random (valve_pose_a): success 0.000" in out
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # a column the references do not hold, or a file that is not one, is one clear line
    assert cli.main(["plot", str(a), "--out", str(png), "--y", "vice_accuracy",
                     "--reference", str(ref)]) == 2
    err = capsys.readouterr().err
    assert "y='vice_accuracy'" in err and "allowed: success, return" in err
    bad = tmp_path / "bad.json"
    bad.write_text("{}")
    assert cli.main(["plot", str(a), "--out", str(png), "--reference", str(bad)]) == 2
    assert "not a `reboot reference` file" in capsys.readouterr().err


def test_bench_runs_put_each_learner_beside_the_others(tmp_path):
    """A peer benchmark file's seeds become rows `aggregate` bands per learner: the band
    of each final evaluation spans that learner's seeds' final returns."""
    e = [{"method": m, "runs": [[{"env_step": 10, "return": r0}, {"env_step": 20, "return": r}]
                                for r0, r in seeds]}
         for m, seeds in (("rlpd_utd1", [(1.0, 700.0), (2.0, 800.0)]),
                          ("brax_sac", [(3.0, 650.0), (4.0, 750.0)]))]
    path = tmp_path / "peer.json"
    path.write_text(json.dumps({"benchmark": "peer", "peer_env": "CartpoleSwingup",
                                "entries": e}))
    agg = curves.aggregate(curves.bench_runs(path), y="return")
    last = agg[agg["eval"] == 1].set_index("arm")
    assert last.loc["rlpd_utd1", "mean"] == 750.0 and last.loc["brax_sac", "mean"] == 700.0
    assert 700.0 <= last.loc["rlpd_utd1", "ci_lo"] < last.loc["rlpd_utd1", "ci_hi"] <= 800.0
    assert set(agg["run"]) == {"CartpoleSwingup"} and set(agg["seeds"]) == {2}
    path.write_text(json.dumps({"benchmark": "loop", "entries": []}))
    with pytest.raises(ValueError, match="path: .* 'loop' file; allowed: a 'sac' or 'peer'"):
        curves.bench_runs(path)
