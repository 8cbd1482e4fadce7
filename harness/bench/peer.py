"""`reboot bench peer`: our RLPD (UTD 1 and 4) and Brax's SAC on a task no one here wrote,
MuJoCo Playground's DM Control Suite `CartpoleSwingup` (MJX, state observations), with the
same env steps and the same evaluation.

Why an adapter and not `harness.train`: the training loop is bound to our envs (envs.make,
object states for VICE relabelling, BC resets). Here `algos.rlpd` and `algos.replay` run one
jitted scan per evaluation interval with seeds on a vmap axis: uniform random actions for the
first `START_STEPS` env steps, then the policy and one update (`utd` critic steps) per env
step; an episode ends at `done` or after `episode_length` steps and restarts from
`env.reset`. Brax SAC runs through bench sac's settings and jax shim with Playground's own
training wrapper, its seeds one after another. Both: one env, batch 256, Adam 3e-4, discount
0.99, tau 0.005, (256, 256) networks, a replay holding every step, the deterministic policy
on `eval_episodes` fresh episodes every `eval_every` env steps; a return is the sum of an
episode's rewards (cartpole: each step's in [0, 1], so at most `episode_length`). Brax's
evaluations fall at its own schedule (1,000 prefill steps, then equal epochs): the same
last step, the earlier ones up to `START_STEPS` later than ours.

Playground is an optional extra; MJX's JAX backend (`impl="jax"`) runs it, so warp-lang is
not needed.
"""

from __future__ import annotations

import pathlib
import time
from importlib import metadata

import jax
import jax.numpy as jnp
import numpy as np

from algos import replay
from algos.rlpd import RLPDConfig, make_rlpd
from harness.bench.record import DEFAULT_OUT, Record
from harness.bench.sac import EVAL_EPISODES, START_STEPS, first_reaching, mean_curve

ENV = "CartpoleSwingup"
TARGET_RETURN = 750.0  # issue 34: within 100K env steps
LEARNERS = {"rlpd_utd1": 1, "brax_sac": 1, "rlpd_utd4": 4}  # name -> updates per env step
MISSING = ("needs MuJoCo Playground, an optional extra: pip install -e '.[playground]' "
           "(or pip install --no-deps playground==0.2.0 lxml tqdm)")


def load_env(name: str = ENV):
    """Playground's env on MJX's JAX backend -> (env, its default episode length)."""
    try:
        from mujoco_playground import registry
    except ImportError:
        raise ValueError(MISSING) from None
    suite = registry.dm_control_suite.ALL_ENVS
    if name not in suite:
        raise ValueError(f"--env {name}: allowed a DM Control Suite env: {', '.join(suite)}")
    env = registry.load(name, config_overrides={"impl": "jax"})
    if not isinstance(env.observation_size, int):
        raise ValueError(f"--env {name}: observations {env.observation_size}; allowed: "
                         "envs with one state vector")
    return env, int(registry.get_default_config(name).episode_length)


def check(total: int, eval_every: int, seeds: int, eval_episodes: int, episode_length,
          learners) -> None:
    """Bad budgets and names fail here, before anything is imported or compiled."""
    if eval_every < START_STEPS or eval_every % 100 or total < 2 * eval_every \
            or total % eval_every:
        raise ValueError(f"--steps {total}, --eval-every {eval_every}; allowed: eval-every a "
                         f"multiple of 100 and >= {START_STEPS} (the random warm-up ends "
                         "before the first evaluation), steps a multiple of it, >= 2x")
    for name, v in (("seeds", seeds), ("eval-episodes", eval_episodes)):
        if v < 1:
            raise ValueError(f"--{name} {v}: allowed an int >= 1")
    if episode_length is not None and episode_length < 1:
        raise ValueError(f"--episode-length {episode_length}: allowed an int >= 1")
    bad = [x for x in learners if x not in LEARNERS]
    if bad or not learners:
        raise ValueError(f"--learners {' '.join(bad)}: allowed {', '.join(LEARNERS)}")


def episode_return(env, episode_length: int, policy, key) -> jax.Array:
    """One fresh episode's return: the sum of its rewards until `done` or `episode_length`
    steps, from `env.reset(key)`; `policy(obs, key)` -> action, a key a step."""
    k_steps = jax.random.fold_in(key, 1)

    def body(c, k):
        s, alive, ret = c
        nxt = env.step(s, policy(s.obs, k))
        return (nxt, alive * (nxt.done <= 0), ret + nxt.reward * alive), None
    init = (env.reset(key), 1.0, 0.0)
    return jax.lax.scan(body, init, jax.random.split(k_steps, episode_length))[0][2]


def make_rlpd_run(env, cfg: RLPDConfig, total: int, eval_every: int, episode_length: int,
                  eval_episodes: int):
    """-> (init(keys) -> carries, chunk(carries, start) -> carries after `eval_every` env
    steps, evaluate(carries, key) -> mean return a seed); carries lead with the seed axis."""
    n, A, L = env.observation_size, env.action_size, episode_length
    agent = make_rlpd(cfg, {"state": jax.ShapeDtypeStruct((n,), jnp.float32)}, A)
    ex = {"obs": {"state": jnp.zeros((n,))}, "action": jnp.zeros((A,)),
          "reward": jnp.zeros(()), "terminal": jnp.zeros((), bool)}
    online = replay.make_buffer(total + total // L + 4, ex)  # every step and its last frame
    prior = replay.make_prior_buffer(4, ex)  # never sampled: prior_fraction 0
    sample = replay.make_mixed_sampler(online, prior, cfg.batch_size, 0.0, cfg.utd)
    prior_state = prior.init()

    def init_one(key):
        k_agent, k_env, k_run = jax.random.split(key, 3)
        return {"agent": agent.init(k_agent), "buf": online.init(), "env": env.reset(k_env),
                "t": jnp.zeros((), jnp.int32), "key": k_run}

    def step(c, learn):
        """One env step of one seed; `learn` is the same for every seed (a real branch)."""
        key, k_act, k_rand, k_samp, k_upd, k_reset = jax.random.split(c["key"], 6)
        obs = {"state": c["env"].obs[None]}
        policy = agent.act(c["agent"], obs, k_act)[0]
        action = jnp.where(learn, policy, jax.random.uniform(k_rand, (A,), minval=-1.0,
                                                             maxval=1.0))
        nxt = env.step(c["env"], action)
        t = c["t"] + 1
        terminal = nxt.done > 0
        last = terminal | (t >= L)
        buf = online.add(c["buf"], {"obs": obs, "next_obs": {"state": nxt.obs[None]},
                                    "action": action[None], "reward": nxt.reward[None],
                                    "terminal": terminal[None], "last": last[None]})
        agent_state = jax.lax.cond(
            learn, lambda s: agent.update(s, sample(buf, prior_state, k_samp), k_upd)[0],
            lambda s: s, c["agent"])
        fresh = env.reset(k_reset)
        state = jax.tree.map(lambda f, x: jnp.where(last, f, x), fresh, nxt)
        return {"agent": agent_state, "buf": buf, "env": state, "t": jnp.where(last, 0, t),
                "key": key}

    def chunk(carries, start):
        def body(c, i):
            return jax.vmap(step, in_axes=(0, None))(c, start + i >= START_STEPS), None
        return jax.lax.scan(body, carries, jnp.arange(eval_every))[0]

    def evaluate_one(agent_state, key):
        act = lambda obs, _: agent.act(agent_state, {"state": obs[None]}, None,
                                       deterministic=True)[0]
        return jnp.mean(jax.vmap(lambda k: episode_return(env, L, act, k))(
            jax.random.split(key, eval_episodes)))

    def evaluate(carries, key):
        keys = jax.random.split(key, carries["t"].shape[0])
        return jax.vmap(evaluate_one)(carries["agent"], keys)

    return (jax.jit(jax.vmap(init_one)), jax.jit(chunk, donate_argnums=0),
            jax.jit(evaluate))


def rlpd_runs(env, utd: int, total: int, eval_every: int, seeds: int, episode_length: int,
              eval_episodes: int = EVAL_EPISODES, sizes=None, log=print) -> list[list[dict]]:
    """Our RLPD (appendix B defaults, `utd`; `sizes` replaces RLPDConfig fields), seeds
    vmapped -> one row list per seed."""
    cfg = RLPDConfig(utd=utd, **dict(sizes or {}))
    init, chunk, evaluate = make_rlpd_run(env, cfg, total, eval_every, episode_length,
                                          eval_episodes)
    t0 = time.perf_counter()
    carries = init(jax.random.split(jax.random.PRNGKey(0), seeds))
    runs = [[] for _ in range(seeds)]
    for k in range(total // eval_every):
        carries = chunk(carries, jnp.asarray(k * eval_every, jnp.int32))
        returns = np.asarray(evaluate(carries, jax.random.PRNGKey(10_000 + k)))
        wall = time.perf_counter() - t0
        for run, r in zip(runs, returns):
            run.append({"env_step": (k + 1) * eval_every, "return": float(r), "wall_s": wall})
        log(f"rlpd utd {utd}: step {(k + 1) * eval_every:,} return "
            f"{' '.join(f'{r:.1f}' for r in returns)}")
    return runs


def brax_runs(env, total: int, eval_every: int, seeds: int, episode_length: int,
              eval_episodes: int = EVAL_EPISODES, sizes=None, log=print) -> list[list[dict]]:
    """Brax SAC on the Playground env, with Playground's training wrapper, seed by seed
    (`sizes`: its "hidden" and "batch_size" apply)."""
    from mujoco_playground import wrapper

    from harness.bench.sac import train_brax_sac

    kw = {k: v for k, v in dict(sizes or {}).items() if k in ("hidden", "batch_size")}
    return [train_brax_sac(env, total, eval_every, s, episode_length, eval_episodes,
                           wrapper.wrap_for_brax_training, log=log, **kw)
            for s in range(seeds)]


def floors(env, episode_length: int, episodes: int = 32, seed: int = 0) -> dict:
    """What learning nothing scores, the floors a curve is drawn against: the zero action
    (hold still) and uniform random actions, on `episodes` fresh episodes, in the layout of
    `reboot reference` files ({"policies": {name: {"return", "return_stderr"}}})."""
    A, L = env.action_size, episode_length

    def episode(key, random):
        act = lambda obs, k: jnp.where(random, jax.random.uniform(k, (A,), minval=-1.0,
                                                                  maxval=1.0), 0.0)
        return episode_return(env, L, act, key)

    run = jax.jit(jax.vmap(episode, in_axes=(0, None)))
    keys = jax.random.split(jax.random.PRNGKey(seed), episodes)
    out = {}
    for name, random in (("hold", False), ("random", True)):
        r = np.asarray(run(keys, random), np.float64)
        out[name] = {"return": float(r.mean()), "return_stderr": float(r.std() / len(r) ** 0.5)}
    return {"policies": out, "episodes": episodes, "episode_length": L}


def entry(name: str, utd: int, runs: list[list[dict]], wall_s: float, target: float) -> dict:
    curve = mean_curve(runs)
    return {"method": name, "utd": utd, "seeds": len(runs), "runs": runs, "curve": curve,
            "final_returns": [r[-1]["return"] for r in runs],
            "final_return": curve[-1]["return"], "total_wall_s": wall_s,
            **first_reaching(curve, target)}


def band(entries: list[dict]) -> dict:
    """Where each RLPD entry's mean final return falls against Brax SAC's seeds' range."""
    brax = next((e for e in entries if e["method"] == "brax_sac"), None)
    if brax is None:
        return {}
    lo, hi = min(brax["final_returns"]), max(brax["final_returns"])
    where = {e["method"]: ("below" if e["final_return"] < lo else
                           "above" if e["final_return"] > hi else "within")
             for e in entries if e["method"] != "brax_sac"}
    return {"brax_final_band": [lo, hi], "rlpd_final_vs_band": where}


def versions() -> dict:
    def ver(name):
        try:
            return metadata.version(name)
        except metadata.PackageNotFoundError:
            return None
    return {"playground": ver("playground"), "warp_lang": ver("warp-lang")}


def measure(env_name: str = ENV, total: int = 100_000, eval_every: int = 10_000,
            seeds: int = 2, eval_episodes: int = EVAL_EPISODES, episode_length=None,
            learners=tuple(LEARNERS), target_return: float = TARGET_RETURN, out_dir=DEFAULT_OUT,
            sizes=None, log=print) -> pathlib.Path:
    """Each learner in turn on the same env and budget; the JSON is saved after each, so a
    run stopped by a time limit keeps the learners it finished. `sizes` (tests only): smaller
    networks and batches, {"hidden", "batch_size"} for both, "num_critics" for ours."""
    check(total, eval_every, seeds, eval_episodes, episode_length, learners)
    env, default_length = load_env(env_name)
    L = int(episode_length or default_length)
    log(f"bench peer: {', '.join(learners)} on Playground's {env_name}, {seeds} "
        f"seed{'s' if seeds != 1 else ''} x "
        f"{total:,} env steps, episodes of {L} (each learner compiles first: minutes on a "
        "CPU) ...")
    rec = Record(out_dir, f"peer-{env_name}", benchmark="peer", peer_env=env_name,
                 source="mujoco_playground registry.load, impl=jax, state observations",
                 total_env_steps=total, eval_every=eval_every, eval_episodes=eval_episodes,
                 episode_length=L, target_return=target_return, learners=list(learners),
                 start_steps=START_STEPS, sizes=dict(sizes or {}), **versions())
    rec.save(floors=floors(env, L, eval_episodes))  # seconds: tiny next to one learner
    for name in learners:
        t0 = time.perf_counter()
        if name == "brax_sac":
            runs = brax_runs(env, total, eval_every, seeds, L, eval_episodes, sizes, log=log)
            wall, how = (time.perf_counter() - t0) / seeds, "a seed (seeds in turn)"
        else:
            runs = rlpd_runs(env, LEARNERS[name], total, eval_every, seeds, L, eval_episodes,
                             sizes, log=log)
            wall, how = time.perf_counter() - t0, "all seeds (vmapped)"
        e = {**entry(name, LEARNERS[name], runs, wall, target_return), "wall_is": how}
        rec.record["entries"].append(e)
        rec.save(**band(rec.record["entries"]))
        log(f"{name}: final return {e['final_return']:.1f} (seeds "
            f"{' '.join(f'{r:.1f}' for r in e['final_returns'])}), steps to "
            f"{target_return:g}: {e['steps_to_target']}, wall {wall:.0f} s {how}")
    return rec.save(complete=True, **band(rec.record["entries"]))
