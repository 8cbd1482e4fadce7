"""`reboot export RUN_DIR --out ART_DIR`: one lane's networks leave the training process.

Each network becomes a `jax.export` artifact (serialized StableHLO with its parameters
inside, lowered for every platform asked, batch size symbolic), so a robot loop runs the
exact program training evaluated, with jax alone: no flax, no MJX, no config tree.
`manifest.json` says what each artifact reads and returns and what the robot must match
(joint order and ranges, cameras, image size, the action's meaning, the control rate), with
the versions and run identity it came from. The orbax checkpoint stays the source of truth;
this reads it through `rundir.restore`, the path every reader of a run takes.

ART_DIR:
  manifest.json        format, run, versions, robot spec, one entry per artifact
  policy.jaxexport     in-hand policy: obs -> actions in [-1, 1] (deterministic)
  classifier.jaxexport VICE: camera frames -> {"logit", "reward" = log p(goal | frames)}
  reset_multi.jaxexport / reset_single.jaxexport   BC pick-up policies (where the run has
                       them): pick-up obs (with "phase") -> actions in [-1, 1]; the
                       manifest's `reset_robot` and `reset` then say how the robot runs
                       the reset (pick-up observation and action, phase clock, roll)
"""

from __future__ import annotations

import datetime
import hashlib
import json
import math
import pathlib

import jax
import jax.numpy as jnp
from jax import export as jax_export

from harness import atomic, prior as prior_lib, rundir
from harness.provenance import environment

FORMAT = 2  # 2: `reset` says how to run the learned reset on a robot
MANIFEST = "manifest.json"
PLATFORMS = ("cpu", "cuda")


def _spec_entry(v) -> dict:
    return {"shape": [int(d) for d in v.shape], "dtype": str(jnp.dtype(v.dtype))}


def _export(fn, inputs: dict, platforms, params=None) -> jax_export.Exported:
    """`fn(obs)` over a batch of any size: leading dimension symbolic ("b"). With `params`
    (a tree of arrays or shapes), `fn(params, obs)`: the parameters an argument, unbatched,
    so a robot actor swaps in a learner's new ones without compiling anything."""
    b, = jax_export.symbolic_shape("b")
    args = {k: jax.ShapeDtypeStruct((b,) + tuple(v.shape), v.dtype) for k, v in inputs.items()}
    if params is None:
        return jax_export.export(jax.jit(fn), platforms=tuple(platforms))(args)
    spec = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype), params)
    return jax_export.export(jax.jit(fn), platforms=tuple(platforms))(spec, args)


def pick_lane(lanes, seed: int | None, lane: str | None) -> int:
    """The lane index of seed number `seed` (default: the run's first) in arm `lane` (the
    run.lanes label; needed only where several arms share the seed)."""
    seeds = [int(s) for s in lanes.seeds]
    seed = seeds[0] if seed is None else seed
    hits = [i for i, s in enumerate(seeds) if s == seed
            and (lane is None or lanes.label[i] == lane)]
    if not hits:
        labels = sorted(set(lanes.label) - {""})
        raise ValueError(f"--seed {seed}" + (f" --lane {lane!r}" if lane is not None else "")
                         + f": allowed seeds {sorted(set(seeds))}"
                         + (f", lanes {labels}" if labels else ""))
    if len(hits) > 1:
        raise ValueError(f"--seed {seed}: {len(hits)} lanes have it; choose one with --lane "
                         f"(allowed {[lanes.label[i] for i in hits]})")
    return hits[0]


def networks(programs, agent, vice, bc_params: dict | None = None) -> dict:
    """name -> (fn(obs), input specs) of one lane's networks (unbatched states)."""
    obs_spec = programs.obs_spec
    nets = {"policy": (lambda obs: programs.agent.act(agent, obs, jax.random.PRNGKey(0),
                                                      deterministic=True), obs_spec)}
    if programs.vice is not None:
        cams = {k: v for k, v in obs_spec.items() if k != "state"}
        nets["classifier"] = (lambda obs: {"logit": programs.vice.logits(vice, obs),
                                           "reward": programs.vice.reward(vice, obs)}, cams)
    if programs.bc is not None and bc_params is not None:
        bc = programs.bc
        bc_spec = {name: jax.ShapeDtypeStruct(tuple(shape), dtype)
                   for name, shape, dtype in bc.obs_spec}
        for which in ("multi", "single"):
            nets[f"reset_{which}"] = (lambda obs, p=bc_params[which]: bc.act(p, obs), bc_spec)
    return nets


def live_networks(programs, agent, vice) -> dict:
    """name -> (fn(params, obs), input specs, params) of one lane's policy and classifier
    with their parameters an argument (`_export`): what `reboot train --robot` sends its
    actor. The policy's params are {"view": `agent.actor_view`, "key": a PRNG key (uint32
    [2]), "greedy": bool}: sampled actions while training, the deterministic ones when
    greedy; the classifier's are its VICE parameters."""
    from algos.vice.update import VICEState

    obs_spec, rl = programs.obs_spec, programs.agent
    nets = {"policy": (lambda p, obs: rl.act_view(p["view"], obs, p["key"], p["greedy"]),
                       obs_spec, {"view": rl.actor_view(agent),
                                  "key": jax.random.PRNGKey(0), "greedy": jnp.zeros((), bool)})}
    if programs.vice is not None:
        cams = {k: v for k, v in obs_spec.items() if k != "state"}
        v = programs.vice

        def classify(params, obs):
            state = VICEState(params=params, opt_state=(), step=jnp.zeros((), jnp.int32))
            return {"logit": v.logits(state, obs), "reward": v.reward(state, obs)}
        nets["classifier"] = (classify, cams, vice.params)
    return nets


def write(out, nets: dict, platforms, header: dict, log=print) -> pathlib.Path:
    """Lower and serialize `nets` (name -> (fn, inputs) or, parameters an argument,
    (fn, inputs, params)) into ART_DIR `out` with its manifest (`header` + format,
    creation time, versions, one entry per artifact); -> the manifest's path."""
    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    entries = {}
    for name, (fn, inputs, *params) in nets.items():
        exp = _export(fn, inputs, platforms, *params)
        data = bytes(exp.serialize())
        path = atomic.replace_with(out / f"{name}.jaxexport",
                                   lambda tmp, d=data: pathlib.Path(tmp).write_bytes(d))
        entries[name] = {
            "file": path.name, "sha256": hashlib.sha256(data).hexdigest(),
            "inputs": {k: _spec_entry(v) for k, v in inputs.items()},
            "outputs": jax.tree.map(lambda a: {"shape": ["b"] + [int(d) for d in a.shape[1:]],
                                               "dtype": str(a.dtype)},
                                    exp.out_tree.unflatten(exp.out_avals)),
            "platforms": list(exp.platforms),
            "calling_convention_version": exp.calling_convention_version}
        if params:  # the leaves, in the order the wire sends them (jax's flattening)
            entries[name]["params"] = [_spec_entry(x) for x in jax.tree.leaves(params[0])]
        log(f"exported {name}: {len(data) / 1e6:.2f} MB ({', '.join(exp.platforms)})")
    env = environment()
    manifest = {
        "format": FORMAT,
        "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "versions": {k: env[k] for k in ("jax", "mujoco", "mujoco_mjx", "python")},
        **header, "artifacts": entries}
    path = atomic.write_text(out / MANIFEST, json.dumps(manifest, indent=2) + "\n")
    log(f"wrote {path}")
    return path


def export_run(run_dir, out, seed: int | None = None, lane: str | None = None,
               platforms=PLATFORMS, log=print) -> pathlib.Path:
    """Write ART_DIR for one lane of a run's newest checkpoint; -> the manifest's path."""
    bad = [p for p in platforms if p not in PLATFORMS]
    if bad or not platforms:
        raise ValueError(f"--platforms {' '.join(bad)}: allowed {', '.join(PLATFORMS)}")
    out = pathlib.Path(out)
    if (out / "config.yaml").exists() or out.resolve() == pathlib.Path(run_dir).resolve():
        raise ValueError(f"--out {out}: a run directory; the artifacts go to a folder of "
                         "their own")
    run = rundir.restore(run_dir, need="networks")
    i = pick_lane(run.lanes, seed, lane)
    has_bc = (run.compiled.programs.bc is not None
              and (pathlib.Path(run_dir) / rundir.BC_PARAMS).exists())
    return export_lane(run, i, out, platforms,
                       rundir.load_bc_params(run_dir) if has_bc else None, log,
                       source=pathlib.Path(run_dir).resolve())


def export_lane(run: rundir.Restored, i: int, out, platforms=PLATFORMS,
                bc_params: dict | None = None, log=print, source=None,
                nets: dict | None = None) -> pathlib.Path:
    """Write ART_DIR for lane `i` of a restored run; `bc_params` ({"multi", "single"}, for
    a run with learned resets) adds the pick-up policies and what the robot needs to run the
    REBOOT reset (the pick-up's observation and action, its phase clock, the roll);
    `source`: the RUN_DIR, recorded in the manifest; `nets` replace the lane's own by name
    (`live_networks`: the robot learner's actor)."""
    cfg, programs = run.cfg, run.compiled.programs
    robot = programs.env.robot_spec()
    if robot["privileged"]:
        raise ValueError("env.privileged=true: the policy reads the object's simulated pose, "
                         "which a robot does not observe; export a run without it")
    at = lambda tree: jax.tree.map(lambda x: x[i], tree)
    has_bc = programs.bc is not None and bc_params is not None
    nets = {**networks(programs, at(run.carry.agent), at(run.carry.vice),
                       bc_params if has_bc else None), **(nets or {})}
    rows = [r for r in run.rows if int(r.get("seed", -1)) == int(run.lanes.seeds[i])
            and r.get("lane", "") == run.lanes.label[i]]
    header = {
        "run": {"run_dir": None if source is None else str(source), "run_id": cfg.run_id,
                "task": cfg.task, "seed": int(run.lanes.seeds[i]),
                "lane": run.lanes.label[i], "chunk": run.chunk,
                "env_step": rows[-1]["env_step"] if rows else None,
                "success": rows[-1]["success"] if rows else None},
        "robot": robot, "reset_robot": None, "reset": None,
        "reward": cfg.run.reward, "episode_length": cfg.run.episode_length,
        # what `reboot logs to-buffer` needs to make the robot's episodes prior data that
        # `reboot train --prior` reads: the run's config and the buffer file's format
        "run_meta": json.loads(json.dumps(rundir.meta(cfg, (), None, None))),
        "prior_format": {"version": prior_lib.FORMAT_VERSION,
                         "object_field": prior_lib.OBJECT_FIELD,
                         "object_size": prior_lib.OBJECT_SIZE}}
    if has_bc:
        pickup = _pickup_robot_spec(cfg)
        if pickup["privileged"]:
            raise ValueError("the run's pick-up policies read the object's simulated pose "
                             "(a state-only run); a robot needs a run with run.pixels=true")
        header["reset_robot"], header["reset"] = pickup, reset_spec(cfg, programs.env)
    return write(out, nets, platforms, header, log)


def reset_spec(cfg, inhand_env) -> dict:
    """What a robot loop needs to run appendix F's reset as training did: which BC policy
    (p_multi), the pick-up's length and phase clock, and the scripted roll's schedule."""
    from harness.loop.resets import ROLL_FRACTION

    r = cfg.reset
    return {"p_multi": r.p_multi, "pickup_steps": r.pickup_steps, "roll_steps": r.roll_steps,
            "roll_moving_steps": max(1, int(round(ROLL_FRACTION * r.roll_steps))),
            "wrist_goal": [0.0, 0.0, float(inhand_env.config.palm_height), math.pi],
            "phase": pickup_phase(), "demos": demo_format(inhand_env.task.object)}


def pickup_phase() -> dict:
    """The BC pick-up policy's clock (envs.demos.phase_features) as plain numbers."""
    from envs import demos
    return {"horizon": float(demos.PHASE_HORIZON), "freqs": int(demos.PHASE_FREQS)}


def demo_format(obj: str) -> dict:
    """What `reboot logs to-buffer` needs to write BC demos envs.demos.load reads without
    importing envs: the format version and the object's name and id."""
    from envs import demos, scene
    return {"version": int(demos.FORMAT_VERSION), "object": obj,
            "object_id": scene.OBJECTS.index(obj)}


def pickup_robot_spec(obj: str, overrides: dict) -> dict:
    """The pick-up env's robot spec (the `state` layout, action mode and scaling, joint and
    target ranges, cameras, rate): the one source of the manifest's `reset_robot` and of
    what `reboot record` records demos against. `overrides`: resets.pickup_overrides'."""
    import envs
    return envs.make(f"pickup_{obj}", **overrides).robot_spec()


def _pickup_robot_spec(cfg) -> dict:
    import envs
    from harness.loop.resets import pickup_overrides

    return pickup_robot_spec(envs.TASK_SPECS[cfg.task].object, pickup_overrides(cfg))
