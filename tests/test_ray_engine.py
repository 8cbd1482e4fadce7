"""`reboot sweep --engine ray`: a sweep's runs as Ray tasks on a local Ray instance (CPU):
dependency order, a worker killed mid-run retried and resumed, rows in plan order, a failing
run stopping the sweep with its one-line error. The training itself is a stand-in here that
writes what a run writes (tests/test_sweep_runner.py and test_train.py train for real);
the real thing on Ray: tests/test_ray_engine.py::test_ray_sweep_gives_the_local_rows (slow)."""

from __future__ import annotations

import json
import os
import pathlib
import sys
import time

import pytest

ray = pytest.importorskip("ray")

from harness import sweep  # noqa: E402

STATE_GT = {"run.pixels": False, "run.reward": "ground_truth", "env.privileged": True}


@pytest.fixture(scope="module")
def local_ray():
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])  # workers get our fakes
    ray.init(num_cpus=2, include_dashboard=False, configure_logging=False,
             log_to_driver=False, object_store_memory=100 << 20)  # rows only: 100 MB
    yield
    ray.shutdown()


def _fake_train(cfg, out, priors=(), init_transitions=None, finetune_from=None, log=None,
                **_):
    """A run's observable behaviour: it reads finished priors, resumes where a dead attempt
    stopped (its `progress` file) and ends with DONE and rows; pose A's first attempt kills
    its own worker half way."""
    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    for p in priors:
        if not (pathlib.Path(p) / "DONE").exists():
            raise AssertionError(f"{out.name} started before its prior {p} finished")
    attempts = int((out / "attempts").read_text()) + 1 if (out / "attempts").exists() else 1
    (out / "attempts").write_text(str(attempts))
    progress = out / "progress"
    done = int(progress.read_text()) if progress.exists() else 0
    for chunk in range(done, 4):
        progress.write_text(str(chunk + 1))  # a checkpoint
        if out.name == "pose_a" and attempts == 1 and chunk == 1:
            os._exit(1)  # the worker dies mid-run
    time.sleep(0.2)
    arms = ["prior" if priors else "scratch"] + ["scratch"] * cfg.run.scratch_seeds
    rows = [{"run_id": cfg.run_id, "seed": i, "arm": arm, "chunk": 3, "env_step": 40,
             "success": 0.0, "return": float(len(priors))} for i, arm in enumerate(arms)]
    (out / "DONE").write_text(cfg.run_id + "\n")
    return rows


def test_runs_follow_their_priors_and_a_dead_worker_resumes(local_ray, tmp_path):
    rows = sweep.run("fig5_pose_b", tmp_path, "smoke", seeds=1, sets=STATE_GT,
                     init_transitions=20, train_fn=_fake_train, engine="ray",
                     log=lambda s: None)
    assert [r["run"] for r in rows] == ["pose_a", "pose_b_scratch_utd1", "pose_b_reboot",
                                        "pose_b_scratch"]  # plan order, the twin relabelled
    assert (tmp_path / "pose_a" / "attempts").read_text() == "2"  # retried once
    assert (tmp_path / "pose_a" / "progress").read_text() == "4"  # resumed, not restarted
    written = [json.loads(line) for line in
               (tmp_path / "results.jsonl").read_text().splitlines()]
    assert [r["run"] for r in written] == [r["run"] for r in rows]
    # the same command again: every run is finished, the rows are the same
    again = sweep.run("fig5_pose_b", tmp_path, "smoke", seeds=1, sets=STATE_GT,
                      init_transitions=20, train_fn=_fake_train, engine="ray",
                      log=lambda s: None)
    assert again == rows


def _failing_train(cfg, out, **kw):
    if pathlib.Path(out).name == "pose_a":
        raise ValueError("run.something=1: allowed 2")
    return _fake_train(cfg, out, **kw)


def test_a_failing_run_stops_the_sweep_with_its_error(local_ray, tmp_path):
    with pytest.raises(ValueError, match=r"^run 'pose_a': run.something=1: allowed 2$"):
        sweep.run("fig5_pose_b", tmp_path, "smoke", seeds=1, sets=STATE_GT,
                  init_transitions=20, train_fn=_failing_train, engine="ray",
                  log=lambda s: None, only=["pose_b_reboot"])
    assert not (tmp_path / "pose_b_reboot" / "DONE").exists()


@pytest.mark.slow
def test_ray_sweep_gives_the_local_rows(tmp_path):
    """pose A then pose B with its buffer (and the fused scratch twin), state smoke runs,
    trained by Ray workers and by this process: the same rows (the same programs on the
    same CPU). Minutes on 2 cores: REBOOT_SLOW=1."""
    sets = {**STATE_GT, "run.seeds": 1}
    kw = dict(preset="smoke", sets=sets, init_transitions=20, only=["pose_b_reboot",
                                                                     "pose_b_scratch"],
              log=lambda s: None)
    ray.init(num_cpus=2, include_dashboard=False, configure_logging=False,
             object_store_memory=100 << 20)
    try:
        by_ray = sweep.run("fig5_pose_b", tmp_path / "ray", engine="ray", **kw)
    finally:
        ray.shutdown()
    local = sweep.run("fig5_pose_b", tmp_path / "local", **kw)
    drop = ("wall_s",)
    assert [{k: v for k, v in r.items() if k not in drop} for r in by_ray] == \
        [{k: v for k, v in r.items() if k not in drop} for r in local]
