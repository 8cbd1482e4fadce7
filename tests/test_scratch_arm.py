"""run.scratch_seeds: from-scratch lanes in a --prior run's vmapped program. State-based
with the ground-truth reward (cheap compiles on a CPU); its own file so pytest-xdist runs it
beside tests/test_train.py."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from harness import config, prior as prior_lib, train
from harness.loop import TASK_IDS

STATE_GT = {"run.pixels": False, "run.reward": "ground_truth", "env.privileged": True}


def test_scratch_arm_ignores_the_prior(tmp_path):
    """With the same compiled program, a scratch lane's parameters do not depend on what the
    prior holds, while a prior lane's do; results rows name each lane's arm."""
    base = config.build("smoke", "valve_pose_a", STATE_GT)
    src = tmp_path / "src"
    train.train(base, src)
    cfg = config.override(base, {"run.seeds": 1, "run.scratch_seeds": 1})
    cap = max(base.run.prior_capacity, 4)
    c = train.compiled(cfg, cap)
    files = sorted(src.glob("buffer-seed*.npz"))
    full = prior_lib.build_prior(prior_lib.load_sources(files, [TASK_IDS[cfg.task]] * len(files)),
                                 20, capacity=cap)
    use_prior = jnp.asarray([True, False])

    def run(prior_state):
        carry = c.init(jax.vmap(jax.random.PRNGKey)(np.arange(2)))
        for _ in range(2):
            carry, _ = c.iteration(carry, prior_state, {}, jnp.asarray(True), {}, use_prior)
        return [np.asarray(x) for x in jax.tree.leaves(carry.agent.critic_params)]

    with_data, without = run(full), run(c.programs.prior.init())
    for a, b in zip(with_data, without):
        np.testing.assert_array_equal(a[1], b[1])  # the scratch lane
    assert max(np.abs(a[0] - b[0]).max() for a, b in zip(with_data, without)) > 0

    rows = train.train(cfg, tmp_path / "arms", priors=[src], init_transitions=20)
    assert {(r["seed"], r["arm"]) for r in rows} == {(0, "prior"), (1, "scratch")}
    with pytest.raises(ValueError, match="scratch_seeds"):
        train.train(cfg, tmp_path / "no_prior")
