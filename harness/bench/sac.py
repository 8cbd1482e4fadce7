"""`reboot bench sac`: our RLPD (UTD 1 and 4) against Brax's SAC, same env, same budget.

Both learn from the privileged state with the ground-truth reward, one env per agent, a
1,000-step random warm-up, batch 256, Adam 3e-4, discount 0.99, soft target tau 0.005, and
are evaluated with the deterministic policy every `eval_every` env steps. Reported per
method: the mean eval return curve, env steps and wall-clock seconds (compile included for
both) until the mean return first reaches the target.

Benchmark-only compatibility (never in library code): Brax 0.14.2's trainers call
`jax.device_put_replicated`, which current jax has removed; `_brax_compat` puts a stand-in
on `jax` for the duration of the Brax call and takes it away after. Brax SAC also refuses
dict observations, so `_FlatState` hands it `obs["state"]`.
"""

from __future__ import annotations

import contextlib
import tempfile
import time

import jax
import jax.numpy as jnp
import numpy as np

import envs
from harness import config as config_lib

START_STEPS = 1_000
EVAL_EPISODES = 32


@contextlib.contextmanager
def _brax_compat():
    had = hasattr(jax, "device_put_replicated")

    def replicated(x, devices):  # what the removed function did: one copy per device
        def put(a):
            a = jnp.asarray(a)
            shards = [jax.device_put(a[None], d) for d in devices]
            mesh = jax.sharding.Mesh(np.array(devices), ("d",))
            spec = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("d"))
            return jax.make_array_from_single_device_arrays((len(devices),) + a.shape, spec,
                                                            shards)
        return jax.tree.map(put, x)

    if not had:
        jax.device_put_replicated = replicated
    try:
        yield
    finally:
        if not had:
            del jax.device_put_replicated


def _flat_state_env(env):
    from brax.envs.base import Wrapper

    class _FlatState(Wrapper):
        """obs = obs["state"] (Brax SAC takes only array observations)."""

        @property
        def observation_size(self):
            return self.env.observation_size["state"][0]

        def reset(self, rng):
            s = self.env.reset(rng)
            return s.replace(obs=s.obs["state"])

        def step(self, state, action):
            s = self.env.step(state.replace(obs={"state": state.obs}), action)
            return s.replace(obs=s.obs["state"])

    return _FlatState(env)


def brax_sac(task: str, total: int, eval_every: int, seed: int, episode_length: int = 100,
             log=print) -> list[dict]:
    """One Brax SAC run -> [{env_step, return, wall_s}] (one row per evaluation)."""
    env = _flat_state_env(envs.make(task, privileged=True, episode_length=episode_length))
    return train_brax_sac(env, total, eval_every, seed, episode_length, log=log)


def train_brax_sac(env, total: int, eval_every: int, seed: int, episode_length: int,
                   eval_episodes: int = EVAL_EPISODES, wrap_env_fn=None, hidden=(256, 256),
                   batch_size: int = 256, log=print) -> list[dict]:
    """Brax SAC with this benchmark's settings on any Brax-style `env` with array
    observations (`wrap_env_fn`: Brax's own wrapping when None; `hidden`, `batch_size`:
    smaller for tests) -> rows as `brax_sac`."""
    import functools

    from brax.training.agents.sac import networks, train as sac

    rows, t0 = [], time.perf_counter()

    def progress(step, metrics):
        rows.append({"env_step": int(step), "return": float(metrics["eval/episode_reward"]),
                     "wall_s": time.perf_counter() - t0})
        log(f"brax sac seed {seed}: step {step:,} return {rows[-1]['return']:.2f}")

    with _brax_compat():
        sac.train(env, num_timesteps=total, episode_length=episode_length, num_envs=1,
                  num_eval_envs=eval_episodes, learning_rate=3e-4, discounting=0.99,
                  batch_size=batch_size, tau=0.005, num_evals=total // eval_every + 1,
                  min_replay_size=START_STEPS, max_replay_size=total,
                  grad_updates_per_step=1, deterministic_eval=True, seed=seed,
                  progress_fn=progress, wrap_env_fn=wrap_env_fn,
                  network_factory=functools.partial(networks.make_sac_networks,
                                                    hidden_layer_sizes=tuple(hidden)))
    return [r for r in rows if r["env_step"] > 0]  # ours has no step-0 evaluation


def rlpd(task: str, total: int, eval_every: int, seeds: int, utd: int, episode_length: int = 100,
         log=print) -> list[list[dict]]:
    """Our RLPD through the training harness (seeds vmapped) -> one row list per seed."""
    from harness.train import train

    cfg = config_lib.build("small", task, {
        "run.pixels": False, "run.reward": "ground_truth", "env.privileged": True,
        "run.total_env_steps": total, "run.eval_every": eval_every,
        "run.eval_episodes": EVAL_EPISODES, "run.start_steps": START_STEPS,
        "run.episode_length": episode_length, "run.online_capacity": total,
        "run.seeds": seeds, "agent.utd": utd})
    with tempfile.TemporaryDirectory() as out:
        rows = train(cfg, out, log=log)
    per_seed = {}
    for r in rows:
        per_seed.setdefault(r["seed"], []).append(
            {"env_step": r["env_step"], "return": r["return"], "wall_s": r["wall_s"]})
    return list(per_seed.values())


def mean_curve(runs: list[list[dict]]) -> list[dict]:
    """Seeds' curves averaged evaluation by evaluation (same schedule for every seed)."""
    n = min(len(r) for r in runs)
    return [{"env_step": int(round(np.mean([r[i]["env_step"] for r in runs]))),
             **{k: float(np.mean([r[i][k] for r in runs])) for k in ("return", "wall_s")}}
            for i in range(n)]


def first_reaching(curve: list[dict], target: float) -> dict:
    """-> env steps and wall seconds at the first evaluation with return >= target."""
    for row in curve:
        if row["return"] >= target:
            return {"steps_to_target": row["env_step"], "wall_to_target_s": row["wall_s"]}
    return {"steps_to_target": None, "wall_to_target_s": None}


def compare(task: str = "valve_pose_a", total: int = 30_000, eval_every: int = 3_000,
            seeds: int = 2, target_return: float | None = None, log=print) -> dict:
    """-> {"task", "target_return", "entries": one per method}. Without a target, it is
    half-way from the lowest to the highest mean evaluation return any method reached."""
    if total < 2 * eval_every or eval_every < START_STEPS or eval_every % 100:
        raise ValueError(f"total={total}, eval_every={eval_every}; allowed: eval_every a "
                         f"multiple of 100 and >= {START_STEPS} (the random warm-up ends "
                         "before the first evaluation), total >= 2 * eval_every")
    curves = {}
    for utd in (1, 4):
        t0 = time.perf_counter()
        curves[f"rlpd_utd{utd}"] = (utd, mean_curve(rlpd(task, total, eval_every, seeds, utd,
                                                        log=log)), time.perf_counter() - t0)
    t0 = time.perf_counter()
    runs = [brax_sac(task, total, eval_every, s, log=log) for s in range(seeds)]
    # Brax runs seeds one after another: its wall clock is per seed, as ours is per program
    curves["brax_sac"] = (1, mean_curve(runs), (time.perf_counter() - t0) / seeds)
    returns = [r["return"] for _, c, _ in curves.values() for r in c]
    target = (target_return if target_return is not None
              else float(min(returns) + 0.5 * (max(returns) - min(returns))))
    entries = []
    for name, (utd, curve, wall) in curves.items():
        entries.append({"method": name, "utd": utd, "seeds": seeds, "total_env_steps": total,
                        "curve": curve, "total_wall_s": wall, "final_return": curve[-1]["return"],
                        **first_reaching(curve, target)})
        log(f"{name}: final return {curve[-1]['return']:.2f}, steps to {target:.2f}: "
            f"{entries[-1]['steps_to_target']}, wall {wall:.0f} s")
    return {"task": task, "target_return": target, "eval_every": eval_every,
            "entries": entries}
