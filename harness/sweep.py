"""`reboot sweep NAME --out DIR`: one of `sweeps.SPECS` run to the end in one process.

Runs go in dependency order (a run's `prior` and `finetune_from` runs first), one RUN_DIR
per run under DIR, so a sweep stopped anywhere resumes: finished runs return their rows,
the unfinished one resumes from its checkpoint. One process matters on a GPU: runs with
equal configs reuse compiled programs (`lanes.compiled` is cached), jobs started side by
side on one card time-slice rather than overlap, and runs with equal configs are fused into
one program as extra vmapped lanes (`_fuse`): prior-data runs that differ only in their
prior data (figure 9's prior tasks, figure 10's buffer sizes) as prior groups, a
from-scratch run as their scratch lanes.
DIR/results.jsonl (and .parquet) holds every run's rows with a `run` column, the input of
the figure notebooks.
"""

from __future__ import annotations

import pathlib
from typing import Callable, NamedTuple

import yaml

import sweeps
from harness import config as config_lib
from harness.config import TrainConfig


# how a sweep's runs are placed: "local", one after another on jax's default device;
# "devices", the same order with each run's lanes split over every local device
# (harness/engines/devices.py), so 2, 4 or 8 GPUs of one host run one program a run; "ray", one
# Ray task a run (a GPU each where the cluster has them), after the runs it reads
# (harness/engines/ray_cluster.py)
ENGINES = ("local", "devices", "ray")


class Step(NamedTuple):
    name: str
    cfg: TrainConfig
    out: pathlib.Path
    # with run.prior_groups > 1: one tuple of paths, and one count, per fused run
    priors: tuple
    init_transitions: int | None | tuple
    finetune_from: pathlib.Path | None
    scratch_run: str | None = None  # a from-scratch run fused in as this run's scratch lanes
    group_runs: tuple[str, ...] = ()  # the fused prior-data runs, prior group g's name at g

    def reads(self) -> set:
        """The RUN_DIRs this step reads (its prior runs, its fine-tuning source)."""
        flat = [p for g in self.priors for p in (g if isinstance(g, tuple) else (g,))]
        return set(flat) | ({self.finetune_from} if self.finetune_from else set())


def order(runs: dict, only=None) -> list[str]:
    """Run names with every run after the runs it reads; `only` keeps those runs and what
    they depend on. Raises on unknown names and on cycles."""
    def deps(name):
        r = runs[name]
        return list(r.get("prior", [])) + ([r["finetune_from"]] if r.get("finetune_from")
                                           else [])

    for name in list(only or []) + [d for n in runs for d in deps(n)]:
        if name not in runs:
            raise ValueError(f"run={name!r} is not in the sweep; allowed: {', '.join(runs)}")
    done, visiting, out = set(), set(), []

    def visit(name):
        if name in done:
            return
        if name in visiting:
            raise ValueError(f"run={name!r}: its prior/finetune_from references form a cycle")
        visiting.add(name)
        for d in deps(name):
            visit(d)
        visiting.discard(name)
        done.add(name)
        out.append(name)

    for name in (only or runs):
        visit(name)
    return out


def plan(spec: dict, out, preset: str = "small", seeds: int | None = None,
         sets: dict | None = None, only=None, init_transitions: int | None = None,
         fuse: bool = True) -> list[Step]:
    """-> validated Steps (every config is built before anything runs). `sets` apply to
    every run after the spec's own; `seeds` overrides every run's seed count and
    `init_transitions` every prior-data run's (smaller presets store fewer than 60K).
    `fuse`: see `_fuse`."""
    out = pathlib.Path(out)
    runs, steps, built = spec["runs"], [], {}
    for name in order(runs, only):
        r = runs[name]
        pairs = {**r.get("set", {}), **(sets or {})}
        if seeds is not None:
            pairs["run.seeds"] = seeds
        elif "seeds" in r:
            pairs["run.seeds"] = r["seeds"]
        cfg = built[name] = config_lib.build(preset, r["task"], pairs)
        if init_transitions is not None and r.get("prior"):
            r = {**r, "init_transitions": init_transitions}
        n, most = r.get("init_transitions"), sum(_most_transitions(built[p])
                                                 for p in r.get("prior", []))
        if n is not None and n > most:  # found now, not after the prior runs trained
            raise ValueError(f"run {name!r}: init_transitions={n:,}; allowed: at most "
                             f"{most:,} (what its prior runs can store at preset {preset!r}: "
                             "seeds x min(total_env_steps, online_capacity))")
        cap = cfg.run.prior_capacity
        if n is not None and cap and cap < n + 1:  # each drawn transition keeps its next frame
            raise ValueError(f"run {name!r}: run.prior_capacity={cap:,} cannot hold "
                             f"init_transitions={n:,} (at least {n + 1:,} slots, up to "
                             f"{2 * n:,}); allowed: 0 (sized to the data) or >= {2 * n:,}")
        ft = r.get("finetune_from")
        steps.append(Step(name, cfg, out / name, tuple(out / p for p in r.get("prior", [])),
                          r.get("init_transitions"), out / ft if ft else None))
    return _fuse(steps, runs) if fuse else steps


def _fuse(steps: list[Step], runs: dict) -> list[Step]:
    """Runs of one config become one vmapped program in one RUN_DIR, each run's rows
    relabelled with its own name: prior-data runs that differ only in their prior data
    (figure 9's pose_b_from_*) become `run.prior_groups` (`_fuse_groups`), and a
    from-scratch run whose config equals a prior-data run's (figure 5's pose_b_scratch and
    pose_b_reboot) becomes its `run.scratch_seeds` lanes. Runs that others read take no
    part (their saved buffers are later runs' prior data)."""
    read = {d for r in runs.values() for d in list(r.get("prior", []))
            + ([r["finetune_from"]] if r.get("finetune_from") else [])}
    steps = _fuse_groups(steps, read)
    fused, out = {}, []
    for s in steps:
        # a run others read keeps only its own lanes: its buffers become their prior data
        if (s.priors and s.finetune_from is None and not s.cfg.run.scratch_seeds
                and s.name not in read):
            for x in steps:
                if (x.name not in read and x.name not in fused.values() and not x.priors
                        and x.finetune_from is None and x.cfg == _member_cfg(s.cfg)):
                    fused[s.name] = x.name
                    s = s._replace(cfg=config_lib.override(
                        s.cfg, {"run.scratch_seeds": x.cfg.run.seeds}), scratch_run=x.name)
                    break
        out.append(s)
    return [s for s in out if s.name not in fused.values()]


def _fuse_groups(steps: list[Step], read: set) -> list[Step]:
    """Prior-data runs with equal configs, none read by another run nor fine-tuned -> one
    step with a prior group per run (in plan order), where its last member was: every
    member's prior runs come before it."""
    def fusable(s):
        return bool(s.priors) and s.finetune_from is None and s.name not in read

    members: dict[str, list[Step]] = {}
    for s in steps:
        if fusable(s):
            members.setdefault(s.cfg.run_id, []).append(s)
    out = []
    for s in steps:
        group = members.get(s.cfg.run_id) if fusable(s) else None
        if not group or len(group) == 1:
            out.append(s)
        elif s is group[-1]:
            first = group[0]
            cap = first.cfg.run.prior_capacity
            # each group's rows fit the capacity a member run has: the ring holds them all
            out.append(first._replace(
                cfg=config_lib.override(first.cfg, {"run.prior_groups": len(group),
                                                    "run.prior_capacity": cap * len(group)}),
                priors=tuple(tuple(g.priors) for g in group),
                init_transitions=tuple(g.init_transitions for g in group),
                group_runs=tuple(g.name for g in group)))
    return out


def _member_cfg(cfg: TrainConfig) -> TrainConfig:
    """A fused step's config -> the config each of its prior-group runs has."""
    G = cfg.run.prior_groups
    return cfg if G == 1 else config_lib.override(cfg, {
        "run.prior_groups": 1, "run.prior_capacity": cfg.run.prior_capacity // G})


def _most_transitions(cfg: TrainConfig) -> int:
    r = cfg.run
    return config_lib.lane_count(cfg) * (min(r.total_env_steps, r.online_capacity) - 1)


def devices_for(engine: str, steps: list[Step]) -> int | None:
    """The device count each run's lanes split over (None: jax's default device), checked
    for every run before any starts."""
    if engine not in ENGINES:
        raise ValueError(f"--engine {engine!r}: allowed {', '.join(ENGINES)}")
    if engine in ("local", "ray"):
        return None
    import jax
    n = len(jax.local_devices())
    for s in steps:
        lanes = config_lib.lane_count(s.cfg)
        if lanes % n:
            raise ValueError(f"--engine devices: run {s.name!r} has {lanes} lanes, which do "
                             f"not split over this host's {n} devices; allowed --seeds (and "
                             f"run.lanes arms) giving a multiple of {n}")
    return n


def run(name: str, out, preset: str = "small", seeds: int | None = None,
        sets: dict | None = None, only=None, init_transitions: int | None = None,
        fuse: bool = True, train_fn: Callable | None = None, log=print,
        engine: str = "local", ray_address: str | None = None) -> list[dict]:
    """Run (or resume) sweep `name` under `out` -> all rows, each with its `run` name.
    `engine`: see ENGINES; `ray_address`: the Ray cluster to use (None: a local one)."""
    from harness import rundir, train as train_lib

    train_fn = train_fn or train_lib.train
    spec = sweeps.load(name)
    steps = plan(spec, out, preset, seeds, sets, only, init_transitions, fuse)
    devices = devices_for(engine, steps)
    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    meta = {"sweep": name, "preset": preset, "seeds": seeds, "set": dict(sets or {}),
            "init_transitions": init_transitions,
            "fuse": "prior groups and scratch lanes" if fuse else False}
    path = out / "sweep.yaml"
    if path.exists() and (old := yaml.safe_load(path.read_text())) != meta:
        raise ValueError(f"{out} holds sweep {old.get('sweep')!r} with other arguments "
                         f"({old}); choose a new --out")
    path.write_text(yaml.safe_dump(meta, sort_keys=True))
    done: dict[str, list] = {}

    def finished(step: Step, rows: list) -> None:  # rows so far, in plan order
        done[step.name] = rows
        rundir.write_results(out, [r for s in steps for r in done.get(s.name, [])],
                             columns=None)

    def announce(i: int, s: Step) -> None:
        both = (f" + {', '.join(s.group_runs[1:])} as prior groups" if s.group_runs else "")
        both += f" + {s.scratch_run} as its scratch lanes" if s.scratch_run else ""
        log(f"sweep {name}: run {i + 1}/{len(steps)} {s.name}{both} ({s.cfg.task}) -> {s.out}")

    if engine == "ray":  # every run is handed to Ray at once; Ray orders them
        from harness.engines import ray_cluster
        for i, s in enumerate(steps):
            announce(i, s)
        ray_cluster.run_steps(steps, train_fn, finished, address=ray_address, log=log)
    else:
        for i, s in enumerate(steps):
            announce(i, s)  # just before the run it names
            finished(s, run_step(s, train_fn, log, devices))
    return [r for s in steps for r in done[s.name]]


def run_step(s: Step, train_fn: Callable, log=print, devices=None) -> list[dict]:
    """Train (or resume) one step -> its rows, each with its `run` name (a fused run's
    lanes under that run's own name, prior groups' arms 'prior' again) and task."""
    got = train_fn(s.cfg, s.out, priors=s.priors, init_transitions=s.init_transitions,
                   finetune_from=s.finetune_from, log=log,
                   **({} if devices is None else {"devices": devices}))
    rows = []
    for r in got:
        w = _whose(s, r.get("arm", ""))
        rows.append({"run": w["run"], "task": s.cfg.task, **r, **w})
    return rows


def _whose(s: Step, arm: str) -> dict:
    """A fused step's row -> its `run` (and a prior group's `arm` without its number)."""
    from harness.lanes import arm_base

    base, label = arm_base(arm), arm[len(arm_base(arm)):]
    if s.scratch_run and base == "scratch":
        return {"run": s.scratch_run}
    if s.group_runs and base.startswith("prior/"):
        return {"run": s.group_runs[int(base.split("/")[1])], "arm": "prior" + label}
    return {"run": s.name}


def depends_on(s: Step, steps: list[Step]) -> list[Step]:
    """The steps whose RUN_DIRs `s` reads (its prior runs, its fine-tuning source)."""
    reads = s.reads()
    return [x for x in steps if x.out in reads]
