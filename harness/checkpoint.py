"""Run checkpoints with orbax: the whole vmapped carry (agents, classifiers, online buffers,
RNG, counters) plus the results rows so far, written after every evaluation chunk.

Each checkpoint is a directory `ckpt/<chunk>`; `ckpt/LATEST` names the newest complete one
and is replaced atomically only after orbax has finished writing, so a run killed at any
moment resumes from the last complete checkpoint and, the programs being deterministic,
ends with exactly the parameters and results of an uninterrupted run. Older checkpoints
beyond `keep` are deleted after the pointer moves.

Each checkpoint lists its files in `FILES.json` (size, and sha256 up to `HASHED_BYTES`),
written before the pointer moves and checked before a restore: a file damaged on disk
since (truncated, emptied, deleted, overwritten) is named in one line instead of surfacing
as whatever the array store's reader raises, or not at all.
"""

from __future__ import annotations

import hashlib
import json
import pathlib
import shutil

import jax
import jax.numpy as jnp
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


HASHED_BYTES = 64 << 20  # larger files (a pixel run's replay ring) are checked by size
FILES = "FILES.json"


class CheckpointError(ValueError):
    """A checkpoint on disk that cannot be read as written (the message names the file)."""


def _listing(path: pathlib.Path) -> dict:
    out = {}
    for p in sorted(path.rglob("*")):
        if p.is_file() and p.name != FILES:
            size = p.stat().st_size
            digest = (hashlib.sha256(p.read_bytes()).hexdigest() if size <= HASHED_BYTES
                      else None)
            out[str(p.relative_to(path))] = {"bytes": size, "sha256": digest}
    return out


def verify(path: pathlib.Path) -> None:
    """Raise CheckpointError naming the first file of checkpoint `path` that differs from
    its FILES.json."""
    listing = path / FILES
    if not listing.exists():
        raise CheckpointError(f"{listing}: missing (the checkpoint's file list)")
    try:
        want = json.loads(listing.read_text())
        assert isinstance(want, dict)
    except (ValueError, AssertionError):
        raise CheckpointError(f"{listing}: unreadable (not the JSON file list "
                              "save wrote)") from None
    have = _listing(path)
    for name, w in want.items():
        h = have.get(name)
        if h is None:
            raise CheckpointError(f"{path / name}: missing from the checkpoint")
        if h["bytes"] != w.get("bytes") or (w.get("sha256") and h["sha256"] != w["sha256"]):
            raise CheckpointError(f"{path / name}: changed since it was written "
                                  f"({h['bytes']} bytes, written {w.get('bytes')})")


def _dir(run_dir) -> pathlib.Path:
    return pathlib.Path(run_dir) / "ckpt"


def latest(run_dir) -> int | None:
    pointer = _dir(run_dir) / "LATEST"
    if not pointer.exists():
        return None
    text = pointer.read_text(errors="replace").strip()
    if not text.isdigit():
        raise CheckpointError(f"{pointer}: {text[:20]!r} is not a checkpoint number (the "
                              "pointer save writes)")
    return int(text)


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
    (path / FILES).write_text(json.dumps(_listing(path)))
    atomic.write_text(root / "LATEST", str(chunk))
    done = sorted(int(p.name) for p in root.iterdir() if p.name.isdigit())
    for old in done[:-keep]:
        if old != chunk:
            shutil.rmtree(root / f"{old:06d}", ignore_errors=True)
    return path


def restore(run_dir, like):
    """-> (chunk, carry shaped like `like` (arrays or shapes), rows) from the newest complete
    checkpoint, its files checked against their list first."""
    chunk = latest(run_dir)
    if chunk is None:
        raise FileNotFoundError(f"{run_dir}: no checkpoint")
    path = (_dir(run_dir) / f"{chunk:06d}").resolve()
    if not path.is_dir():
        raise CheckpointError(f"{path}: missing (ckpt/LATEST names it)")
    verify(path)
    # each array comes back where `like`'s lives (split over devices for a run whose lanes
    # are; harness/engines/devices.py), whatever devices wrote it
    target = jax.tree.map(lambda x: jax.ShapeDtypeStruct(
        () if _empty(x) else x.shape, x.dtype,
        sharding=None if _empty(x) else getattr(x, "sharding", None))
        if hasattr(x, "shape") else x, like)
    try:
        carry = ocp.StandardCheckpointer().restore(path, target)
        rows = json.loads((path / "rows.json").read_text())
    except Exception as e:  # noqa: BLE001 - intact files that are not this run's carry
        what = " ".join(str(e).split())[:160] or type(e).__name__
        raise CheckpointError(f"{path}: does not restore into this run's training state "
                              f"({what})") from None
    carry = jax.tree.map(lambda x, ref: np.zeros(ref.shape, ref.dtype) if _empty(ref)
                         else _as_committed(x, ref), carry, like)
    return chunk, carry, rows


def _as_committed(x, ref):
    """A restored array committed to a device only where `ref` is (an array split over
    devices, engines/devices.py): orbax commits what it restores, and a jitted program called
    with committed arrays where a fresh run's were not compiles again (a resumed run's
    first iteration took 21 s instead of 0.6 on the CPU, 2026-12-24)."""
    committed = (ref.committed if isinstance(ref, jax.Array)
                 else getattr(ref, "sharding", None) is not None)  # a shape: its sharding
    return x if committed else jnp.asarray(np.asarray(x))
