"""`reboot value-check RUN_DIR`: does a run's critic know what its policy is worth?

When a curve stays flat, the first question is whether the critic is wrong (over- or
under-estimation, the failure REDQ's ensemble minimum exists to curb at high UTD) or right
about a policy that has not yet found anything better (an exploration problem). REDQ's own
diagnostic answers it: run the policy, and compare the critics' estimate Q(s_t, a_t) with
the discounted return that actually followed.

The critic of a SAC agent estimates the *soft* value of its *stochastic* policy, so the
episodes here sample actions from it (not the deterministic evaluation action) and the
return counts the entropy bonus of every later step, as the critic's target does:
    G_t = r_t + gamma (1 - terminal_t) (-alpha log pi(a_{t+1}|s_{t+1}) + G_{t+1}),
with the rewards the run learns from (ground truth, or its classifier's log p of the next
frame). A drop under VICE with `run.vice_terminal="absorbing"` is valued as the critic values
it: its reward and entropy bonus for ever. Episodes start from oracle placements and run
`horizon` steps past the training episode length, so the return of every step a training
episode holds is cut off with weight at most gamma^(horizon + 1) (0.049 at 300 steps, 0.99).
The critics' numbers are their mean over the ensemble, as REDQ reports them.
"""

from __future__ import annotations

import json
import pathlib

import jax
import jax.numpy as jnp
import numpy as np

from envs import batching, rollout
from harness import atomic


def soft_returns(reward, logp, terminal, alpha: float, discount: float,
                 absorbing: bool = False, entropy: bool = True) -> np.ndarray:
    """Discounted soft returns, float64, `[T, n]` inputs (step t: reward r_t of the step
    taken at s_t, log pi of the action drawn at s_t, terminal_t = the step ended the
    episode). Steps after a terminal one are not used by the caller; the last row keeps
    only its reward (the cut-off). With `absorbing`, a terminal step's state is kept for
    ever at its reward plus the next state's entropy bonus."""
    r, lp = np.asarray(reward, np.float64), np.asarray(logp, np.float64)
    term = np.asarray(terminal, bool)
    bonus = -alpha * lp if entropy else np.zeros_like(lp)
    g = np.zeros_like(r)
    g[-1] = r[-1]
    for t in range(len(r) - 2, -1, -1):
        cont = r[t] + discount * (bonus[t + 1] + g[t + 1])
        stop = r[t] + (discount * (r[t] + bonus[t + 1]) / (1.0 - discount) if absorbing
                       else 0.0)
        g[t] = np.where(term[t], stop, cont)
    return g


def _rollout_program(programs, episodes: int, steps: int):
    """-> jitted (agent_state, vice_state, key) -> per-step arrays `[steps, episodes]`."""
    env, agent, vice = programs.env, programs.agent, programs.vice

    def run(agent_state, vice_state, key):
        k_reset, k_act = jax.random.split(key)

        def policy(state, t):
            a, *values = agent.values(agent_state, state.obs, jax.random.fold_in(k_act, t))
            return a, values

        def record(state, a, values, nxt, t):
            logp, qs, alpha = values
            reward = nxt.reward if vice is None else vice.reward(vice_state, nxt.obs)
            out = {"reward": reward, "logp": logp, "q": jnp.mean(qs, axis=0),
                   "terminal": nxt.done > 0, "nan": nxt.metrics["nan_reset"] > 0,
                   "alpha": jnp.broadcast_to(alpha, logp.shape)}
            if "object_speed" in nxt.metrics:  # reposition: how the valve left the table
                out["object_speed"] = nxt.metrics["object_speed"]
            return out

        # episodes run on past their end: `seed_report` reads the terminals itself
        return rollout.rollout(env, policy, rollout.reset(env, k_reset, episodes),
                               jnp.arange(steps), record)[1]

    return jax.jit(run)


FLING_SPEED = 0.5  # m/s: faster than any push (the wrist moves at most 0.2 m/s)


def exit_speeds(arrays: dict, episode_length: int) -> dict:
    """Reposition: the valve's speed on the step each episode ended off the table ->
    {"exit_speed_median" (m/s, None without such episodes), "flung" (the share of them
    faster than FLING_SPEED)}; {} for tasks without the metric."""
    if "object_speed" not in arrays:
        return {}
    term = np.asarray(arrays["terminal"], bool)[:episode_length]
    if "nan" in arrays:  # a NaN restart also ends an episode; it is not an exit
        term = term & ~np.asarray(arrays["nan"], bool)[:episode_length]
    ended = term.any(0)
    first = term.argmax(0)[ended]
    speed = np.asarray(arrays["object_speed"], np.float64)[first, np.flatnonzero(ended)]
    return {"exit_speed_median": float(np.median(speed)) if speed.size else None,
            "flung": float((speed > FLING_SPEED).mean()) if speed.size else None}


def seed_report(arrays: dict, episode_length: int, discount: float, absorbing: bool,
                entropy: bool) -> dict:
    """The comparison for one seed's episodes (`arrays`: the rollout's outputs, numpy)."""
    term = np.asarray(arrays["terminal"], bool) | np.asarray(arrays["nan"], bool)
    alpha = float(np.asarray(arrays["alpha"])[0, 0])
    g = soft_returns(arrays["reward"], arrays["logp"], arrays["terminal"], alpha, discount,
                     absorbing, entropy)
    T, n = g.shape
    # step t is in the episode while no earlier step ended it; an episode with a NaN restart
    # before it ended is left out whole (one after a drop is past its end)
    alive = np.concatenate([np.ones((1, n), bool), ~np.cumsum(term, 0)[:-1].astype(bool)])
    alive &= ~(np.asarray(arrays["nan"], bool) & alive).any(0)[None]
    alive[episode_length:] = False
    q = np.asarray(arrays["q"], np.float64)
    qs, gs = q[alive], g[alive]
    scale = max(abs(float(gs.mean())), 1e-8) if gs.size else 1.0
    norm = (qs - gs) / scale
    dropped = np.asarray(arrays["terminal"], bool)[:episode_length].any(0)
    return {**exit_speeds(arrays, episode_length),
            "states": int(alive.sum()), "episodes": int(n), "alpha": alpha,
            "dropped": float(dropped.mean()),
            "q": float(qs.mean()), "return": float(gs.mean()),
            "bias": float((qs - gs).mean()), "normalized_bias": float(norm.mean()),
            "normalized_bias_std": float(norm.std()),
            "correlation": (float(np.corrcoef(qs, gs)[0, 1])
                            if qs.size > 1 and qs.std() > 0 and gs.std() > 0 else None),
            "q_start": float(q[0][alive[0]].mean()) if alive[0].any() else None,
            "return_start": float(g[0][alive[0]].mean()) if alive[0].any() else None}


def check_run(run_dir, episodes: int = 16, horizon: int = 300, seed: int = 0,
              log=print) -> dict:
    """Every seed's critic against its policy's soft returns, from the run's newest
    checkpoint; writes RUN_DIR/value_check.json."""
    from harness import rundir

    for name, v, lo in (("episodes", episodes, 1), ("horizon", horizon, 0)):
        if not (isinstance(v, int) and v >= lo):
            raise ValueError(f"{name}={v!r}: allowed an int >= {lo}")
    run = rundir.restore(run_dir, need="a critic")
    cfg, c, ln, chunk, carry = run.cfg, run.compiled, run.lanes, run.chunk, run.carry
    n_seeds = len(ln.seeds)
    run_dir = pathlib.Path(run_dir)
    L = cfg.run.episode_length
    episodes = batching.max_batch(episodes)
    program = _rollout_program(c.programs, episodes, L + horizon)
    vice = c.programs.vice is not None
    absorbing = vice and cfg.run.vice_terminal == "absorbing"
    out_rows = []
    for s in range(n_seeds):
        pick = lambda tree: jax.tree.map(lambda x: jnp.asarray(x[s]), tree)
        arrays = program(pick(carry.agent), pick(carry.vice) if vice else None,
                         jax.random.PRNGKey(seed))
        arrays = jax.tree.map(np.asarray, arrays)
        discount = (float(ln.hp["agent"]["discount"][s]) if ln.hp and "agent" in ln.hp
                    else cfg.agent.discount)
        row = {"seed": int(ln.seeds[s]), "lane": ln.label[s], "chunk": int(chunk),
               "env_step": int(np.asarray(carry.env_steps)[s]),
               **seed_report(arrays, L, discount, absorbing,
                             cfg.agent.backup_entropy)}
        out_rows.append(row)
        lane = f" [{row['lane']}]" if row["lane"] else ""
        log(f"seed {row['seed']}{lane}: Q {row['q']:.2f} vs return {row['return']:.2f} "
            f"(normalized bias {row['normalized_bias']:+.2f} +- "
            f"{row['normalized_bias_std']:.2f}, correlation {row['correlation']}), "
            f"alpha {row['alpha']:.3g}, {row['dropped']:.0%} of episodes dropped"
            + (f" (median exit speed {row['exit_speed_median']:.2f} m/s, "
               f"{row['flung']:.0%} flung)" if row.get("exit_speed_median") is not None
               else ""))
    out = {"run_id": cfg.run_id, "task": cfg.task, "reward": cfg.run.reward,
           "episodes": episodes,
           "horizon": horizon, "seed": seed,
           "cutoff_weight_max": cfg.agent.discount ** (horizon + 1), "per_seed": out_rows}
    path = run_dir / "value_check.json"
    atomic.write_text(path, json.dumps(out, indent=2) + "\n")
    log(f"wrote {path}")
    return out


__all__ = ["check_run", "seed_report", "soft_returns"]
