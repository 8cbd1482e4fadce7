"""RUN_DIR, read and written: its metadata (config.yaml), the same-run check that makes a
RUN_DIR resumable and refuses another config, the results rows, and `restore`, the one way
every reader (checks, fine-tuning, export) opens a run's newest checkpoint.

RUN_DIR layout:
  config.yaml         the full TrainConfig (+ prior runs, init transitions, finetune source)
  goals.npz           the goal images the classifier trains on (appendix E procedure)
  demos.npz           the scripted pick-up demos the BC reset policies learn from
  bc_params.msgpack   the two trained BC pick-up policies (multi-object, this object)
  results.parquet     one row per evaluation per lane (also results.jsonl, same rows);
                      the chunk's non-finite values kept out (loop.transitions.FAULTS) too
  ckpt/               orbax checkpoints of the whole carry (harness/checkpoint.py)
  buffer-seed<k>.npz  each lane's final online buffer with its static rewards (prior data);
                      with run.envs_per_seed > 1 one file per env row (-env<e> added)
  DONE                written last; a finished run refuses a different config
"""

from __future__ import annotations

import collections
import contextlib
import json
import pathlib
from typing import Any, NamedTuple

import flax.serialization
import jax
import numpy as np
import yaml

from harness import atomic, checkpoint
from harness import lanes as lanes_lib
from harness.config import TrainConfig, from_dict
from harness.loop.transitions import FAULTS

RESULT_COLUMNS = ("run_id", "seed", "arm", "lane", "env_step", "robot_hours", "success", "return",
                  "success_steps", "drop_rate", "final_error", "vice_accuracy", "vice_reward",
                  "episodes", "wall_s") + FAULTS

# RUN_DIR format: 2 from 2026-12-19 (checkpoints list their files; run ids hash the whole
# config). Directories written before carry no `format` and are refused, not converted.
FORMAT = 2


class RunError(ValueError):
    """A RUN_DIR that cannot be used as asked (message says why and what to do)."""


@contextlib.contextmanager
def reading(path):
    """Whatever a file's parser raises on a damaged file (numpy, zip, YAML, msgpack, orbax
    each have their own errors) becomes one RunError naming the file."""
    try:
        yield
    except RunError:
        raise
    except FileNotFoundError:
        raise RunError(f"{path}: missing") from None
    except Exception as e:  # noqa: BLE001 - a parser's error on damaged bytes, any type
        what = " ".join(str(e).split())[:160] or type(e).__name__
        raise RunError(f"{path}: unreadable ({what})") from None


def read_meta(out) -> dict:
    """RUN_DIR/config.yaml, checked to be this format's."""
    path = pathlib.Path(out) / "config.yaml"
    with reading(path):
        old = yaml.safe_load(path.read_text())
    if not isinstance(old, dict) or not isinstance(old.get("config"), dict):
        raise RunError(f"{path}: not a run's metadata (a mapping with its config)")
    if old.get("format") != FORMAT:
        raise RunError(f"{out}: written by an older harness (RUN_DIR format "
                       f"{old.get('format', 1)}; this version reads format {FORMAT}, from "
                       "2026-12-19): train it again into a new --out")
    return old


def meta(cfg: TrainConfig, priors, init_transitions, finetune_from) -> dict:
    """config.yaml's content. With run.prior_groups > 1, `prior` holds a list of paths and
    `init_transitions` a count per group."""
    paths = [[str(p) for p in g] if isinstance(g, (list, tuple)) else str(g) for g in priors]
    if isinstance(init_transitions, (list, tuple)):
        init_transitions = list(init_transitions)
    return {"format": FORMAT, "config": cfg.to_dict(), "run_id": cfg.run_id,
            "prior": paths, "init_transitions": init_transitions,
            "finetune_from": str(finetune_from) if finetune_from else None}


def check(out: pathlib.Path, meta: dict) -> bool:
    """-> True when `out` holds this run unfinished (resume); raises when it holds another."""
    if not (out / "config.yaml").exists():
        kept = [n for n in ("ckpt", "results.jsonl", "DONE", BC_PARAMS) if (out / n).exists()]
        kept += [p.name for p in out.glob("buffer-seed*.npz")][:1]
        if kept:  # a run's files without its config: training here would overwrite them
            raise RunError(f"{out} holds a run's files ({', '.join(kept)}) but no config.yaml;"
                           " choose a new --out")
        return False
    old = read_meta(out)
    if not same_run(old, meta):
        state = "a finished" if (out / "DONE").exists() else "an unfinished"
        raise RunError(f"{out} holds {state} run with another config ({differences(old, meta)})"
                       "; choose a new --out")
    return True


def same_run(old: dict, meta: dict) -> bool:
    """The stored meta against this run's, the stored config read back through the
    config tree (so a key left at its default compares equal)."""
    if not isinstance(old, dict) or set(old) != set(meta):
        return False
    try:
        filled = from_dict(old["config"]).to_dict()
    except (ValueError, TypeError, AttributeError):
        return False
    return filled == meta["config"] and all(old[k] == meta[k] for k in meta if k != "config")


def differences(old: dict, new: dict, limit: int = 3) -> str:
    """'key: old -> new' for the first differing (dotted) keys of two run metas."""
    def flat(d, prefix=""):
        out = {}
        for k, v in (d or {}).items():
            if isinstance(v, dict):
                out.update(flat(v, f"{prefix}{k}."))
            else:
                out[f"{prefix}{k}"] = v
        return out
    a, b = flat(old), flat(new)
    keys = [k for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k) and k != "run_id"]
    text = ", ".join(f"{k}: {a.get(k)!r} -> {b.get(k)!r}" for k in keys[:limit])
    return text + (f", and {len(keys) - limit} more" if len(keys) > limit else "")


def write_results(out: pathlib.Path, rows: list[dict], columns=RESULT_COLUMNS) -> None:
    """rows -> out/results.jsonl (every key) and out/results.parquet (`columns`; None =
    every key any row has), each replaced atomically."""
    atomic.write_text(out / "results.jsonl", "".join(json.dumps(r) + "\n" for r in rows))
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:  # e.g. the GPU image: the jsonl holds the same rows
        return
    columns = columns or list(dict.fromkeys(k for r in rows for k in r))
    cols = {c: [r.get(c) for r in rows] for c in columns}
    atomic.replace_with(out / "results.parquet", lambda tmp: pq.write_table(pa.table(cols), tmp))


def load_config(out) -> TrainConfig:
    config = read_meta(out)["config"]
    try:
        return from_dict(config)
    except ValueError as e:
        raise RunError(f"{pathlib.Path(out) / 'config.yaml'}: {e}") from None


def read_results(out) -> list[dict]:
    """The rows a run has written so far ([] before its first evaluation)."""
    path = pathlib.Path(out) / "results.jsonl"
    if not path.exists():
        return []
    with reading(path):
        rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
        if not all(isinstance(r, dict) for r in rows):
            raise ValueError("a line that is not a row")
    return rows


def missing_rows(rows: list[dict], chunks: int, lanes: int) -> str | None:
    """What a finished run's rows lack (None: one row per lane for each of its `chunks`
    evaluations). A results file cut at a line end still parses, so the rows themselves
    are counted before a finished run's results are handed on."""
    per_chunk = collections.Counter(r.get("chunk") for r in rows)
    if per_chunk == {c: lanes for c in range(chunks)}:
        return None
    off = [c for c in range(chunks) if per_chunk.get(c, 0) != lanes]
    alien = sorted(str(c) for c in per_chunk if c not in range(chunks))
    return (f"{len(rows)} rows, not the {chunks} evaluations x {lanes} lanes = "
            f"{chunks * lanes} of the finished run"
            + (f"; chunks short or over: {off[:5]}" if off else "")
            + (f"; chunks not of this run: {alien[:5]}" if alien else ""))


BC_PARAMS = "bc_params.msgpack"


def save_bc_params(out, params: dict) -> None:
    """{"multi": ..., "single": ...} BC parameter trees (nested dicts of arrays)."""
    data = flax.serialization.msgpack_serialize(jax.tree.map(np.asarray, params))
    atomic.replace_with(pathlib.Path(out) / BC_PARAMS, lambda tmp: pathlib.Path(tmp)
                        .write_bytes(data))


def load_bc_params(out) -> dict:
    path = pathlib.Path(out) / BC_PARAMS
    with reading(path):
        raw = flax.serialization.msgpack_restore(path.read_bytes())
        if not (isinstance(raw, dict) and {"multi", "single"} <= set(raw)):
            raise ValueError("not the two BC policies' parameters")
    return jax.tree.map(jax.numpy.asarray, raw)


class Restored(NamedTuple):
    cfg: TrainConfig
    compiled: lanes_lib.Compiled  # the run's programs (shared with training in-process)
    lanes: lanes_lib.Lanes
    chunk: int  # the checkpoint's chunk (evaluation index)
    carry: Any  # every lane's training state, leaves stacked on the lane axis
    rows: list  # results rows up to that chunk


def restore(run_dir, need: str = "a checkpoint") -> Restored:
    """The run's config and newest checkpoint, in the shapes its own programs give (the
    carry holds no prior ring, so any capacity restores it). `need` words the error when
    RUN_DIR has none: it names what the caller wanted to read."""
    run_dir = pathlib.Path(run_dir)
    if not (run_dir / "config.yaml").exists():
        raise FileNotFoundError(f"{run_dir}: no config.yaml (not a run directory)")
    if checkpoint.latest(run_dir) is None:
        raise FileNotFoundError(f"{run_dir}: no checkpoint yet ({need} to read)")
    cfg = load_config(run_dir)
    c = lanes_lib.compiled(cfg, max(cfg.run.prior_capacity, 4))
    ln = lanes_lib.of(cfg, c.programs)
    like = jax.eval_shape(c.init, ln.keys, *(() if ln.hp is None else (ln.hp,)))
    chunk, carry, rows = checkpoint.restore(run_dir, like)
    return Restored(cfg, c, ln, int(chunk), jax.tree.map(jax.numpy.asarray, carry), rows)
