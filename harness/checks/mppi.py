"""A planner with the simulator as its model: what the task allows, above the learned curves.

The reference levels (`harness.checks.reference`) say what learning nothing scores; this says what
an agent that knows the dynamics can reach within the same episode, reward and success
criterion. If it solves the task, flat learning curves are the learner's problem; if it
does not, the scene, the reward or the criterion is.

MPPI (Williams et al., "Information theoretic MPC", 2017): every control step, `samples`
action sequences of `horizon` steps are drawn around the current plan (Gaussian noise,
clipped to the action box; one sample is the plan itself), rolled out from the true state
in C MuJoCo (`mujoco.rollout`), and scored by the env's own ground-truth reward
(`Env.score`: the same terms, scales and drop as training). The plan becomes the average
of the samples weighted by exp(return / (temperature x spread of returns)); its first
action is applied, and the plan shifts by one step. A sampled sequence's return stops at
its first drop (the drop's charge included), as the episode would.

With `checked` (the default since 2026-12-22) that average is rolled out too before it is
applied, and where it scores below the best sampled sequence, that sequence is the plan
instead. The average is a sequence nobody scored: on reposition_valve, where the hand pushes
the valve through contacts, it fell below the best sample in 95-98% of steps, and applying
it flicked valves off the table (analysis/benchmarks/NOTES.md, 2026-12-22).

Physics runs in C MuJoCo, not MJX: both integrate the same model, but contacts and solver
details differ, so these numbers describe the task in C MuJoCo. The executed episode is
scored from its states with kinematics recomputed from qpos (MJX's step scores the
kinematics of the last substep's start, one 10 ms integration step behind). Success is read
on the episode's last step and the return summed until the episode ends, as in
`harness.evaluate`. Starts are the env's oracle resets from `split(fold_in(PRNGKey(seed), 0),
episodes)`.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time

import jax
import jax.numpy as jnp
import mujoco
import mujoco.rollout
import numpy as np
from mujoco import mjx

import envs
from envs import batching, rewards
from harness.provenance import environment


@dataclasses.dataclass(frozen=True)
class MPPIConfig:
    samples: int = 128  # action sequences a control step
    horizon: int = 10  # control steps each (1 s at 10 Hz)
    noise: float = 0.3  # std of the Gaussian around the plan, in action units ([-1, 1])
    temperature: float = 0.1  # of the spread (max - min) of the sampled returns
    checked: bool = True  # apply the average only where it scores no less than the best sample

    def __post_init__(self):
        for name, low in (("samples", 2), ("horizon", 1)):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < low:
                raise ValueError(f"{name}={v!r}; allowed: an integer >= {low}")
        for name in ("noise", "temperature"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name}={v!r}; allowed: a number > 0")
        if not isinstance(self.checked, bool):
            raise ValueError(f"checked={self.checked!r}; allowed: True or False")


@functools.lru_cache(maxsize=None)
def make_scorer(env):
    """-> jitted score(qpos [..., H, nq], qvel [..., H, nv], info) -> (reward, done,
    success, info after the last state): reward, done and success [..., H], the
    ground-truth terms of each state of a sequence, carrying the episode's info (the
    progress terms' previous angle or palm distance) along it. One per env object
    (`envs.make` shares them), so planners of one env share its compiled programs."""
    template = mjx.put_data(env.mj_model, mujoco.MjData(env.mj_model))
    model = env.mjx_model

    def one(qpos, qvel, info):
        def step(info, x):
            d = mjx.kinematics(model, template.replace(qpos=x[0], qvel=x[1]))
            reward, done, metrics, new = env.score(d, info)
            return {**info, **new}, (reward, done, metrics["success"])

        last, out = jax.lax.scan(step, info, (qpos, qvel))
        return (*out, last)

    def score(qpos, qvel, info):
        lead = qpos.shape[:-2]
        flat = lambda x: x.reshape((-1,) + x.shape[-2:])
        *out, last = jax.vmap(one, in_axes=(0, 0, None))(flat(qpos), flat(qvel), info)
        return (*(o.reshape(lead + o.shape[-1:]) for o in out),
                jax.tree.map(lambda x: x.reshape(lead + x.shape[1:]), last))

    return jax.jit(score)


def sequence_returns(reward: np.ndarray, done: np.ndarray) -> np.ndarray:
    """[K, H] rewards and done flags -> [K] returns up to and including each sequence's first
    done step (nothing after it counts)."""
    done = np.asarray(done) > 0
    before = np.concatenate([np.zeros_like(done[:, :1]), done[:, :-1]], axis=1)
    alive = ~np.logical_or.accumulate(before, axis=1)
    return (np.asarray(reward, np.float64) * alive).sum(axis=1)


def plan_weights(returns: np.ndarray, temperature: float) -> np.ndarray:
    """MPPI's weights: softmax of returns over temperature x their spread (sum to 1). A
    return of -inf (a rollout that diverged) weighs 0; if every one is, all weigh alike."""
    r = np.asarray(returns, np.float64)
    ok = np.isfinite(r)
    if not ok.any():
        return np.full(r.shape, 1.0 / r.size)
    spread = max(float(r[ok].max() - r[ok].min()), 1e-9)
    w = np.exp((r - r[ok].max()) / (temperature * spread))
    return w / w.sum()


def diverged(start_time: float, times: np.ndarray) -> np.ndarray:
    """[K, T] simulation times after each physics step of K rollouts from `start_time` -> [K]
    whether each one diverged: C MuJoCo resets unstable data to qpos0 (time 0), and the
    table tasks' qpos0 has the object at the table centre, so on reposition_valve a
    diverged rollout would score as the task solved."""
    t = np.concatenate([np.full((len(times), 1), start_time), np.asarray(times)], axis=1)
    return np.any(np.diff(t, axis=1) <= 0, axis=1)


def choose_plan(average: np.ndarray, average_return: float, actions: np.ndarray,
                returns: np.ndarray) -> tuple[np.ndarray, bool]:
    """-> (plan, fell back): MPPI's weighted `average` [H, A] where its own rollout scored
    `average_return` >= the best of the sampled `actions` [K, H, A] (`returns` [K]), else
    that best sequence, so the applied plan is never worse than one the planner scored."""
    best = int(np.argmax(returns))
    if average_return >= float(returns[best]):
        return average, False
    return np.asarray(actions[best]), True


@functools.lru_cache(maxsize=None)
def _commands(env):
    """-> jitted (targets [nu], actions [K, H, A]) -> the targets of each step [K, H, nu]."""
    def sequence(ctrl, actions):
        def step(c, a):
            c = env.command(c, a)
            return c, c
        return jax.lax.scan(step, ctrl, actions)[1]

    return jax.jit(jax.vmap(sequence, in_axes=(None, 0)))


@functools.lru_cache(maxsize=None)
def _starts(env):
    """-> jitted keys [N, 2] -> N reset states: one program per env object, as above."""
    return jax.jit(jax.vmap(env.reset))


class Planner:
    """MPPI on one C MuJoCo episode of `env`'s task; `run_episode` plays one start."""

    def __init__(self, env, cfg: MPPIConfig = MPPIConfig()):
        self.env, self.cfg = env, cfg
        self.model = env.mj_model
        self.substeps = env.config.substeps
        self.score = make_scorer(env)
        self._command = _commands(env)
        self._spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        self._data = mujoco.MjData(self.model)
        nq, nv = self.model.nq, self.model.nv
        self._qpos = slice(1, 1 + nq)  # FULLPHYSICS: time, qpos, qvel, ...
        self._qvel = slice(1 + nq, 1 + nq + nv)

    def _rollout(self, data, actions) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """[K, H, A] actions from `data` -> qpos [K, H, nq], qvel [K, H, nv] after each
        control step, and [K] whether each rollout diverged (`diverged`)."""
        ctrl = np.asarray(self._command(jnp.asarray(data.ctrl, jnp.float32),
                                        jnp.asarray(actions, jnp.float32)), np.float64)
        control = np.repeat(ctrl, self.substeps, axis=1)  # one target held for a step
        state0 = np.empty(mujoco.mj_stateSize(self.model, self._spec))
        mujoco.mj_getState(self.model, data, state0, self._spec)
        initial = np.broadcast_to(state0, (len(actions), state0.size)).copy()
        # the solver's warm start too, as the real episode's next step has it (measured on
        # valve_pose_a: no difference with Newton's 3 iterations, but not every model is that)
        warm = np.broadcast_to(data.qacc_warmstart, (len(actions), self.model.nv)).copy()
        states, _ = mujoco.rollout.rollout(self.model, self._data, initial, control,
                                           initial_warmstart=warm)
        ends = states[:, self.substeps - 1::self.substeps]
        return ends[..., self._qpos], ends[..., self._qvel], diverged(data.time, states[..., 0])

    def _returns(self, data, actions, info) -> np.ndarray:
        """[K, H, A] actions from `data` -> their [K] returns under the env's reward; -inf
        for a rollout that diverged, so it is never the plan."""
        qpos, qvel, bad = self._rollout(data, actions)
        r, done, _, _ = self.score(jnp.asarray(qpos, jnp.float32),
                                   jnp.asarray(qvel, jnp.float32), info)
        return np.where(bad, -np.inf, sequence_returns(np.asarray(r), np.asarray(done)))

    def _apply(self, d, action) -> np.ndarray:
        """One control step of the real episode, in place: -> the targets applied."""
        ctrl = self._command(jnp.asarray(d.ctrl, jnp.float32),
                             jnp.asarray(action[None, None], jnp.float32))
        d.ctrl[:] = np.asarray(ctrl)[0, 0]
        for _ in range(self.substeps):
            mujoco.mj_step(self.model, d)
        return d.ctrl.copy()

    def run_episode(self, state, rng: np.random.Generator, record: list | None = None) -> dict:
        """One episode from the env `state` (an unbatched reset): -> {"success", "return",
        "steps", "dropped", "diverged", "success_steps", "fallback_steps"}; success_steps
        counts the steps whose state met the success criterion (success is read on the last
        one only), fallback_steps those that applied the best sample instead of the average.
        A step whose physics diverged (C MuJoCo reset the data) ends the episode there, with
        no success and that step unscored, as an MJX env's NaN restart does. With a `record`
        list, each step appends (qpos, qvel, warm start, targets applied, qpos after) for
        `mjx_gap`."""
        cfg, env = self.cfg, self.env
        A, L = env.action_size, env.episode_length
        d = mujoco.MjData(self.model)
        ps = state.pipeline_state
        d.qpos[:], d.qvel[:], d.ctrl[:] = (np.asarray(x) for x in (ps.qpos, ps.qvel, ps.ctrl))
        mujoco.mj_forward(self.model, d)
        info = {k: v for k, v in state.info.items() if k in rewards.INFO_KEYS}
        plan = np.broadcast_to(env.hold_action(), (cfg.horizon, A)).astype(np.float64)
        total, success, dropped, blew, t, held, fell = 0.0, 0.0, False, False, 0, 0, 0
        for t in range(L):
            noise = rng.normal(0.0, cfg.noise, (cfg.samples, cfg.horizon, A))
            noise[0] = 0.0
            actions = np.clip(plan[None] + noise, -1.0, 1.0)
            returns = self._returns(d, actions, info)
            plan = np.tensordot(plan_weights(returns, cfg.temperature), actions, axes=1)
            if cfg.checked:
                plan, back = choose_plan(plan, float(self._returns(d, plan[None], info)[0]),
                                         actions, returns)
                fell += int(back)
            action = plan[0]
            plan = np.concatenate([plan[1:], plan[-1:]])
            before = (d.qpos.copy(), d.qvel.copy(), d.qacc_warmstart.copy())
            clock = d.time
            ctrl = self._apply(d, action)
            if d.time <= clock:
                blew, success = True, 0.0
                break
            if record is not None:
                record.append((*before, ctrl, d.qpos.copy()))
            r, done, succ, after = self.score(jnp.asarray(d.qpos[None, None], jnp.float32),
                                              jnp.asarray(d.qvel[None, None], jnp.float32),
                                              info)
            info = jax.tree.map(lambda x: x[0], after)
            total += float(r[0, 0])
            success = float(succ[0, 0])
            held += int(success > 0)
            if float(done[0, 0]) > 0:
                dropped, success = True, 0.0
                break
        return {"success": success, "return": total, "steps": t + 1, "dropped": dropped,
                "diverged": blew, "success_steps": held, "fallback_steps": fell}


def mjx_gap(env, record: list) -> dict:
    """How far MJX's step lands from C MuJoCo's on the planner's own states: each recorded
    (qpos, qvel, solver warm start, targets, C MuJoCo's next qpos) is stepped once in MJX
    (`substeps` x `mjx.step` with the same targets and warm start), and the object's pose
    compared.
    -> {"steps", "angle_gap_deg" / "position_gap_mm": mean and p95 of the difference between
    the two next poses, "angle_change_deg" / "position_change_mm": the same statistics of
    how far C MuJoCo moved the object in that step, for scale}."""
    m = env.mj_model
    o = m.jnt_qposadr[m.joint("object").id]
    q, v, w, c, nxt = (np.stack(x) for x in zip(*record))
    template = mjx.put_data(m, mujoco.MjData(m))

    def step(qpos, qvel, warm, ctrl):
        d = template.replace(qpos=qpos, qvel=qvel, qacc_warmstart=warm, ctrl=ctrl)
        d = jax.lax.fori_loop(0, env.config.substeps, lambda _, d: mjx.step(env.mjx_model, d), d)
        return d.qpos

    run = jax.jit(jax.vmap(step))
    f32 = lambda x: jnp.asarray(x, jnp.float32)
    rows = np.arange(len(record))
    at = lambda x, i: f32(x[np.asarray(i)])
    got = np.asarray(batching.map_chunks(lambda i: run(at(q, i), at(v, i), at(w, i), at(c, i)),
                                         rows, batching.max_batch(len(rows))), np.float64)

    def angle(a, b):  # degrees between unit quaternions
        dot = np.abs(np.sum(a * b, -1)) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1))
        return np.degrees(2.0 * np.arccos(np.clip(dot, 0.0, 1.0)))

    def stats(x):
        return {"mean": float(np.mean(x)), "p95": float(np.percentile(x, 95))}

    quat = slice(o + 3, o + 7)
    pos = slice(o, o + 3)
    return {"steps": len(record),
            "angle_gap_deg": stats(angle(got[:, quat], nxt[:, quat])),
            "position_gap_mm": stats(1e3 * np.linalg.norm(got[:, pos] - nxt[:, pos], axis=-1)),
            "angle_change_deg": stats(angle(q[:, quat], nxt[:, quat])),
            "position_change_mm": stats(1e3 * np.linalg.norm(q[:, pos] - nxt[:, pos], axis=-1))}


def mppi_levels(task: str, episodes: int = 16, seed: int = 0, cfg: MPPIConfig = MPPIConfig(),
                log=print, check_mjx: int = 0, **overrides) -> dict:
    """-> the `reboot reference` file layout with one policy, "mppi", plus "planner"
    (its settings), "simulator" and the per-episode results; with check_mjx > 0 also
    "mjx_gap" (`mjx_gap` on that many of the episodes' steps, evenly spaced)."""
    for name, v, low in (("episodes", episodes, 1), ("check_mjx", check_mjx, 0)):
        if not isinstance(v, int) or isinstance(v, bool) or v < low:
            raise ValueError(f"{name}={v!r}; allowed: an integer >= {low}")
    env = envs.make(task, **overrides)
    planner = Planner(env, cfg)
    keys = jax.random.split(jax.random.fold_in(jax.random.PRNGKey(seed), 0), episodes)
    starts = _starts(env)(keys)
    rng = np.random.default_rng(seed)
    results, record, t0 = [], [], time.perf_counter()
    for i in range(episodes):
        start = jax.tree.map(lambda x: x[i], starts)
        res = planner.run_episode(start, rng, record if check_mjx else None)
        results.append(res)
        log(f"episode {i + 1}/{episodes}: success {res['success']:.0f}  return "
            f"{res['return']:.1f}  steps {res['steps']}  best sample applied "
            f"{res['fallback_steps']}  ({time.perf_counter() - t0:.0f} s)")
    s = np.array([r["success"] for r in results])
    ret = np.array([r["return"] for r in results])
    n = len(results)
    level = {"success": float(s.mean()),
             "success_stderr": math.sqrt(s.mean() * (1 - s.mean()) / n),
             "return": float(ret.mean()),
             "return_stderr": float(ret.std(ddof=1) / math.sqrt(n)) if n > 1 else None,
             "dropped": float(np.mean([r["dropped"] for r in results])),
             "diverged": float(np.mean([r["diverged"] for r in results]))}
    extra = {}
    if check_mjx:
        pick = np.unique(np.linspace(0, len(record) - 1, min(check_mjx, len(record))).astype(int))
        extra["mjx_gap"] = mjx_gap(env, [record[i] for i in pick])
    return {"task": task, "episodes": n, "episode_length": env.episode_length,
            "seed": int(seed), "env_config": dataclasses.asdict(env.config),
            "reward_scales": rewards.scales(env.task, env.config.reward_scales),
            "env": environment(), "simulator": f"C MuJoCo {mujoco.__version__}",
            "planner": {"method": "mppi", **dataclasses.asdict(cfg)},
            "seconds": time.perf_counter() - t0,
            "policies": {"mppi": level}, "per_episode": results, **extra}


__all__ = ["MPPIConfig", "Planner", "choose_plan", "diverged", "make_scorer", "mjx_gap",
           "mppi_levels", "plan_weights", "sequence_returns"]
