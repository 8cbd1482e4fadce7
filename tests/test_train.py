"""The REBOOT loop end to end on the smoke preset: RUN_DIR contents, results columns,
resume after a forced kill (same final parameters and rows as an uninterrupted run), a
prior-data run that reads the first run's buffer, fine-tuning, the CLI's refusals, and
`reboot vice-check` on the finished run."""

from __future__ import annotations

import io
import os
import pathlib
import shutil
import signal
import subprocess
import sys
import time

import jax
import numpy as np
import pytest
import yaml

from harness import checkpoint, config, lanes as lanes_lib, train
from harness.loop.transitions import FAULTS

ROOT = pathlib.Path(__file__).resolve().parent.parent


def _params(run_dir, cfg):
    c = lanes_lib.compiled(cfg, max(cfg.run.prior_capacity, 4))
    like = c.init(jax.vmap(jax.random.PRNGKey)(np.arange(cfg.run.seeds)))
    _, carry, rows = checkpoint.restore(run_dir, like)
    return carry, rows


def test_run_dir_contents(first_run, smoke):
    out, rows = first_run
    for name in ("config.yaml", "goals.npz", "results.parquet", "results.jsonl", "DONE",
                 "buffer-seed0.npz"):
        assert (out / name).exists(), name
    import pyarrow.parquet as pq
    table = pq.read_table(out / "results.parquet").to_pydict()
    for col in ("run_id", "seed", "env_step", "robot_hours", "success", "return",
                "vice_accuracy") + FAULTS:
        assert col in table, col
    for col in FAULTS:  # counts of what was kept out of buffers and parameters
        assert all(isinstance(v, int) and v >= 0 for v in table[col]), (col, table[col])
    r = smoke.run
    n_evals = -(-r.total_env_steps // r.eval_every)
    assert len(table["env_step"]) == n_evals * r.seeds
    steps = table["env_step"]
    # one seed: evaluated at each mark of eval_every env steps taken, or < 1 episode past
    marks = [min((k + 1) * r.eval_every, r.total_env_steps) for k in range(n_evals)]
    assert all(m <= s < m + r.episode_length for m, s in zip(marks, steps)), (marks, steps)
    # robot hours count every control step at 10 Hz (oracle resets cost none)
    assert np.allclose(table["robot_hours"], np.array(steps) / 36_000)
    assert all(0.0 <= a <= 1.0 for a in table["vice_accuracy"])
    assert all(0.0 <= s <= 1.0 for s in table["success"])


def test_saved_buffer_holds_classifier_rewards(first_run):
    out, _ = first_run
    with np.load(out / "buffer-seed0.npz") as f:
        reward, valid = f["reward"], f["valid"]
    assert valid.sum() > 0
    assert np.all(reward[valid] <= 0.0)  # log p(goal | next frame)
    assert np.all(np.isfinite(reward[valid]))


def test_finished_run_refuses_other_config(first_run, smoke, capsys):
    from harness.cli import main
    out, _ = first_run
    rc = main(["train", "--task", "valve_pose_a", "--preset", "smoke", "--out", str(out),
               "--set", "agent.utd=1"])
    err = capsys.readouterr().err
    assert rc == 2 and "another config" in err and err.count("\n") == 1
    assert "config.agent.utd: 2 -> 1" in err  # names what differs
    assert (out / "DONE").exists() and (out / "buffer-seed0.npz").exists()  # nothing lost


def test_bad_override_names_field(capsys):
    from harness.cli import main
    rc = main(["train", "--task", "valve_pose_a", "--preset", "smoke", "--out", "/nonexistent",
               "--set", "run.reward=typo"])
    err = capsys.readouterr().err
    assert rc == 2 and "run.reward" in err and "vice" in err
    # warm-up must end before the first evaluation (the schedule counts it in chunk 0)
    rc = main(["train", "--task", "valve_pose_a", "--preset", "smoke", "--out", "/nonexistent",
               "--set", "run.start_steps=30"])
    err = capsys.readouterr().err
    assert rc == 2 and "run.start_steps" in err and "eval_every (20)" in err
    rc = main(["train", "--task", "valve_pose_a", "--preset", "smoke", "--out", "/nonexistent",
               "--set", "run.vice_terminal=none"])
    err = capsys.readouterr().err
    assert rc == 2 and "run.vice_terminal='none'" in err and "absorbing" in err


def test_a_run_dir_of_an_older_format_is_refused(first_run, smoke, tmp_path, capsys):
    """RUN_DIRs written before format 2 (no `format` in config.yaml) are refused by every
    reader in one line, not converted."""
    from harness import rundir
    from harness.cli import main
    old = tmp_path / "old"
    shutil.copytree(first_run[0], old)
    meta = yaml.safe_load((old / "config.yaml").read_text())
    assert meta.pop("format") == rundir.FORMAT
    (old / "config.yaml").write_text(yaml.safe_dump(meta))
    before = sorted(p.name for p in old.iterdir())
    for argv in (["train", "--task", "valve_pose_a", "--preset", "smoke", "--out", str(old)],
                 ["export", str(old), "--out", str(tmp_path / "art")],
                 ["train", "--task", "valve_pose_a", "--preset", "smoke", "--out",
                  str(tmp_path / "new"), "--prior", str(old)]):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "older harness (RUN_DIR format 1" in err, err
    assert sorted(p.name for p in old.iterdir()) == before


@pytest.mark.slow  # ~2 min; `.ci/run` runs it after `make test`; in `make test`,
# test_auto_reset's cut-and-resumed run checks resuming in process
def test_resume_after_kill_matches_uninterrupted(first_run, smoke, tmp_path):
    """SIGKILL a CLI run right after its first checkpoint, resume in-process: final
    parameters and result rows equal the uninterrupted run's (first_run). The killed run
    starts with first_run's goal images (same task and seed, so the same images: collecting
    them again would only cost the subprocess another trace of the camera program)."""
    out = tmp_path / "killed"
    out.mkdir()
    shutil.copy(first_run[0] / "goals.npz", out / "goals.npz")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(
        [sys.executable, "-c", "from harness.cli import main; import sys; "
         "sys.exit(main(sys.argv[1:]))", "train", "--task", "valve_pose_a", "--preset",
         "smoke", "--out", str(out)], env=env, stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL)
    deadline = time.time() + 600
    while checkpoint.latest(out) is None and proc.poll() is None and time.time() < deadline:
        time.sleep(0.2)
    killed_at = checkpoint.latest(out)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert killed_at is not None, "the run never checkpointed"
    assert not (out / "DONE").exists()
    rows = train.train(smoke, out)  # resumes
    ref_rows = first_run[1]
    strip = lambda rs: [{k: v for k, v in r.items() if k != "wall_s"} for r in rs]
    assert strip(rows) == strip(ref_rows)
    a, _ = _params(out, smoke)
    b, _ = _params(first_run[0], smoke)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_prior_and_finetune_runs(first_run, smoke, tmp_path):
    """Same task and config as the first run (so nothing recompiles): the mechanics of
    --prior/--init-transitions and --finetune-from."""
    src, _ = first_run
    rows = train.train(smoke, tmp_path / "with_prior", priors=[src], init_transitions=20)
    assert rows and (tmp_path / "with_prior" / "DONE").exists()
    meta = yaml.safe_load((tmp_path / "with_prior" / "config.yaml").read_text())
    assert meta["init_transitions"] == 20 and meta["prior"] == [str(src)]
    with pytest.raises(ValueError, match="init_transitions"):
        train.train(smoke, tmp_path / "too_many", priors=[src], init_transitions=10**6)
    assert not (tmp_path / "too_many").exists()  # refused before anything was written
    # prior data whose rewards are of another kind
    fake = tmp_path / "gt_run"
    fake.mkdir()
    for f in ("DONE", "buffer-seed0.npz"):
        (fake / f).symlink_to(src / f)
    old = yaml.safe_load((src / "config.yaml").read_text())
    old["config"]["run"]["reward"] = "ground_truth"
    (fake / "config.yaml").write_text(yaml.safe_dump(old))
    with pytest.raises(ValueError, match="run.reward='ground_truth', this run's 'vice'"):
        train.train(smoke, tmp_path / "mixed", priors=[fake])
    # prior data whose actions are of the other finger action mode
    old["config"]["run"]["reward"] = smoke.run.reward
    env, old["config"]["env"] = old["config"]["env"], [["action_mode", "absolute"]]
    (fake / "config.yaml").write_text(yaml.safe_dump(old))
    with pytest.raises(ValueError, match="env.action_mode='absolute', this run's 'delta'"):
        train.train(smoke, tmp_path / "mixed", priors=[fake])
    old["config"]["env"] = env
    # prior data from a RUN_DIR of an older format (e.g. one whose stored rewards charge a
    # drop the old -20): refused, not read
    del old["format"]
    old["config"]["run"]["pixels"] = False
    (fake / "config.yaml").write_text(yaml.safe_dump(old))
    gt = config.build("smoke", "valve_pose_a", {"run.pixels": False, "env.privileged": True,
                                                "run.reward": "ground_truth"})
    with pytest.raises(ValueError, match="older harness"):
        train.train(gt, tmp_path / "old_drop", priors=[fake])
    assert not (tmp_path / "mixed").exists() and not (tmp_path / "old_drop").exists()
    # fine-tuning starts from the source's actor and critics, with fresh optimisers
    c = lanes_lib.compiled(smoke, max(smoke.run.prior_capacity, 4))
    like = c.init(jax.vmap(jax.random.PRNGKey)(np.arange(smoke.run.seeds)))
    start = train._finetune(like, src)
    src_carry, _ = _params(src, smoke)
    for x, y in zip(jax.tree.leaves(start.agent.actor_params),
                    jax.tree.leaves(src_carry.agent.actor_params)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert int(np.asarray(start.agent.step)[0]) == 0
    ft = train.train(smoke, tmp_path / "ft", finetune_from=src)
    assert ft and (tmp_path / "ft" / "DONE").exists()


def test_vice_check_scores_each_seed_from_the_checkpoint(first_run):
    """`reboot vice-check` on a finished run: one row per seed, written to the run dir
    (last in the file: it adds reward_quality.json to the shared run)."""
    import json

    from harness.checks import vice as reward_check
    out, _ = first_run
    # as many held-out goals as the run collected: the same compiled goal program serves
    n_goals = len(np.load(out / "goals.npz")["overhead"])
    report = reward_check.check_run(out, states=4, goals=n_goals, log=lambda s: None)
    assert json.loads((out / "reward_quality.json").read_text()) == report
    assert [r["seed"] for r in report["per_seed"]] == [0]
    row = report["per_seed"][0]
    assert 0.0 <= row["heldout_goal_accuracy"] <= 1.0 and 0.0 <= row["state_accuracy"] <= 1.0
    assert report["heldout_goal_success_rate"] > 0.5  # the appendix-E procedure's images


def test_progress_line_counts_a_resumed_runs_rate_anew(monkeypatch):
    clock = iter([0.0, 100.0, 110.0, 120.0, 130.0, 140.0, 4140.0])
    monkeypatch.setattr(train.time, "perf_counter", lambda: next(clock))
    stream = io.StringIO()
    bar = train.ProgressBar(stream=stream)  # train's default `progress`
    bar("start", {"total_env_steps": 10_000, "env_steps": 4_000, "chunk": 2})  # resumed
    bar("iteration", {"chunk": 2, "env_steps": 5_000})  # no evaluation yet this session
    assert "5,000/10,000 env steps  100 steps/s  success -  ETA 50 s" in stream.getvalue()
    bar("chunk", {"chunk": 2, "env_steps": 6_000, "success": 0.25, "rows": []})
    bar("iteration", {"chunk": 3, "env_steps": 7_000})  # success stays until the next one
    assert stream.getvalue().endswith("7,000/10,000 env steps  100 steps/s  success 0.25  "
                                      "ETA 30 s ")
    bar.update(10_040)  # the last episode ran past the total: full bar, nothing left
    assert stream.getvalue().endswith("[" + "#" * 30 + "] 10,040/10,000 env steps  151 "
                                      "steps/s  success 0.25  ETA 0 s ")
    bar.update(5_000)  # slow: under 10 steps/s the rate keeps two digits, not "0"
    assert "5,000/10,000 env steps  0.25 steps/s" in stream.getvalue()


def test_progress_events_name_each_phase_in_order(first_run_events, smoke):
    """train's `progress` callback: start, the iterations, then per chunk evaluate ->
    checkpoint -> chunk (with that chunk's rows), then buffers and end."""
    names = [e for e, _ in first_run_events]
    n_chunks = -(-smoke.run.total_env_steps // smoke.run.eval_every)
    assert names[0] == "start" and names[-2:] == ["buffers", "end"]
    phases = [e for e in names if e in ("evaluate", "checkpoint", "chunk")]
    assert phases == ["evaluate", "checkpoint", "chunk"] * n_chunks
    assert names.index("iteration") < names.index("evaluate")
    chunks = [info for e, info in first_run_events if e == "chunk"]
    assert [c["chunk"] for c in chunks] == list(range(n_chunks))
    assert all(len(c["rows"]) == smoke.run.seeds and c["rows"][0]["chunk"] == c["chunk"]
               for c in chunks)
    steps = [info["env_steps"] for e, info in first_run_events if e == "iteration"]
    assert steps == sorted(steps) and first_run_events[0][1]["env_steps"] == 0


def test_evaluation_keys_are_a_stream_of_their_own():
    """No evaluation reuses a key the run's init or first iterations draw from: jax's
    threefry makes fold_in(k, i) equal split(k, n)[i], so the chunk folded in directly
    gave chunk 0's evaluation the agent's init key."""
    roots = jax.vmap(jax.random.PRNGKey)(np.arange(3))
    used = set()
    for k in roots:
        for child in jax.random.split(k, 4):  # init: agent, classifier, run (+ envs)
            used.add(tuple(np.asarray(child).tolist()))
            for grand in jax.random.split(child, 3):  # an iteration's key, reset, episode
                used.add(tuple(np.asarray(grand).tolist()))
    evals = [tuple(np.asarray(k).tolist()) for c in range(8)
             for k in lanes_lib.eval_keys(roots, c)]
    assert len(set(evals)) == len(evals) and not used & set(evals)
