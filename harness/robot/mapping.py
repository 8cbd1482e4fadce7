"""The maps between a robot's units and the policy's: readings to the `state` observation in
the manifest's layout, policy actions to safe finger targets, and back (the action that
commands what was executed, for logs and demos), plus the pick-up policy's clock and the
scripted roll's wrist schedule. Plain numpy: the robot side imports no envs or jax. One
copy for the 10 Hz runner and `reboot record`, so a recorded step is what the policy sees.
"""

from __future__ import annotations

import numpy as np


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


def normalized(targets, lo, hi) -> np.ndarray:
    """Finger targets -> [-1, 1] over their ranges (the absolute action that commands them,
    and the state's normalised-targets entry)."""
    return 2.0 * (np.asarray(targets, np.float64) - lo) / (hi - lo) - 1.0


def executed_action(targets, before, lo, hi, action: dict) -> np.ndarray:
    """The in-hand action that commands `targets` from `before` (what the robot executed
    after the clamps, in the policy's [-1, 1] units): absolute, the targets normalised to
    their ranges; delta, the step over `delta_scale`."""
    targets = np.asarray(targets, np.float64)
    if action["mode"] == "delta":
        a = (targets - np.asarray(before, np.float64)) / action["delta_scale"]
    else:
        a = normalized(targets, lo, hi)
    return np.clip(a, -1.0, 1.0).astype(np.float32)


def pickup_obs(layout, phase: dict, t: int, reply: dict, frames: dict) -> dict:
    """The BC pick-up policy's view at pick-up step t from a robot's `observe` reply
    (unbatched): as `envs.demos.policy_obs` builds it, the pick-up state without the
    previous action, the phase clock (`phase`: the manifest's {horizon, freqs}) and the
    preprocessed frames. One function for the runner and `reboot record`, so a recorded
    demo is exactly what the policy will see."""
    state = state_vector(layout, reply["finger_qpos"], reply["wrist_qpos"], None)
    return {"state": state, "phase": phase_features(t, phase["horizon"], phase["freqs"]),
            **frames}


def pickup_action(fingers, wrist, before_f, before_w, spec: dict) -> np.ndarray:
    """The BC pick-up action ([size] in [-1, 1]) that commands `fingers` and `wrist` from
    `before_f` / `before_w`: the inverse of `_pickup_control`'s mapping (wrist x/y/z move
    over `wrist_step`; fingers normalised to their target ranges, or the step over
    `delta_scale` in delta mode), so logged and teleoperated steps label BC data."""
    a = spec["action"]
    f0, f1 = a["finger_slice"]
    out = np.zeros(int(a["size"]), np.float64)
    out[:3] = (np.asarray(wrist, np.float64)[:3] - np.asarray(before_w, np.float64)[:3]
               ) / a["wrist_step"]
    lo = np.array([r[0] for r in spec["finger_target_range"]])
    hi = np.array([r[1] for r in spec["finger_target_range"]])
    out[f0:f1] = executed_action(fingers, before_f, lo, hi, a)
    return np.clip(out, -1.0, 1.0).astype(np.float32)


def phase_features(t, horizon: float, freqs: int) -> np.ndarray:
    """The pick-up policy's clock, as `envs.demos.phase_features` computes it (numpy here:
    the robot side does not import envs): t / horizon and sin/cos of it at `freqs`
    harmonics."""
    x = np.float32(t) / np.float32(horizon)
    ang = np.float32(2.0 * np.pi) * x * np.arange(1, freqs + 1, dtype=np.float32)
    return np.concatenate([[x], np.sin(ang), np.cos(ang)]).astype(np.float32)


def roll_target(current, goal, j: int, moving_steps: int) -> np.ndarray:
    """Wrist targets at roll step j (harness/loop/resets.py's schedule): the rest of the way to
    `goal` split evenly over the moving steps left, then `goal`."""
    current, goal = np.asarray(current, np.float64), np.asarray(goal, np.float64)
    if j >= moving_steps:
        return goal.copy()
    return current + (goal - current) / max(moving_steps - j, 1)
