"""`reboot train`: one run directory, K seeds vmapped, resumable.

RUN_DIR's files: harness/rundir.py.

Schedule: `start_steps / (episode_length * envs_per_seed)` warm-up iterations of random
actions (rounded up), then iterations. Chunk k ends once every seed has taken
(k + 1) * eval_every env steps (capped at total_env_steps) with evaluation, results rows and
a checkpoint. Episodes cut short by a drop take fewer steps, so seeds get there after
different numbers of episodes; one that arrives first sits the remaining iterations out. A
row's `env_step` is the seed's own count: at the mark or less than one iteration (one
episode per env) past it. With `run.auto_reset` an iteration is exactly
episode_length x envs_per_seed env steps, so every seed reaches each mark together.
"""

from __future__ import annotations

import pathlib
import sys
import time
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import yaml

from envs import batching
from harness import atomic, checkpoint, lanes as lanes_lib, prior as prior_lib, rundir
from harness.engines import devices as placement
from harness.config import TrainConfig, lane_count
from harness.lanes import Compiled, arm_names, compiled, eval_keys, initial_carry
from harness.rundir import RunError, write_results
from harness.loop.iteration import TASK_IDS, Carry
from harness.loop.transitions import FAULTS

ROBOT_STEPS_PER_HOUR = 36_000  # 10 Hz


def load_goals(cfg: TrainConfig, out: pathlib.Path) -> dict:
    """The goal images (appendix E): RUN_DIR/goals.npz, collected once."""
    path = out / "goals.npz"
    if path.exists():
        with rundir.reading(path), np.load(path) as f:
            return {k: f[k] for k in ("overhead", "palm")}
    from envs import goals
    g = goals.collect(cfg.task, cfg.run.goal_images, cfg.run.image_size, seed=cfg.run.seed,
                      render_method=cfg.env_config.render_method,
                      finger_scale=cfg.run.goal_finger_scale)
    atomic.replace_with(path, lambda tmp: np.savez_compressed(tmp, **g))
    return {k: g[k] for k in ("overhead", "palm")}


def load_resets(cfg: TrainConfig, out: pathlib.Path, log, demos=None) -> dict:
    """BC reset policies (Algorithm 1, line 3): RUN_DIR/demos.npz (the `--demos` file
    copied there, else the scripted expert's, collected once), one policy on every object's
    demos and one on this object's (the same data when the demos hold one object), trained
    once into RUN_DIR/bc_params.msgpack. {} for the oracle reset. `demos`: a DEMO_FILE
    `check_demos` passed."""
    if cfg.reset.oracle:
        return {}
    if demos is not None and not (out / "demos.npz").exists():
        import shutil
        atomic.replace_with(out / "demos.npz", lambda tmp: shutil.copyfile(demos, tmp))
        log(f"{out / 'demos.npz'}: the BC resets train from {demos}")
    from envs import demos as demos_lib
    from harness.loop.resets import pickup_overrides
    from harness.loop.resets import prepare_bc

    saved = out / rundir.BC_PARAMS
    if saved.exists():  # trained once per run: a resumed run and `reboot export` read these
        params = rundir.load_bc_params(out)
        multi, single = params["multi"], params["single"]
    else:
        path = out / "demos.npz"
        if path.exists():
            demos = demos_lib.load(path)
        else:
            kw = pickup_overrides(cfg)
            log(f"collecting scripted pick-up demos {dict(cfg.reset.demos)} ...")
            demos = demos_lib.collect(dict(cfg.reset.demos), pixels=kw["pixels"],
                                      image_size=kw["image_size"], seed=cfg.run.seed, batch=64)
            atomic.replace_with(path, lambda tmp: demos_lib.save(tmp, demos))
        log("training the BC pick-up policies (a minute or more on a CPU) ...")
        _, multi, single = prepare_bc(demos, envs_object(cfg.task), cfg.reset.bc,
                                      jax.random.PRNGKey(cfg.run.seed + 7919))
        rundir.save_bc_params(out, {"multi": multi, "single": single})
    p = cfg.reset.p_multi
    return {"multi": multi, "single": single,
            "weights": jnp.asarray([p, 1.0 - p, 0.0], jnp.float32)}


def check_demos(cfg: TrainConfig, path, out: pathlib.Path) -> pathlib.Path:
    """`--demos DEMO_FILE` (or a DEMO_DIR holding demos.npz): recorded demos train the BC
    resets instead of the scripted expert's, if the pick-up env they were recorded in
    observes what this run's does. -> the file; RunError (one line naming the field)."""
    from envs import demos as demos_lib
    from harness.loop.resets import pickup_overrides

    path = pathlib.Path(path)
    path = path / "demos.npz" if path.is_dir() else path
    if cfg.reset.oracle:
        raise RunError("--demos: reset.oracle=true places the object by oracle and trains no "
                       "BC reset; add --set reset.oracle=false")
    if not path.is_file():
        raise RunError(f"--demos {path}: no such file (a demos.npz of `reboot record`)")
    try:
        demos = demos_lib.load(path)
    except (ValueError, OSError, KeyError) as e:
        raise RunError(f"--demos {path}: not a demo file ({e})") from None
    meta, want = demos["meta"], pickup_overrides(cfg)
    for field, where in (("pixels", "run.pixels"), ("image_size", "run.image_size"),
                         ("privileged", "run.pixels")):
        if meta.get(field) != want[field]:
            raise RunError(f"--demos {path}: {field}={meta.get(field)!r}, this run's pick-up "
                           f"env has {want[field]!r} ({where}); record demos for it")
    obj = envs_object(cfg.task)
    if obj not in demos["objects"]:
        raise RunError(f"--demos {path}: object: it holds demos of "
                       f"{', '.join(sorted(demos['objects']))}; task {cfg.task} needs the "
                       f"{obj}'s")
    have = out / "demos.npz"
    if have.exists() and have.read_bytes() != path.read_bytes():
        raise RunError(f"--demos {path}: {have} holds other demos (the run trained its resets "
                       "from those); start a new RUN_DIR")
    return path


def envs_object(task: str) -> str:
    import envs
    return envs.TASK_SPECS[task].object


def prior_groups(cfg, priors, init_transitions) -> list[tuple[list, int | None]]:
    """-> [(prior RUN_DIRs, init_transitions)] per prior group: one group of `priors` and
    `init_transitions` as given, or with run.prior_groups=G > 1 (a sweep's fused runs) G
    groups, `priors` a list of G lists and `init_transitions` a list of G."""
    G = cfg.run.prior_groups
    if G == 1:
        return [([pathlib.Path(p) for p in priors], init_transitions)] if priors else []
    n = init_transitions if isinstance(init_transitions, (list, tuple)) else None
    if (not isinstance(priors, (list, tuple)) or len(priors) != G or n is None
            or len(n) != G or not all(isinstance(g, (list, tuple)) and g for g in priors)):
        raise RunError(f"run.prior_groups={G}: allowed only with {G} groups of --prior runs "
                       f"and {G} init_transitions, as `reboot sweep` fuses runs; allowed for "
                       "one --prior group: 1")
    return [([pathlib.Path(p) for p in g], k) for g, k in zip(priors, n)]


def load_priors(cfg, priors, init_transitions):
    """The `--prior` runs' buffers as one prior ring (None without them), each checked
    against this run (finished, same observations, action mode and reward kind); with
    run.prior_groups > 1, each group's (`prior_groups`) side by side, its rows marked
    with the group's `source`."""
    groups = prior_groups(cfg, priors, init_transitions)
    if not groups:
        return None
    return prior_lib.build_groups([(_sources(cfg, paths), n) for paths, n in groups],
                                  seed=cfg.run.seed, capacity=cfg.run.prior_capacity)


def _sources(cfg, priors) -> list[dict]:
    """The prior runs' buffers, checked against this run."""
    paths, tids = [], []
    for run in priors:
        run = pathlib.Path(run)
        files = sorted(run.glob("buffer-seed*.npz"))
        if not (run / "config.yaml").exists() or not files or not (run / "DONE").exists():
            raise RunError(f"--prior {run}: not a finished run directory (needs config.yaml, "
                           "DONE and buffer-seed*.npz)")
        meta = rundir.read_meta(run)
        src = rundir.load_config(run)
        src_run = src.run
        if src_run.image_size != cfg.run.image_size or src_run.pixels != cfg.run.pixels:
            raise RunError(f"--prior {run}: observations differ (pixels/image_size "
                           f"{src_run.pixels}/{src_run.image_size}, this run "
                           f"{cfg.run.pixels}/{cfg.run.image_size})")
        mode, ours = src.env_config.action_mode, cfg.env_config.action_mode
        if mode != ours:
            raise RunError(f"--prior {run}: its actions are env.action_mode={mode!r}, this "
                           f"run's {ours!r}; an action means another thing in each mode")
        if src_run.reward != cfg.run.reward:
            raise RunError(f"--prior {run}: its rewards are run.reward={src_run.reward!r}, "
                           f"this run's {cfg.run.reward!r}; prior data must carry rewards of "
                           "the same kind")
        paths += files
        tids += [TASK_IDS[meta["config"]["task"]]] * len(files)
    sources = []
    for path, tid in zip(paths, tids):
        with rundir.reading(path):
            sources += prior_lib.load_sources([path], [tid])
    return sources


def _finetune(carry: Carry, source: pathlib.Path) -> Carry:
    """Load actor and critics (and their targets) from a finished run; fresh optimisers.
    The source's carry is read in its own config's shapes (its buffers, envs a seed or
    auto-reset may differ from this run's); the networks must match."""
    src = rundir.restore(source, need="networks")
    n_src, n = len(src.lanes.seeds), int(carry.key.shape[0])
    if n_src != n:
        raise RunError(f"--finetune-from {source}: it has {n_src} seeds, this run {n}; "
                       "fine-tuning loads each seed's networks, so the counts must match")
    src = src.carry
    shapes = lambda t: jax.tree.map(lambda x: (tuple(x.shape), str(x.dtype)), t)
    for name in ("critic_params", "actor_params"):
        if shapes(getattr(src.agent, name)) != shapes(getattr(carry.agent, name)):
            raise RunError(f"--finetune-from {source}: its {name} differ in shape from this "
                           "run's (another agent config); fine-tune from a run of the same "
                           "networks")
    agent = carry.agent.replace(critic_params=src.agent.critic_params,
                                target_critic_params=src.agent.target_critic_params,
                                actor_params=src.agent.actor_params)
    return carry.replace(agent=agent)


class ProgressBar:
    """The default `progress` of `train`: one status line (steps/s, success, ETA) on
    stderr, so stdout stays parseable."""

    def __init__(self, stream=sys.stderr):
        self.stream, self.total, self.first, self.t0 = stream, 1, 0, time.perf_counter()
        self.success = float("nan")

    def __call__(self, event: str, info: dict) -> None:
        if event == "start":  # a resumed run's rate counts anew
            self.total, self.first = info["total_env_steps"], info["env_steps"]
            self.t0 = time.perf_counter()
        elif event == "iteration":
            self.update(info["env_steps"])
        elif event == "chunk":
            self.update(info["env_steps"], info["success"])
        elif event == "end":
            print(file=self.stream)

    def update(self, done: int, success: float | None = None, extra: str = ""):
        """`success` from the latest evaluation; None keeps the last one shown."""
        self.success = self.success if success is None else success
        dt = time.perf_counter() - self.t0
        rate = (done - self.first) / dt if dt > 0 else 0.0
        # seeds stop at a mark or less than one episode past it: the mean may pass the total
        eta = max(self.total - done, 0) / rate if rate > 0 else float("inf")
        bar = "#" * int(30 * min(done, self.total) / self.total)
        shown = "-" if np.isnan(self.success) else f"{self.success:.2f}"
        speed = f"{rate:,.0f}" if rate >= 10 else f"{rate:.2g}"  # a CPU smoke run: 0.3, not 0
        print(f"\r[{bar:<30}] {done:,}/{self.total:,} env steps  {speed} steps/s  "
              f"success {shown}  ETA {eta:,.0f} s {extra}", end="", file=self.stream,
              flush=True)


class Setup(NamedTuple):
    """What a run needs before its first iteration, each read back from RUN_DIR when the
    run resumes: the compiled programs, the prior ring (an empty one without prior data),
    the goal images ({} unless VICE) and the BC reset policies ({} for the oracle)."""
    c: Compiled
    prior: Any
    goals: dict
    resets: dict


def prepare(cfg: TrainConfig, out: pathlib.Path, meta: dict, resume: bool, priors=(),
            init_transitions: int | None = None, demos=None, log=print) -> Setup:
    """The set-up `train` and the robot learner share, after `rundir.check` said whether
    `out` resumes. The prior data and a `demos` file are checked (and the prior ring, whose
    shape is static, built) before anything is written, so a bad --prior,
    --init-transitions or --demos leaves no half-made RUN_DIR."""
    prior_state = load_priors(cfg, priors, init_transitions)
    demo_file = None if demos is None else check_demos(cfg, demos, out)
    out.mkdir(parents=True, exist_ok=True)
    if not resume:
        atomic.write_text(out / "config.yaml", yaml.safe_dump(meta, sort_keys=True))
    goals = load_goals(cfg, out) if cfg.run.reward == "vice" else {}
    cap = (int(prior_state.valid.shape[1]) if prior_state is not None
           else max(cfg.run.prior_capacity, 4))
    c = compiled(cfg, cap)
    return Setup(c, c.programs.prior.init() if prior_state is None else prior_state,
                 {k: jnp.asarray(v) for k, v in goals.items()},
                 load_resets(cfg, out, log, demo_file))


def train(cfg: TrainConfig, out, priors=(), init_transitions: int | None = None,
          finetune_from=None, log=print, max_chunks: int | None = None,
          progress: Callable[[str, dict], None] | None = None,
          devices=None, demos=None) -> list[dict]:
    """Run (or resume) to the end; -> results rows. `max_chunks` stops early (tests).
    `demos`: a DEMO_FILE that trains the BC resets (`check_demos`), copied into
    RUN_DIR/demos.npz where `load_resets`, a resumed run, reads it.
    `devices` (jax devices, or a count of this host's): the lanes split over them
    (harness/engines/devices.py); None: jax's default device.

    `progress(event, info)` (default: a `ProgressBar`), as Brax's `progress_fn`, is told
    where the run is, each event before the work it names unless it says otherwise:
      start       {total_env_steps, env_steps (mean over seeds, a resumed run's so far),
                   chunk (the first to run)}
      iteration   {chunk, env_steps} after an iteration is queued (the steps of the one
                   before it: reading them waits only for work already done)
      evaluate    {chunk}                  checkpoint  {chunk}
      chunk       {chunk, env_steps, success, rows (this chunk's)} after its checkpoint
      buffers     {}  the prior-data buffers being saved, then DONE
      end         {}
    """
    out = pathlib.Path(out)
    groups = prior_groups(cfg, priors, init_transitions)
    if groups and cfg.run.prior_groups > 1 and finetune_from is not None:
        raise RunError(f"run.prior_groups={cfg.run.prior_groups}: not with --finetune-from")
    # one group: a flat list of paths, as before; several: a list of paths per group
    priors = ([p for g, _ in groups for p in g] if cfg.run.prior_groups == 1
              else [g for g, _ in groups])
    if finetune_from is not None and not (pathlib.Path(finetune_from) / "DONE").exists():
        raise RunError(f"--finetune-from {finetune_from}: not a finished run directory")
    if cfg.run.scratch_seeds and (not priors or finetune_from is not None):
        raise RunError(f"run.scratch_seeds={cfg.run.scratch_seeds}: allowed only with --prior "
                       "(the from-scratch arm of a buffer-initialisation run), not with "
                       "--finetune-from")
    place = (placement.single() if devices is None
             else placement.over(devices, lane_count(cfg)))
    meta = rundir.meta(cfg, priors, init_transitions, finetune_from)
    resume = rundir.check(out, meta)
    n_chunks = -(-cfg.run.total_env_steps // cfg.run.eval_every)  # evaluations of the run
    if resume and (out / "DONE").exists():
        rows = rundir.read_results(out)
        if not rows:
            raise RunError(f"{out}: finished (DONE) but its results.jsonl is missing or "
                           "empty")
        lack = rundir.missing_rows(rows, n_chunks, lane_count(cfg))
        if lack:
            raise RunError(f"{out}: finished (DONE) but its results.jsonl holds {lack}")
        log(f"{out}: run {cfg.run_id} already finished")
        return rows
    setup = prepare(cfg, out, meta, resume, priors, init_transitions, demos, log)
    r, c = cfg.run, setup.c
    programs = c.programs
    prior_state, goals, resets = (place.shared(x) for x in (setup.prior, setup.goals,
                                                              setup.resets))

    ln = lanes_lib.of(cfg, programs)
    ln = ln._replace(keys=place.lanes(ln.keys), prior_group=place.lanes(ln.prior_group),
                     hp=None if ln.hp is None else place.lanes(ln.hp))
    n_seeds = len(ln.seeds)  # lanes: seeds (+ scratch seeds) of every run.lanes arm
    if batching.max_batch(n_seeds * r.eval_episodes) < n_seeds * r.eval_episodes:
        log(f"warning: {n_seeds} seeds x {r.eval_episodes} evaluation episodes vmap more "
            f"than {batching.CPU_MAX_BATCH} envs on a CPU whose jax thread pool was made "
            f"before `import envs` with fewer than {batching.CPU_POOL_MIN} threads, where "
            "jaxlib 0.10 can hang (envs/batching.py); import envs first, or set "
            f"PJRT_NPROC={batching.CPU_POOL_MIN} before starting Python")
    seeds, keys, use_prior = ln.seeds, ln.keys, ln.prior_group
    arms = arm_names(r.seeds, r.scratch_seeds, bool(priors), finetune_from is not None,
                     ln.label, r.prior_groups)
    like = place.lanes(initial_carry(c, cfg, ln))
    iteration, evaluate = c.iteration, c.evaluate

    L = r.episode_length
    per_iter = L * r.envs_per_seed  # env steps an iteration takes at most
    warm_eps = -(-r.start_steps // per_iter)  # all in chunk 0 (start_steps <= eval_every)
    if resume and checkpoint.latest(out) is not None:
        chunk, carry, rows = checkpoint.restore(out, like)
        carry = place.lanes(jax.tree.map(jnp.asarray, carry))
        log(f"{out}: resuming run {cfg.run_id} after chunk {chunk}")
        start = chunk + 1
    else:
        carry, rows, start = like, [], 0
        if finetune_from is not None:
            carry = place.lanes(_finetune(carry, pathlib.Path(finetune_from)))
    progress = ProgressBar() if progress is None else progress
    progress("start", {"total_env_steps": r.total_env_steps, "chunk": start,
                       "env_steps": int(np.mean(np.asarray(carry.env_steps)))})
    if start < n_chunks and (max_chunks is None or max_chunks > 0):
        took = "minutes" if jax.default_backend() == "cpu" else "about a minute"
        log(f"compiling the training iteration for {n_seeds} lane(s) ({took}; "
            "JAX_COMPILATION_CACHE_DIR keeps it for the next start) ...")
    t_start = time.perf_counter()
    for chunk in range(start, n_chunks):
        if max_chunks is not None and chunk - start >= max_chunks:
            break
        # every seed runs episodes until it has taken `target` env steps; one that gets
        # there first sits out (carry unchanged) until the others have too
        target = min((chunk + 1) * r.eval_every, r.total_env_steps)
        until = place.lanes(jnp.full((n_seeds,), target, jnp.int32))
        metrics, queued, e = {}, None, 0
        faults = {k: jnp.zeros((n_seeds,), jnp.float32) for k in FAULTS}  # this chunk's
        while (behind := target - int(np.min(np.asarray(carry.env_steps)))) > 0:
            # as many episodes as the seed furthest behind needs if none drops, queued
            # without waiting; then look again
            for _ in range(-(-behind // per_iter)):
                learn = chunk > 0 or e >= warm_eps
                carry, m = iteration(carry, prior_state, goals, jnp.asarray(learn), resets,
                                     use_prior, until)
                e += 1
                faults = {k: faults[k] + m[k] for k in FAULTS}
                if learn:  # each seed keeps the metrics of the last episode it ran
                    metrics = m if not metrics else jax.tree.map(
                        lambda new, old: jnp.where(m["active"], new, old), m, metrics)
                # the bar shows the episode before the one just queued, so reading its
                # step count waits only for work already done and the device queue stays
                # full (a copy: the next iteration donates the carry, deleting its arrays)
                if queued is not None:
                    progress("iteration", {"chunk": chunk,
                                           "env_steps": int(np.mean(np.asarray(queued)))})
                queued = jnp.copy(carry.env_steps)
        progress("evaluate", {"chunk": chunk})
        ev = evaluate(carry.agent, carry.vice, eval_keys(keys, chunk), resets)
        ev = jax.tree.map(np.asarray, ev)
        env_steps = np.asarray(carry.env_steps)
        robot = np.asarray(carry.robot_steps) / ROBOT_STEPS_PER_HOUR
        for i in range(n_seeds):
            rows.append({
                "run_id": cfg.run_id, "seed": int(seeds[i]), "arm": arms[i],
                "lane": ln.label[i], "chunk": chunk,
                "env_step": int(env_steps[i]), "robot_hours": float(robot[i]),
                "success": float(ev["success"][i]), "return": float(ev["return"][i]),
                **{k: float(ev[k][i]) for k in ("success_steps", "drop_rate", "final_error")},
                "vice_accuracy": float(np.asarray(metrics["vice_accuracy"])[i])
                if "vice_accuracy" in metrics else None,
                "vice_reward": float(ev["vice_reward"][i]) if "vice_reward" in ev else None,
                "episodes": int(np.asarray(carry.episodes)[i]),
                **{k: int(np.asarray(faults[k])[i]) for k in FAULTS},
                "wall_s": time.perf_counter() - t_start})
        write_results(out, rows)
        progress("checkpoint", {"chunk": chunk})
        checkpoint.save(out, chunk, carry, rows)
        progress("chunk", {"chunk": chunk, "env_steps": int(np.mean(env_steps)),
                           "success": float(np.mean(ev["success"])),
                           "rows": rows[-n_seeds:]})
    if max_chunks is None or n_chunks - start <= max_chunks:
        progress("buffers", {})
        finish(cfg, c, carry, out)
    progress("end", {})
    return rows


def finish(cfg: TrainConfig, c: Compiled, carry, out: pathlib.Path) -> None:
    """Save each seed's buffer with the rewards it keeps as prior data, then DONE."""
    task = cfg.task
    online = carry.online
    rewards = np.array(online.data["reward"])  # [seeds, E, C], writable copy
    n_seeds, E, C = rewards.shape
    if cfg.run.reward == "vice":
        rew = c.vice_reward
        obs = online.data["obs"]
        for s in range(n_seeds):
            vs = jax.tree.map(lambda x: x[s], carry.vice)
            for e in range(E):
                # reward of transition i is log p(goal | next frame) = frame i + 1 of its row
                nxt = jax.tree.map(lambda x: jnp.roll(x[s, e], -1, axis=0), obs)
                vals = []
                for lo in range(0, C, 1024):
                    vals.append(np.asarray(rew(vs, jax.tree.map(lambda x: x[lo:lo + 1024],
                                                                nxt))))
                rewards[s, e] = np.concatenate(vals)
    for s in range(n_seeds):
        for e in range(E):  # each env row is a ring of its own: one prior source each
            name = f"buffer-seed{s}.npz" if E == 1 else f"buffer-seed{s}-env{e}.npz"
            prior_lib.save_source(out / name, online, s, rewards[s, e], task, row=e)
    (out / "DONE").write_text(cfg.run_id + "\n")
