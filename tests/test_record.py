"""`reboot record` against the sim twin: teleoperated pick-up demos from scripted keys, in
envs/demos.py's format, labelled with the BC actions that command what went over the wire;
bad input is one line, exit 2, nothing written."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest

from harness.robot import mapping, protocol, simtwin, teleop

SIZE, T = 32, 6


@pytest.fixture(scope="module")
def twin():
    proc, address = simtwin.spawn(image_size=SIZE)
    yield proc, address
    proc.terminate()
    proc.wait(timeout=30)


class _Spy(protocol.Client):
    """A client that keeps every request it sent and the reply it got."""

    def __init__(self, address):
        super().__init__(address)
        self.log = []

    def request(self, op, timeout_s=None, **fields):
        reply = super().request(op, timeout_s=1.0 if op == "observe" else timeout_s,
                                **fields)
        self.log.append((op, fields, reply))
        return reply


# ep 0: +x, +x+y, up and close, close twice, down, open, then success; ep 1: no keys
KEYS = ["d", "dw", "rc", "cc", "f", "oy"] + ["", "a", "c", "", "", ""]


def _episodes(spy):
    """-> per episode: (start targets after the reset, [(command fields, observe reply)]).
    A step's observation is the last one before its command (the ones before the first
    step are the wait for frames taken after the reset)."""
    eps, cur, start, last = [], None, None, None
    for op, fields, reply in spy.log:
        if op == "reset":
            cur = []
            eps.append(cur)
            start = None
        elif op == "observe" and not fields.get("frames", True) and start is None:
            start = reply
            cur.append(("start", reply))
        elif op == "observe" and fields.get("frames", True):
            last = reply
        elif op == "command":
            cur += [("obs", last), ("cmd", fields)]
    return eps


@pytest.fixture(scope="module")
def recorded(twin, tmp_path_factory):
    """Two demos of T steps recorded through a spying client: (spy, DEMO_DIR, summary)."""
    from harness import teleop_demos

    spy = _Spy(twin[1])
    out = tmp_path_factory.mktemp("rec") / "demos"
    summary = teleop_demos.record(spy, out, "valve", teleop.ScriptedKeys(KEYS), 2, T, SIZE,
                                  seed=5, input_name="script", log=lambda s: None)
    return spy, out, summary


def test_recorded_demos_load_and_their_actions_replay_the_sent_targets(recorded):
    from envs import demos
    from harness import export

    spy, out, summary = recorded
    d = demos.load(out / "demos.npz")
    assert d["meta"]["image_size"] == SIZE and d["meta"]["pixels"] is True
    assert d["meta"]["steps"] == T and d["meta"]["objects"] == {"valve": 2}
    v = d["objects"]["valve"]
    assert v["obs"]["state"].shape == (2, T, 21) and v["obs"]["phase"].shape == (2, T, 33)
    for cam in ("overhead", "palm"):
        assert v["obs"][cam].shape == (2, T, SIZE, SIZE, 3) and v["obs"][cam].dtype == np.uint8
    assert v["actions"].shape == (2, T, 19) and v["success"].shape == (2, T)
    assert np.all(np.abs(v["actions"]) <= 1.0)
    np.testing.assert_allclose(v["obs"]["phase"][0], np.asarray(demos.phase_features(
        np.arange(T))), atol=2e-6)  # the BC policy's clock, from step 0
    # the operator's mark labels episode 0; episode 1 has none: the twin's own report
    assert v["success"][0, -1] and summary["episodes"][0]["success_from"] == "operator"
    assert summary["episodes"][1]["success_from"] == "sim"
    assert json.loads((out / "demos.json").read_text())["episodes"][1]["steps"] == T

    spec = export.pickup_robot_spec("valve", {"pixels": True, "image_size": SIZE,
                                              "privileged": False})
    step = spec["action"]["wrist_step"]
    lo, hi = np.asarray(spec["finger_target_range"]).T
    wlo, whi = np.asarray(spec["wrist_target_range"]).T
    layout = [e for e in spec["state_layout"] if not e[0].startswith("previous_action")]
    eps = _episodes(spy)
    assert len(eps) == 2
    for e, ep in enumerate(eps):
        start = ep[0][1]
        w = np.asarray(start["wrist_targets"], np.float64)
        obs = [r for kind, r in ep if kind == "obs"]
        cmds = [f for kind, f in ep if kind == "cmd"]
        assert len(cmds) == T
        for t, a in enumerate(v["actions"][e]):
            # the runner's mapping of a BC action (harness/robot/runner.py _pickup_control)
            w = w.copy()
            w[:3] = np.clip(w[:3] + a[:3] * step, wlo[:3], whi[:3])
            f = lo + (a[3:].astype(np.float64) + 1) * 0.5 * (hi - lo)
            np.testing.assert_allclose(w, cmds[t]["wrist_targets"], atol=1e-6)
            np.testing.assert_allclose(f, cmds[t]["finger_targets"], atol=1e-5)
            w = np.asarray(cmds[t]["wrist_targets"])
            # what the policy would have seen at step t, from that step's readings
            want = mapping.state_vector(layout, obs[t]["finger_qpos"], obs[t]["wrist_qpos"],
                                       None)
            np.testing.assert_array_equal(v["obs"]["state"][e, t], want)
    a0 = v["actions"][0]
    assert a0[0, 0] == 1 and a0[1, 1] == 1 and a0[2, 2] == 1 and a0[4, 2] == -1  # the keys
    assert np.all(a0[:, :3][np.abs(a0[:, :3]) > 0] ** 2 == 1)  # a key is a full step


def _cli(argv) -> int:
    """`reboot ...`'s exit status (argparse exits on a bad command line)."""
    from harness import cli
    try:
        return cli.main(argv)
    except SystemExit as e:
        return e.code


def test_record_from_the_command_line_with_a_key_script(twin, tmp_path, capsys):
    _, address = twin
    script = tmp_path / "keys.txt"
    script.write_text("d\nc\nc\n")
    out = tmp_path / "cli"
    assert _cli(["record", "--robot", address, "--out", str(out), "--object", "valve",
                 "--steps", "3", "--image-size", str(SIZE), "--input", "script",
                 "--script", str(script)]) == 0
    assert "1 demos of the valve" in capsys.readouterr().out
    from envs import demos
    assert demos.load(out / "demos.npz")["objects"]["valve"]["actions"].shape == (1, 3, 19)
    # a second session into the same DEMO_DIR would overwrite it: refused
    assert _cli(["record", "--robot", address, "--out", str(out), "--object", "valve",
                 "--input", "script", "--script", str(script)]) == 2
    assert "already holds demos.npz" in capsys.readouterr().err


@pytest.mark.parametrize("argv, want", [
    (["--object", "cube"], "--object"),
    (["--object", "valve", "--no-out"], "--out"),
    (["--object", "valve", "--input", "spacemouse"], "pyspacemouse"),
    (["--object", "valve", "--image-size", "64"], "image_size"),
    (["--object", "valve", "--input", "script"], "--script FILE is required"),
    (["--object", "valve", "--steps", "0"], "--steps 0: allowed"),
])
def test_bad_input_is_one_line_and_writes_nothing(twin, tmp_path, capsys, monkeypatch,
                                                  argv, want):
    _, address = twin
    monkeypatch.setitem(sys.modules, "pyspacemouse", None)  # not installed, whatever is
    out = tmp_path / "d"
    base = ["record", "--robot", address, "--image-size", str(SIZE)]
    if "--no-out" in argv:
        argv = [a for a in argv if a != "--no-out"]
    else:
        base += ["--out", str(out)]
    if "--input" not in argv:
        (tmp_path / "k.txt").write_text("\n")
        argv = argv + ["--input", "script", "--script", str(tmp_path / "k.txt")]
    assert _cli(base + argv) == 2
    err = capsys.readouterr().err.strip()
    assert want in err and "\n" not in err, err
    assert not out.exists()


def test_train_takes_recorded_demos_for_its_bc_resets(recorded, tmp_path, capsys):
    """`reboot train --demos`: refused with one line naming the field where the demos do not
    fit the run (nothing written); accepted, they are RUN_DIR/demos.npz, which the BC reset
    training reads."""
    import dataclasses

    from harness import config, train

    _, out, _ = recorded
    file = out / "demos.npz"
    base = ["train", "--preset", "smoke", "--demos", str(file)]
    bc_off = ["--set", "reset.oracle=false"]
    for argv, want in ((["--task", "valve_pose_a"], "reset.oracle=true"),
                       (["--task", "valve_pose_a"] + bc_off + ["run.image_size=64"],
                        "image_size=32"),
                       (["--task", "tpipe"] + bc_off, "object: it holds demos of valve"),
                       (["--task", "valve_pose_a", "--demos", str(tmp_path / "none.npz")]
                        + bc_off, "no such file")):
        run = tmp_path / "run"
        assert _cli(base + ["--out", str(run)] + argv) == 2
        err = capsys.readouterr().err.strip()
        assert want in err and "\n" not in err, err
        assert not run.exists()
    cfg = config.preset("smoke")
    cfg = dataclasses.replace(cfg, reset=dataclasses.replace(
        cfg.reset, oracle=False, bc=dataclasses.replace(cfg.reset.bc, steps=2, batch_size=8)))
    run = tmp_path / "run"
    run.mkdir()
    assert train.check_demos(cfg, out, run) == file  # a DEMO_DIR names its demos.npz
    said = []
    resets = train.load_resets(cfg, run, said.append, file)
    assert (run / "demos.npz").read_bytes() == file.read_bytes()  # a resumed run reads it
    assert set(resets) == {"multi", "single", "weights"}
    assert not any("collecting scripted" in s for s in said)  # the recorded demos, not new
    assert (run / "bc_params.msgpack").exists()


def test_terminal_keys_arrive_without_enter_and_the_terminal_is_given_back():
    """The keyboard source reads a terminal in cbreak mode without blocking (a pty stands
    in for the operator's terminal)."""
    import os
    import termios
    import time

    master, slave = os.openpty()
    with os.fdopen(slave, "rb", buffering=0) as tty_in:
        before = termios.tcgetattr(slave)
        keys = teleop.TerminalKeys(tty_in)
        try:
            idle = keys.read()  # nothing typed: the zero intent, at once
            assert not idle.move.any() and idle.grasp == 0 and idle.success is None
            os.write(master, b"ddc")  # no newline: cbreak delivers each key at once
            time.sleep(0.05)
            got = keys.read()
            assert list(got.move) == [1.0, 0.0, 0.0] and got.grasp == 1.0
        finally:
            keys.close()
        assert termios.tcgetattr(slave) == before
    os.close(master)
