"""Run checkpoints with orbax: the whole vmapped carry (agents, classifiers, online buffers,
RNG, counters) plus the results rows so far, written after every evaluation chunk.

Each checkpoint is a directory `ckpt/<chunk>`; `ckpt/LATEST` names the newest complete one
and is replaced atomically only after orbax has finished writing, so a run killed at any
moment resumes from the last complete checkpoint and, the programs being deterministic,
ends with exactly the parameters and results of an uninterrupted run. Older checkpoints
beyond `keep` are deleted after the pointer moves.
"""

from __future__ import annotations

import json
import pathlib
import shutil

import jax
import numpy as np
import orbax.checkpoint as ocp

from harness import atomic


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
    ckptr.save(path, jax.tree.map(np.asarray, carry))
    ckptr.wait_until_finished()
    (path / "rows.json").write_text(json.dumps(rows))
    atomic.write_text(root / "LATEST", str(chunk))
    done = sorted(int(p.name) for p in root.iterdir() if p.name.isdigit())
    for old in done[:-keep]:
        if old != chunk:
            shutil.rmtree(root / f"{old:06d}", ignore_errors=True)
    return path


def restore(run_dir, like):
    """-> (chunk, carry shaped like `like`, rows) from the newest complete checkpoint."""
    chunk = latest(run_dir)
    if chunk is None:
        raise FileNotFoundError(f"{run_dir}: no checkpoint")
    path = (_dir(run_dir) / f"{chunk:06d}").resolve()
    target = jax.tree.map(lambda x: jax.ShapeDtypeStruct(np.shape(x), np.asarray(x).dtype)
                          if hasattr(x, "shape") else x, like)
    carry = ocp.StandardCheckpointer().restore(path, target)
    rows = json.loads((path / "rows.json").read_text())
    return chunk, carry, rows
