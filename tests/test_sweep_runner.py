"""The sweep runner orchestrates `train`: dependency order, the RUN_DIRs and prior /
finetune paths it hands over, validation before any run starts, resumable combined rows.
`train` itself is exercised in tests/test_train.py; here a recording stand-in takes its
place, so these tests compile nothing."""

from __future__ import annotations

import json
import pathlib

import pytest

import sweeps
from harness import config, lanes as lanes_lib, sweep, train


class FakeTrain:
    def __init__(self):
        self.calls = []

    def __call__(self, cfg, out, priors=(), init_transitions=None, finetune_from=None,
                 log=print):
        out = pathlib.Path(out)
        groups = train.prior_groups(cfg, priors, init_transitions)  # train's own check
        for p in [p for g, _ in groups for p in g]:
            assert (p / "DONE").exists(), f"{out.name} ran before its prior {p.name}"
        self.calls.append({"out": out, "task": cfg.task, "priors": list(priors),
                           "init": init_transitions, "ft": finetune_from,
                           "seeds": cfg.run.seeds, "scratch": cfg.run.scratch_seeds,
                           "groups": cfg.run.prior_groups, "utd": cfg.agent.utd,
                           "prior_capacity": cfg.run.prior_capacity})
        out.mkdir(parents=True, exist_ok=True)
        (out / "DONE").write_text("x")
        ln = lanes_lib.of(cfg)
        arms = lanes_lib.arm_names(cfg.run.seeds, cfg.run.scratch_seeds, bool(priors),
                                   finetune_from is not None, ln.label, cfg.run.prior_groups)
        return [{"seed": int(seed), "arm": arm, "env_step": 100, "success": 0.5}
                for seed, arm in zip(ln.seeds, arms)]


def test_runs_in_dependency_order_with_paths(tmp_path):
    fake = FakeTrain()
    rows = sweep.run("ablation_finetune", tmp_path, preset="smoke", seeds=2,
                     init_transitions=50, train_fn=fake, log=lambda *_: None)
    names = [c["out"].name for c in fake.calls]
    assert names.index("pose_a_utd1_long") < names.index("pose_b_finetune")
    assert names.index("pose_a") < names.index("pose_b_reboot")
    by = {c["out"].name: c for c in fake.calls}
    assert by["pose_b_finetune"]["ft"] == tmp_path / "pose_a_utd1_long"
    assert by["pose_b_reboot"]["priors"] == [tmp_path / "pose_a"]
    assert by["pose_b_reboot"]["init"] == 50 and by["pose_a"]["init"] is None
    default_utd = config.build("smoke").agent.utd
    assert default_utd != 1  # so the spec's override is visible
    assert by["pose_a_utd1_long"]["utd"] == 1 and by["pose_a"]["utd"] == default_utd
    assert all(c["seeds"] == 2 for c in fake.calls)
    assert len(rows) == 2 * len(sweeps.SPECS["ablation_finetune"]["runs"])
    saved = [json.loads(x) for x in (tmp_path / "results.jsonl").read_text().splitlines()]
    assert saved == rows and {r["run"] for r in rows} == set(names)


def test_scratch_run_fused_into_its_prior_twin(tmp_path):
    """fig5: pose_b_scratch has pose_b_reboot's config minus the prior, so it runs as that
    program's scratch lanes; the UTD-1 baseline (another config) stays a run of its own."""
    fake = FakeTrain()
    rows = sweep.run("fig5_pose_b", tmp_path, preset="smoke", seeds=2, init_transitions=10,
                     train_fn=fake, log=lambda *_: None)
    by = {c["out"].name: c for c in fake.calls}
    assert set(by) == {"pose_a", "pose_b_scratch_utd1", "pose_b_reboot"}
    assert by["pose_b_reboot"]["scratch"] == 2 and by["pose_b_reboot"]["seeds"] == 2
    assert by["pose_b_scratch_utd1"]["scratch"] == 0
    runs = {(r["run"], r["seed"]) for r in rows}
    assert {("pose_b_reboot", 0), ("pose_b_reboot", 1), ("pose_b_scratch", 2),
            ("pose_b_scratch", 3)} <= runs
    fake = FakeTrain()
    sweep.run("fig5_pose_b", tmp_path / "unfused", preset="smoke", seeds=2,
              init_transitions=10, fuse=False, train_fn=fake, log=lambda *_: None)
    assert len(fake.calls) == 4 and all(c["scratch"] == 0 for c in fake.calls)


def test_runs_differing_only_in_prior_data_fuse_as_prior_groups(tmp_path):
    """Figure 9: pose_b_from_pose_a, _from_tpipe and _from_football share a config and
    differ in their prior runs, so they run as one program's three prior groups (their
    prior ring three groups' worth), with pose_b_none as its scratch lanes; each run's rows
    come back under its own name, arm 'prior', seeds 0 and 1 as run alone. Unfused, four
    runs of their own."""
    fake = FakeTrain()
    rows = sweep.run("ablation_task_order", tmp_path, preset="smoke", seeds=2,
                     init_transitions=10, train_fn=fake, log=lambda *_: None)
    by = {c["out"].name: c for c in fake.calls}
    assert set(by) == {"pose_a", "tpipe", "football", "pose_b_from_pose_a"}
    fused, alone = by["pose_b_from_pose_a"], config.build("smoke", "valve_pose_b")
    assert fused["priors"] == [(tmp_path / "pose_a",), (tmp_path / "tpipe",),
                               (tmp_path / "football",)]
    assert (fused["groups"], fused["seeds"], fused["scratch"], fused["init"]) == (
        3, 2, 2, (10, 10, 10))
    assert fused["prior_capacity"] == 3 * alone.run.prior_capacity
    got = sorted((r["run"], r["arm"], r["seed"]) for r in rows if r["task"] == "valve_pose_b")
    assert got == sorted([(f"pose_b_from_{p}", "prior", s) for p in ("pose_a", "tpipe",
                                                                        "football")
                          for s in (0, 1)] + [("pose_b_none", "scratch", 2),
                                              ("pose_b_none", "scratch", 3)])
    fake = FakeTrain()
    sweep.run("ablation_task_order", tmp_path / "unfused", preset="smoke", seeds=2,
              init_transitions=10, fuse=False, train_fn=fake, log=lambda *_: None)
    assert len(fake.calls) == 7 and all(c["groups"] == 1 for c in fake.calls)


def test_prior_groups_need_a_group_of_prior_runs_each():
    cfg = config.build("smoke", "valve_pose_b", {"run.prior_groups": 2})
    with pytest.raises(train.RunError, match=r"^run.prior_groups=2: allowed only with 2 groups"):
        train.prior_groups(cfg, ["a"], 10)
    assert [n for _, n in train.prior_groups(cfg, [["a"], ["b", "c"]], [5, None])] == [5, None]
    with pytest.raises(ValueError, match="prior_groups"):
        config.build("smoke", "valve_pose_b", {"run.prior_groups": 0})


def test_fused_scratch_lanes_keep_their_run_name_with_config_lanes(tmp_path):
    """With run.lanes every arm holds the scratch twin's lanes too; each is relabelled."""
    fake = FakeTrain()
    rows = sweep.run("fig5_pose_b", tmp_path, preset="smoke", seeds=1, init_transitions=10,
                     sets={"run.lanes": {"agent.tau": [0.005, 0.01]}}, train_fn=fake,
                     log=lambda *_: None)
    reboot = sorted((r["run"], r["arm"]) for r in rows if r["task"] == "valve_pose_b"
                    and r["run"] in ("pose_b_reboot", "pose_b_scratch"))
    assert reboot == [("pose_b_reboot", "prior[tau=0.005]"), ("pose_b_reboot", "prior[tau=0.01]"),
                      ("pose_b_scratch", "scratch[tau=0.005]"),
                      ("pose_b_scratch", "scratch[tau=0.01]")]


def test_only_keeps_dependencies(tmp_path):
    fake = FakeTrain()
    sweep.run("ablation_task_order", tmp_path, preset="smoke", init_transitions=10,
              only=["pose_b_from_tpipe"], train_fn=fake, log=lambda *_: None)
    assert [c["out"].name for c in fake.calls] == ["tpipe", "pose_b_from_tpipe"]


def test_too_many_prior_transitions_refused_before_any_run(tmp_path):
    fake = FakeTrain()
    # the smoke preset stores 40 transitions per seed: the spec's 60,000 cannot be drawn
    with pytest.raises(ValueError, match="init_transitions=60,000; allowed: at most"):
        sweep.run("fig5_pose_b", tmp_path, preset="smoke", train_fn=fake)
    assert fake.calls == []


def test_bad_arguments_are_one_clear_error(tmp_path):
    with pytest.raises(ValueError, match="allowed: pose_a"):
        sweep.run("fig5_pose_b", tmp_path, preset="smoke", only=["nope"],
                  train_fn=FakeTrain())
    with pytest.raises(ValueError, match="allowed: fig5_pose_b"):
        sweep.run("nope", tmp_path)
    sweep.run("fig5_pose_b", tmp_path, preset="smoke", init_transitions=10,
              only=["pose_a"], train_fn=FakeTrain(), log=lambda *_: None)
    with pytest.raises(ValueError, match="choose a new --out"):  # same dir, other arguments
        sweep.run("fig5_pose_b", tmp_path, preset="smoke", init_transitions=20,
                  train_fn=FakeTrain(), log=lambda *_: None)
    assert (tmp_path / "pose_a" / "DONE").exists()  # nothing already written was lost


def test_order_detects_cycles():
    runs = {"a": {"task": "valve_pose_a", "prior": ["b"]},
            "b": {"task": "valve_pose_b", "prior": ["a"]}}
    with pytest.raises(ValueError, match="cycle"):
        sweep.order(runs)


def test_runs_others_read_are_not_fused(tmp_path):
    runs = {"a": {"task": "valve_pose_a"},
            "b": {"task": "valve_pose_b", "prior": ["a"], "init_transitions": 10},
            "b0": {"task": "valve_pose_b"},
            "c": {"task": "tpipe", "prior": ["b"], "init_transitions": 10}}
    steps = sweep.plan({"runs": runs}, tmp_path, preset="smoke")
    assert [s.name for s in steps] == ["a", "b", "b0", "c"]  # b's buffers are c's prior
    assert all(s.scratch_run is None for s in steps)
    fused = sweep.plan(sweeps.load("fig5_new_objects"), tmp_path, preset="smoke",
                       init_transitions=10)
    # football_reboot reads tpipe_reboot's buffers (section 5), so tpipe_reboot runs alone
    assert {s.name: s.scratch_run for s in fused if s.scratch_run} == {
        "football_reboot": "football_scratch"}
