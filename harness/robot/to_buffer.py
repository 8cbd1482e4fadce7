"""`reboot logs to-buffer LOG_DIR --out DIR`: a robot's episode logs back into prior data.

Every in-hand step the runner logs what the policy saw (`/obs`: the `state` vector, and
each camera's frame losslessly on `/raw/<camera>`, at the same log time), what the robot
executed (`/transition`: the action that commands the clamped targets that were delivered)
and the classifier's reward of the frames (`/classifier`). A transition k is (obs k, action
k, reward = the classifier's log p(goal) of obs k + 1), as a VICE run stores it; steps whose
command was held or lost, or whose next observation is missing, end a stretch, and each
stretch is laid out as the online buffer lays out an episode (its last frame in a slot of
its own). DIR then holds what a finished run leaves for `reboot train --prior`: the
exported run's config.yaml, buffer-seed0.npz (prior format 2; the object-state field is
zeros, which VICE prior data never reads) and DONE; where the logs hold learned-reset
pick-ups, also reset_demos.npz, BC reset demos (harness/robot/reset_demos.py) that `reboot
train --demos` reads.
"""

from __future__ import annotations

import io
import json
import pathlib

import numpy as np

from harness.robot import log, reset_demos


class _Episode:
    def __init__(self, path: pathlib.Path):
        self.path = path
        self.meta = log.metadata(path)
        obs_at, raw_at, pickup_at = {}, {}, {}
        self.obs, self.actions, self.rewards = {}, {}, {}
        self.pickup, self.lifted = {}, {}  # pick-up steps {k: record}; the robot's reports
        for topic, t, m in log.read(path):
            if topic == "/pickup":
                pickup_at[t] = int(m["step"])
                self.pickup[int(m["step"])] = {**m, "frames": {}}
            elif topic == "/joints" and "lifted" in (m.get("sim") or {}):
                self.lifted[int(m["step"])] = bool(m["sim"]["lifted"])
            elif topic == "/obs":
                obs_at[t] = int(m["step"])
                self.obs[int(m["step"])] = {"state": np.asarray(m["state"], np.float32)}
            elif topic.startswith("/raw/"):
                raw_at.setdefault(t, {})[topic.removeprefix("/raw/")] = log.decode_raw(m)
            elif topic == "/transition":
                self.actions[int(m["step"])] = np.asarray(m["action"], np.float32)
            elif topic == "/classifier":
                self.rewards[int(m["step"])] = float(m["reward"])
        for t, step in obs_at.items():
            self.obs[step].update(raw_at.get(t, {}))
        for t, step in pickup_at.items():
            self.pickup[step]["frames"].update(raw_at.get(t, {}))

    def stretches(self, cameras) -> list[list[int]]:
        """Runs of consecutive steps k that make a whole transition."""
        def whole(k):
            return (k in self.actions and k in self.obs and k + 1 in self.obs
                    and k + 1 in self.rewards
                    and all(c in self.obs[j] for j in (k, k + 1) for c in cameras))
        out, cur = [], []
        for k in sorted(self.actions):
            if whole(k) and (not cur or k == cur[-1] + 1):
                cur.append(k)
            else:
                if cur:
                    out.append(cur)
                cur = [k] if whole(k) else []
        return out + ([cur] if cur else [])


def stretch_arrays(ep: _Episode, run: list[int], cameras) -> dict:
    """One stretch (`_Episode.stretches`) -> {"obs": {name: [n + 1, ...]} (its last frame
    included), "action": [n, A], "reward": [n]}: what the learner of `reboot train --robot`
    receives and what `to_buffer` lays out as prior data."""
    frames = run + [run[-1] + 1]
    return {"obs": {c: np.stack([ep.obs[k][c] for k in frames]) for c in ["state", *cameras]},
            "action": np.stack([ep.actions[k] for k in run]),
            "reward": np.asarray([ep.rewards[k + 1] for k in run], np.float32)}


def episode_stretches(path, cameras, ep=None) -> list[dict]:
    """An episode log's whole stretches as `stretch_arrays` (`ep`: the log, parsed)."""
    ep = ep or read_episode(pathlib.Path(path))
    return [stretch_arrays(ep, run, cameras) for run in ep.stretches(cameras)]


def read_episode(path: pathlib.Path) -> _Episode:
    try:
        return _Episode(path)
    except Exception as e:  # noqa: BLE001 - mcap raises its own types for a torn file
        raise ValueError(f"{path}: not a readable episode log ({type(e).__name__}); "
                         "`reboot logs recover` salvages a file whose logger died") from None


def to_buffer(log_dir, out) -> tuple[pathlib.Path, int]:
    """Convert every `episode-*.mcap` under `log_dir` -> (DIR, transitions written)."""
    import yaml

    log_dir, out = pathlib.Path(log_dir), pathlib.Path(out)
    paths = sorted(log_dir.glob("episode-*.mcap"))
    if not paths:
        raise ValueError(f"{log_dir}: no episode-*.mcap files (written by `reboot deploy "
                         "--log`)")
    if out.exists() and any(out.iterdir()):
        raise ValueError(f"--out {out}: not empty; the prior data goes to a new folder")
    episodes = [read_episode(p) for p in paths]
    manifest = episodes[0].meta.get("manifest") or {}
    for key in ("run_meta", "prior_format", "robot", "run"):
        if key not in manifest:
            raise ValueError(f"{paths[0]}: its manifest lacks {key!r} (logged by an older "
                             "export); export the run again and deploy it")
    run_id = manifest["run"]["run_id"]
    for ep in episodes:
        other = (ep.meta.get("manifest") or {}).get("run", {}).get("run_id")
        if other != run_id:
            raise ValueError(f"{ep.path}: from run {other!r}, {paths[0].name} from "
                             f"{run_id!r}; one run's logs make one prior folder")
    if not any(ep.rewards for ep in episodes):
        raise ValueError(f"{log_dir}: no classifier rewards in the logs (the export has no "
                         "VICE classifier); a robot's prior data needs them")
    cams = list(manifest["robot"]["cameras"])
    slots = {"state": [], **{c: [] for c in cams}, "action": [], "reward": [], "valid": []}
    n = 0
    A = int(manifest["robot"]["action"]["size"])
    for ep in episodes:
        for run in ep.stretches(cams):
            st = stretch_arrays(ep, run, cams)
            for c in ["state"] + cams:
                slots[c] += list(st["obs"][c])
            # the stretch's last frame: a slot of its own, no action
            slots["action"] += list(st["action"]) + [np.zeros(A, np.float32)]
            slots["reward"] += list(st["reward"]) + [0.0]
            slots["valid"] += [True] * len(run) + [False]
            n += len(run)
    if not n:
        raise ValueError(f"{log_dir}: no whole transitions (every step held, or no step "
                         "followed by an observation with a classifier reward)")
    pf = manifest["prior_format"]
    C = len(slots["valid"])
    arrays = {f"obs/{k}": np.stack(slots[k]) for k in ["state"] + cams}
    arrays.update(action=np.stack(slots["action"]), reward=np.asarray(slots["reward"],
                                                                      np.float32),
                  terminal=np.zeros(C, bool), valid=np.asarray(slots["valid"]),
                  ptr=np.asarray(0, np.int32))
    arrays[pf["object_field"]] = np.zeros((C, int(pf["object_size"])), np.float32)
    resets, skipped = reset_demos.collect(episodes, manifest)
    out.mkdir(parents=True, exist_ok=True)
    if resets is not None:
        reset_demos.save(out / reset_demos.FILE, resets)
    buf = io.BytesIO()
    np.savez_compressed(buf, format_version=int(pf["version"]),
                        task=manifest["run"]["task"], **arrays)
    (out / "buffer-seed0.npz").write_bytes(buf.getvalue())
    (out / "config.yaml").write_text(yaml.safe_dump(manifest["run_meta"], sort_keys=True))
    (out / "robot.json").write_text(json.dumps(
        {"logs": [str(p) for p in paths], "transitions": n, "run_id": run_id,
         "reset_demos": None if resets is None else {
             "file": reset_demos.FILE, "demos": sum(resets["meta"]["objects"].values()),
             "skipped": skipped, "success_from": resets["meta"]["success_from"]}},
        indent=2) + "\n")
    (out / "DONE").write_text(str(run_id) + "\n")
    return out, n
