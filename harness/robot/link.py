"""The actor-learner link of `reboot train --robot`: msgpack maps over ZeroMQ REQ/REP, as the
robot protocol (protocol.py: same framing, version field and timeouts), with its own ops.
The learner binds; actors connect.

Ops (request fields -> reply fields when ok):
- `hello`: `actor` (a name) -> `art` {file name: bytes} (the live ART_DIR: manifest.json and
  its programs), `params`, `episodes` (taken so far: the actor's next index), `next_seq`,
  `warmup_episodes`, `episode_steps`, `session`, `done`.
- `episode`: `seq`, `index`, `stretches` [{`obs` {name: array [n+1]}, `action` [n],
  `reward` [n]}], `summary`, `reset_demo` (a learned reset's whole pick-up as a BC demo, or
  null) -> progress: `received` (the highest seq taken), `learned` (the highest learnt
  from), `durable` (the highest in a checkpoint), `version`, `session`, `done`.
- `params`: `have` (version), `session` -> progress, and `params` when newer than `have` or
  of another session (a restarted learner counts anew).

Exactly once: the actor numbers its episodes (`seq` 1, 2, ...) and keeps each until the
learner says it is `durable`; the learner takes seq `received + 1` and only that (one it has
already taken is acknowledged, not stored again; one past it is not stored). A learner
restarted from its checkpoint reports the checkpoint's seq as `received`, and the actor
sends again what came after it. The actor starts no episode while `max_ahead` of its
episodes wait to be learnt from.

Arrays travel as {"shape", "dtype", "data" (bytes, C order)}; parameters as {"version",
"policy": [array, ...] (the `actor_view` leaves), "classifier": [array, ...]}, each list in
jax's flattening order of its tree (the live manifest entry's `params` lists the shapes).
"""

from __future__ import annotations

import numpy as np

OPS = ("hello", "episode", "params")


def array_to_wire(x) -> dict:
    x = np.ascontiguousarray(x)
    return {"shape": list(x.shape), "dtype": str(x.dtype), "data": x.tobytes()}


def array_from_wire(m: dict) -> np.ndarray:
    from harness.robot.protocol import ProtocolError

    try:
        dtype, shape = np.dtype(m["dtype"]), tuple(int(d) for d in m["shape"])
        return np.frombuffer(m["data"], dtype).reshape(shape).copy()
    except (KeyError, TypeError, ValueError) as e:
        raise ProtocolError(f"not an array message ({type(e).__name__}: {e})") from None


def tree_to_wire(tree):
    """dicts / lists of arrays -> the same with every array as `array_to_wire`."""
    if isinstance(tree, dict):
        return {k: tree_to_wire(v) for k, v in tree.items()}
    if isinstance(tree, (list, tuple)):
        return [tree_to_wire(v) for v in tree]
    return array_to_wire(tree)


def tree_from_wire(tree):
    if isinstance(tree, dict) and set(tree) == {"shape", "dtype", "data"}:
        return array_from_wire(tree)
    if isinstance(tree, dict):
        return {k: tree_from_wire(v) for k, v in tree.items()}
    if isinstance(tree, list):
        return [tree_from_wire(v) for v in tree]
    return tree
