"""`reboot record`: teleoperated BC reset demos, the part that needs the env.

The robot loop is harness/robot/record.py (no env there); this gives it what only the env
knows and writes the file: the pick-up spec from `export.pickup_robot_spec` (what `reboot
export` writes as `reset_robot`, so a demo and the deployed pick-up agree on the observation
layout and the action's scaling), the clock from `export.pickup_phase`, and the grasp
synergy's two hand poses from the scripted expert (envs/expert.py `schedule`): open is its
approach preshape (step 0, the hook whose tips hang at table level outside the object),
closed its final fist. DEMO_DIR gets demos.npz in envs/demos.py's format (rewritten after
every episode, so a session cut short keeps its finished episodes) and demos.json, the
session's summary.
"""

from __future__ import annotations

import json
import pathlib

import numpy as np

from harness import atomic

DEMOS, SUMMARY = "demos.npz", "demos.json"


def hand_poses(obj: str, spec: dict):
    """The synergy's open and closed finger targets (rad, inside the target ranges)."""
    from envs import expert
    from harness.robot.record import Hand

    fingers, _, _ = expert.schedule(obj)
    lo, hi = np.asarray(spec["finger_target_range"], np.float64).T
    return Hand(np.clip(fingers[0], lo, hi), np.clip(fingers[-1], lo, hi))


def check_args(out, episodes: int, steps: int, image_size: int) -> None:
    """Bad numbers or an occupied DEMO_DIR: one ValueError line, before anything moves."""
    for name, v, ok in (("--episodes", episodes, episodes >= 1), ("--steps", steps, steps >= 1),
                        ("--image-size", image_size, 32 <= image_size <= 256)):
        if not ok:
            allowed = "32..256" if name == "--image-size" else "an int >= 1"
            raise ValueError(f"{name} {v}: allowed {allowed}")
    if (pathlib.Path(out) / DEMOS).exists():
        raise ValueError(f"--out {out}: already holds {DEMOS}; record into a new folder")


def _stack(eps: list[dict], key: str):
    if key == "obs":
        return {k: np.stack([e["obs"][k] for e in eps]) for k in eps[0]["obs"]}
    return np.stack([e[key] for e in eps])


def record(client, out, obj: str, source, episodes: int, steps: int, image_size: int,
           seed: int = 0, input_name: str = "keyboard", log=print) -> dict:
    """Record `episodes` pick-ups of `obj` through `client` (a protocol.Client) into
    DEMO_DIR `out`; -> the summary. Checks the robot's hello against the spec first."""
    from envs import demos, scene
    from harness import export
    from harness.robot import record as rec

    overrides = {"pixels": True, "image_size": int(image_size), "privileged": False}
    spec = export.pickup_robot_spec(obj, overrides)
    hello = client.request("hello", timeout_s=5.0)
    if hello is None or not hello.get("ok"):
        raise ConnectionError(f"{client.address}: no hello reply in 5 s (is the robot or "
                              "`reboot simtwin` serving there?)")
    rec.check_spec(spec, hello["robot"])
    phase, hand = export.pickup_phase(), hand_poses(obj, spec)
    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    meta = {"version": demos.FORMAT_VERSION, "pixels": True, "privileged": False,
            "image_size": int(image_size), "steps": int(steps), "noise": 0.0,
            "objects": {}, "overrides": {}, "source": "teleop", "input": input_name}
    summary = {"object": obj, "robot": client.address, "input": input_name,
               "steps": int(steps), "image_size": int(image_size), "file": DEMOS,
               "hand": {"open": hand.open.tolist(), "closed": hand.closed.tolist(),
                        "from": "envs/expert.py schedule: step 0 preshape, final fist"},
               "pickup_spec": spec, "phase": phase, "episodes": []}
    eps = []
    for i in range(episodes):
        log(f"episode {i + 1}/{episodes}: {steps} steps at {spec['control_hz']:g} Hz "
            f"({'keys: ' + _keys_help() if input_name != 'spacemouse' else 'the 3-D mouse'})")
        ep = rec.record_episode(client, spec, phase, hand, source, steps, seed=seed + i)
        eps.append(ep)
        summary["episodes"].append(ep["info"])
        data = {"obs": _stack(eps, "obs"), "actions": _stack(eps, "actions"),
                "success": _stack(eps, "success"), "object_id": scene.OBJECTS.index(obj)}
        meta["objects"] = {obj: len(eps)}
        atomic.replace_with(out / DEMOS, lambda tmp: demos.save(tmp, {
            "meta": meta, "objects": {obj: data}}))
        summary["success_rate"] = float(np.mean([e["info"]["success"] for e in eps]))
        atomic.write_text(out / SUMMARY, json.dumps(summary, indent=2) + "\n")
        log(f"episode {i + 1}: success {ep['info']['success']} "
            f"({ep['info']['success_from']}), {ep['info']['overruns']} overruns")
    return summary


def _keys_help() -> str:
    from harness.robot.teleop import KEYS_HELP
    return KEYS_HELP
