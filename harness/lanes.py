"""The run's lanes: seeds x scratch seeds x `run.lanes` arms on one vmap axis, and the
programs jitted over that axis (cached, so a resumed run, a check or a benchmark in the same
process compiles nothing again)."""

from __future__ import annotations

import functools
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from harness.config import TrainConfig, arm_label, lane_arms, lane_count
from harness.loop.iteration import make_programs

SEED_AXIS = "seeds"  # the vmap axis of the run's lanes (the episode loops reduce over it)


class Compiled(NamedTuple):
    programs: Any
    init: Callable
    iteration: Callable
    evaluate: Callable
    vice_reward: Callable | None


# the iteration's vmap over seeds: carry, prior group and until per seed, the rest shared
ITERATION_AXES = (0, None, None, None, None, 0, 0)


class Lanes(NamedTuple):
    """The run's vmapped lanes, in order: per arm of run.lanes (first field slowest), its
    `seeds` lanes of each of its `prior_groups`, then its `scratch_seeds` lanes. Arms and
    prior groups share seed numbers, so each one's seed k starts from the same networks and
    env starts (a paired comparison)."""
    seeds: np.ndarray  # seed number of each lane
    keys: jax.Array  # PRNGKey(seed) of each lane
    # int32: the prior group whose rows the lane samples (loop.iteration's `use_prior`);
    # -1 for scratch lanes, which never see the prior data
    prior_group: jax.Array
    label: list  # each lane's arm of run.lanes ('' without lanes)
    # each lane's scalars, stacked: {"agent": {...}, "vice": {...}}, a section where
    # run.lanes names one of its fields; None without run.lanes
    hp: dict | None


def of(cfg: TrainConfig, programs=None) -> Lanes:
    """The run's lanes (see `Lanes`); `programs` (the run's, for the lane scalars' checked
    values) is built when not given and run.lanes needs it."""
    r = cfg.run
    with_prior = r.seeds * r.prior_groups
    per = with_prior + r.scratch_seeds
    arms = lane_arms(cfg)
    idx = np.arange(per * len(arms))
    at = idx % per  # the lane's place in its arm
    # a prior group's seed k is seed k of every group; scratch seeds follow the seeds
    seeds = (np.where(at < with_prior, at % r.seeds, at - with_prior + r.seeds)
             + r.seed).astype(np.int64)
    group = np.where(at < with_prior, at // r.seeds, -1).astype(np.int32)
    hp = None
    if r.lanes:
        p = programs or compiled(cfg, max(r.prior_capacity, 4)).programs
        sections = {k.partition(".")[0] for k, _ in r.lanes}
        per_arm = [{s: getattr(p, s).hparams(a.get(s, {})) for s in sections} for a in arms]
        hp = jax.tree.map(lambda *v: jnp.repeat(jnp.stack(v), per, axis=0), *per_arm)
    return Lanes(seeds, jax.vmap(jax.random.PRNGKey)(jnp.asarray(seeds)), jnp.asarray(group),
                 [arm_label(arms[i // per]) for i in idx], hp)


def initial_carry(c: "Compiled", cfg: TrainConfig, ln: Lanes | None = None):
    """Every lane's fresh carry (what a checkpoint of the run restores into); `ln`: the
    run's `lanes`, if the caller has them already."""
    ln = ln or of(cfg, c.programs)
    return c.init(ln.keys) if ln.hp is None else c.init(ln.keys, ln.hp)


def iteration_inputs(programs, cfg: TrainConfig, resets=None) -> tuple:
    """Shapes of the seed-vmapped iteration's arguments (carry, prior, goals, learn, resets,
    use_prior, until), for tracing or compiling it without allocating anything."""
    r, S = cfg.run, jax.ShapeDtypeStruct
    n = lane_count(cfg)
    hp = of(cfg, programs).hp
    carry = jax.eval_shape(jax.vmap(programs.init), S((n, 2), jnp.uint32),
                           *(() if hp is None else (hp,)))
    s = r.image_size
    goals = ({cam: S((r.goal_images, s, s, 3), jnp.uint8)
              for cam in programs.obs_spec if cam != "state"} if r.reward == "vice" else {})
    return (carry, jax.eval_shape(programs.prior.init), goals, S((), bool),
            {} if resets is None else resets, S((n,), jnp.int32), S((n,), jnp.int32))


@functools.lru_cache(maxsize=8)
def compiled(cfg: TrainConfig, prior_capacity: int) -> Compiled:
    """The run's jitted programs, cached per (config, prior capacity), so a resumed or
    repeated run in the same process compiles nothing again."""
    programs = make_programs(cfg, prior_capacity, seed_axis=SEED_AXIS)
    iteration = jax.jit(jax.vmap(programs.iteration, in_axes=ITERATION_AXES,
                                 axis_name=SEED_AXIS), donate_argnums=0)
    return Compiled(programs, jax.jit(jax.vmap(programs.init)), iteration,
                    jax.jit(jax.vmap(programs.evaluate, in_axes=(0, 0, 0, None),
                                     axis_name=SEED_AXIS)),
                    jax.jit(programs.vice.reward) if programs.vice is not None else None)


def arm_names(seeds: int, scratch_seeds: int, has_prior: bool, finetune: bool,
              labels=None, prior_groups: int = 1) -> list[str]:
    """The `arm` of each vmapped lane: the first `seeds` lanes read the prior data (or start
    from the fine-tuning source; with several prior groups, `seeds` lanes each, arms
    'prior/0', 'prior/1', ...), the last `scratch_seeds` never see the prior; repeated per
    arm of run.lanes, whose `labels` (one per lane) are appended: 'scratch[tau=0.01]'."""
    first = "prior" if has_prior else "finetune" if finetune else "scratch"
    firsts = [first] if prior_groups == 1 else [f"{first}/{g}" for g in range(prior_groups)]
    base = [a for a in firsts for _ in range(seeds)] + ["scratch"] * scratch_seeds
    labels = labels or [""] * len(base)
    return [base[i % len(base)] + (f"[{lab}]" if lab else "") for i, lab in enumerate(labels)]


def arm_base(arm: str) -> str:
    """'scratch[tau=0.01]' -> 'scratch', 'prior/1[tau=0.1]' -> 'prior/1': the arm without
    its run.lanes label."""
    return arm.split("[", 1)[0]


# the evaluations' key stream, folded off each seed's root key. jax's (partitionable)
# threefry makes fold_in(k, i) equal split(k, n)[i], so folding the chunk in directly gave
# chunk 0's evaluation the agent's init key and chunk 2's the run key (its first episode's
# starts); a fold of its own first keeps the stream apart from init's split (i < 4).
EVAL_STREAM = 0x45564C  # "EVL"


def eval_keys(keys: jax.Array, chunk: int) -> jax.Array:
    """The seeds' evaluation keys after chunk `chunk` (one per seed, from their root keys)."""
    return jax.vmap(lambda k: jax.random.fold_in(jax.random.fold_in(k, EVAL_STREAM), chunk)
                    )(keys)
