"""run.scratch_seeds and run.prior_groups: from-scratch lanes and lanes of other prior data
in a --prior run's vmapped program, and the seeds' shared episode loop. State-based with the
ground-truth reward (cheap compiles on a CPU), a synthetic prior, no training run. One prior
lane and one scratch lane with two envs each: the same program as
tests/test_envs_per_seed.py's two seeds (identical lowered HLO, checked 2026-12-18), so in
its xdist group the iteration loads from the persistent compilation cache (a speed-up only:
nothing here depends on it). The idle-seed test compiles one of its own (DROPPY)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from harness import config, lanes as lanes_lib, train
from tests.test_envs_per_seed import SETS as TWO_ENVS

STATE_GT = {"run.pixels": False, "run.reward": "ground_truth", "env.privileged": True}
# a prior lane and a scratch lane (the lanes of TWO_ENVS' two seeds), two envs each
LANES = {**TWO_ENVS, "run.seeds": 1, "run.scratch_seeds": 1}
E = TWO_ENVS["run.envs_per_seed"]
NEVER = jnp.full((2,), 2**30, jnp.int32)  # `until` per lane: no lane sits out
# two lanes of one env each whose objects start off-centre under noisy fingers: ~14% of
# uniform-random 10-step episodes drop the object early (64 envs, 2026-12-24), against
# ~6% at the defaults, where with two envs a seed (LANES) no seed of 0-63 ended its
# warm-up early on one VM (both envs must end) while seeds 1 and 0 did on another
DROPPY = {**LANES, "run.envs_per_seed": 1, "env.reset_offset": 0.03, "env.finger_noise": 0.5}


def test_each_lane_sees_only_its_own_prior_data():
    """With the same compiled program (lanes' `use_prior` an int32 prior source, as
    `train` passes it): a scratch lane's parameters do not depend on what the prior holds,
    while a prior lane's do; and a lane reading prior group 1 of a ring holding two groups
    (a sweep's fused runs) ends where a run with only group 1's rows ends."""
    cfg = config.build("smoke", "valve_pose_a", LANES)
    c = lanes_lib.compiled(cfg, max(cfg.run.prior_capacity, 4))
    empty = c.programs.prior.init()
    C = empty.valid.shape[1]
    h = C // 2
    leaves, tree = jax.tree.flatten(empty.data)
    keys = jax.random.split(jax.random.PRNGKey(3), len(leaves))
    data = jax.tree.unflatten(tree, [  # every slot a random transition
        (jax.random.normal(k, x.shape) * 0.5).astype(x.dtype)
        if jnp.issubdtype(x.dtype, jnp.floating) else x for k, x in zip(keys, leaves)])
    # group 0 in slots [0, h), group 1 in [h, C); each group's last slot frame-only, as
    # prior.build_groups leaves it (a drawn slot's next frame is its own group's)
    valid = jnp.ones_like(empty.valid).at[:, [h - 1, C - 1]].set(False)
    two = empty.replace(data={**data, "source": (jnp.arange(C) >= h).astype(jnp.int32)[None]},
                        valid=valid)
    # group 1's rows alone, at the front of a ring of the same size
    alone = empty.replace(data=jax.tree.map(lambda x: jnp.roll(x, -h, axis=1), data),
                          valid=jnp.zeros_like(valid).at[:, :h - 1].set(True))

    def run(prior_state, sources):
        carry = c.init(jax.vmap(jax.random.PRNGKey)(np.arange(2)))
        for _ in range(2):
            carry, _ = c.iteration(carry, prior_state, {}, jnp.asarray(True), {},
                                   jnp.asarray(sources, jnp.int32), NEVER)
        return [np.asarray(x) for x in jax.tree.leaves(carry.agent.critic_params)]

    with_data, without = run(two, [0, -1]), run(empty, [0, -1])
    for a, b in zip(with_data, without):
        np.testing.assert_array_equal(a[1], b[1])  # the scratch lane
    assert max(np.abs(a[0] - b[0]).max() for a, b in zip(with_data, without)) > 0
    fused, single = run(two, [0, 1]), run(alone, [-1, 0])
    for a, b in zip(fused, single):
        np.testing.assert_allclose(a[1], b[1], rtol=1e-6, atol=1e-7)  # lane 1: group 1
    assert max(np.abs(a[1] - b[1]).max() for a, b in zip(fused, without)) > 0


def test_a_seed_that_ends_first_is_unchanged_while_the_others_run():
    """The episode loop runs until every vmapped seed's episode has ended; a seed that
    ended first idles, and its results must be those it gets when it never waits: nothing
    stored, counted or updated meanwhile. (The scratch test's program, two lanes, reused:
    with an empty prior both lanes run the same algorithm.)"""
    cfg = config.build("smoke", "valve_pose_a", DROPPY)
    c = lanes_lib.compiled(cfg, max(cfg.run.prior_capacity, 4))
    prior = c.programs.prior.init()

    def run(seeds, iterations=3):
        carry = c.init(jax.vmap(jax.random.PRNGKey)(np.asarray(seeds)))
        steps, ticks = [], []
        for i in range(iterations):  # a warm-up episode, then two learning episodes
            carry, m = c.iteration(carry, prior, {}, jnp.asarray(i > 0), {},
                                   jnp.zeros((len(seeds),), jnp.int32), NEVER)
            steps.append(np.asarray(m["episode_steps"]))  # env steps of the seed's envs
            ticks.append(np.asarray(m["loop_steps"]))  # loop trips a seed was alive for
        return carry, np.stack(steps, 1), np.stack(ticks, 1)

    # a seed is alive until its longer episode ends: paired, the seed whose envs end first
    # idles while the other runs on; paired with itself, neither ever idles (the loop stops
    # when both are done). Which random episodes drop the object early differs between
    # CPUs, so the first pair of seeds whose warm-up episodes ended apart is the one checked
    pair = next((p for p in ([2 * k + 1, 2 * k] for k in range(32))
                 if len(set(run(p, 1)[2][:, 0].tolist())) == 2), None)
    assert pair is not None, "no pair of seeds 0-63 ended its warm-up episode apart"
    mixed, steps, ticks = run(pair)
    assert (ticks[0] != ticks[1]).any(), ticks  # in some iteration one seed idled
    np.testing.assert_array_equal(np.asarray(mixed.env_steps), steps.sum(1))
    for lane, seed in enumerate(pair):
        alone, alone_steps, alone_ticks = run([seed, seed])
        assert (alone_ticks[0] == alone_ticks[1]).all()
        np.testing.assert_array_equal(alone_steps[lane], steps[lane])
        np.testing.assert_array_equal(alone_ticks[lane], ticks[lane])
        # the same compiled program, lane by lane: bit for bit
        for x, y in zip(jax.tree.leaves(alone), jax.tree.leaves(mixed)):
            np.testing.assert_array_equal(np.asarray(x)[lane], np.asarray(y)[lane])


def test_a_seed_at_its_mark_sits_the_iteration_out():
    """`until`: a lane that has taken its steps comes back bit for bit unchanged (keys,
    agent, ring, counters), while the other lane runs its episode (and learns)."""
    cfg = config.build("smoke", "valve_pose_a", LANES)
    c = lanes_lib.compiled(cfg, max(cfg.run.prior_capacity, 4))
    prior = c.programs.prior.init()
    both = jnp.zeros((2,), jnp.int32)  # both lanes read prior source 0
    carry = c.init(jax.vmap(jax.random.PRNGKey)(np.arange(2)))
    carry, _ = c.iteration(carry, prior, {}, jnp.asarray(False), {}, both, NEVER)
    before = [np.asarray(x) for x in jax.tree.leaves(carry)]
    steps = np.asarray(carry.env_steps)
    until = jnp.asarray([steps[0], 2**30], jnp.int32)  # lane 0 is at its mark
    after, m = c.iteration(carry, prior, {}, jnp.asarray(True), {}, both, until)
    assert np.asarray(m["active"]).tolist() == [False, True]
    assert np.asarray(m["episode_steps"])[0] == 0
    moved = False
    for x, y in zip(before, jax.tree.leaves(after)):
        np.testing.assert_array_equal(x[0], np.asarray(y)[0])
        moved |= not np.array_equal(x[1], np.asarray(y)[1])
    assert moved and np.asarray(after.episodes).tolist() == [E, 2 * E]
    assert np.asarray(after.env_steps)[1] > steps[1]


def test_arm_names_and_refusals(tmp_path):
    assert lanes_lib.arm_names(2, 1, True, False) == ["prior", "prior", "scratch"]
    assert lanes_lib.arm_names(1, 0, False, True) == ["finetune"]
    assert lanes_lib.arm_names(2, 0, False, False) == ["scratch", "scratch"]
    cfg = config.build("smoke", "valve_pose_a", {**STATE_GT, "run.scratch_seeds": 1})
    with pytest.raises(ValueError, match="scratch_seeds=1: allowed only with --prior"):
        train.train(cfg, tmp_path / "no_prior")
    assert not (tmp_path / "no_prior").exists()  # refused before anything was written
