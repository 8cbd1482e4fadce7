"""`reboot bench update`: RLPD critic updates/s (state and pixel agents, vmapped over seeds),
where the time goes, and what a pixel agent's replay costs in device memory.

Each timed program is `jit(vmap over seeds)` of a `lax.scan` of `iters` steps, so dispatch
overhead is amortised the way the training loop amortises it. One step of the full program
is what the loop does per env step: draw a 50/50 prior/online batch of `[utd, 256]` from
device-resident replay, then `update` (UTD critic steps, one actor and one temperature
step). The split programs time the pieces alone on a fixed batch: sampling, DrQ shifts,
the critic gradient (encoder included) and the actor gradient.
"""

from __future__ import annotations

import dataclasses
import gc
import time

import jax
import jax.numpy as jnp
import numpy as np

from algos import drq, replay
from algos.encoders import pixel_keys
from algos.rlpd import RLPDConfig, make_rlpd, redq_subset
from harness.bench import flops, hlo_census, kernel_profile
from harness.loop.transitions import example_transition


def obs_spec(kind: str, state_dim: int = 50, image_size: int = 64) -> dict:
    """state: proprio-sized vector; pixels: two cameras + proprio (as the envs emit)."""
    spec = {"state": jax.ShapeDtypeStruct((state_dim,), jnp.float32)}
    if kind == "pixels":
        for cam in ("overhead", "palm"):
            spec[cam] = jax.ShapeDtypeStruct((image_size, image_size, 3), jnp.uint8)
    elif kind != "state":
        raise ValueError(f"kind={kind!r}; allowed: state, pixels")
    return spec


def _filled(buf: replay.Buffer, key, random: bool = True) -> replay.BufferState:
    """A full buffer. Images get a hashed pixel pattern (one fused elementwise kernel, no
    4-byte intermediate the size of the buffer); floats are random when `random`."""
    st = buf.init()
    leaves, tree = jax.tree.flatten(st.data)
    keys = jax.random.split(key, len(leaves))
    salt = jax.random.bits(key, (), jnp.uint32)

    def fill(k, x):
        if x.dtype == jnp.uint8:
            flat = jax.lax.iota(jnp.uint32, x.size).reshape(x.shape)
            return ((flat * jnp.uint32(2654435761) + salt) >> 13).astype(jnp.uint8)
        if x.dtype == jnp.bool_ or not random:
            return jnp.zeros(x.shape, x.dtype)
        return jax.random.normal(k, x.shape, jnp.float32).astype(x.dtype)

    data = jax.tree.unflatten(tree, [fill(k, x) for k, x in zip(keys, leaves)])
    return st.replace(data=data, valid=jnp.ones_like(st.valid))


def _nbytes(tree) -> int:
    return int(sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(tree)))


def _peak_bytes() -> dict:
    stats = jax.devices()[0].memory_stats() or {}
    return {"peak_bytes_in_use": stats.get("peak_bytes_in_use"),
            "bytes_in_use": stats.get("bytes_in_use"), "bytes_limit": stats.get("bytes_limit")}


class _Setup:
    """Agent + buffers + sampler for `n` seeds, shared by the timed programs."""

    def __init__(self, kind, n, cfg, action_size, online_capacity, prior_capacity,
                 image_size, abstract: bool = False):
        """`abstract`: shapes only (`jax.eval_shape`), nothing allocated: enough to compile
        a program and read XLA's memory account."""
        self.n, self.cfg, self.A = n, cfg, action_size
        spec = obs_spec(kind, image_size=image_size)
        self.cams = pixel_keys(spec)
        self.agent = make_rlpd(cfg, spec, action_size)
        ex = self.example = example_transition(spec, action_size)
        online = self.online_buffer = replay.make_buffer(online_capacity, ex)
        prior = replay.make_prior_buffer(prior_capacity, ex)
        self.sampler = replay.make_mixed_sampler(online, prior, cfg.batch_size,
                                                 num_batches=cfg.utd)
        keys = jax.random.split(jax.random.PRNGKey(0), 3 * n).reshape(3, n, -1)
        make = jax.eval_shape if abstract else (lambda f, *a: jax.jit(f)(*a))
        self.agent_state = make(jax.vmap(self.agent.init), keys[0])
        self.online = make(jax.vmap(lambda k: _filled(online, k)), keys[1])
        self.prior = make(jax.vmap(lambda k: _filled(prior, k)), keys[2])
        self.online_bytes_per_transition = _nbytes(self.online) / n / online_capacity
        self.batch = make(jax.vmap(self.sampler), self.online, self.prior, keys[0])

    def update_flops(self) -> dict:
        """Matmul + conv FLOPs of one seed's full update (sample, UTD critic steps, actor,
        temperature), counted from the jaxpr (`harness.bench.flops`)."""
        def one(tree):
            return jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape[1:], x.dtype), tree)

        def full(state, online, prior, key):
            k1, k2 = jax.random.split(key)
            return self.agent.update(state, self.sampler(online, prior, k1), k2)

        return flops.count(full, one(self.agent_state), one(self.online), one(self.prior),
                           jax.eval_shape(lambda: jax.random.PRNGKey(0)))

    def program(self, which: str, iters: int, seed_batch: int | None = None):
        """`seed_batch`: vmap that many seeds at a time and run the groups one after
        another (`lax.map(batch_size=...)`); None vmaps all of them."""
        ag, sampler, cfg, cams, A = self.agent, self.sampler, self.cfg, self.cams, self.A
        B, N, M = cfg.batch_size, cfg.num_critics, cfg.num_min

        def full(carry, key, online, prior, batch):
            k1, k2 = jax.random.split(key)
            state, m = ag.update(carry, sampler(online, prior, k1), k2)
            return state, m["critic_loss"]

        def update(carry, key, online, prior, batch):
            state, m = ag.update(carry, batch, key)
            return state, m["critic_loss"]

        def sample(carry, key, online, prior, batch):
            b = sampler(online, prior, key)
            return carry, sum(jnp.sum(x.astype(jnp.float32)) for x in jax.tree.leaves(b))

        def augment(carry, key, online, prior, batch):
            b = drq.augment_batch(key, jax.tree.map(lambda x: x[0], batch), cams)
            return carry, sum(jnp.sum(b["obs"][c].astype(jnp.float32)) for c in cams)

        def critic(carry, key, online, prior, batch):
            mb = jax.tree.map(lambda x: x[0], batch)
            ke, ks = jax.random.split(key)
            g, _ = jax.grad(ag.losses.critic, has_aux=True)(
                carry.critic_params, carry.target_critic_params, carry.actor_params,
                carry.log_alpha, mb, jax.random.normal(ke, (B, A)), redq_subset(ks, N, M))
            return carry, sum(jnp.sum(x) for x in jax.tree.leaves(g))

        def actor(carry, key, online, prior, batch):
            mb = jax.tree.map(lambda x: x[0], batch)
            g, _ = jax.grad(ag.losses.actor, has_aux=True)(
                carry.actor_params, carry.critic_params, carry.log_alpha, mb["obs"],
                jax.random.normal(key, (B, A)))
            return carry, sum(jnp.sum(x) for x in jax.tree.leaves(g))

        body = {"full": full, "update": update, "sample": sample, "augment": augment,
                "critic": critic, "actor": actor}[which]

        def run(state, online, prior, batch, key):
            def step(c, k):
                return body(c, k, online, prior, batch)
            return jax.lax.scan(step, state, jax.random.split(key, iters))

        keys = jax.random.split(jax.random.PRNGKey(1), self.n)
        args = (self.agent_state, self.online, self.prior, self.batch, keys)
        if _group(seed_batch, self.n) is None:
            prog = jax.vmap(run)
        else:
            def prog(*a):
                return jax.lax.map(lambda t: run(*t), a, batch_size=seed_batch)
        compiled = jax.jit(prog).lower(*args).compile()

        def thunk():
            return compiled(*args)

        thunk.hlo = compiled.as_text  # the optimised program, for the kernel census
        return thunk


def _time(thunk, repeats: int = 2) -> float:
    jax.block_until_ready(thunk())  # compile + warm-up
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(thunk())
        best = min(best, time.perf_counter() - t0)
    return float(best)


def _kernels(hlo: str, iters: int) -> dict:
    """Kernel launches per agent-update of the full program (`harness.bench.hlo_census`), with
    the ten most frequent opcodes' and the fifteen busiest code scopes' shares, and the
    bytes its stand-alone copies and transposes write."""
    try:
        c = hlo_census.census(hlo)
    except ValueError as e:  # keep the rate; say why the count is missing
        return {"kernels_per_update": None, "kernel_census_error": str(e)}
    return {"kernels_per_update": c["kernels"] / iters,
            "layout_copy_bytes_per_update": c["layout_bytes"] / iters,
            "kernels_per_update_by_op": {k: v / iters for k, v in
                                         list(c["by_op"].items())[:10]},
            "kernels_per_update_by_scope": {k: v / iters for k, v in
                                            list(c["by_scope"].items())[:15]}}


def _profile_line(p: dict) -> str:
    areas = ", ".join(f"{k} {v:.2f}" for k, v in list(p["ms_by_area"].items())[:8])
    return (f"\n  profile: {p['wall_ms']:.2f} ms/update wall, busy {p['busy_fraction']:.2f}; "
            f"ms by area: {areas}")


# the timed programs' sizes (the memory entry has its own: the issue's 200K + 60K buffers)
ACTION_SIZE, TIMED_CAPACITY, IMAGE_SIZE = 16, 10_000, 64


def throughput(kind: str, n: int, cfg: RLPDConfig, action_size: int = ACTION_SIZE,
               iters: int = 50, capacity: int = TIMED_CAPACITY, image_size: int = IMAGE_SIZE,
               split: bool = True,
               profile: bool = False, seed_batch: int | None = None, log=print,
               setup: "_Setup | None" = None) -> dict:
    """One entry: the full program's rate and kernel count; with `split`, each piece timed
    alone; with `profile`, the full program's device time by code scope (`kernel_profile`).
    `seed_batch`: seeds vmapped together, the groups run in turn (None: all at once).
    `setup`: the agent and buffers of an earlier entry with the same kind, seeds and config
    (built here when None)."""
    s = setup or _Setup(kind, n, cfg, action_size, capacity, capacity, image_size)
    seed_batch = _group(seed_batch, n)
    full = s.program("full", iters, seed_batch)
    secs = _time(full)
    kernels = _kernels(full.hlo(), iters)
    entry = {"kind": kind, "seeds": n, "iters": iters, "utd": cfg.utd,
             "batch_size": cfg.batch_size, "seed_batch": seed_batch or n, "seconds": secs,
             "ensemble_input": cfg.ensemble_input,
             **({"encoder": cfg.encoder, "encoder_kwargs": dict(cfg.encoder_kwargs)}
                if kind == "pixels" else {}),
             "critic_updates_per_s": n * iters * cfg.utd / secs,
             "updates_per_s": n * iters / secs, **kernels}
    work = s.update_flops()
    entry["flops_per_update"] = work["flops"]  # one seed's update; matmuls + convs only
    entry["achieved_tflops"] = work["flops"] * entry["updates_per_s"] / 1e12
    if profile:
        try:
            entry["profile_per_update"] = kernel_profile.profile(full, full.hlo(), per=iters)
        except Exception as e:  # noqa: BLE001 - keep the rate; say why the trace is missing
            entry["profile_error"] = f"{type(e).__name__}: {e}"
    if split:
        parts = ["sample", "update", "critic", "actor"] + (["augment"] if s.cams else [])
        # ms per agent-update (one env step's worth of learning), each piece alone
        entry["split_ms_per_update"] = {
            p: 1e3 * _time(s.program(p, iters, seed_batch)) / iters for p in parts}
        entry["split_ms_per_update"]["full"] = 1e3 * secs / iters
        entry["split_note"] = ("critic/actor/augment: one gradient on one minibatch "
                               "(update runs utd critic steps + 1 actor step)")
    enc = (f" {cfg.encoder}" if kind == "pixels" and cfg.encoder != "conv" else "") + "".join(
        f" {k}={v}" for k, v in entry.get("encoder_kwargs", {}).items())
    grp = f" seed_batch={seed_batch}" if seed_batch else ""
    grp += f" ensemble_input={cfg.ensemble_input}" if cfg.ensemble_input != "shared" else ""
    log(f"update {kind}{enc} seeds={n}{grp}: {entry['critic_updates_per_s']:,.0f} critic updates/s"
        f" ({entry['kernels_per_update'] or 0:,.0f} kernels per update, "
        f"{entry['flops_per_update'] / 1e9:.2f} GFLOP per seed-update, "
        f"{entry['achieved_tflops']:.2f} TFLOP/s)"
        + (f"  split ms {', '.join(f'{k} {v:.2f}' for k, v in entry['split_ms_per_update'].items())}"
           if split else "")
        + (_profile_line(entry["profile_per_update"]) if "profile_per_update" in entry
           else ""))
    if setup is None:
        del s
        gc.collect()
    return entry


def _group(seed_batch: int | None, n: int) -> int | None:
    """A group size as the programs take it: None when all `n` seeds are vmapped at once."""
    return None if seed_batch is None or seed_batch >= n else seed_batch


def _train_like(s: "_Setup", iters: int):
    """The training loop's memory pattern, compiled: agent state and online buffer in a
    donated carry, one transition added and one full update per step. (Closing the buffers
    over a scan without donating them, as the timed programs do, lets XLA copy them into
    the loop.) -> (compiled, its keys)."""
    ag, sampler, online = s.agent, s.sampler, s.online_buffer
    step_tr = jax.tree.map(lambda x: x[None], {**s.example, "next_obs": s.example["obs"],
                                               "last": jnp.zeros((), bool)})

    def run(state, online_st, prior_st, key):
        def step(c, k):
            st, on = c
            k1, k2 = jax.random.split(k)
            on = online.add(on, step_tr)
            st, m = ag.update(st, sampler(on, prior_st, k1), k2)
            return (st, on), m["critic_loss"]
        (state, online_st), loss = jax.lax.scan(step, (state, online_st),
                                                jax.random.split(key, iters))
        return state, online_st, loss

    keys = jax.random.split(jax.random.PRNGKey(2), s.n)
    compiled = jax.jit(jax.vmap(run), donate_argnums=(0, 1)).lower(
        s.agent_state, s.online, s.prior, keys).compile()
    return compiled, keys


def _execute(compiled, keys, s: "_Setup") -> str | None:
    """Runs the training-like program once -> None, or the allocator's message when the card
    ran out (so the account and the smaller seed counts already measured still get saved)."""
    try:
        s.agent_state, s.online, _ = compiled(s.agent_state, s.online, s.prior, keys)
        jax.block_until_ready(s.online)
    except jax.errors.JaxRuntimeError as e:
        if "RESOURCE_EXHAUSTED" not in str(e):
            raise
        return str(e).splitlines()[0][:300]
    return None


def memory(n: int, cfg: RLPDConfig, online_capacity: int = 200_000,
           prior_capacity: int = 60_000, image_size: int = 64, action_size: int = 16,
           execute: bool = True, log=print) -> dict:
    """Pixel agents with the issue's buffers: bytes per transition, XLA's own account of
    the training-like program (arguments, outputs, scratch, what donation aliases) and the
    allocator's peak after running it. `execute=False` compiles from shapes only (nothing
    allocated, no peak): how much a card would need, asked on any machine."""
    s = _Setup("pixels", n, cfg, action_size, online_capacity, prior_capacity, image_size,
               abstract=not execute)
    compiled, keys = _train_like(s, 2)
    ma = compiled.memory_analysis()
    oom = _execute(compiled, keys, s) if execute else None
    image_bytes = 2 * image_size * image_size * 3
    entry = {"kind": "pixels", "seeds": n, "online_capacity": online_capacity,
             "prior_capacity": prior_capacity, "image_size": image_size,
             "bytes_per_transition": s.online_bytes_per_transition,
             "image_bytes_per_frame": image_bytes,
             "buffer_bytes_per_agent": s.online_bytes_per_transition
             * (online_capacity + prior_capacity),
             "agent_param_bytes": _nbytes(s.agent_state) // n,
             **({f"program_{k}_bytes": int(getattr(ma, f"{k}_size_in_bytes"))
                 for k in ("argument", "output", "alias", "temp")} if ma else {}),
             "executed": execute and oom is None,
             **(_peak_bytes() if execute and oom is None else {}),
             **({"out_of_memory": oom, "bytes_limit": _peak_bytes()["bytes_limit"]}
                if oom else {})}
    entry["program_bytes"] = program_bytes(entry)
    log(f"memory pixels seeds={n}: {entry['bytes_per_transition']:,.0f} B/transition "
        f"(frame {image_bytes:,} B), update scratch {entry.get('program_temp_bytes')} B, "
        + (f"out of memory: {oom}" if oom else f"peak {entry.get('peak_bytes_in_use')} B"))
    del s
    gc.collect()
    return entry


def program_bytes(m: dict) -> int | None:
    """Device bytes the training-like program needs at once by XLA's account: inputs,
    outputs not aliased to a donated input, and scratch."""
    if "program_temp_bytes" not in m:
        return None
    return (m["program_argument_bytes"] + m["program_output_bytes"] - m["program_alias_bytes"]
            + m["program_temp_bytes"])


def _fit(a: dict, b: dict) -> dict:
    """Bytes per extra agent between two memory entries, and how many agents the
    allocator's limit holds, by the program's own account and by the measured peak."""
    out, ds = {}, b["seeds"] - a["seeds"]
    for name, get in (("program", program_bytes),
                      ("peak", lambda m: m.get("peak_bytes_in_use"))):
        ya, yb = get(a), get(b)
        if ya is None or yb is None or not ds:
            continue
        per = (yb - ya) / ds
        fixed = ya - per * a["seeds"]
        out[f"{name}_bytes_per_agent"] = per
        if a.get("bytes_limit") and per > 0:
            out[f"agents_that_fit_by_{name}"] = int((a["bytes_limit"] - fixed) // per)
    return out


def run(seeds=(1, 8, 32), kinds=("state", "pixels"), iters: int = 50,
        memory_seeds=(1, 8), cfg: RLPDConfig | None = None, log=print,
        on_entry=lambda e: None, on_memory=lambda m: None,
        pixel_variants: tuple = ((),), split: bool = True, profile: bool = False,
        memory_execute: bool = True, seed_batches: tuple = (None,),
        ensemble_inputs: tuple = ("shared",)) -> dict:
    """-> {"entries", "memory", "config"}; `on_entry(entry)` / `on_memory(list)` see each
    result as soon as it is measured (the benchmark file is rewritten after each).
    `pixel_variants`: encoder `encoder_kwargs` to time the pixel agent with, each in turn
    (e.g. `(("conv", "gemm"), ("dtype", "bfloat16"))`; `()` is the config's own); a pair
    `("encoder", name)` picks another encoder (e.g. `(("encoder", "mobilenet"),)`).
    `split`: time the pieces at the largest seed count (five more compiles per kind).
    `profile`: add each entry's device time by code scope (one traced run, no compile).
    `memory_execute=False`: memory entries from shapes only (`memory(execute=False)`).
    `seed_batches`: for each seed count, the group sizes to time (None: all vmapped; a
    group as large as the seed count is the same program, timed once).
    `ensemble_inputs`: the critic ensemble's input modes to time each entry with."""
    cfg = cfg or RLPDConfig()
    mem = []
    for n in memory_seeds:
        mem.append(memory(n, cfg, execute=memory_execute, log=log))
        on_memory(list(mem))
    if len(mem) >= 2:
        mem.append(_fit(mem[0], mem[-1]))
        log(f"memory: {mem[-1]}")
        on_memory(list(mem))
    # the time split (five more compiles each) only at the largest seed count
    entries = []
    for k, ens, variant in ((k, ens, v) for k in kinds for ens in ensemble_inputs
                            for v in (pixel_variants if k == "pixels" else ((),))):
        kw = dict(variant)
        c = dataclasses.replace(cfg, encoder=kw.pop("encoder", cfg.encoder),
                                encoder_kwargs=tuple(cfg.encoder_kwargs) + tuple(kw.items()),
                                ensemble_input=ens)
        for n in seeds:
            # one agent and buffers for every group size
            s = _Setup(k, n, c, ACTION_SIZE, TIMED_CAPACITY, TIMED_CAPACITY, IMAGE_SIZE)
            for g in dict.fromkeys(_group(g, n) for g in seed_batches):
                entries.append(throughput(k, n, c, iters=iters,
                                          split=split and n == max(seeds), profile=profile,
                                          seed_batch=g, log=log, setup=s))
                on_entry(entries[-1])
            del s
            gc.collect()
    return {"entries": entries, "memory": mem,
            "config": {k: v for k, v in cfg.__dict__.items() if not k.startswith("_")}}
