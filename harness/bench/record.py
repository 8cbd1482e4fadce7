"""A benchmark's JSON record: card, date, versions and one entry per measured size, saved
after every entry so a benchmark stopped by a time limit keeps what it measured."""

from __future__ import annotations

import hashlib
import json
import pathlib
import re
import time

import jax

from envs import scene
from harness import atomic
from harness.provenance import environment

DEFAULT_OUT = pathlib.Path(__file__).resolve().parents[2] / "analysis" / "benchmarks"


def env_record(env) -> dict:
    c = env.config
    xml = scene.build_xml(env.task.object, c.timestep, c.solver_iterations, c.ls_iterations,
                          c.max_contacts)
    return {"scene_sha256": hashlib.sha256(xml.encode()).hexdigest()[:16],
            "timestep": c.timestep, "substeps": c.substeps, "solver": "Newton",
            "cone": "pyramidal", "solver_iterations": c.solver_iterations,
            "ls_iterations": c.ls_iterations, "max_contacts": c.max_contacts,
            "contacts": _ncon(env), "render_method": c.render_method}


def _ncon(env) -> int:
    from mujoco import mjx
    d = mjx.make_data(env.mjx_model)
    return int(d._impl.contact.dist.shape[0])


class Record:
    """One benchmark's JSON file, rewritten after every entry (`complete: false` until the
    end), so a benchmark killed by a time limit keeps what it measured."""

    def __init__(self, out_dir, stem: str, **header):
        out_dir = pathlib.Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        self.record = {**header, "env": environment(), "entries": [], "complete": False}
        env = self.record["env"]
        card = re.sub(r"[^A-Za-z0-9]+", "-", env["card"]).strip("-").lower()
        path = out_dir / f"{stem}-{card}-{env['date']}.json"
        n = 1
        while path.exists():  # never overwrite an earlier measurement
            n += 1
            path = out_dir / f"{stem}-{card}-{env['date']}-{n}.json"
        self.path = path

    def add(self, entry: dict, **fields) -> None:
        self.record["entries"].append(entry)
        self.save(**fields)

    def save(self, complete: bool = False, **fields) -> pathlib.Path:
        self.record.update(fields, complete=complete)
        return atomic.write_text(self.path,
                                 json.dumps(self.record, indent=2, sort_keys=True) + "\n")


def timed(fn, *args):
    jax.block_until_ready(fn(*args))  # compile + warm up
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    return out, time.perf_counter() - t0
