"""Brax's own training wrappers (episode, auto-reset, vmap) run on our env unchanged."""

import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.wrappers import training

import envs


def test_brax_training_wrap_runs_and_auto_resets():
    # EvalWrapper (what Brax's evaluators add) on top: its extra metric key must survive
    env = training.EvalWrapper(training.wrap(envs.make("valve_pose_a"), episode_length=3))
    reset, step = jax.jit(env.reset), jax.jit(env.step)
    state = reset(jax.random.split(jax.random.PRNGKey(0), 2))
    action = jnp.zeros((2, env.action_size))
    dones, rewards = [], []
    for _ in range(4):
        state = step(state, action)
        dones.append(np.asarray(state.done).copy())
        rewards.append(np.asarray(state.reward))
    assert dones[2].all() and not dones[0].any()  # the time limit ends the episode
    assert np.asarray(state.info["steps"]).tolist() == [1, 1]  # auto-reset started anew
    assert np.isfinite(np.asarray(state.obs["state"])).all()
    assert state.obs["state"].shape == (2,) + env.observation_size["state"]
    assert np.asarray(state.metrics["in_palm"]).all()
    ev = state.info["eval_metrics"]  # the first episode's sums, frozen once it ended
    np.testing.assert_allclose(np.asarray(ev.episode_metrics["reward"]),
                               np.sum(rewards[:3], axis=0), rtol=1e-5, atol=1e-6)
    assert np.asarray(ev.episode_steps).tolist() == [3, 3]


_PPO = """
import numpy as np
from brax.training.agents.ppo import train as ppo
import envs
from harness.bench.sac import _brax_compat, _flat_state_env
env = _flat_state_env(envs.make("valve_pose_a", privileged=True, episode_length=10))
seen = []
with _brax_compat():
    ppo.train(env, num_timesteps=80, episode_length=10, num_envs=4, batch_size=4,
              num_minibatches=1, unroll_length=5, num_updates_per_batch=1, num_evals=2,
              seed=0, progress_fn=lambda step, m: seen.append(float(m["eval/episode_reward"])))
print(len(seen), bool(np.isfinite(seen).all()))
"""


@pytest.mark.slow
def test_brax_ppo_with_its_default_evaluation_batch_runs_on_the_cpu():
    """Brax's PPO trainer with its default 128 evaluation envs on our env: before `import
    envs` sized jax's CPU pool (envs/batching.py) it hung silently on 2 cores; with 4
    evaluation envs it ran. In a fresh process with the default pool (this suite keeps a
    small one) and a deadline, so a hang fails; minutes of compile on a CPU, hence slow."""
    env = {k: v for k, v in os.environ.items() if k not in ("PJRT_NPROC", "NPROC")}
    out = subprocess.run([sys.executable, "-c", _PPO], capture_output=True, text=True,
                         timeout=900, env=env)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split()[-2:] == ["2", "True"]
