"""Teleoperated pick-up demos against a robot: the loop `reboot record` runs.

An episode: `reset` with start=table (the object on the table, the hand open above it,
where the learned reset begins), then `steps` control steps at the robot's rate. Each step
observes, builds the BC pick-up policy's view with the runner's own function
(`mapping.pickup_obs`: the pick-up state without the previous action, the phase clock, the
preprocessed frames), reads the operator's intent (harness/robot/teleop.py), turns it into
targets and commands them. The wrist moves by at most `wrist_step` an axis a step (what one
BC action can express), the fingers follow a grasp synergy, a scalar g in [0, 1] from the
`open` to the `closed` hand, at most `max_step` rad a step (the runner's clamp; in delta
mode also at most `delta_scale`). The label is the BC action that commands what was sent
(`mapping.pickup_action`, the inverse of the runner's mapping), so BC learns exactly the
commands the operator gave, in the units the policy will output.

Success per step: the operator's last y/n mark when there is one, else the robot's own
report (`sim.lifted`, which the sim twin gives) of the observation after the step, else
False. This module takes the pick-up spec (the manifest's `reset_robot` format) and the hand
poses as arguments: it imports no env (the robot side's rule, tests/test_layout.py).
"""

from __future__ import annotations

import time
from typing import NamedTuple

import numpy as np

from harness.robot import mapping, protocol, runner
from harness.robot.artifacts import ArtifactError, check_robot
from harness.robot.camera import preprocess

RESET_TIMEOUT_S = runner.RESET_TIMEOUT_S
GRASP_STEP = 0.125  # of the open-to-closed way one key press moves the grasp


class Hand(NamedTuple):
    open: np.ndarray  # (16,) finger targets, rad, of the open hand (g = 0)
    closed: np.ndarray  # (16,) of the closed hand (g = 1)


def check_spec(spec: dict, robot: dict) -> None:
    """The robot's `hello` against the pick-up spec demos are recorded for (joint order,
    cameras, image size, control rate): one ArtifactError line naming the field."""
    try:
        check_robot({"reset_robot": spec}, robot, key="reset_robot")
    except ArtifactError as e:
        raise ArtifactError(str(e).replace("the artifacts expect", "the pick-up spec has")
                            ) from None


def _ranges(spec, key):
    r = np.asarray(spec[key], np.float64)
    return r[:, 0], r[:, 1]


def teleop_targets(intent, grasp: float, last_f, last_w, spec: dict, hand: Hand,
                   max_step: float) -> tuple[np.ndarray, np.ndarray, float]:
    """Operator intent -> (finger targets, wrist targets, new grasp g) from the last
    targets, inside the ranges and what one BC action can command."""
    a = spec["action"]
    g = float(np.clip(grasp + intent.grasp * GRASP_STEP, 0.0, 1.0))
    flo, fhi = _ranges(spec, "finger_target_range")
    want = np.asarray(hand.open) + g * (np.asarray(hand.closed) - np.asarray(hand.open))
    step = max_step if a["mode"] != "delta" else min(max_step, a["delta_scale"])
    fingers = np.clip(np.clip(want, last_f - step, last_f + step), flo, fhi)
    wlo, whi = _ranges(spec, "wrist_target_range")
    wrist = np.asarray(last_w, np.float64).copy()
    move = np.clip(np.asarray(intent.move, np.float64), -1.0, 1.0)
    wrist[:3] = np.clip(wrist[:3] + move * a["wrist_step"], wlo[:3], whi[:3])
    return fingers, wrist, g


def _ask(client, op, timeout_s, **fields) -> dict:
    got = client.request(op, timeout_s=timeout_s, **fields)
    if got is None or not got.get("ok"):
        why = f"no reply in {timeout_s:.2g} s" if got is None else got["error"]
        raise ConnectionError(f"{client.address}: {op} failed: {why}")
    return got


def record_episode(client: protocol.Client, spec: dict, phase: dict, hand: Hand, source,
                   steps: int, seed: int = 0, max_step: float = 0.25) -> dict:
    """One teleoperated pick-up -> {"obs": {k: [T, ...]}, "actions": [T, A], "success":
    [T] bool, "info": {...}}; obs[t] is what the policy would see before actions[t].
    ConnectionError when the robot stops answering (the episode is lost, not half-kept)."""
    hz = float(spec["control_hz"])
    period = 1.0 / hz
    layout = [e for e in spec["state_layout"] if not e[0].startswith("previous_action")]
    _ask(client, "reset", RESET_TIMEOUT_S, seed=int(seed), start="table")
    first = _ask(client, "observe", 2.0, frames=False)
    if first.get("wrist_targets") is None:
        raise ConnectionError(f"{client.address}: observe replies carry no wrist_targets, "
                              "which recording a pick-up needs (PROTOCOL.md)")
    runner.await_frames_after(client, list(spec["cameras"]), first.get("t_ns"), period)
    last_f = np.asarray(first["finger_targets"], np.float64)
    last_w = np.asarray(first["wrist_targets"], np.float64)
    views, actions, lifted, marks = [], [], [], []
    grasp, mark, overruns, stale = 0.0, None, 0, 0
    t0 = time.monotonic()
    for j in range(steps):
        deadline = t0 + (j + 1) * period
        reply = _ask(client, "observe", period)
        now = time.time_ns()
        frames = {}
        for cam in spec["cameras"]:
            f = reply.get("frames", {}).get(cam)
            if f is None:
                raise ConnectionError(f"{client.address}: observe sent no {cam!r} frame")
            stale += (now - int(f["t_ns"])) > 0.35e9
            frames[cam] = preprocess(protocol.frame_from_wire(f), spec["image_size"])
        if j:
            lifted.append(bool(reply.get("sim", {}).get("lifted", False)))
        views.append(mapping.pickup_obs(layout, phase, j, reply, frames))
        intent = source.read()
        mark = mark if intent.success is None else intent.success
        marks.append(mark)
        fingers, wrist, grasp = teleop_targets(intent, grasp, last_f, last_w, spec, hand,
                                               max_step)
        _ask(client, "command", period, finger_targets=fingers.tolist(),
             wrist_targets=wrist.tolist())
        actions.append(mapping.pickup_action(fingers, wrist, last_f, last_w, spec))
        last_f, last_w = fingers, wrist
        if time.monotonic() > deadline:
            overruns += 1
        else:
            runner.wait_until(deadline)
    end = _ask(client, "observe", 2.0, frames=False)
    has_sim = "lifted" in end.get("sim", {})
    lifted.append(bool(end.get("sim", {}).get("lifted", False)))
    success = [m if m is not None else (s if has_sim else False)
               for m, s in zip(marks, lifted)]
    obs = {k: np.stack([v[k] for v in views]) for k in views[0]}
    how = "operator" if mark is not None else "sim" if has_sim else "none"
    info = {"seed": int(seed), "steps": int(steps), "success": bool(success[-1]),
            "success_from": how, "overruns": overruns, "stale_frames": int(stale),
            "final_grasp": grasp}
    return {"obs": obs, "actions": np.stack(actions).astype(np.float32),
            "success": np.asarray(success, bool), "info": info}
