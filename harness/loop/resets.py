"""Learned resets (paper section 4 and appendix F): BC pick-up, then a scripted wrist roll.

One reset, unbatched and jittable (vmap it over envs/seeds):

1. `pickup_env.reset`: the object lies at a random table pose, the hand open above it.
2. `pickup_steps` control steps of a pick-up policy: the multi-object BC policy with
   probability p_multi, else the current object's BC policy (one draw per reset; both are
   param pytrees of the same network, so the choice is a `jnp.where` over leaves and one
   program serves both). The scripted expert is a third choice, used to measure the upper
   bound of the roll phase (and for demos); its weight is 0 in `make_bc_reset`.
3. `roll_steps` scripted steps ("grip and roll"): the finger targets stay at the pick-up's
   last command (the fist closed on the object), and the wrist targets move linearly, over
   the first ROLL_FRACTION of the phase, from where the lift ended to (0, 0, palm_height)
   with roll 0 -> pi; the rest of the phase holds that pose so the object settles. The
   wrist is commanded by writing `ctrl` directly (the pick-up env only moves x/y/z by
   deltas and never touches roll) and physics runs through `pickup_env.step` with a zero
   wrist delta and the held finger action, so both phases share one scanned step.
4. `inhand_env.state_from_data` turns the physics state into the in-hand episode's start:
   the episode begins wherever the grasp left the object.

Why the fingers stay closed at the end rather than opening to the in-hand neutral cup
(measured in C MuJoCo on 32 expert pick-ups per object, then confirmed in MJX): rolling
with the grip held leaves the object in the palm and at rest in 32/32 valve, T-pipe and
football starts. Opening to scene.NEUTRAL_FINGERS once palm-up lost every valve and T-pipe
and 56% of footballs within 1 s, and no opening tried did much better (distal joints first,
MCP first, thumb first, via a hyper-extended pose, slow, and a random search over
two-keyframe releases with a palm tilt: best 50% / 50% / 25%). The scoop grasp wraps the
distal links around the object's legs / crossbar (friction 1.5), so unfurling drags it off
the palm, and a released football rolls off the palm's side when the grasp left it more
than ~3 cm off centre. So the in-hand policy starts from the grasp, as in the paper ("the
reset policy can grasp the object in a variety of poses, the in-hand policy must learn to
rotate and translate the object").

`reset_steps = pickup_steps + roll_steps`: robot time a reset costs, for the robot-hours
axis.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Callable

import jax
import jax.numpy as jnp
import numpy as np

import envs
from algos.bc import BC, BCConfig, make_bc, train
from envs import batching, demos as demos_lib
from envs.expert_rollout import expert_policy
from envs.rewards import REST_SPEED

if TYPE_CHECKING:
    from harness.config import TrainConfig

ROLL_FRACTION = 0.6  # of roll_steps spent moving; the rest holds palm-up so the object settles
INHAND_TASK = {"valve": "valve_pose_a", "tpipe": "tpipe", "football": "football"}
_WRIST = ("wrist_x", "wrist_y", "wrist_z", "wrist_roll")


def _check_envs(inhand_env, pickup_env):
    ti, tp = inhand_env.task, pickup_env.task
    if ti.kind != "inhand" or tp.kind != "pickup":
        raise ValueError(f"need an in-hand and a pick-up env; got {ti.name!r} ({ti.kind}) "
                         f"and {tp.name!r} ({tp.kind})")
    if ti.object != tp.object:
        raise ValueError(f"in-hand task {ti.name!r} holds the {ti.object}, pick-up task "
                         f"{tp.name!r} the {tp.object}")
    mi, mp = inhand_env.mj_model, pickup_env.mj_model
    same = (mi.nq == mp.nq and mi.nv == mp.nv and mi.nu == mp.nu
            and mi.opt.timestep == mp.opt.timestep
            and inhand_env.config.substeps == pickup_env.config.substeps
            and inhand_env.config.max_contacts == pickup_env.config.max_contacts
            and inhand_env.config.solver_iterations == pickup_env.config.solver_iterations)
    if not same:
        raise ValueError("in-hand and pick-up envs must share the physics model (timestep, "
                         "substeps, solver iterations, max_contacts)")


def _check_bc(bc: BC, pickup_env):
    zeros = {k: jax.ShapeDtypeStruct(tuple(v), jnp.float32)
             for k, v in pickup_env.observation_size.items()}
    view = jax.eval_shape(lambda o: demos_lib.policy_obs(o, 0), zeros)
    want = {k: tuple(v.shape) for k, v in view.items()}
    have = {k: s for k, s, _ in bc.obs_spec}
    if have != want:
        raise ValueError(f"BC policy observes {have}, this pick-up env gives {want} "
                         "(policy view); make the pick-up env with the demos' settings "
                         "(envs.demos.env_overrides)")


def choose_policy(key, weights) -> jax.Array:
    """One categorical draw over (multi-object BC, single-object BC, expert) from weights
    that sum to 1: 0, 1 or 2 (int32). Weight 1 picks that policy for every key."""
    w = jnp.asarray(weights, jnp.float32)
    u = jax.random.uniform(key)
    return jnp.where(u < w[0], 0, jnp.where(u < w[0] + w[1], 1, 2)).astype(jnp.int32)


def make_reset_program(inhand_env, pickup_env, bc: BC | None = None, pickup_steps: int = 70,
                       roll_steps: int = 20) -> Callable:
    """-> program(key, multi_params, single_params, weights) -> (in-hand State, traj).

    weights = (p_multi, p_single, p_expert), one categorical draw per call; with bc=None
    only the expert runs (pass None params). traj = (obs before the action incl. phase,
    action, pick-up success) per control step, [pickup_steps + roll_steps, ...]."""
    _check_envs(inhand_env, pickup_env)
    if bc is not None:
        _check_bc(bc, pickup_env)
    if pickup_steps < 1 or roll_steps < 1:
        raise ValueError(f"pickup_steps={pickup_steps}, roll_steps={roll_steps}: need >= 1")
    P, R = int(pickup_steps), int(roll_steps)
    n_roll = max(1, int(round(ROLL_FRACTION * R)))
    m = pickup_env.mj_model
    wrist_u = np.array([m.actuator(n).id for n in _WRIST])
    goal = jnp.array([0.0, 0.0, inhand_env.config.palm_height, math.pi], jnp.float32)
    expert = expert_policy(pickup_env)

    def program(key, multi_params, single_params, weights):
        k_env, k_sel, k_state = jax.random.split(key, 3)
        state = pickup_env.reset(k_env)
        choice = choose_policy(k_sel, weights)
        if bc is not None:
            params = jax.tree.map(lambda a, b: jnp.where(choice == 0, a, b),
                                  multi_params, single_params)

        def body(state, t):
            obs = demos_lib.policy_obs(state.obs, state.info["t"])
            action = expert(state)
            if bc is not None:
                learned = bc.act(params, jax.tree.map(lambda x: x[None], obs))[0]
                action = jnp.where(choice == 2, action, learned)
            # roll phase: wrist targets written straight into ctrl, fingers held
            k = t - P
            rolling = k >= 0
            data = state.pipeline_state
            cur = data.ctrl[wrist_u]
            remaining = jnp.maximum(n_roll - k, 1).astype(jnp.float32)
            target = jnp.where(k < n_roll, cur + (goal - cur) / remaining, goal)
            ctrl = jnp.where(rolling, data.ctrl.at[wrist_u].set(target), data.ctrl)
            held = jnp.concatenate([jnp.zeros(3), state.info["prev_action"][3:]])
            action = jnp.where(rolling, held, action)
            state = state.replace(pipeline_state=data.replace(ctrl=ctrl))
            state = pickup_env.step(state, action)
            return state, (obs, action, state.metrics["success"])

        state, traj = jax.lax.scan(body, state, jnp.arange(P + R))
        return inhand_env.state_from_data(state.pipeline_state, k_state), traj

    return program


def roll_in_mujoco(model, data, palm_height: float, roll_steps: int = 20,
                   substeps: int = 10) -> None:
    """The same grip-and-roll on C MuJoCo (`mujoco.mj_step`, in place): the reference the
    schedule was tuned on, and a fast CPU cross-check of the MJX program."""
    import mujoco

    u = np.array([model.actuator(n).id for n in _WRIST])
    goal = np.array([0.0, 0.0, palm_height, math.pi])
    n_roll = max(1, int(round(ROLL_FRACTION * roll_steps)))
    for k in range(roll_steps):
        if k < n_roll:
            data.ctrl[u] += (goal - data.ctrl[u]) / (n_roll - k)
        for _ in range(substeps):
            mujoco.mj_step(model, data)


def make_bc_reset(inhand_env, pickup_env, bc_multi_params, bc_single_params, bc: BC,
                  p_multi: float = 0.8, pickup_steps: int = 70, roll_steps: int = 20):
    """-> (reset_fn(key) -> in-hand State, reset_steps). Appendix F: the multi-object BC
    policy with probability p_multi, the current object's otherwise, drawn per reset."""
    if not 0.0 <= p_multi <= 1.0:
        raise ValueError(f"p_multi={p_multi!r}: must be in [0, 1]")
    program = make_reset_program(inhand_env, pickup_env, bc, pickup_steps, roll_steps)
    weights = jnp.array([p_multi, 1.0 - p_multi, 0.0], jnp.float32)

    def reset_fn(key):
        return program(key, bc_multi_params, bc_single_params, weights)[0]

    return reset_fn, int(pickup_steps) + int(roll_steps)


def make_expert_reset(inhand_env, pickup_env, pickup_steps: int = 70, roll_steps: int = 20):
    """The scripted expert + the same roll: the upper bound of the BC reset (sim only: the
    expert reads the object pose)."""
    program = make_reset_program(inhand_env, pickup_env, None, pickup_steps, roll_steps)
    weights = jnp.array([0.0, 0.0, 1.0], jnp.float32)
    return (lambda key: program(key, None, None, weights)[0],
            int(pickup_steps) + int(roll_steps))


def in_palm_at_rest(inhand_env, state) -> jax.Array:
    """Reset success: the object in the palm region (metrics["in_palm"]) and at rest, with
    finite physics. Works batched."""
    v = inhand_env.mj_model.jnt_dofadr[inhand_env.mj_model.joint("object").id]
    d = state.pipeline_state
    speed = jnp.linalg.norm(d.qvel[..., v:v + 3], axis=-1)
    finite = jnp.all(jnp.isfinite(d.qpos), -1) & jnp.all(jnp.isfinite(d.qvel), -1)
    return (state.metrics["in_palm"] > 0.5) & (speed < REST_SPEED) & finite


def reset_success(reset_fn, inhand_env, starts: int = 32, seed: int = 0, chunk: int = 64):
    """-> (rate, per-start bool array): the fraction of resets that leave the object resting
    in the palm. Runs `jit(vmap(reset_fn))` over chunks of starts."""
    run = jax.jit(jax.vmap(reset_fn))
    keys = jax.random.split(jax.random.PRNGKey(seed), starts)
    state = batching.map_chunks(run, keys, batching.max_batch(chunk))
    flags = np.asarray(in_palm_at_rest(inhand_env, state))
    return float(flags.mean()), flags


def obs_spec_of(dataset: dict) -> dict:
    return {k: jax.ShapeDtypeStruct(tuple(v.shape[1:]), v.dtype)
            for k, v in dataset["obs"].items()}


def prepare_bc(objects_demos: dict, current_object: str, config: BCConfig, key: jax.Array):
    """Train the two reset policies of appendix F from a demo dataset (envs.demos format):
    one on every object's demos, one on `current_object`'s. -> (bc, multi_params,
    single_params)."""
    if current_object not in objects_demos["objects"]:
        raise ValueError(f"no demos of {current_object!r}; have "
                         f"{sorted(objects_demos['objects'])}")
    multi = demos_lib.flatten(objects_demos)
    single = demos_lib.flatten(objects_demos, [current_object])
    bc = make_bc(config, obs_spec_of(multi), multi["action"].shape[-1])
    k_m, k_s, k_tm, k_ts = jax.random.split(key, 4)
    out = []
    for k_init, k_train, ds in ((k_m, k_tm, multi), (k_s, k_ts, single)):
        state = bc.init(k_init, ds)
        state, _ = train(bc, state, ds, k_train)
        out.append(state.params)
    return bc, out[0], out[1]


def evaluate_resets(demos: dict, config: BCConfig, starts: int = 64, seed: int = 0,
                    p_multi: float = 0.8, objects=None, chunk: int = 64,
                    pickup_steps: int = 70, roll_steps: int = 20, log=print) -> dict:
    """Appendix F's table: per object, the fraction of resets that end with the object at
    rest in the palm, for the BC reset ("bc": the p_multi mix), each BC policy alone
    ("bc_multi", "bc_single") and the scripted expert + roll ("expert", the upper bound),
    all on the same starts. The multi-object policy is trained once and shared; one reset
    program per object serves all four (the policy weights are an argument).
    -> {obj: {"bc", "bc_multi", "bc_single", "expert", "pickup_expert"}}."""
    key = jax.random.PRNGKey(seed)
    multi_ds = demos_lib.flatten(demos)
    bc = make_bc(config, obs_spec_of(multi_ds), multi_ds["action"].shape[-1])
    key, k1, k2 = jax.random.split(key, 3)
    multi, m_metrics = train(bc, bc.init(k1, multi_ds), multi_ds, k2)
    log(f"multi-object BC ({multi_ds['action'].shape[0]} steps of data): final loss "
        f"{float(np.mean(m_metrics['bc_loss'][-100:])):.4f}")
    modes = {"bc": (p_multi, 1.0 - p_multi, 0.0), "bc_multi": (1.0, 0.0, 0.0),
             "bc_single": (0.0, 1.0, 0.0), "expert": (0.0, 0.0, 1.0)}
    out = {}
    for obj in (objects or list(demos["objects"])):
        ds = demos_lib.flatten(demos, [obj])
        key, k1, k2 = jax.random.split(key, 3)
        single, s_metrics = train(bc, bc.init(k1, ds), ds, k2)
        inhand, pickup = make_envs(obj, demos)
        prog = make_reset_program(inhand, pickup, bc, pickup_steps, roll_steps)
        run = jax.jit(jax.vmap(prog, in_axes=(0, None, None, None)))
        keys = jax.random.split(jax.random.PRNGKey(seed + 1), starts)
        res = {}
        for mode, w in modes.items():
            def outcome(ks, w=jnp.asarray(w)):
                state, traj = run(ks, multi.params, single.params, w)
                return in_palm_at_rest(inhand, state), traj[2][:, pickup_steps - 1]

            ok, lifted = batching.map_chunks(outcome, keys, batching.max_batch(chunk))
            res[mode] = float(np.asarray(ok).mean())
            if mode == "expert":
                res["pickup_expert"] = float((np.asarray(lifted) > 0.5).mean())
        log(f"{obj}: single-object BC final loss "
            f"{float(np.mean(s_metrics['bc_loss'][-100:])):.4f}; reset success {res}")
        out[obj] = res
    return out


def make_envs(obj: str, demos: dict | None = None, **inhand_overrides):
    """(in-hand env, pick-up env) for `obj`; the pick-up env observes what the demos did."""
    pick_kw = demos_lib.env_overrides(demos) if demos is not None else {}
    return envs.make(INHAND_TASK[obj], **inhand_overrides), envs.make(f"pickup_{obj}",
                                                                      **pick_kw)


def pickup_overrides(cfg: TrainConfig) -> dict:
    """The pick-up env observes what the demos recorded: cameras when the run has pixels,
    else the privileged object pose (state-only BC could not find the object)."""
    r = cfg.run
    return {"pixels": r.pixels, "image_size": r.image_size, "privileged": not r.pixels}


def bc_reset_program(cfg: TrainConfig, env):
    """-> (BC module, reset program(key, multi, single, weights)) for the run's object."""
    pickup = envs.make(f"pickup_{envs.TASK_SPECS[cfg.task].object}", **pickup_overrides(cfg))
    spec = jax.eval_shape(lambda k: demos_lib.policy_obs(pickup.reset(k).obs, 0),
                          jax.random.PRNGKey(0))
    bc = make_bc(cfg.reset.bc, spec, pickup.action_size)
    program = make_reset_program(env, pickup, bc, cfg.reset.pickup_steps, cfg.reset.roll_steps)
    return bc, program


__all__ = ["INHAND_TASK", "ROLL_FRACTION", "bc_reset_program", "choose_policy", "in_palm_at_rest",
           "make_bc_reset", "make_envs", "make_expert_reset", "make_reset_program",
           "pickup_overrides", "prepare_bc", "reset_success"]

