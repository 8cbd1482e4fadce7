"""`analysis/benchmarks/gpu_suite.sh` without a GPU: every stage reaches `reboot` (a stand-in
that records its arguments) and every recorded command line parses with the real CLI, so
a stage cannot fail on the device for a typo or a shell mistake."""

from __future__ import annotations

import json
import os
import pathlib
import subprocess


from harness import cli, config

SUITE = pathlib.Path(__file__).resolve().parent.parent / "analysis" / "benchmarks" / "gpu_suite.sh"
STAGES = ("render64 render-ab render128 memory loop-memory encoder-ab strides mobilenet profile "
          "seed-groups ensemble-ab state-split resets-pixels loop loop-pixels gt-curves gt-ab sac "
          "peer vice").split()


def _fake_reboot(tmp_path, **env):
    """-> (environment whose `reboot` records its arguments, the file it records them in)."""
    fake = tmp_path / "bin" / "reboot"
    fake.parent.mkdir()
    log = tmp_path / "calls.jsonl"
    fake.write_text("#!/usr/bin/env python3\nimport json, sys\n"
                    f"open({str(log)!r}, 'a').write(json.dumps(sys.argv[1:]) + '\\n')\n")
    fake.chmod(0o755)
    return {**os.environ, "PATH": f"{fake.parent}{os.pathsep}{os.environ['PATH']}",
            **env}, log


def test_every_stage_runs_a_command_the_cli_accepts(tmp_path):
    env, log = _fake_reboot(tmp_path)
    out = subprocess.run(["bash", str(SUITE), str(tmp_path / "out"), "600", *STAGES],
                         env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "rc=127" not in out.stdout and "rc=126" not in out.stdout, out.stdout
    calls = [json.loads(line) for line in log.read_text().splitlines()]
    assert [c[0] for c in calls].count("bench") == 19 and [c[0] for c in calls].count(
        "train") == 8 and [c[0] for c in calls].count("value-check") == 8, calls
    parser = cli._parser()
    for argv in calls:
        args = parser.parse_args(argv)  # exits (fails the test) on an unknown option
        if args.cmd == "train":  # and every run's config builds (overrides validated)
            sets = cli._overrides(args.set)
            sets["run.seeds"] = args.seeds or 1
            config.build(args.preset, args.task, sets)
    vice = [c for c in calls if c[0] == "train" and "run.image_size=32" in c]
    assert vice and all("run.seed_batch=1" in c for c in vice)
    strides = next(c for c in calls if "--encoder-strides" in c)
    assert strides[strides.index("--encoder-strides") + 1:][:2] == ["2,2,1,1", "2,2,2,2"]


def _gt_train_args(tmp_path, **env):
    """The `reboot train` arguments the gt-curves stage gives under `env`, parsed."""
    env, log = _fake_reboot(tmp_path, GT_TASKS="valve_pose_a", **env)
    out = subprocess.run(["bash", str(SUITE), str(tmp_path / "out"), "600", "gt-curves"],
                         env=env, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    train = next(json.loads(line) for line in log.read_text().splitlines()
                 if json.loads(line)[0] == "train")
    return cli._parser().parse_args(train)


def test_gt_overrides_reach_the_run_and_name_its_directory(tmp_path):
    args = _gt_train_args(tmp_path, GT_SET="agent.init_temperature=0.1")
    assert "agent.init_temperature=0.1" in args.set
    assert args.out.name == "gt_valve_pose_a_agent.init_temperature_0.1"
    sets = cli._overrides(args.set)
    sets["run.seeds"] = args.seeds
    assert config.build(args.preset, args.task, sets).agent.init_temperature == 0.1
    assert (tmp_path / "out" / "runs" / args.out.name).is_dir()


def test_gt_lanes_reach_the_run(tmp_path):
    args = _gt_train_args(tmp_path, GT_LANES="agent.init_temperature=1.0,0.1")
    assert args.out.name == "gt_valve_pose_a__lanes_agent.init_temperature_1.0_0.1"
    sets = {**cli._overrides(args.set), "run.seeds": args.seeds,
            "run.lanes": cli._lanes(args.lanes)}
    cfg = config.build(args.preset, args.task, sets)
    assert config.lane_count(cfg) == 16 and cfg.run.envs_per_seed == 8


def test_an_unknown_stage_is_refused_before_anything_runs(tmp_path):
    out = subprocess.run(["bash", str(SUITE), str(tmp_path), "60", "render64", "nope"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    assert out.stderr.strip().startswith("gpu_suite.sh: stage=nope; allowed: render64,")
    assert not (tmp_path / "bench").exists()


def test_gt_ab_runs_both_action_modes_side_by_side(tmp_path):
    env, log = _fake_reboot(tmp_path, GT_TASKS="valve_pose_a",
                            GT_LANES="agent.init_temperature=1.0,0.1")
    out = subprocess.run(["bash", str(SUITE), str(tmp_path / "out"), "600", "gt-ab"],
                         env=env, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    trains = [cli._parser().parse_args(c) for c in map(json.loads, log.read_text().splitlines())
              if c[0] == "train"]
    modes = sorted(next(s for s in a.set if s.startswith("env.action_mode=")) for a in trains)
    assert modes == ["env.action_mode=absolute", "env.action_mode=delta"]
    assert len({a.out for a in trains}) == 2 and all(a.lanes for a in trains)


def test_peer_runs_the_issue_budget_and_a_learner_subset(tmp_path):
    """Issue 34's budget (100K env steps) with names `bench peer` accepts (it checks them
    itself, not argparse); PEER_LEARNERS picks the learners a later call still owes."""
    from harness.bench import peer

    for learners in (None, "rlpd_utd4"):
        (tmp_path / str(learners)).mkdir()
        env, log = _fake_reboot(tmp_path / str(learners), **(
            {"PEER_LEARNERS": learners} if learners else {}))
        out = subprocess.run(["bash", str(SUITE), str(tmp_path / "out"), "600", "peer"],
                             env=env, capture_output=True, text=True, timeout=60)
        # (the script's own status is its final `ls`, 2 when no stage made a run directory)
        assert "=== rc=0" in out.stdout, out.stdout + out.stderr
        args = cli._parser().parse_args(json.loads(log.read_text().splitlines()[0]))
        assert args.steps == 100_000 and args.learners == (
            [learners] if learners else list(peer.LEARNERS))
        peer.check(args.steps, args.eval_every, args.seeds, args.eval_episodes,
                   args.episode_length, args.learners)
