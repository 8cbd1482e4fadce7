"""The robot side for real: exported artifacts driving `reboot simtwin` in its own process over
ZeroMQ, the watchdog against a twin that stops answering (SIGSTOP), the e-stop of `reboot
deploy` (SIGINT), malformed messages, and the safety clamps and stale-frame hold against an
in-process fake robot. Timing bounds are generous (CI has two busy cores); the real targets
are `reboot bench robot`."""

from __future__ import annotations

import os
import signal
import subprocess
import threading
import time

import numpy as np
import pytest
import zmq

from harness.robot import artifacts, log, mapping, protocol, runner, simtwin

SIZE = 32  # the smoke run's image size


@pytest.fixture(scope="module")
def twin():
    proc, address = simtwin.spawn(image_size=SIZE)
    yield proc, address
    proc.terminate()
    proc.wait(timeout=30)


def _messages(path, topic):
    return [m for t, _, m in log.read(path) if t == topic]


def test_deploy_runs_episodes_and_logs_them(exported, twin, tmp_path):
    _, art = exported
    _, address = twin
    arts = artifacts.load(art)
    r = runner.Runner(arts, protocol.Client(address), runner.RunnerConfig(episode_steps=8),
                      tmp_path, log=lambda s: None)
    s = r.episode(0, seed=1)
    assert s["steps"] == 8 and s["reward"] is not None and s["reward"] <= 0
    cmds = _messages(s["log"], "/command")
    assert len(cmds) == 8
    lo, hi = (np.array(v) for v in zip(*arts.manifest["robot"]["finger_target_range"]))
    for c in cmds:
        t = np.array(c["finger_targets"])
        assert np.all(t >= lo - 1e-9) and np.all(t <= hi + 1e-9)
    frames = _messages(s["log"], "/camera/overhead")
    assert frames and log.decode_image(frames[0]).shape == (SIZE, SIZE, 3)
    assert len(_messages(s["log"], "/classifier")) == len(frames)
    assert log.metadata(s["log"])["manifest"]["run"]["run_id"] == arts.manifest["run"]["run_id"]


def test_watchdog_holds_while_the_twin_stops_answering(exported, twin, tmp_path):
    _, art = exported
    proc, address = twin
    r = runner.Runner(artifacts.load(art), protocol.Client(address),
                      runner.RunnerConfig(episode_steps=30), tmp_path, log=lambda s: None)
    marks = {}

    def pause():
        marks["stop"] = time.time_ns()
        os.kill(proc.pid, signal.SIGSTOP)
        time.sleep(1.0)
        marks["cont"] = time.time_ns()
        os.kill(proc.pid, signal.SIGCONT)
    timer = threading.Timer(0.8, pause)
    timer.start()
    s = r.episode(1, seed=2)
    timer.join()
    assert s["events"]["link_stale"] >= 5  # ~10 periods of 1 s without replies
    cmds = [(t, m) for topic, t, m in log.read(s["log"]) if topic == "/command"]
    # every step of the stall (after the one in flight when it began) held, none delivered
    stalled = [m for t, m in cmds if marks["stop"] + 200_000_000 < t < marks["cont"]]
    assert len(stalled) >= 5 and all(m["hold"] and not m["delivered"] for m in stalled)
    # and it resumed: commands from fresh observations were delivered after the stall
    after = [m for t, m in cmds if t > marks["cont"] + 300_000_000]
    assert any(m["delivered"] and not m["hold"] for m in after)
    timing = _messages(s["log"], "/timing")
    assert max(t["work_ms"] for t in timing) < 3 * 100  # no step waited on the stalled link


def test_twin_rejects_malformed_messages_and_keeps_serving(twin):
    _, address = twin
    ctx = zmq.Context.instance()
    for payload in (b"\xc1 not msgpack", protocol.msgpack.packb({"v": 99, "op": "hello"}),
                    protocol.pack({"op": "fly"}), protocol.pack({"op": "command",
                                                                 "finger_targets": [0.0]})):
        s = ctx.socket(zmq.REQ)
        s.setsockopt(zmq.LINGER, 0)
        s.connect(address)
        s.send(payload)
        assert s.poll(5000), "no reply"
        reply = protocol.unpack(s.recv(), kind="reply")
        assert reply["ok"] is False and reply["error"]
        s.close()
    hello = protocol.Client(address, timeout_s=5).request("hello")
    assert hello["ok"] and len(hello["robot"]["finger_joints"]) == 16


def test_estop_stops_commands_at_once(exported, twin, tmp_path):
    _, art = exported
    _, address = twin
    proc = subprocess.Popen(simtwin.REBOOT + ["deploy", str(art), "--robot", address,
                                              "--episodes", "3", "--steps", "400", "--log",
                                              str(tmp_path)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    path = tmp_path / "episode-0000.mcap"
    deadline = time.monotonic() + 120
    while not path.exists() and time.monotonic() < deadline:
        time.sleep(0.2)
    time.sleep(1.5)  # some steps in
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 130, out
    assert "e-stop" in out and not (tmp_path / "episode-0001.mcap").exists()
    msgs = list(log.read(path))
    stop_t = next(t for topic, t, m in msgs if topic == "/safety" and m["event"] == "estop")
    assert not [m for topic, t, m in msgs if topic == "/command" and t > stop_t]
    obs = protocol.Client(address, timeout_s=5).request("observe", frames=False)
    assert obs["stopped"] is True  # the twin was told to stop and holds
    protocol.Client(address, timeout_s=10).request("reset", seed=0)


class _FakeRobot:
    """A protocol server in a thread: fixed joints, frames whose stamps can go stale."""

    def __init__(self, manifest, stale_after: float | None = None, lag: float = 0.0):
        """`lag`: for this many seconds after a reset the cameras still send the last frame
        from before it (a camera pipeline's latency)."""
        spec = manifest["robot"]
        self.spec, self.stale_after, self.lag = spec, stale_after, lag
        self.targets = [(lo + hi) / 2 for lo, hi in spec["finger_target_range"]]
        self.commands, self.t0, self._frozen = [], time.monotonic(), time.time_ns()
        self.sock = zmq.Context.instance().socket(zmq.REP)
        port = self.sock.bind_to_random_port("tcp://127.0.0.1")
        self.address = f"tcp://127.0.0.1:{port}"
        self.done = False
        self.thread = threading.Thread(target=self._loop, daemon=True)
        self.thread.start()

    def _loop(self):
        while not self.done:
            if not protocol.serve_once(self.sock, self.handle):
                time.sleep(0.001)
        self.sock.close(linger=0)

    def handle(self, msg):
        op, s = msg["op"], self.spec
        if op == "hello":
            return {"robot": {k: s[k] for k in ("finger_joints", "wrist_joints", "cameras",
                                                "image_size", "control_hz")}}
        if op == "observe":
            since = time.monotonic() - self.t0
            fresh = self.stale_after is None or since < self.stale_after
            t = time.time_ns() if fresh and since >= self.lag else self._frozen
            self._frozen = t
            img = np.zeros((s["image_size"],) * 2 + (3,), np.uint8)
            return {"t_ns": time.time_ns(), "finger_qpos": self.targets,
                    "wrist_qpos": [0.0, 0.0, 0.2, np.pi], "finger_targets": self.targets,
                    "frames": {c: protocol.frame_to_wire(img, t) for c in s["cameras"]},
                    "stopped": False}
        if op == "command":
            self.commands.append(np.array(msg["finger_targets"]))
        if op == "reset":  # the episode starts: frames go stale `stale_after` s from here
            self.t0 = time.monotonic()
        return {}


def test_clamps_hold_on_adversarial_policy_outputs(exported, tmp_path):
    _, art = exported
    real = artifacts.load(art)
    outputs = iter([np.zeros(16)]  # the runner's warm-up call
                   + [np.full(16, np.nan), np.full(16, np.inf), np.full(16, 1e9),
                      np.full(16, -1e9)] * 3)
    arts = real._replace(policy=lambda obs: next(outputs)[None])
    fake = _FakeRobot(real.manifest)
    try:
        # max_step below delta_scale (0.1), so a full step clamps in either action mode
        r = runner.Runner(arts, protocol.Client(fake.address), runner.RunnerConfig(
            episode_steps=12, max_step=0.05), tmp_path, log=lambda s: None)
        s = r.episode(0)
    finally:
        fake.done = True
    lo, hi = (np.array(v) for v in zip(*real.manifest["robot"]["finger_target_range"]))
    prev = np.array(fake.targets)
    assert len(fake.commands) == 12
    for c in fake.commands:
        assert np.all(np.isfinite(c)) and np.all(c >= lo - 1e-9) and np.all(c <= hi + 1e-9)
        assert np.max(np.abs(c - prev)) <= 0.05 + 1e-9  # at most max_step a step
        prev = c
    ev = s["events"]
    assert ev["nonfinite_action"] == 6 and ev["action_clipped"] == 6 and ev["step_clamped"] >= 1


def test_stale_frames_hold_the_last_target(exported, tmp_path):
    _, art = exported
    real = artifacts.load(art)
    fake = _FakeRobot(real.manifest, stale_after=0.3)
    try:
        r = runner.Runner(real, protocol.Client(fake.address), runner.RunnerConfig(
            episode_steps=12), tmp_path, log=lambda s: None)
        s = r.episode(0)
    finally:
        fake.done = True
    # frames frozen 0.3 s into the episode are stale 0.35 s later: 12 steps of 0.1 s hold 4+
    assert s["events"]["camera_stale"] >= 4
    cmds = _messages(s["log"], "/command")
    held = [np.array(c["finger_targets"]) for c in cmds if c["hold"]]
    assert held and all(np.array_equal(h, held[0]) for h in held)


def test_the_episode_starts_on_frames_taken_after_the_reset(exported, tmp_path):
    """Frames from before the reset, sent for 0.5 s after it (older than the 0.35 s
    staleness limit by then): the runner waits for frames taken after the reset before
    the episode's clock starts, so no step holds and none acts on the old world; a robot
    whose cameras never catch up is refused in one line."""
    _, art = exported
    real = artifacts.load(art)
    fake = _FakeRobot(real.manifest, lag=0.5)
    try:
        r = runner.Runner(real, protocol.Client(fake.address), runner.RunnerConfig(
            episode_steps=4), tmp_path / "a", log=lambda s: None)
        t_reset = time.time_ns()
        s = r.episode(0)
        assert s["events"]["camera_stale"] == 0, s["events"]
        first = min(t for topic, t, _ in log.read(s["log"]) if topic == "/obs")
        assert first - t_reset >= 0.5e9
        fake.lag = 3.0
        with pytest.raises(ConnectionError, match="taken after the reset in 2 s"):
            r.episode(1)
    finally:
        fake.done = True


def test_a_local_video_camera_replaces_the_robots_frames(exported, tmp_path):
    import cv2

    from harness.robot import camera

    _, art = exported
    real = artifacts.load(art)
    video = tmp_path / "overhead.avi"
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (64, 48))
    for i in range(4):  # flat colours, BGR as OpenCV writes them: red, green, blue, grey
        w.write(np.full((48, 64, 3), [(0, 0, 200), (0, 200, 0), (200, 0, 0), (90, 90, 90)][i],
                        np.uint8))
    w.release()
    fake = _FakeRobot(real.manifest)
    try:
        r = runner.Runner(real, protocol.Client(fake.address), runner.RunnerConfig(
            episode_steps=4), tmp_path, log=lambda s: None,
            cameras=camera.parse_sources([f"overhead={video}"], ["overhead", "palm"]))
        s = r.episode(0)
    finally:
        fake.done = True
    frames = [log.decode_image(m) for m in _messages(s["log"], "/camera/overhead")]
    assert frames and frames[0].shape == (SIZE, SIZE, 3)
    # the video's first frames in RGB (the warm-up call reads none), JPEG twice over
    want = [(200, 0, 0), (0, 200, 0), (0, 0, 200), (90, 90, 90)]
    for got, rgb in zip(frames, want):
        assert np.abs(got.reshape(-1, 3).mean(0) - rgb).max() < 12, (got.mean((0, 1)), rgb)
    palm = [log.decode_image(m) for m in _messages(s["log"], "/camera/palm")]
    assert palm and palm[0].max() < 12  # still the robot's (black) frames
    with pytest.raises(ValueError, match="--camera 'wrist=0': expected NAME=SOURCE"):
        camera.parse_sources(["wrist=0"], ["overhead", "palm"])
    with pytest.raises(ValueError, match="OpenCV cannot open it"):
        camera.VideoSource(str(tmp_path / "none.avi"))


def test_preprocess_is_rgb_and_area_resized():
    from harness.robot import camera

    bgr = np.zeros((4, 8, 3), np.uint8)
    bgr[:, :4] = (255, 0, 0)  # blue left half (BGR)
    out = camera.preprocess(bgr, 2, bgr=True)
    assert out.shape == (2, 2, 3) and tuple(out[0, 0]) == (0, 0, 255)
    assert tuple(out[0, 1]) == (0, 0, 0)
    with pytest.raises(ValueError, match="need uint8"):
        camera.preprocess(np.zeros((4, 4), np.uint8), 2)


# --- the learned (REBOOT) reset on the robot ----------------------------------------------
PICKUP, ROLL = 6, 4


@pytest.fixture(scope="module")
def exported_with_resets(exported, tmp_path_factory):
    """The smoke run's lane 0 exported with two fresh (untrained) BC pick-up policies for
    its pixel pick-up env, as `reboot export` writes a run trained with reset.oracle=false:
    the mechanics of the reset on the robot, not a grasp."""
    import dataclasses

    import jax

    from harness import export, rundir
    from harness.loop import resets

    run_dir, _ = exported
    run = rundir.restore(run_dir)
    cfg = dataclasses.replace(run.cfg, reset=dataclasses.replace(
        run.cfg.reset, oracle=False, pickup_steps=PICKUP, roll_steps=ROLL))
    programs = run.compiled.programs
    bc, _ = resets.bc_reset_program(cfg, programs.env)
    params = {k: bc.init(jax.random.PRNGKey(i)).params for i, k in enumerate(("multi",
                                                                                 "single"))}
    run = run._replace(cfg=cfg, compiled=run.compiled._replace(
        programs=programs._replace(bc=bc)))
    art = tmp_path_factory.mktemp("art") / "with_resets"
    export.export_lane(run, 0, art, ["cpu"], params, log=lambda s: None)
    return art


def test_pickup_clock_and_roll_follow_the_training_reset():
    """The runner's numpy copies of the pick-up policy's phase clock and the roll schedule
    give what envs.demos and harness.loop.resets compute."""
    from envs import demos

    for t in (0, 1, 5, 35, 69, 70, 89):
        np.testing.assert_allclose(
            mapping.phase_features(t, demos.PHASE_HORIZON, demos.PHASE_FREQS),
            np.asarray(demos.phase_features(t)), rtol=0, atol=2e-6)
    goal, cur, n = np.array([0.0, 0.0, 0.25, np.pi]), np.array([0.1, -0.05, 0.4, 0.0]), 12
    path = []
    for j in range(20):
        cur = mapping.roll_target(cur, goal, j, n)
        path.append(cur)
    path = np.array(path)
    # harness/loop/resets.py: equal steps from start to goal, reached at step n, then held
    np.testing.assert_allclose(np.diff(path[:n], axis=0), np.diff(path[:n], axis=0)[:1]
                               .repeat(n - 1, 0), atol=1e-12)
    np.testing.assert_allclose(path[n - 1:], goal[None].repeat(20 - n + 1, 0), atol=1e-12)


def test_pickup_observation_matches_the_pickup_env():
    """What the runner builds for the BC policy from a robot's readings of the table start
    equals `envs.demos.policy_obs` of the pick-up env's own observation there."""
    import jax

    import envs
    from envs import demos

    twin = simtwin.Twin(simtwin.TwinConfig(image_size=SIZE))
    twin.reset(3, start="table")
    reply = twin.handle({"op": "observe", "frames": False})
    env = envs.make("pickup_valve", pixels=False)
    want = demos.policy_obs(env.reset(jax.random.PRNGKey(3)).obs, 0)["state"]
    layout = [e for e in env.robot_spec()["state_layout"]
              if not e[0].startswith("previous_action")]
    got = mapping.state_vector(layout, reply["finger_qpos"], reply["wrist_qpos"], None)
    np.testing.assert_allclose(got, np.asarray(want), rtol=0, atol=1e-5)
    targets = np.asarray(reply["wrist_targets"])
    assert targets.shape == (4,) and targets[2] > reply["wrist_qpos"][2] - 0.05  # above
    with pytest.raises(ValueError, match="start='wall': allowed palm, table"):
        twin.reset(0, start="wall")


def test_learned_reset_picks_up_rolls_and_hands_over(exported, exported_with_resets, twin,
                                                     tmp_path):
    art = exported_with_resets
    _, address = twin
    arts = artifacts.load(art)
    assert set(arts.resets) == {"multi", "single"}
    m = arts.manifest
    r = runner.Runner(arts, protocol.Client(address), runner.RunnerConfig(episode_steps=5),
                      tmp_path, log=lambda s: None)
    s = r.episode(0, seed=4)
    assert s["reset"]["mode"] == "learned" and s["reset"]["policy"] in ("multi", "single")
    assert s["reset"]["steps"] == {"pickup": PICKUP, "roll": ROLL} and s["steps"] == 5
    cmds = _messages(s["log"], "/command")
    assert [c["phase"] for c in cmds] == ["pickup"] * PICKUP + ["roll"] * ROLL + ["inhand"] * 5
    assert [c["step"] for c in cmds] == list(range(PICKUP + ROLL + 5))
    wrist = np.array([c["wrist_targets"] for c in cmds[:PICKUP + ROLL]])
    step = m["reset_robot"]["action"]["wrist_step"]
    moves = np.abs(np.diff(wrist[:PICKUP, :3], axis=0))
    assert np.all(moves <= step + 1e-9)  # the BC moves the wrist by at most wrist_step
    goal = np.array(m["reset"]["wrist_goal"])
    np.testing.assert_allclose(wrist[-1], goal, atol=1e-9)  # the roll ends palm-up
    held = np.array([c["finger_targets"] for c in cmds[PICKUP - 1:PICKUP + ROLL]])
    np.testing.assert_array_equal(held, held[:1].repeat(len(held), 0))  # grasp held
    assert all("wrist_targets" not in c for c in cmds[PICKUP + ROLL:])
    # the classifier scores the in-hand steps only, and the final look after the last one
    final = PICKUP + ROLL + 5
    assert [c["step"] for c in _messages(s["log"], "/classifier") if c["step"] < final] == \
        [c["step"] for c in cmds[PICKUP + ROLL:] if not c["hold"]]
    seen = protocol.Client(address, timeout_s=5).request("observe", frames=False)
    np.testing.assert_allclose(seen["wrist_targets"], goal, atol=1e-6)
    assert log.metadata(s["log"])["episode"]["reset"]["mode"] == "learned"
    # a robot start is still there to ask for; an export without pick-ups cannot learn one
    assert r.episode(1, seed=0, reset="robot")["reset"] == {"mode": "robot", "steps": {}}
    plain = runner.Runner(artifacts.load(exported[1]), protocol.Client(address),
                          runner.RunnerConfig(episode_steps=2), tmp_path, log=lambda s: None)
    with pytest.raises(ValueError, match="^reset='learned': this ART_DIR has no pick-up"):
        plain.episode(2, reset="learned")


def test_logs_become_prior_data_that_train_reads(exported, twin, tmp_path, capsys):
    """Deployed episodes -> `reboot logs to-buffer` -> the prior buffer `--prior` builds:
    each transition is what the policy saw (exactly), what the robot executed and the
    classifier's reward of the next frames."""
    from harness import rundir, train
    from harness.robot import to_buffer

    run_dir, art = exported
    _, address = twin
    arts = artifacts.load(art)
    r = runner.Runner(arts, protocol.Client(address), runner.RunnerConfig(episode_steps=6),
                      tmp_path / "logs", log=lambda s: None)
    logs = [r.episode(i, seed=i)["log"] for i in range(2)]
    out, n = to_buffer.to_buffer(tmp_path / "logs", tmp_path / "prior")
    with np.load(out / "buffer-seed0.npz") as f:
        buf = {k: f[k] for k in f.files}
    obs = [m for m in _messages(logs[0], "/obs")]
    trans = {m["step"]: m for m in _messages(logs[0], "/transition")}
    rewards = {m["step"]: m["reward"] for m in _messages(logs[0], "/classifier")}
    # 6 steps an episode, and the final look after the last command: 6 transitions each
    assert 2 <= n <= 12 and int(buf["valid"].sum()) == n
    if all(k in trans for k in range(6)):  # no held step (a busy CI machine may hold one)
        assert len(obs) == 7  # the final observation after the 6th command
        assert list(buf["valid"][:7]) == [True] * 6 + [False]
        np.testing.assert_array_equal(buf["obs/state"][:7], [o["state"] for o in obs[:7]])
        raw = [log.decode_raw(m) for m in _messages(logs[0], "/raw/palm")]
        np.testing.assert_array_equal(buf["obs/palm"][:7], raw[:7])  # lossless
        np.testing.assert_allclose(buf["reward"][:6], [rewards[k + 1] for k in range(6)])
        lo, hi = (np.array(v) for v in zip(*arts.manifest["robot"]["finger_target_range"]))
        cmds = [np.array(c["finger_targets"]) for c in _messages(logs[0], "/command")]
        act = arts.manifest["robot"]["action"]
        if act["mode"] == "delta":  # an action is the step from the last target, scaled
            np.testing.assert_allclose(buf["action"][1:6], [
                (cmds[k] - cmds[k - 1]) / act["delta_scale"] for k in range(1, 6)], atol=1e-5)
        else:  # the target itself, normalised to its range
            np.testing.assert_allclose(buf["action"][:6], [2 * (c - lo) / (hi - lo) - 1
                                                           for c in cmds[:6]], atol=1e-6)
    assert not (out / "reset_demos.npz").exists()  # no learned reset, no pick-up demos
    cfg = rundir.load_config(run_dir)
    prior = train.load_priors(cfg, [out], None)  # what `reboot train --prior DIR` builds
    assert int(prior.valid.sum()) == n
    # one line for what cannot become prior data, and nothing written
    for argv, want in ((["to-buffer", str(tmp_path / "logs")], "--out DIR is required"),
                       (["to-buffer", str(tmp_path), "--out", str(tmp_path / "p2")],
                        "no episode-*.mcap files"),
                       (["to-buffer", str(tmp_path / "logs"), "--out", str(out)],
                        "not empty")):
        assert cli_main(["logs"] + argv) == 2
        err = capsys.readouterr().err.strip()
        assert want in err and "\n" not in err, err
    assert not (tmp_path / "p2").exists()


def test_learned_reset_logs_become_bc_reset_demos(exported_with_resets, twin, tmp_path):
    """Deployed learned resets -> `reboot logs to-buffer` -> DIR/reset_demos.npz, which
    envs.demos.load reads: each demo step is exactly what the BC policy saw (state, phase
    clock, raw frames) and the action that commands what was sent."""
    import json

    from envs import demos
    from harness.robot import to_buffer

    _, address = twin
    arts = artifacts.load(exported_with_resets)
    r = runner.Runner(arts, protocol.Client(address), runner.RunnerConfig(episode_steps=3),
                      tmp_path / "logs", log=lambda s: None)

    def whole_pickup(path):
        pick = [m for topic, _, m in log.read(path) if topic == "/pickup"]
        return [m["t"] for m in pick] == list(range(PICKUP)) and all(m["delivered"]
                                                                      for m in pick)

    logs = []  # two episodes, or up to four until one pick-up is whole (a busy machine)
    while len(logs) < 2 or (len(logs) < 4 and not any(map(whole_pickup, logs))):
        logs.append(r.episode(len(logs), seed=len(logs))["log"])
    out, _ = to_buffer.to_buffer(tmp_path / "logs", tmp_path / "prior")
    info = json.loads((out / "robot.json").read_text())["reset_demos"]
    d = demos.load(out / "reset_demos.npz")
    assert d["meta"]["steps"] == PICKUP and d["meta"]["image_size"] == SIZE
    assert d["meta"]["success_from"] == "sim"  # the twin reports `lifted`
    v = d["objects"]["valve"]
    spec = arts.manifest["reset_robot"]
    whole = []
    for path in logs:
        msgs = list(log.read(path))
        pick = [(t, m) for topic, t, m in msgs if topic == "/pickup"]
        ts = [m["t"] for _, m in pick]  # a step held on a bad observation is not logged
        assert ts == sorted(set(ts)) and set(ts) <= set(range(PICKUP)) and ts, ts
        # a busy CI machine may hold a step; such a pick-up is not whole and is skipped
        if ts == list(range(PICKUP)) and all(m["delivered"] for _, m in pick):
            raw = {(topic, t): m for topic, t, m in msgs if topic.startswith("/raw/")}
            cmds = [m for topic, _, m in msgs if topic == "/command"][:PICKUP]
            whole.append((pick, raw, cmds))
    assert info["demos"] == len(whole) >= 1 and info["skipped"] == len(logs) - len(whole)
    assert v["obs"]["state"].shape == (len(whole), PICKUP, 21)
    lo, hi = (np.array(x) for x in zip(*spec["finger_target_range"]))
    for i, (pick, raw, cmds) in enumerate(whole):
        np.testing.assert_array_equal(v["obs"]["state"][i], [m["state"] for _, m in pick])
        np.testing.assert_array_equal(v["obs"]["phase"][i], [m["phase"] for _, m in pick])
        np.testing.assert_allclose(v["obs"]["phase"][i], np.asarray(demos.phase_features(
            np.arange(PICKUP))), atol=2e-6)
        for cam in ("overhead", "palm"):
            np.testing.assert_array_equal(v["obs"][cam][i], [
                log.decode_raw(raw[(f"/raw/{cam}", t)]) for t, _ in pick])
        # the labels command what was sent: fingers normalised, wrist moves over wrist_step
        a = v["actions"][i].astype(np.float64)
        f = np.array([c["finger_targets"] for c in cmds])
        w = np.array([c["wrist_targets"] for c in cmds])
        np.testing.assert_allclose(lo + (a[:, 3:] + 1) * 0.5 * (hi - lo), f, atol=1e-5)
        np.testing.assert_allclose(a[1:, :3] * spec["action"]["wrist_step"],
                                   np.diff(w[:, :3], axis=0), atol=1e-6)


def cli_main(argv):
    from harness.robot import cli
    return cli.main(argv)
