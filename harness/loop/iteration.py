"""Algorithm 1 of the paper as jitted pure functions, vmapped over seeds.

One *iteration* is: reset (oracle placement, or the BC pick-up + scripted roll), one in-hand
episode of `episode_length` control steps whose transitions go to the online buffer with a
UTD update after every env step (50/50 prior/online batches, rewards from the current VICE
classifier for online and same-object prior rows, the stored static reward for other-object
prior rows), then one VICE step (goal images vs replay observations).

With VICE rewards (log p <= 0) the transition of a drop is valued as an absorbing state,
its frame's reward (and the entropy bonus) for ever (`run.vice_terminal`): a zero value
after it would make dropping the object the cheapest way out of an episode. A NaN restart
is stored as a truncation, not as a drop (`harness.loop.transitions`). No NaN or inf
reaches the ring or a parameter: a non-finite action becomes the zero action, a non-finite
row is not stored, a non-finite update is not applied, and each is counted
(`transitions.FAULTS`, in the results rows).

Episodes end early when the object leaves the palm (the env's `done`). The episode is a
`while_loop` that runs until every seed's episode has ended (at most `episode_length` steps):
a seed that is done idles (no env step counted, nothing stored, no update applied: a `where`
on the carry, since under `vmap` a `cond` would run both branches anyway), and no step is
paid once all are done. Early in training, when episodes last a third of their length, this
is most of the compute. The loop's predicate is the max over the seed vmap (`seed_axis`, a
collective), so it is unbatched: a batched predicate would make JAX select the whole carry,
replay ring included, at every step.

Several envs a seed (`run.envs_per_seed` E, beyond the paper): the seed's agent acts in E
envs side by side, an iteration is E episodes (one per env, each its own ring row), every
live env's transition gets its own agent update (in turn: updates per transition stay
`agent.utd`) and the iteration E classifier steps. A GPU steps E envs in about the time of
one, since an MJX step at a few envs costs kernel launches, not work.

Auto-reset (`run.auto_reset`, oracle resets, beyond the paper; a mode of the same loop,
which keeps one set of sums for both): the loop above idles an
ended env until the iteration's longest episode ends (on an H100 early in training, 8 seeds
x 8 envs: 36-39% of lane-steps live, 2026-12-17). With it, an iteration is exactly L steps
of every env: an env whose episode ends is reset on that step and its next episode starts
on the next one; an episode still running at the iteration's end carries over into the next
iteration (`Carry.envs`, checkpointed with the rest). The reset runs only on steps where
some env of some seed ended (the same unbatched-predicate trick), and the classifier takes
E steps an iteration (one per episode length of experience) however many episodes ended.

Programs (each `jit(vmap(..., axis_name=seed_axis))` over seeds, compiled once per run):
  iteration(carry, prior, goals, learn, resets, use_prior, until)  one training iteration as
                                 above; learn=False is a warm-up episode of uniform random
                                 actions, stored, no updates; use_prior (per seed): the
                                 prior data (`source`) the seed samples, -1 (or False)
                                 none: the from-scratch arm in the same program; a seed
                                 whose env steps already reach `until` (per seed) sits the
                                 iteration out, its carry unchanged, so the caller can
                                 bring every seed to the same evaluation point
  evaluate(agent, vice, key, resets)  N deterministic episodes on fresh envs, ground-truth
                                 success (the learners' states only, not the carry)
  learn(carry, prior, goals, block, learn)  robot training (harness/robot_train.py), one
                                 lane unvmapped: a robot's stretch stored, the iteration's
                                 own agent and classifier steps after it
Python runs only between chunks of iterations (evaluation, checkpoint, results row).
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import flax.struct
import jax
import jax.numpy as jnp

import envs
from algos import replay
from algos.rlpd import make_rlpd
from algos.vice import make_vice, sample_goals
from envs import batching, rollout
from harness.config import TrainConfig
from harness.evaluate import make_evaluate
from harness.loop.relabel import make_relabel
from harness.loop.resets import bc_reset_program
from harness.loop.seed_groups import in_groups
from harness.loop.transitions import (add_faults, example_transition, finite_rows,
                                      keep_if_finite, no_faults, transition)
from harness.prior import OBJECT_FIELD

TASK_IDS = {name: i for i, name in enumerate(envs.ALL_TASKS)}  # new tasks go last: ids stay


@flax.struct.dataclass
class Carry:
    agent: Any  # RLPDState
    vice: Any  # VICEState (a placeholder scalar when rewards are ground truth)
    online: replay.BufferState
    key: jax.Array
    env_steps: jax.Array  # in-hand control steps taken (int32)
    robot_steps: jax.Array  # every control step the robot would spend, resets included
    episodes: jax.Array  # episodes ended
    # run.auto_reset: the E envs' unfinished episodes (env state, return so far), carried
    # from one iteration to the next; a placeholder scalar otherwise
    envs: Any
    # run.lanes: this lane's scalars, fixed for the run: {"agent": {...}, "vice": {...}}
    # (`LANE_FIELDS` of algos.rlpd / algos.vice, float32; a section where run.lanes names
    # one of its fields); a placeholder scalar when the run has one config
    hp: Any


class Programs(NamedTuple):
    init: Callable  # (key, hp=None) -> Carry (one lane)
    iteration: Callable  # (carry, prior, goals, learn, resets, use_prior, until) -> (carry, m)
    evaluate: Callable
    learn: Callable  # (one lane's carry, prior, goals, block, learn) -> (carry, m), robot
    env: Any
    online: replay.Buffer
    prior: replay.Buffer
    agent: Any
    vice: Any
    obs_spec: dict
    reset_steps: int  # robot control steps a reset costs (0 for the oracle)
    bc: Any  # the BC module of the reset policies (None for the oracle)


def make_programs(cfg: TrainConfig, prior_capacity: int,
                  seed_axis: str | None = None) -> Programs:
    """`seed_axis`: the name of the vmap axis the caller maps seeds over (see the module
    docstring); None when the programs run unvmapped."""
    r = cfg.run
    env = envs.make(cfg.task, **cfg.env_overrides)
    spec = {k: jax.ShapeDtypeStruct(tuple(v), jnp.uint8 if k != "state" else jnp.float32)
            for k, v in env.observation_size.items()}
    A, L, E = env.action_size, r.episode_length, r.envs_per_seed
    agent = make_rlpd(cfg.agent, spec, A)
    use_vice = r.reward == "vice"
    vice = make_vice(cfg.vice, spec) if use_vice else None
    ex = example_transition(spec, A)
    online = replay.make_buffer(r.online_capacity, ex, num_envs=E, extra_fields=(OBJECT_FIELD,))
    prior = replay.make_prior_buffer(max(prior_capacity, 4), ex, extra_fields=(OBJECT_FIELD,))
    sampler = replay.make_mixed_sampler(online, prior, cfg.agent.batch_size,
                                        r.prior_fraction, num_batches=cfg.agent.utd,
                                        online_task_id=TASK_IDS[cfg.task])
    relabel = make_relabel(cfg, env, vice)
    if cfg.reset.oracle:
        bc, reset_steps = None, 0

        def reset_env(key, resets):
            return env.reset(key)
    else:
        bc, program = bc_reset_program(cfg, env)
        reset_steps = cfg.reset.pickup_steps + cfg.reset.roll_steps

        def reset_env(key, resets):
            """BC pick-up (multi-object policy with p_multi) + scripted roll."""
            return program(key, resets["multi"], resets["single"], resets["weights"])[0]

    reset_envs = over_envs(reset_env, E, in_axes=(0, None))
    step_envs = over_envs(env.step, E)
    object_states = over_envs(env.object_state, E)

    has_lanes = bool(r.lanes)

    def init(key, hp=None) -> Carry:
        """One lane's carry; `hp`: its scalars by section (run.lanes), None for the
        config's own."""
        if has_lanes != (hp is not None):
            raise ValueError(f"run.lanes={r.lanes!r}: init needs a lane's hp exactly when "
                             "the run has lanes (harness.lanes.of(cfg).hp)")
        if not r.auto_reset:
            k_agent, k_vice, k_run = jax.random.split(key, 3)
            lanes = jnp.zeros(())
        else:  # the first episodes' placements: a key of their own
            k_agent, k_vice, k_run, k_envs = jax.random.split(key, 4)
            lanes = {"state": reset_envs(env_keys(k_envs, E), {}),
                     "return": jnp.zeros((E,), jnp.float32)}
        return Carry(agent=agent.init(k_agent, (hp or {}).get("agent")),
                     vice=vice.init(k_vice) if use_vice else jnp.zeros(()),
                     online=online.init(), key=k_run, env_steps=jnp.zeros((), jnp.int32),
                     robot_steps=jnp.zeros((), jnp.int32), episodes=jnp.zeros((), jnp.int32),
                     envs=lanes, hp=hp if has_lanes else jnp.zeros(()))

    def lane_hp(carry: Carry, section: str):
        """The lane's scalars of `section` (run.lanes), None for the config's own."""
        return carry.hp.get(section) if has_lanes else None

    def learn_from(agent_state, vice_state, batch, key, hp):
        batch, mean_reward = relabel(vice_state, batch)
        new_agent, m = agent.update(agent_state, batch, key, hp)
        new_agent, ok = keep_if_finite(new_agent, agent_state)
        return new_agent, (m["critic_loss"], m["q"], mean_reward,
                           (~ok).astype(jnp.float32))

    grouped_learn = in_groups(learn_from, r.seed_batch)
    # the classifier's conv gradients (and its gradient penalty's) likewise
    vice_update = in_groups(vice.update, r.seed_batch) if use_vice else None

    def agent_step(carry, agent_state, buf, prior_state, k_samp, k_upd):
        """One agent update (UTD critic steps + actor) on a fresh mixed minibatch: sampled
        under the seed vmap (a gather from each seed's ring), relabelled and learned from in
        groups of run.seed_batch seeds. The one update of simulated and robot training."""
        return grouped_learn(agent_state, carry.vice, sampler(buf, prior_state, k_samp),
                             k_upd, lane_hp(carry, "agent"))

    def no_step(agent_state, buf, k_samp, k_upd, alive):
        return agent_state, (jnp.zeros(()),) * 4

    def advance(agent_state, buf, state, alive, key, learn, learn_steps):
        """One control step of the seed's E envs: act (policy, or uniform when warming
        up), step, store the live envs' transitions, one agent update per live env.
        -> (agent, ring, next env states, `last` per env, update metrics, any env alive,
        the step's `FAULTS` counts but the classifier's)

        Nothing non-finite goes on: an action that is not (a policy whose input was) is
        replaced by the zero action, a transition with a non-finite value is not stored,
        and an update whose result is not finite is not applied."""
        k_act, k_rand, k_samp, k_upd = jax.random.split(key, 4)
        obs = state.obs
        policy_a = agent.act(agent_state, obs, k_act)
        random_a = jax.random.uniform(k_rand, (E, A), minval=-1.0, maxval=1.0)
        action = jnp.where(learn, policy_a, random_a)
        bad_action = ~jnp.all(jnp.isfinite(action), axis=-1)
        action = jnp.where(bad_action[:, None], 0.0, action)
        nxt = step_envs(state, action)
        tr = transition(obs, action, nxt, L, (object_states(state.pipeline_state),
                                               object_states(nxt.pipeline_state)))
        last = tr["last"]
        stored = finite_rows(tr)
        # an env that is not alive (its episode has ended, or its seed sits out) idles: its
        # ring row is not written
        buf = online.add(buf, tr, mask=alive & stored)
        any_alive = jnp.any(alive)
        new_agent, (closs, q, brew, skipped) = jax.lax.cond(
            learn, learn_steps, no_step, agent_state, buf, k_samp, k_upd, alive)
        agent_state = jax.tree.map(lambda a, b: jnp.where(any_alive, a, b), new_agent,
                                   agent_state)
        count = lambda m: jnp.sum(m & alive).astype(jnp.float32)
        faults = {"nan_resets": count(nxt.metrics["nan_reset"] > 0),
                  "nonfinite_actions": count(bad_action), "nonfinite_transitions":
                  count(~stored), "skipped_updates": skipped * any_alive}
        return agent_state, buf, nxt, last, (closs, q, brew), any_alive, faults

    def episode(carry: Carry, prior_state, learn, resets, use_prior, active):
        """One episode; `learn` (an unbatched traced bool) picks policy actions + updates
        over uniform random actions without updates (warm-up). Unbatched, so under the seed
        vmap `lax.cond` still runs one branch only, and both phases share one program.
        `active=False`: the seed takes no step and its carry comes back unchanged."""
        key, k_reset, k_ep = jax.random.split(carry.key, 3)
        # a lane sees only its own prior data's rows; one without (source -1) sees an empty
        # ring, so the sampler falls back to online rows exactly as in a run without --prior
        prior_state = replay.of_source(prior_state, use_prior)

        def learn_step(agent_state, buf, k_samp, k_upd):
            return agent_step(carry, agent_state, buf, prior_state, k_samp, k_upd)

        def learn_steps(agent_state, buf, k_samp, k_upd, alive):
            """One agent update (UTD critic steps + actor) per transition stored: with E
            envs, a step's live envs' transitions get an update each, in turn, each on a
            fresh minibatch, so updates per transition stay the paper's whatever E is."""
            if E == 1:  # the caller keeps the old state when the env has ended
                return learn_step(agent_state, buf, k_samp, k_upd)

            def one(a, x):
                ks, ku, on = x
                new, m = learn_step(a, buf, ks, ku)
                return jax.tree.map(lambda n, o: jnp.where(on, n, o), new, a), m

            agent_state, ms = jax.lax.scan(one, agent_state, (
                jax.random.split(k_samp, E), jax.random.split(k_upd, E), alive))
            w = alive.astype(jnp.float32) / jnp.maximum(jnp.sum(alive), 1)
            *means, skipped = ms  # the losses averaged over live envs, skips counted
            return agent_state, (*(jnp.sum(m * w) for m in means),
                                 jnp.sum(skipped * alive))

        keys = jax.random.split(k_ep, L)
        f32 = jnp.float32
        if r.auto_reset:  # the episodes running when the last iteration ended go on
            state, ret0 = carry.envs["state"], carry.envs["return"]
            reset_keys = jax.random.split(k_reset, L)
        else:  # every iteration starts E fresh episodes
            state, ret0 = reset_envs(env_keys(k_reset, E), resets), jnp.zeros((E,), f32)

        def step(c):
            """One control step of the seed's E envs. Without auto-reset an env whose
            episode ended idles until the loop ends; with it, it is reset (oracle) for the
            next step and every env stays live for exactly L steps. Either way an episode's
            return and success are counted once, on its last step."""
            t, agent_state, buf, state, alive, ret, taken, ticks, sums = c
            agent_state, buf, nxt, last, (closs, q, brew), any_alive, faults = advance(
                agent_state, buf, state, alive, keys[t], learn, learn_steps)
            tick = any_alive.astype(f32)
            ret = jnp.where(alive, ret + nxt.reward, ret)
            ended = last & alive
            on = ended.astype(f32)
            sums = {"critic_loss": sums["critic_loss"] + closs * tick,
                    "q": sums["q"] + q * tick, "batch_reward": sums["batch_reward"] + brew * tick,
                    "return_gt": sums["return_gt"] + ret * on,
                    "success_end": sums["success_end"] + nxt.metrics["success"] * on,
                    "ended": sums["ended"] + ended.astype(jnp.int32),
                    "faults": add_faults(sums["faults"], faults)}
            if r.auto_reset:
                # reset only on a step where some env (of any seed) has ended: unbatched, so
                # under the seed vmap `cond` runs one branch (late in training, most none)
                reset_now = jnp.any(ended)
                if seed_axis is not None:
                    reset_now = jax.lax.pmax(reset_now.astype(jnp.int32), seed_axis) > 0
                fresh = jax.lax.cond(reset_now,
                                     lambda: reset_envs(env_keys(reset_keys[t], E), {}),
                                     lambda: nxt)
                nxt = rollout.rows_where(last, fresh, nxt)
                ret = jnp.where(ended, 0.0, ret)
            else:
                alive = alive & ~last
            state = rollout.rows_where(c[4], nxt, state)
            return (t + 1, agent_state, buf, state, alive, ret,
                    taken + jnp.sum(c[4]).astype(jnp.int32), ticks + any_alive, sums)

        def running(c):
            """L steps, or (without auto-reset) until every seed's episodes have ended: with
            `seed_axis` that predicate is the max over the seed vmap, unbatched, so the loop
            carries no per-seed select of the whole replay ring (what a batched
            `while_loop` predicate would add)."""
            if r.auto_reset:
                return c[0] < L
            alive = jnp.any(c[4])
            if seed_axis is not None:
                alive = jax.lax.pmax(alive.astype(jnp.int32), seed_axis) > 0
            return (c[0] < L) & alive

        zero, zeros = jnp.zeros((), f32), jnp.zeros((E,), f32)
        sums0 = {"critic_loss": zero, "q": zero, "batch_reward": zero, "return_gt": zeros,
                 "success_end": zeros, "ended": jnp.zeros((E,), jnp.int32),
                 "faults": no_faults()}
        # the step counter stays shared by the seeds; the rest is per seed from the start
        # (agent and ring already are), so the loop body is traced once under the seed vmap
        count0 = jnp.zeros((), jnp.int32)
        alive0, ret0, taken0, ticks0, state, sums0 = batching.per_lane(
            (jnp.full((E,), active), ret0, count0, count0, state, sums0), carry.episodes)
        c0 = (count0, carry.agent, carry.online, state, alive0, ret0, taken0, ticks0, sums0)
        _, agent_state, buf, state, _, ret, taken, ticks, sums = jax.lax.while_loop(
            running, step, c0)
        ended = jnp.sum(sums["ended"])
        carry = carry.replace(agent=agent_state, online=buf,
                              envs={"state": state, "return": ret} if r.auto_reset
                              else carry.envs,
                              key=jnp.where(active, key, carry.key),
                              env_steps=carry.env_steps + taken,
                              robot_steps=carry.robot_steps + taken + reset_steps * E * active,
                              episodes=carry.episodes + ended)
        n, trips = jnp.maximum(ended, 1).astype(f32), jnp.maximum(ticks, 1).astype(f32)
        # env steps over the seed's envs, and the loop trips it was alive for
        summary = {"episode_steps": taken, "loop_steps": ticks, "episodes_ended": ended,
                   "episode_success_end": jnp.sum(sums["success_end"]) / n,
                   "episode_return_gt": jnp.sum(sums["return_gt"]) / n, **sums["faults"],
                   **{k: sums[k] / trips for k in ("critic_loss", "q", "batch_reward")}}
        return carry, summary

    def vice_step(carry: Carry, goals, learn, active):
        if not use_vice:
            return carry, {"skipped_vice_updates": jnp.zeros(())}
        key, k_g, k_n, k_u = jax.random.split(carry.key, 4)

        def one(vstate, ks):
            goal = sample_goals(goals, ks[0], cfg.vice.batch_size)
            neg = online.sample(carry.online, ks[1], cfg.vice.batch_size)["obs"]
            new, m = vice_update(vstate, goal, {c: neg[c] for c in goal}, ks[2],
                                 lane_hp(carry, "vice"))
            new, ok = keep_if_finite(new, vstate)
            return new, (m["accuracy"], m["loss"], (~ok).astype(jnp.float32))

        def do(vstate):
            """One classifier step per episode: E in turn with E envs a seed."""
            if E == 1:
                return one(vstate, (k_g, k_n, k_u))
            vstate, (acc, loss, skipped) = jax.lax.scan(one, vstate, tuple(
                jax.random.split(k, E) for k in (k_g, k_n, k_u)))
            return vstate, (jnp.mean(acc), jnp.mean(loss), jnp.sum(skipped))

        def skip(vstate):
            return vstate, (jnp.zeros(()),) * 3

        vstate, (acc, loss, skipped) = jax.lax.cond(learn, do, skip, carry.vice)
        keep = lambda new, old: jax.tree.map(lambda a, b: jnp.where(active, a, b), new, old)
        return (carry.replace(vice=keep(vstate, carry.vice), key=keep(key, carry.key)),
                {"vice_accuracy": acc, "vice_loss": loss,
                 "skipped_vice_updates": skipped * active})

    def iteration(carry, prior_state, goals, learn, resets, use_prior=True, until=None):
        """Algorithm 1, one iteration (`learn=False`: a warm-up episode, nothing trained).
        `resets`: the BC reset policies' params and choice weights ({} for the oracle);
        `use_prior`: the prior data the seed samples (an int32 `source` of the ring, -1:
        none, a from-scratch arm; a bool means source 0 or none); `until`: env steps after
        which the seed sits out (None: never). Metrics say whether the seed ran (`active`)."""
        active = (jnp.ones((), bool) if until is None
                  else carry.env_steps < jnp.asarray(until, jnp.int32))
        source = jnp.asarray(use_prior)
        if source.dtype == jnp.bool_:
            source = jnp.where(source, 0, -1)
        carry, s = episode(carry, prior_state, learn, resets, source.astype(jnp.int32),
                           active)
        carry, v = vice_step(carry, goals, learn, active)
        return carry, {**s, **v, "active": active}

    def learn(carry, prior_state, goals, block, learn):
        """Robot training (harness/robot_train.py), one lane, unvmapped: a stretch of a
        robot's episode, `block` (leaves `[L, ...]` as `transition` lays out one env's row,
        and `valid` [L], the stretch's rows first), goes to the online ring in order, each
        stored row followed by one `agent_step`, as `advance` does after an env step; then
        one classifier step (`vice_step`), as after a simulated episode. `learn=False`: a
        warm-up stretch, stored, nothing trained. -> (carry, metrics)."""
        key, k_steps = jax.random.split(carry.key)
        keys = jax.random.split(k_steps, block["valid"].shape[0])

        def one(c, x):
            agent_state, buf, faults = c
            row, k = x
            tr = jax.tree.map(lambda v: v[None], {n: v for n, v in row.items() if n != "valid"})
            stored = row["valid"] & finite_rows(tr)[0]
            buf = online.add(buf, tr, mask=stored[None])
            k_samp, k_upd = jax.random.split(k)
            agent_state, (closs, q, brew, skipped) = jax.lax.cond(
                learn & stored, lambda a: agent_step(carry, a, buf, prior_state, k_samp, k_upd),
                lambda a: (a, (jnp.zeros(()),) * 4), agent_state)
            faults = {"nonfinite_transitions": faults["nonfinite_transitions"]
                      + (row["valid"] & ~stored), "skipped_updates":
                      faults["skipped_updates"] + skipped}
            return (agent_state, buf, faults), (closs, q, brew, stored)

        zero = jnp.zeros((), jnp.float32)
        (agent_state, buf, faults), (closs, q, brew, stored) = jax.lax.scan(
            one, (carry.agent, carry.online, {"nonfinite_transitions": zero,
                                              "skipped_updates": zero}), (block, keys))
        taken = jnp.sum(block["valid"]).astype(jnp.int32)
        carry = carry.replace(agent=agent_state, online=buf, key=key,
                              env_steps=carry.env_steps + taken,
                              robot_steps=carry.robot_steps + taken,
                              episodes=carry.episodes + jnp.any(block["last"] & block["valid"]))
        w = stored.astype(jnp.float32) / jnp.maximum(jnp.sum(stored), 1)
        carry, v = vice_step(carry, goals, learn, jnp.ones((), bool))
        return carry, {"stored": jnp.sum(stored), **faults, **v,
                       **{k: jnp.sum(m * w) for k, m in (("critic_loss", closs), ("q", q),
                                                         ("batch_reward", brew))}}

    evaluate = make_evaluate(env, agent, vice, reset_env, r.eval_episodes, L, seed_axis)

    return Programs(init=init, iteration=iteration, evaluate=evaluate, learn=learn, env=env,
                    online=online, prior=prior, agent=agent, vice=vice, obs_spec=spec,
                    reset_steps=reset_steps, bc=bc)


def env_keys(key: jax.Array, n: int) -> jax.Array:
    """`n` keys for a seed's envs; with one env, the seed's own key (the same draws as a
    loop written for one env)."""
    return key[None] if n == 1 else jax.random.split(key, n)


def over_envs(fn: Callable, n: int, in_axes=0) -> Callable:
    """`fn` over a leading axis of `n` envs: a vmap, or with one env a plain call with the
    axis squeezed off and put back (the program of an unbatched env)."""
    if n > 1:
        return jax.vmap(fn, in_axes=in_axes)
    axes = in_axes if isinstance(in_axes, tuple) else None

    def one(*args):
        args = [a if axes is not None and axes[i] is None else jax.tree.map(lambda x: x[0], a)
                for i, a in enumerate(args)]
        return jax.tree.map(lambda x: jnp.asarray(x)[None], fn(*args))

    return one
