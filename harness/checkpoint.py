"""Run checkpoints with orbax: the whole vmapped carry (agents, classifiers, online buffers,
RNG, counters) plus the results rows so far, written after every evaluation chunk.

Each checkpoint is a directory `ckpt/<chunk>`; `ckpt/LATEST` names the newest complete one
and is replaced atomically only after orbax has finished writing, so a run killed at any
moment resumes from the last complete checkpoint and, the programs being deterministic,
ends with exactly the parameters and results of an uninterrupted run. Older checkpoints
beyond `keep` are deleted after the pointer moves.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import shutil

import jax
import numpy as np
import orbax.checkpoint as ocp

from harness import atomic


def _empty(x) -> bool:
    """Orbax refuses zero-size arrays (an MJX `Data` has them, e.g. `act` of a model
    without actuator state): those are stored as a scalar and rebuilt from `like`."""
    return hasattr(x, "shape") and np.prod(x.shape) == 0


def _storable(x) -> np.ndarray:
    x = np.asarray(x)
    return np.zeros((), x.dtype) if _empty(x) else x


def _dir(run_dir) -> pathlib.Path:
    return pathlib.Path(run_dir) / "ckpt"


def latest(run_dir) -> int | None:
    pointer = _dir(run_dir) / "LATEST"
    if not pointer.exists():
        return None
    return int(pointer.read_text().strip())


def save(run_dir, chunk: int, carry, rows: list[dict], keep: int = 2) -> pathlib.Path:
    root = _dir(run_dir)
    root.mkdir(parents=True, exist_ok=True)
    path = (root / f"{chunk:06d}").resolve()
    if path.exists():  # a half-written one from a killed run
        shutil.rmtree(path)
    ckptr = ocp.StandardCheckpointer()
    ckptr.save(path, jax.tree.map(_storable, carry))
    ckptr.wait_until_finished()
    (path / "rows.json").write_text(json.dumps(rows))
    atomic.write_text(root / "LATEST", str(chunk))
    done = sorted(int(p.name) for p in root.iterdir() if p.name.isdigit())
    for old in done[:-keep]:
        if old != chunk:
            shutil.rmtree(root / f"{old:06d}", ignore_errors=True)
    return path


# carry fields added after checkpoints were already on disk, in the order they were added,
# and the placeholder value an older run holds in them (a run that uses the field for more
# was written after it existed): envs (run.auto_reset), hp (run.lanes, 2026-12-18)
ADDED_FIELDS = {"envs": (), "hp": ()}


def _restore_older(path, target, like):
    """A checkpoint written before some of the added fields existed (the newest ones, as
    they were added in order), restored into `like` with their placeholders; None when no
    such reading fits (the caller re-raises)."""
    if not dataclasses.is_dataclass(like):
        return None
    fields = {f.name: getattr(target, f.name) for f in dataclasses.fields(target)}
    added = [k for k, shape in ADDED_FIELDS.items() if k in fields and
             getattr(getattr(like, k), "shape", None) == like.key.shape[:1] + shape]
    # a field's placeholder only stands in for it if every later field is missing too
    for first in range(len(added) - 1, -1, -1):
        missing = added[first:]
        if missing != list(ADDED_FIELDS)[len(ADDED_FIELDS) - len(missing):]:
            continue
        kept = {k: v for k, v in fields.items() if k not in missing}
        try:
            restored = ocp.StandardCheckpointer().restore(path, kept)
        except ValueError:
            continue
        return target.replace(**restored, **{k: np.zeros(getattr(like, k).shape,
                                                         getattr(like, k).dtype)
                                             for k in missing})
    return None


def restore(run_dir, like):
    """-> (chunk, carry shaped like `like` (arrays or shapes), rows) from the newest complete
    checkpoint."""
    chunk = latest(run_dir)
    if chunk is None:
        raise FileNotFoundError(f"{run_dir}: no checkpoint")
    path = (_dir(run_dir) / f"{chunk:06d}").resolve()
    target = jax.tree.map(lambda x: jax.ShapeDtypeStruct(() if _empty(x) else x.shape, x.dtype)
                          if hasattr(x, "shape") else x, like)
    try:
        carry = ocp.StandardCheckpointer().restore(path, target)
    except ValueError:  # written before a field of `ADDED_FIELDS` existed?
        carry = _restore_older(path, target, like)
        if carry is None:
            raise
    rows = json.loads((path / "rows.json").read_text())
    carry = jax.tree.map(lambda x, ref: np.zeros(ref.shape, ref.dtype) if _empty(ref) else x,
                         carry, like)
    return chunk, carry, rows
