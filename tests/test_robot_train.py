"""Learning on a robot, for real: `reboot simtwin`, `reboot train --robot` (the learner) and
`reboot actor` as separate processes over ZeroMQ, small networks, a few episodes. The learner
is killed (SIGKILL) after its first checkpoint and started again, later the actor is stopped
and another started; the run must end with every episode the learner took stored exactly
once, parameters that moved, a RUN_DIR that resumes, exports and serves as `--prior`, and
logs that `reboot logs to-buffer` turns into prior data."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import time

import numpy as np
import pytest

from harness import robot_train as learner_lib
from harness.robot import simtwin

L = 10  # the smoke preset's episode length


def test_stretches_become_learn_blocks_with_their_last_frame():
    """A stretch of 13 transitions -> two blocks of L rows: next_obs is the following frame,
    the final stored row is `last` (its next frame the stretch's own last), padding is not
    valid."""
    n = 13
    obs = {"state": np.arange(n + 1, dtype=np.float32)[:, None] * np.ones((1, 3), np.float32),
           "palm": np.arange(n + 1, dtype=np.uint8)[:, None, None, None]
           * np.ones((1, 2, 2, 3), np.uint8)}
    st = {"obs": obs, "action": np.ones((n, 4), np.float32) * 0.5,
          "reward": -np.arange(n, dtype=np.float32)}
    blocks = learner_lib.block_of(st, L, 4)
    assert len(blocks) == 2
    b0, b1 = blocks
    assert b0["valid"].all() and b1["valid"].tolist() == [True] * 3 + [False] * 7
    assert not b0["last"].any() and b1["last"].tolist() == [False, False, True] + [False] * 7
    np.testing.assert_array_equal(b0["next_obs"]["state"][:, 0], np.arange(1, 11))
    np.testing.assert_array_equal(b1["obs"]["palm"][:3, 0, 0, 0], [10, 11, 12])
    np.testing.assert_array_equal(b1["next_obs"]["palm"][:3, 0, 0, 0], [11, 12, 13])
    np.testing.assert_array_equal(b1["reward"][:3], [-10, -11, -12])
    assert not b0["terminal"].any()  # a robot reports no drop: truncations only
    with pytest.raises(ValueError, match="allowed n >= 1 actions"):
        learner_lib.block_of({**st, "action": np.ones((n, 5), np.float32)}, L, 4)


def test_refuses_configs_a_robot_cannot_run():
    from harness import config
    for sets, field in (({"run.reward": "ground_truth", "run.pixels": False}, "run.reward"),
                        ({"run.seeds": 2}, "run.seeds"),
                        ({"run.envs_per_seed": 2}, "run.envs_per_seed")):
        cfg = config.build("smoke", "valve_pose_a", sets)
        with pytest.raises(ValueError, match=field + ".*allowed"):
            learner_lib.check_config(cfg)


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_for(proc, path, text, timeout_s):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if path.exists() and text in path.read_text():
            return
        if proc.poll() is not None:
            break
        time.sleep(0.5)
    raise AssertionError(f"{text!r} not in {path} (rc {proc.poll()}):\n"
                         f"{path.read_text()[-3000:] if path.exists() else ''}")


@pytest.fixture(scope="module")
def twin():
    proc, address = simtwin.spawn(image_size=32)
    yield address
    proc.terminate()
    proc.wait(timeout=30)


@pytest.mark.slow  # ~2 min; `.ci/run` runs it after `make test` (issue 38's acceptance)
def test_killed_learner_and_stopped_actor_resume_and_store_every_episode_once(twin,
                                                                             tmp_path):
    """~2-3 min on 2 CPU cores: two learner starts (the second's programs from the
    persistent compilation cache), two actor starts, the twin in real time. The learner is
    SIGKILLed after its first checkpoint (the actor holds, then sends again what the
    checkpoint lacks); later the actor is stopped (SIGTERM, the e-stop) and a new one takes
    over, continuing the episode count."""
    import jax

    from harness import config, lanes, rundir, train
    from harness.robot import to_buffer

    run_dir, logs = tmp_path / "run", tmp_path / "logs"
    bind = f"tcp://127.0.0.1:{_port()}"
    learn = simtwin.REBOOT + [
        "train", "--robot", twin, "--task", "valve_pose_a", "--preset", "smoke",
        "--out", str(run_dir), "--learner", bind, "--actor", "remote",
        "--set", "run.total_env_steps=100", "run.eval_every=20"]
    act = simtwin.REBOOT + ["actor", "--learner", bind, "--robot", twin, "--log", str(logs),
                            "--learner-timeout", "3"]
    out = {n: tmp_path / f"{n}.log" for n in ("learner1", "learner2", "actor1", "actor2")}
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}

    def start(cmd, name):
        return subprocess.Popen(cmd, stdout=out[name].open("w"), stderr=subprocess.STDOUT,
                                env=env)

    procs = [start(learn, "learner1"), start(act, "actor1")]
    try:
        _wait_for(procs[0], out["learner1"], "checkpoint 0:", 600)
        procs[0].send_signal(signal.SIGKILL)
        procs[0].wait(timeout=30)
        _wait_for(procs[1], out["actor1"], "the learner is silent; holding", 60)
        procs.append(start(learn, "learner2"))
        _wait_for(procs[2], out["learner2"], "resuming robot run", 300)
        _wait_for(procs[2], out["learner2"], "params v2", 300)  # two episodes learnt since
        procs[1].send_signal(signal.SIGTERM)  # the e-stop: the actor sends what it has, exits
        assert procs[1].wait(timeout=120) == 130, out["actor1"].read_text()[-3000:]
        ran = len(list(logs.glob("episode-*.mcap")))
        procs.append(start(act, "actor2"))
        assert procs[2].wait(timeout=600) == 0, out["learner2"].read_text()[-3000:]
        assert procs[3].wait(timeout=120) == 0, out["actor2"].read_text()[-3000:]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    text_a1, text_a2 = out["actor1"].read_text(), out["actor2"].read_text()
    assert "answers again; resuming" in text_a1
    assert f"actor: episode {ran} " in text_a2  # the new actor numbers on from the old one
    assert (run_dir / "DONE").exists() and (run_dir / "buffer-seed0.npz").exists()

    rows = rundir.read_results(run_dir)
    last = rows[-1]
    assert last["env_step"] >= 100 and last["robot_hours"] > 0
    assert last["success_source"] == "classifier" and last["success"] is not None
    # every episode the learner took, once, from both actors: its stored steps are exactly
    # the logged transitions of those episodes, though some crossed the wire twice
    taken = [i for r in rows for i in r["episode_indices"]]
    assert len(taken) == len(set(taken)) == last["seq"] == last["episodes_received"]
    assert max(taken) >= ran  # the second actor's episodes are among them
    cams = ["overhead", "palm"]
    got = sum(len(s["action"]) for i in taken
              for s in to_buffer.episode_stretches(logs / f"episode-{i:04d}.mcap", cams))
    assert got == last["env_step"], (got, last)

    run = rundir.restore(run_dir)
    fresh = lanes.initial_carry(run.compiled, run.cfg)
    moved = jax.tree.map(lambda a, b: float(np.abs(np.asarray(a) - np.asarray(b)).max()),
                         run.carry.agent.actor_params, fresh.agent.actor_params)
    assert max(jax.tree.leaves(moved)) > 0

    # the robot run is prior data for the next task, and so are its logs
    sized = config.override(run.cfg, {"run.prior_capacity": 0})  # the ring sized to the data
    assert int(train.load_priors(sized, [run_dir], None).valid.sum()) == last["env_step"]
    prior, n = to_buffer.to_buffer(logs, tmp_path / "prior")
    assert n >= last["env_step"]
    assert int(train.load_priors(sized, [prior], None).valid.sum()) == n


# appendix F's resets at the smoke size (tests/test_bc_reset_loop.py's): barely trained
# pick-ups, so this checks the mechanics on the robot, not a grasp
LEARNED_RESET = {"reset.oracle": False, "reset.demos": [["valve", 2]], "reset.bc.steps": 20,
                 "reset.bc.batch_size": 16, "reset.pickup_steps": 6, "reset.roll_steps": 4}


@pytest.mark.slow  # minutes; `.ci/run` runs it after `make test`
def test_robot_run_with_the_learned_reset_keeps_its_pick_ups_as_demos(twin, tmp_path):
    """reset.oracle=false on the robot: the learner trains both BC pick-up policies from the
    scripted expert's demos and sends them with the live policy; the local actor starts every
    episode with a BC pick-up and the roll on the twin and sends each pick-up with its
    episode; the finished run bundles the pick-ups of the episodes it learnt from as BC
    demos (`reboot train --demos` reads them), and its robot hours count the resets."""
    from envs import demos as demos_lib
    from harness import config
    from harness.robot import reset_demos, to_buffer

    cfg = config.build("smoke", "valve_pose_a", {**LEARNED_RESET, "run.total_env_steps": 30,
                                                 "run.eval_every": 10})
    run_dir = tmp_path / "run"
    said = []
    rows = learner_lib.train_robot(cfg, run_dir, twin, f"tcp://127.0.0.1:{_port()}",
                                   log=said.append)
    assert (run_dir / "DONE").exists() and (run_dir / "demos.npz").exists()
    last = rows[-1]
    assert last["env_step"] >= 30 and last["seq"] >= 3
    # each episode: 6 pick-up and 4 roll steps at 10 Hz before its 10 in-hand steps
    assert last["robot_hours"] * 3600 >= 0.1 * (last["env_step"] + 10 * last["seq"]) * 0.9
    logs = sorted((run_dir / learner_lib.LOG_DIR).glob("episode-*.mcap"))
    assert len(logs) >= last["seq"]
    # a pick-up is a demo only when its every step was delivered: a policy overrun holds a
    # step (a loaded CI machine overran on the first policy episode), so count from the logs
    taken = [i for r in rows for i in r["episode_indices"]]
    manifest = json.loads((run_dir / learner_lib.LIVE_DIR / "manifest.json").read_text())
    whole = sum(reset_demos.episode_demo(to_buffer.read_episode(
        run_dir / learner_lib.LOG_DIR / f"episode-{i:04d}.mcap"), manifest) is not None
        for i in taken)
    assert len(taken) == last["seq"] and whole >= 1
    got = demos_lib.load(run_dir / "reset_demos.npz")
    valve = got["objects"]["valve"]
    assert got["meta"]["objects"] == {"valve": whole}
    assert valve["actions"].shape[:2] == (whole, 6) and valve["actions"].shape[-1] == 19
    assert np.isfinite(valve["actions"]).all() and np.abs(valve["actions"]).max() <= 1.0
    # the in-hand steps of those episodes are what the learner stored
    steps = sum(len(st["action"]) for i in taken for st in to_buffer.episode_stretches(
        run_dir / learner_lib.LOG_DIR / f"episode-{i:04d}.mcap", ["overhead", "palm"]))
    assert steps == last["env_step"]


def test_actor_refuses_a_learner_that_is_not_there(tmp_path, capsys):
    from harness.robot import cli
    rc = cli.main(["actor", "--learner", f"tcp://127.0.0.1:{_port()}", "--log",
                   str(tmp_path / "logs"), "--wait", "1"])
    assert rc == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("reboot actor:") and "\n" not in err and "learner" in err


def test_train_robot_refuses_bad_input_before_writing(tmp_path, capsys):
    """A taken learner port, an address that is not tcp://, a config a robot cannot run:
    one line each, exit 2, no RUN_DIR."""
    import zmq

    from harness import cli
    taken = zmq.Context.instance().socket(zmq.REP)
    port = taken.bind_to_random_port("tcp://127.0.0.1")
    base = ["train", "--robot", "tcp://127.0.0.1:1", "--task", "valve_pose_a", "--preset",
            "smoke", "--out", str(tmp_path / "run")]
    try:
        for extra, want in (
                (["--learner", f"tcp://127.0.0.1:{port}"], f"--learner tcp://127.0.0.1:{port}"),
                (["--learner", "localhost:5556"], "allowed tcp://HOST:PORT"),
                (["--set", "run.seeds=2"], "run.seeds=2; allowed 1")):
            assert cli.main(base + extra) == 2
            err = capsys.readouterr().err.strip()
            assert err.startswith("reboot train: ") and want in err and "\n" not in err, err
    finally:
        taken.close(linger=0)
    assert not (tmp_path / "run").exists()


def test_pickups_sent_with_episodes_become_bc_demos(tmp_path):
    """Learned resets' pick-ups go with their episodes; the learner keeps one file per seq
    (a seq sent twice: one file) and bundles those taken into demos `envs.demos.load`
    reads, as `reboot train --demos` does."""
    from envs import demos as demos_lib
    from harness import export
    from harness.robot import link

    T, S = 3, 32
    manifest = {"reset": {"pickup_steps": T, "demos": export.demo_format("valve")},
                "reset_robot": {"cameras": ["overhead", "palm"], "privileged": False,
                                "image_size": S}}
    rng = np.random.default_rng(0)

    def demo():
        return {"obs": {"state": rng.normal(size=(T, 30)).astype(np.float32),
                        "phase": rng.normal(size=(T, 33)).astype(np.float32),
                        **{c: rng.integers(0, 255, (T, S, S, 3), dtype=np.uint8)
                           for c in ("overhead", "palm")}},
                "actions": rng.uniform(-1, 1, (T, 19)).astype(np.float32),
                "success": np.array([False, False, True])}

    sent = {seq: demo() for seq in (1, 2, 3)}
    for seq in (1, 2, 2, 3):  # seq 2 crossed the wire twice
        learner_lib.keep_demo(tmp_path, seq, {**link.tree_to_wire(sent[seq]),
                                              "success_from": "sim"})
    assert len(list((tmp_path / learner_lib.DEMO_DIR).iterdir())) == 3
    path = learner_lib.bundle_demos(tmp_path, 2, manifest)  # seq 3 was never taken
    got = demos_lib.load(path)
    valve = got["objects"]["valve"]
    assert got["meta"]["objects"] == {"valve": 2} and got["meta"]["success_from"] == "sim"
    for i, seq in enumerate((1, 2)):
        np.testing.assert_array_equal(valve["obs"]["palm"][i], sent[seq]["obs"]["palm"])
        np.testing.assert_array_equal(valve["actions"][i], sent[seq]["actions"])
    assert learner_lib.bundle_demos(tmp_path / "none", 5, manifest) is None
