"""The 10 Hz robot loop: exported policy and classifier against a robot over the wire.

Each control step has an absolute deadline (start + k periods, so lateness never
accumulates). In a step: observe (joints and frames), build the observation exactly as the
manifest lays it out, run the policy, turn its action into finger targets and make them safe
(finite, inside the joint ranges, at most `max_step` rad from the last target), command,
score the frames with the classifier, log everything, sleep to the deadline. The watchdog:
when the link misses its reply, a frame is older than `frame_timeout_s` or the policy ends
past the deadline, the step holds the last safe target instead (an event on /safety), and
the next good step resumes from there. The e-stop (`estop()`, wired to SIGINT/SIGTERM by
`reboot deploy`) sends "stop" at once and commands nothing more.
"""

from __future__ import annotations

import dataclasses
import pathlib
import time

import numpy as np

from harness.robot import protocol
from harness.robot.artifacts import Artifacts, check_robot
from harness.robot.camera import preprocess
from harness.robot.log import EpisodeLog

HOLD_EVENTS = ("link_stale", "camera_stale", "policy_overrun", "bad_reply")


@dataclasses.dataclass(frozen=True)
class RunnerConfig:
    control_hz: float | None = None  # None: the manifest's (the rate the policy learnt at)
    max_step: float = 0.25  # rad a finger target may move in one step
    link_timeout_s: float | None = None  # None: 40% of a period
    frame_timeout_s: float = 0.35  # a frame older than this is stale
    episode_steps: int | None = None  # None: the manifest's episode length

    def __post_init__(self):
        for name, v in (("control_hz", self.control_hz), ("link_timeout_s", self.link_timeout_s),
                        ("episode_steps", self.episode_steps)):
            if v is not None and not v > 0:
                raise ValueError(f"{name}={v!r}: allowed a number > 0 (or unset)")
        if not (self.max_step > 0 and self.frame_timeout_s > 0):
            raise ValueError(f"max_step={self.max_step}, frame_timeout_s="
                             f"{self.frame_timeout_s}: allowed numbers > 0")


def state_vector(layout, finger_q, wrist_q, slot) -> np.ndarray:
    """The `state` observation from robot readings, in the manifest's layout."""
    parts = {"finger_qpos": finger_q, "wrist_pos": wrist_q[:3],
             "wrist_roll_sin_cos": [np.sin(wrist_q[3]), np.cos(wrist_q[3])],
             "previous_action": slot, "finger_targets_normalized": slot}
    out = []
    for name, size in layout:
        if name not in parts:
            raise ValueError(f"state_layout {name!r}: a robot cannot provide it (allowed "
                             f"{', '.join(parts)})")
        v = np.asarray(parts[name], np.float32).reshape(-1)
        if v.shape[0] != size:
            raise ValueError(f"state_layout {name!r}: {size} values expected, got {v.shape[0]}")
        out.append(v)
    return np.concatenate(out)


def safe_targets(action, last, lo, hi, mode: str, delta_scale: float, max_step: float):
    """Policy action (16 finger entries) -> (targets, events). Non-finite actions hold the
    last target; actions beyond [-1, 1] are clipped; targets stay in range and within
    `max_step` of `last`."""
    events = []
    a = np.asarray(action, np.float64)
    if not np.all(np.isfinite(a)):
        return last.copy(), ["nonfinite_action"]
    if np.any(np.abs(a) > 1.0):
        events.append("action_clipped")
        a = np.clip(a, -1.0, 1.0)
    t = last + a * delta_scale if mode == "delta" else lo + (a + 1.0) * 0.5 * (hi - lo)
    clamped = np.clip(np.clip(t, last - max_step, last + max_step), lo, hi)
    if np.any(np.abs(clamped - t) > 1e-9):
        events.append("step_clamped")
    return clamped, events


class Runner:
    def __init__(self, arts: Artifacts, client: protocol.Client, cfg: RunnerConfig,
                 log_dir, log=print, cameras: dict | None = None):
        """`cameras`: {name: VideoSource} read on this machine instead of the robot's frames
        (harness/robot/camera.py)."""
        self.arts, self.client, self.cfg, self.say = arts, client, cfg, log
        self.cameras = dict(cameras or {})
        self.log_dir = pathlib.Path(log_dir)
        m = arts.manifest
        self.spec = m["robot"]
        hello = client.request("hello", timeout_s=5.0)
        if hello is None or not hello["ok"]:
            raise ConnectionError(f"{client.address}: no hello reply in 5 s (is the robot or "
                                  "`reboot simtwin` serving there?)")
        check_robot(m, hello["robot"])
        self.hz = cfg.control_hz or self.spec["control_hz"]
        self.period = 1.0 / self.hz
        self.link_timeout = cfg.link_timeout_s or 0.4 * self.period
        self.steps = cfg.episode_steps or m["episode_length"]
        self.lo = np.array([r[0] for r in self.spec["finger_target_range"]])
        self.hi = np.array([r[1] for r in self.spec["finger_target_range"]])
        self.stopped = False
        self._warm_up()

    def _warm_up(self):
        """Run each network once on zeros: its first call compiles (seconds), outside any
        deadline."""
        ins = self.arts.manifest["artifacts"]
        zeros = lambda name: {k: np.zeros([1] + v["shape"], v["dtype"])
                              for k, v in ins[name]["inputs"].items()}
        self.arts.policy(zeros("policy"))
        if self.arts.classifier is not None:
            self.arts.classifier(zeros("classifier"))

    def estop(self, *_):
        """Stop commanding now. Safe in a signal handler: it sets the flag the loop checks
        before every command and sends "stop" on a socket of its own (the loop's REQ socket
        may be mid-request)."""
        if not self.stopped:
            self.stopped = True
            stop = protocol.Client(self.client.address)
            stop.request("stop", timeout_s=0.5)
            stop.close()

    def _frames(self, reply, now_ns):
        """Each camera's frame (the robot's, or a local OpenCV source's), preprocessed as
        training sees frames; -> (frames, stale) with stale when one is missing or old."""
        s = self.spec["image_size"]
        out, stale = {}, False
        for cam in self.spec["cameras"]:
            if cam in self.cameras:
                got = self.cameras[cam].read()
                if got is None:
                    return None, True
                img, t_ns = got
            else:
                f = reply.get("frames", {}).get(cam)
                if f is None:
                    return None, True
                img, t_ns = protocol.frame_from_wire(f), int(f["t_ns"])
            out[cam] = preprocess(img, s)
            stale |= (now_ns - t_ns) > self.cfg.frame_timeout_s * 1e9
        return out, stale

    def episode(self, index: int, seed: int = 0) -> dict:
        """One in-hand episode from the robot's own reset (the sim twin: the env's start)."""
        a = self.spec["action"]
        if self.client.request("reset", timeout_s=10.0, seed=int(seed)) is None:
            raise ConnectionError(f"{self.client.address}: no reply to reset in 10 s")
        first = self.client.request("observe", timeout_s=2.0, frames=False)
        if first is None or not first.get("ok"):
            raise ConnectionError(f"{self.client.address}: no observation after the reset "
                                  f"({'no reply in 2 s' if first is None else first['error']})")
        last = np.asarray(first["finger_targets"], np.float64)
        path = self.log_dir / f"episode-{index:04d}.mcap"
        counts = {k: 0 for k in HOLD_EVENTS + ("nonfinite_action", "action_clipped",
                                                "step_clamped", "overrun", "estop")}
        infer_ms, loop_ms, rewards, successes = [], [], [], []
        with EpisodeLog(path, metadata={"manifest": self.arts.manifest,
                                        "episode": {"index": index, "seed": seed}}) as ep:
            t0 = time.monotonic()
            for k in range(self.steps):
                if self.stopped:
                    counts["estop"] += 1
                    ep.record("/safety", time.time_ns(), {"step": k, "event": "estop"})
                    break
                start = time.monotonic()
                deadline = t0 + (k + 1) * self.period
                event, reply = None, self.client.request("observe", timeout_s=self.link_timeout)
                now = time.time_ns()
                if reply is None:
                    event = "link_stale"
                elif not reply.get("ok"):
                    event = "bad_reply"
                else:
                    frames, stale = self._frames(reply, now)
                    event = "camera_stale" if stale else None
                target, extra = last, []
                if event is None:
                    q, w = reply["finger_qpos"], reply["wrist_qpos"]
                    slot = 2.0 * (last - self.lo) / (self.hi - self.lo) - 1.0
                    obs = {"state": state_vector(self.spec["state_layout"], q, w, slot)[None],
                           **{c: f[None] for c, f in frames.items()}}
                    ti = time.monotonic()
                    action = self.arts.policy(obs)[0]
                    infer_ms.append((time.monotonic() - ti) * 1e3)
                    if time.monotonic() > deadline:
                        event = "policy_overrun"
                    else:
                        target, extra = safe_targets(action, last, self.lo, self.hi, a["mode"],
                                                     a["delta_scale"], self.cfg.max_step)
                if self.stopped:
                    continue  # the e-stop came during the step: nothing more goes out
                # the command goes out first; logging and the classifier come after it
                sent = self.client.request("command", timeout_s=self.link_timeout,
                                           finger_targets=target.tolist())
                delivered = sent is not None and bool(sent.get("ok"))
                if delivered:
                    last = target
                ep.record("/command", time.time_ns(), {"step": k, "finger_targets": target,
                                                       "hold": event is not None,
                                                       "delivered": delivered})
                for e in ([event] if event else []) + extra:
                    counts[e] += 1
                    ep.record("/safety", time.time_ns(), {"step": k, "event": e})
                if event is None:
                    for c, f in frames.items():
                        ep.image(c, now, f)
                    ep.record("/joints", now, {"step": k, "finger_qpos": q, "wrist_qpos": w})
                    if self.arts.classifier is not None:
                        out = self.arts.classifier({c: f[None] for c, f in frames.items()})
                        r, logit = float(out["reward"][0]), float(out["logit"][0])
                        rewards.append(r)
                        successes.append(logit > 0)
                        ep.record("/classifier", now, {"step": k, "logit": logit,
                                                       "reward": r, "success": logit > 0})
                # everything is logged before the wait: a chunk's compression after the
                # deadline would start the next step late
                late = time.monotonic() - deadline
                ep.record("/timing", time.time_ns(), {
                    "step": k, "work_ms": (time.monotonic() - start) * 1e3,
                    "late_ms": max(late, 0) * 1e3,
                    # jitter: how late the step began after its scheduled start
                    "start_late_ms": (start - (t0 + k * self.period)) * 1e3})
                if late > 0:
                    counts["overrun"] += 1
                else:
                    wait_until(deadline)
                loop_ms.append((time.monotonic() - start) * 1e3)
            summary = {"episode": index, "steps": len(loop_ms), "log": str(path),
                       "reward": float(np.sum(rewards)) if rewards else None,
                       "classifier_success": bool(successes[-1]) if successes else None,
                       "events": counts,
                       "inference_ms_p50": _pct(infer_ms, 50),
                       "inference_ms_p99": _pct(infer_ms, 99),
                       "loop_ms_p99": _pct(loop_ms, 99),
                       "loop_ms_histogram": np.histogram(loop_ms, bins=np.arange(
                           0, 4 * self.period * 1e3 + 1, 5))[0].tolist() if loop_ms else []}
            ep.record("/episode", time.time_ns(), summary)
        return summary


SPIN_S = 0.002  # the last stretch before a deadline is spun, not slept: a sleeping thread
# wakes up to milliseconds late on a busy machine (the 10 Hz jitter target is 2 ms p99)


def wait_until(deadline: float) -> None:
    """Sleep, then spin the last SPIN_S, until time.monotonic() reaches `deadline`."""
    rest = deadline - time.monotonic() - SPIN_S
    if rest > 0:
        time.sleep(rest)
    while time.monotonic() < deadline:
        pass


def _pct(xs, q):
    return float(np.percentile(xs, q)) if xs else None
