"""The episode loop runs until every vmapped seed's episode has ended; a seed that ended
first idles. Its results must be those it gets alone: nothing stored, counted or updated
while it waits. State-based, ground-truth reward (cheap compiles); its own file so
pytest-xdist runs it beside tests/test_train.py."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from harness import config, train


def test_a_seed_that_ends_first_is_unchanged_while_the_others_run():
    cfg = config.build("smoke", "valve_pose_a", {"run.pixels": False,
                                                 "run.reward": "ground_truth",
                                                 "env.privileged": True, "run.seeds": 2})
    c = train.compiled(cfg, 4)
    prior = c.programs.prior.init()

    def run(seeds):
        carry = c.init(jax.vmap(jax.random.PRNGKey)(np.asarray(seeds)))
        steps = []
        for i in range(3):  # a warm-up episode, then two learning episodes
            carry, m = c.iteration(carry, prior, {}, jnp.asarray(i > 0), {},
                                   jnp.ones((len(seeds),), bool))
            steps.append(np.asarray(m["episode_steps"]))
        return carry, np.stack(steps, 1)

    # seed 1's warm-up episode ends at step 5 and seed 0's second episode at step 8, the
    # others run all 10: paired, each seed idles while the other runs; paired with itself,
    # neither ever idles (the loop stops when both are done)
    mixed, steps = run([1, 0])
    L = cfg.run.episode_length
    assert (steps < L).any() and (steps[0] != steps[1]).any(), steps
    np.testing.assert_array_equal(np.asarray(mixed.env_steps), steps.sum(1))
    for lane, seed in enumerate([1, 0]):
        alone, alone_steps = run([seed, seed])
        assert (alone_steps[0] == alone_steps[1]).all()
        np.testing.assert_array_equal(alone_steps[lane], steps[lane])
        # the same compiled program, lane by lane: bit for bit
        for x, y in zip(jax.tree.leaves(alone), jax.tree.leaves(mixed)):
            np.testing.assert_array_equal(np.asarray(x)[lane], np.asarray(y)[lane])
