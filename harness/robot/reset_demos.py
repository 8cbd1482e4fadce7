"""The pick-up phase of logged episodes -> BC reset demos (`reboot logs to-buffer`).

Every pick-up step the runner logs the BC policy's view (`/pickup`: `state` and `phase`,
the frames losslessly on `/raw/<camera>` at the same log time) and, when the command was
delivered, the action that commands what was sent (`mapping.pickup_action`). An episode
whose every pick-up step is whole (logged, not held, delivered, all frames) becomes one
demo; the others are counted and left out (a demo is a fixed-length sequence). Success per
step is the robot's own report of the next observation (`sim.lifted` on /joints, the sim
twin's) where it gave one, else False, and `meta.success_from` says which.

The file is envs/demos.py's format (its `load` reads it), written here without importing
envs (the robot side's rule): the format version and the object's id come from the
manifest's `reset.demos`, which `reboot export` fills from envs.
"""

from __future__ import annotations

import io
import json
import pathlib

import numpy as np

FILE = "reset_demos.npz"


def whole(pickup: dict, steps: int, cameras) -> bool:
    """Are pick-up steps t = 0..steps-1 all logged, delivered and with every frame?"""
    got = {int(m["t"]): m for m in pickup.values()}
    return sorted(got) == list(range(steps)) and all(
        m["delivered"] and m["action"] is not None and all(c in m["frames"] for c in cameras)
        for m in got.values())


def demo_of(pickup: dict, lifted: dict, cameras) -> dict:
    """One whole pick-up ({step k: record}) -> obs [T, ...], actions [T, A], success [T]."""
    ks = sorted(pickup, key=lambda k: int(pickup[k]["t"]))
    obs = {"state": np.stack([np.asarray(pickup[k]["state"], np.float32) for k in ks]),
           "phase": np.stack([np.asarray(pickup[k]["phase"], np.float32) for k in ks])}
    for c in cameras:
        obs[c] = np.stack([pickup[k]["frames"][c] for k in ks]).astype(np.uint8)
    return {"obs": obs,
            "actions": np.stack([np.asarray(pickup[k]["action"], np.float32) for k in ks]),
            "success": np.asarray([bool(lifted.get(k + 1, False)) for k in ks])}


def collect(episodes, manifest: dict) -> tuple[dict | None, int]:
    """Parsed episodes (to_buffer._Episode: `.pickup`, `.lifted`) -> (demos dict in
    envs.demos' layout, or None when no episode has a whole pick-up; episodes skipped)."""
    logged = [ep for ep in episodes if ep.pickup]
    if not logged:
        return None, 0
    reset, spec = manifest.get("reset") or {}, manifest.get("reset_robot") or {}
    if "demos" not in reset:
        raise ValueError(f"{logged[0].path}: its manifest's reset lacks 'demos' (an older "
                         "export); export the run again to turn pick-ups into demos")
    steps, cams = int(reset["pickup_steps"]), list(spec["cameras"])
    good = [demo_of(ep.pickup, ep.lifted, cams) for ep in logged
            if whole(ep.pickup, steps, cams)]
    if not good:
        return None, len(logged)
    sim = any(ep.lifted for ep in logged)
    return bundle(good, manifest, "sim" if sim else "none"), len(logged) - len(good)


def episode_demo(ep, manifest: dict) -> dict | None:
    """One parsed episode's pick-up as a demo (`demo_of`), None unless it is whole."""
    reset, spec = manifest.get("reset") or {}, manifest.get("reset_robot") or {}
    if not ep.pickup or "pickup_steps" not in reset:
        return None
    cams = list(spec["cameras"])
    if not whole(ep.pickup, int(reset["pickup_steps"]), cams):
        return None
    return demo_of(ep.pickup, ep.lifted, cams)


def bundle(good: list[dict], manifest: dict, success_from: str,
           source: str = "robot logs") -> dict:
    """Demos (`demo_of`'s) of one export -> envs.demos' layout, its meta from the manifest
    (`reset.demos`: format version and object; `reset_robot`: what the policy saw)."""
    reset, spec = manifest.get("reset") or {}, manifest.get("reset_robot") or {}
    fmt, cams = reset["demos"], list(spec["cameras"])
    data = {"obs": {k: np.stack([g["obs"][k] for g in good]) for k in good[0]["obs"]},
            "actions": np.stack([g["actions"] for g in good]),
            "success": np.stack([g["success"] for g in good]),
            "object_id": int(fmt["object_id"])}
    meta = {"version": int(fmt["version"]), "pixels": bool(cams),
            "privileged": bool(spec["privileged"]), "image_size": spec["image_size"],
            "steps": int(reset["pickup_steps"]), "noise": 0.0,
            "objects": {fmt["object"]: len(good)}, "overrides": {}, "source": source,
            "success_from": success_from}
    return {"meta": meta, "objects": {fmt["object"]: data}}


def save(path, demos: dict) -> pathlib.Path:
    """envs.demos.save's layout: arrays under "<object>/<field>[/<obs key>]", meta JSON."""
    flat = {"__meta__": np.array(json.dumps(demos["meta"]))}
    for name, d in demos["objects"].items():
        for k, v in d["obs"].items():
            flat[f"{name}/obs/{k}"] = np.asarray(v)
        for field in ("actions", "success", "object_id"):
            flat[f"{name}/{field}"] = np.asarray(d[field])
    buf = io.BytesIO()
    np.savez_compressed(buf, **flat)
    path = pathlib.Path(path)
    path.write_bytes(buf.getvalue())
    return path
