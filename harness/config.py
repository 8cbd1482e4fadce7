"""One frozen config tree for a training run, validated before anything is jitted.

`TrainConfig` holds the env overrides, the agent (`RLPDConfig`), the classifier
(`VICEConfig`), the reset, the buffers and the run schedule. It serialises to plain
dicts (YAML on disk) and hashes into a run id, so a RUN_DIR can tell whether a resumed run
is the same run. Presets: `smoke` (CPU minutes, used by the tests), `small` (one GPU, a
10-minute call), `paper` (appendix B/F numbers).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from typing import Any

from algos import rlpd, vice
from algos.bc import BCConfig
from algos.rlpd import RLPDConfig
from algos.vice import VICEConfig
from envs.config import misfit

REWARDS = ("vice", "ground_truth")
VICE_TERMINALS = ("absorbing", "zero")
# env fields whose one home is the run section: `env_overrides` hands them to every env
RUN_HOMED = {"pixels": "run.pixels", "image_size": "run.image_size",
             "episode_length": "run.episode_length"}


def _need(ok: bool, where: str, field: str, value, allowed: str):
    if not ok:
        raise ValueError(f"{where}.{field}={value!r}: allowed {allowed}")


# run.lanes: the config fields that change no shape, per section
LANE_FIELDS = {"agent": rlpd.LANE_FIELDS, "vice": vice.LANE_FIELDS}
_LANES_ALLOWED = ("((SECTION.FIELD, (value, ...)), ...) or {SECTION.FIELD: [value, ...]}, each "
                  "key at most once with 1+ numbers, from "
                  + "; ".join(f"{s}.{{{', '.join(f)}}}" for s, f in LANE_FIELDS.items()))


def _lanes_tuple(lanes) -> tuple:
    """run.lanes as given (a dict from YAML/--set, or pairs) -> ((key, (floats)), ...);
    raises naming run.lanes and the allowed form."""
    pairs = list(lanes.items()) if isinstance(lanes, dict) else list(lanes or ())
    out = []
    for pair in pairs:
        ok = isinstance(pair, (list, tuple)) and len(pair) == 2
        key, values = pair if ok else (None, None)
        values = values if isinstance(values, (list, tuple)) else [values]
        section, _, field = key.partition(".") if isinstance(key, str) else ("", "", "")
        ok = (ok and field in LANE_FIELDS.get(section, ()) and len(values) >= 1
              and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values))
        _need(ok, "run", "lanes", lanes, _LANES_ALLOWED)
        out.append((key, tuple(float(v) for v in values)))
    _need(len({k for k, _ in out}) == len(out), "run", "lanes", lanes, _LANES_ALLOWED)
    return tuple(out)


@dataclasses.dataclass(frozen=True)
class ResetConfig:
    """Appendix F resets: BC pick-up (multi-object policy with p=0.8) or the oracle."""

    oracle: bool = True  # place the object in the palm (fast sweeps)
    p_multi: float = 0.8  # probability of the multi-object BC policy per episode
    pickup_steps: int = 70  # control steps of the BC pick-up phase
    roll_steps: int = 20  # scripted wrist roll to palm-up after the lift
    # scripted-expert demos per object (the paper's 160 + 30 + 30), collected into
    # RUN_DIR/demos.npz on first use, and the BC training both policies get
    demos: tuple[tuple[str, int], ...] = (("valve", 160), ("tpipe", 30), ("football", 30))
    bc: BCConfig = BCConfig()

    def __post_init__(self):
        _need(isinstance(self.oracle, bool), "reset", "oracle", self.oracle, "True/False")
        _need(0.0 <= self.p_multi <= 1.0, "reset", "p_multi", self.p_multi, "in [0, 1]")
        _need(self.pickup_steps >= 1, "reset", "pickup_steps", self.pickup_steps, ">= 1")
        _need(self.roll_steps >= 1, "reset", "roll_steps", self.roll_steps, ">= 1")
        objs = [o for o, _ in self.demos]
        _need(all(o in ("valve", "tpipe", "football") and int(n) >= 1 for o, n in self.demos)
              and len(set(objs)) == len(objs), "reset", "demos", self.demos,
              "((object, count >= 1), ...) with objects from valve, tpipe, football")


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """Schedule. Env steps count in-hand control steps of one agent, over all its envs.

    The schedule is in env steps actually taken: every seed is evaluated once it has taken
    eval_every more of them (total_env_steps in all). An episode that ends early (a drop)
    counts only its live steps, so seeds reach a mark after different numbers of episodes;
    in the one compiled program for all seeds, a seed that reaches it first sits out until
    the others have too. A row's `env_step` is at the mark or less than one episode (one
    per env) past. Warm-up (start_steps of uniform random actions) is counted in episodes
    of episode_length and fits before the first evaluation."""

    total_env_steps: int = 120_000
    eval_every: int = 12_000
    eval_episodes: int = 20
    episode_length: int = 100
    start_steps: int = 1_000  # uniform random actions before learning starts
    online_capacity: int = 200_000
    # prior ring slots (static shape); 0 = sized to the prior data (rounded up to 1,024).
    # Drawn transitions need their next frames, so N transitions take up to 2N slots.
    prior_capacity: int = 0
    prior_fraction: float = 0.5
    reward: str = "vice"
    pixels: bool = True
    image_size: int = 64
    goal_images: int = 400
    # the goal images' random finger actions, half-width about the closed cage (appendix
    # E gives no scale; envs/goals.py)
    goal_finger_scale: float = 0.15
    seed: int = 0
    seeds: int = 1
    # extra seeds in the same vmapped program that never sample the prior data: the
    # from-scratch control arm of a buffer-initialisation run (rows say `arm`)
    scratch_seeds: int = 0
    # prior-data arms in the same vmapped program, each `seeds` lanes drawing from its own
    # prior data (its own --prior runs and init_transitions): runs of a sweep that differ
    # only in what their prior holds, fused by `reboot sweep` (harness/sweep.py). 1: one
    prior_groups: int = 1
    # seeds whose agent updates run vmapped together, one group after another; 0 = all at
    # once. Pixel runs on a GPU want 1: conv gradients vmapped over seeds are slow there
    # (harness/loop/seed_groups.py). Same algorithm either way, up to float rounding.
    seed_batch: int = 0
    # envs each seed's agent acts in side by side (beyond the paper, which has one robot).
    # An iteration is then E episodes, one per env, and each env step's E transitions get
    # E agent updates in turn (updates per transition stay agent.utd) and the iteration E
    # classifier steps (one per episode). Pays where an env step at a few envs costs
    # launch latency, not work: a GPU. The online ring is split into E rows of
    # online_capacity / E slots. Env steps and robot hours count all E envs' steps (E
    # robots' time, summed).
    envs_per_seed: int = 1
    # beyond the paper, oracle resets only: every env steps all episode_length steps of an
    # iteration, an ended episode reset at once and an unfinished one carried into the next
    # iteration (Brax-style auto-reset), where the default loop idles an ended env until
    # the iteration's longest episode ends (early in training most lane-steps idle). An
    # iteration is then exactly episode_length * envs_per_seed env steps, and takes
    # envs_per_seed classifier steps whatever number of episodes ended in it.
    auto_reset: bool = False
    # reward="vice": how the critic values the state after a drop (a terminal step).
    # "absorbing": kept for ever at its frame's classifier reward and the entropy bonus
    # (algos/rlpd.py, `absorbing` rows), so a drop stops no negative log p rewards; whether
    # it is then worse than holding on depends on the classifier scoring an empty palm
    # lowest. "zero": the usual terminal, worth nothing after it. Ground-truth rewards
    # charge a drop through the env's `drop` term instead.
    vice_terminal: str = "absorbing"
    # configs as lanes of the run's one program, beyond the paper: ((SECTION.FIELD, (v1,
    # v2, ...)), ...) over agent and classifier scalars that change no shape (LANE_FIELDS
    # below: algos.rlpd's and algos.vice's). The run holds every combination (the grid,
    # first key slowest), each an `arm` of seeds + scratch_seeds lanes, e.g.
    # {agent.init_temperature: [1.0, 0.1]}: both temperatures for the price of one
    # compile, side by side on the device. () = one config.
    lanes: tuple = ()

    def __post_init__(self):
        w = "run"
        object.__setattr__(self, "lanes", _lanes_tuple(self.lanes))
        _need(self.reward == "vice" or not any(k.startswith("vice.") for k, _ in self.lanes),
              w, "lanes", self.lanes, "agent.* keys only when reward='ground_truth' (no "
              "classifier to vary)")
        _need(self.total_env_steps >= self.episode_length, w, "total_env_steps",
              self.total_env_steps, f">= episode_length ({self.episode_length})")
        _need(self.eval_every >= self.episode_length and self.eval_every % self.episode_length
              == 0, w, "eval_every", self.eval_every,
              f"a positive multiple of episode_length ({self.episode_length})")
        _need(self.eval_episodes >= 1, w, "eval_episodes", self.eval_episodes, ">= 1")
        _need(self.episode_length >= 2, w, "episode_length", self.episode_length, ">= 2")
        _need(0 <= self.start_steps <= self.eval_every, w, "start_steps", self.start_steps,
              f"0..eval_every ({self.eval_every}): warm-up ends before the first evaluation")
        _need(self.online_capacity >= 4 * self.episode_length, w, "online_capacity",
              self.online_capacity, f">= 4 episodes ({4 * self.episode_length})")
        _need(isinstance(self.prior_capacity, int) and (self.prior_capacity == 0 or
                                                        self.prior_capacity >= 4), w,
              "prior_capacity", self.prior_capacity, "0 (sized to the data) or >= 4")
        _need(0.0 <= self.prior_fraction <= 1.0, w, "prior_fraction", self.prior_fraction,
              "in [0, 1]")
        _need(self.reward in REWARDS, w, "reward", self.reward, f"one of {REWARDS}")
        _need(not (self.reward == "vice" and not self.pixels), w, "reward", self.reward,
              "'ground_truth' when pixels=False (VICE learns from images)")
        _need(isinstance(self.image_size, int) and 32 <= self.image_size <= 256, w,
              "image_size", self.image_size, "an integer 32..256")
        _need(self.goal_images >= 1, w, "goal_images", self.goal_images, ">= 1")
        _need(isinstance(self.goal_finger_scale, (int, float))
              and 0 <= self.goal_finger_scale <= 1, w, "goal_finger_scale",
              self.goal_finger_scale, "a number in 0..1")
        _need(isinstance(self.seeds, int) and self.seeds >= 1, w, "seeds", self.seeds, ">= 1")
        _need(isinstance(self.scratch_seeds, int) and self.scratch_seeds >= 0, w,
              "scratch_seeds", self.scratch_seeds, "an int >= 0")
        _need(isinstance(self.prior_groups, int) and self.prior_groups >= 1, w,
              "prior_groups", self.prior_groups, "an int >= 1")
        _need(isinstance(self.seed_batch, int) and self.seed_batch >= 0, w, "seed_batch",
              self.seed_batch, "an int >= 0 (0: all seeds at once)")
        _need(isinstance(self.auto_reset, bool), w, "auto_reset", self.auto_reset,
              "True/False")
        _need(self.vice_terminal in VICE_TERMINALS, w, "vice_terminal", self.vice_terminal,
              f"one of {VICE_TERMINALS}")
        E = self.envs_per_seed
        _need(isinstance(E, int) and E >= 1 and self.online_capacity % E == 0 and
              self.online_capacity // E >= 4 * self.episode_length, w, "envs_per_seed", E,
              f"an int >= 1 dividing online_capacity ({self.online_capacity}) into rows of "
              f">= 4 episodes ({4 * self.episode_length} slots)")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    task: str = "valve_pose_a"
    agent: RLPDConfig = RLPDConfig()
    vice: VICEConfig = VICEConfig()
    reset: ResetConfig = ResetConfig()
    run: RunConfig = RunConfig()
    # extra env overrides (envs.make keywords). Training moves the finger targets by deltas
    # (the H100 A/B of 2026-12-22: delta learned past MPPI on valve_pose_a, absolute
    # dropped the valve); envs.make keeps absolute for the expert, MPPI and pick-ups
    env: tuple[tuple[str, Any], ...] = (("action_mode", "delta"),)

    def __post_init__(self):
        import envs  # the harness may import envs; the check names the allowed tasks
        allowed = trainable_tasks()
        _need(self.task in allowed, "train", "task", self.task, f"one of {allowed}")
        if envs.TASK_SPECS[self.task].kind != "inhand":
            _need(self.run.reward == "ground_truth" and self.reset.oracle, "train", "task",
                  self.task, "an in-hand task unless run.reward='ground_truth' with the "
                  "env's own reset (reset.oracle=True)")
        for arm in lane_arms(self):  # every lane's agent/classifier config is valid
            for section, over in arm.items():
                try:
                    dataclasses.replace(getattr(self, section), **over)
                except ValueError as e:
                    raise ValueError(f"run.lanes: {e}") from None
        _need(self.reset.oracle or not self.run.auto_reset, "run", "auto_reset",
              self.run.auto_reset, "False with BC pick-up resets (reset.oracle=False): an "
              "env is reset inside the step loop only by the oracle")
        for key, value in self.env:  # one home each: the loop reads them from run
            _need(key not in RUN_HOMED, "env", key, value,
                  f"unset here: set {RUN_HOMED.get(key)} (the run's envs and its loop share it)")
        # the loop vmaps seeds, evaluation episodes and reset programs at different sizes;
        # a Warp render context holds one fixed batch (checked first: the env's own check
        # would ask for that batch size instead)
        renderer = dict(self.env).get("renderer", "jax")
        _need(renderer == "jax", "env", "renderer", renderer, "'jax' in training runs")
        try:
            self.env_config  # unknown keys / bad values raise here
        except ValueError as e:
            raise ValueError(f"env: {e}") from None

    @property
    def env_overrides(self) -> dict:
        """The `envs.make` keywords of this run's envs: the run's observation and episode
        fields, then `env` (the one source every env of the run is built from)."""
        r = self.run
        return {"pixels": r.pixels, "image_size": r.image_size,
                "episode_length": r.episode_length, **dict(self.env)}

    @property
    def env_config(self):
        """The env options of this run's envs with the defaults filled in (e.g. the
        render_method that goal collection follows too)."""
        import envs
        return envs.make_config(**self.env_overrides)

    def to_dict(self) -> dict:
        return _plain(dataclasses.asdict(self))

    @property
    def run_id(self) -> str:
        d = self.to_dict()
        for (section, field), default in LATER_FIELDS.items():  # absent from older ids
            if d[section][field] == default:
                del d[section][field]
        text = json.dumps(d, sort_keys=True)
        return f"{self.task}-{hashlib.sha256(text.encode()).hexdigest()[:10]}"


# fields added after run ids were recorded (analysis/runs, RUN_DIRs), with the value that
# keeps the old behaviour: left out of the hash there, so those ids stay what they were
LATER_FIELDS = {("run", "prior_groups"): 1, ("run", "goal_finger_scale"): 0.15}


def lane_arms(cfg: TrainConfig) -> list[dict]:
    """The run's configs: one {section: {field: value}} per arm (sections agent, vice, only
    those run.lanes names), the grid of run.lanes (first key slowest); [{}] when the run
    has one config."""
    import itertools
    keys = [k.partition(".") for k, _ in cfg.run.lanes]
    arms = []
    for combo in itertools.product(*(values for _, values in cfg.run.lanes)):
        arm: dict = {}
        for (section, _, field), v in zip(keys, combo):
            arm.setdefault(section, {})[field] = v
        arms.append(arm)
    return arms


def arm_label(arm: dict) -> str:
    """'init_temperature=0.1,lr=0.001' for a lane arm ('' for the one config); every lane
    field name is unique across the sections."""
    return ",".join(f"{k}={v:g}" for over in arm.values() for k, v in over.items())


def lane_count(cfg: TrainConfig) -> int:
    """Vmapped lanes of the run's program: (seeds x prior_groups + scratch_seeds) per arm."""
    r = cfg.run
    return len(lane_arms(cfg)) * (r.seeds * r.prior_groups + r.scratch_seeds)


def trainable_tasks() -> list[str]:
    """In-hand tasks (the REBOOT loop) and reposition_valve (appendix D, ground truth)."""
    import envs
    return [t for t in envs.ALL_TASKS if envs.TASK_SPECS[t].kind in ("inhand", "reposition")]


def _plain(x):
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    return x


_SECTIONS = {"agent": RLPDConfig, "vice": VICEConfig, "reset": ResetConfig, "run": RunConfig}


def from_dict(d: dict) -> TrainConfig:
    """Inverse of `to_dict` (YAML round trip); unknown keys, and values of another type
    than the field's default, raise naming the field and what it allows."""
    if not isinstance(d, dict):
        raise ValueError(f"config={type(d).__name__}: allowed a mapping of task, env and "
                         f"the sections {sorted(_SECTIONS)}")
    allowed = {f.name for f in dataclasses.fields(TrainConfig)}
    unknown = sorted(set(d) - allowed)
    if unknown:
        raise ValueError(f"config: unknown key(s) {unknown}; allowed {sorted(allowed)}")
    kw = {}
    for name, cls in _SECTIONS.items():
        if name in d:
            kw[name] = _section(cls, d[name], name)
    if "task" in d:
        kw["task"] = d["task"]
    if "env" in d:
        kw["env"] = tuple((k, v) for k, v in (d["env"].items() if isinstance(d["env"], dict)
                                               else d["env"]))
    return TrainConfig(**kw)


def _section(cls, values: dict, name: str):
    fields = {f.name: f for f in dataclasses.fields(cls)}
    if not isinstance(values, dict):
        raise ValueError(f"{name}={values!r}: allowed a mapping of {sorted(fields)}")
    unknown = sorted(set(values) - set(fields))
    if unknown:
        raise ValueError(f"config.{name}: unknown key(s) {unknown}; allowed {sorted(fields)}")
    out = {}
    for k, v in values.items():
        default = getattr(cls(), k)
        if dataclasses.is_dataclass(default):
            out[k] = v if dataclasses.is_dataclass(v) else _section(type(default), v,
                                                                     f"{name}.{k}")
            continue
        if kind := misfit(v, default, fields[k].type):
            raise ValueError(f"{name}.{k}={v!r}: allowed {kind}")
        out[k] = _tupled(v) if isinstance(default, tuple) or isinstance(v, list) else v
    return cls(**out)


def _tupled(v):
    if isinstance(v, (list, tuple)):
        return tuple(_tupled(x) for x in v)
    return v


def preset(name: str, task: str = "valve_pose_a", **run_overrides) -> TrainConfig:
    """smoke: seconds of CPU per phase; small: a GPU call; paper: appendix B/F numbers."""
    return build(name, task, {f"run.{k}": v for k, v in run_overrides.items()})


def build(name: str, task: str = "valve_pose_a", sets: dict | None = None) -> TrainConfig:
    """Preset `name` for `task` with {"SECTION.KEY": value} overrides, validated once at
    the end (so e.g. reposition_valve plus its state/ground-truth overrides is valid)."""
    d = _base(name).to_dict()
    d["task"] = task
    return _apply(d, sets or {})


PRESETS = ("smoke", "small", "paper")  # CPU seconds, one GPU minutes, the paper's


def _base(name: str, task: str = "valve_pose_a", **run_overrides) -> TrainConfig:
    if name == "paper":
        return TrainConfig(task=task, run=RunConfig(**run_overrides))
    if name == "small":
        run = dict(total_env_steps=24_000, eval_every=6_000, eval_episodes=32,
                   start_steps=1_000, online_capacity=50_000, image_size=64, goal_images=400)
        return TrainConfig(task=task, agent=RLPDConfig(),
                           run=RunConfig(**{**run, **run_overrides}))
    if name == "smoke":
        small_enc = (("features", (8, 8)), ("strides", (2, 2)), ("latent", 16))
        run = dict(total_env_steps=40, eval_every=20, eval_episodes=2, episode_length=10,
                   start_steps=10, online_capacity=200, prior_capacity=128, image_size=32,
                   goal_images=16)
        return TrainConfig(
            task=task,
            agent=RLPDConfig(batch_size=8, utd=2, num_critics=2, hidden=(32, 32),
                             encoder_kwargs=small_enc),
            vice=VICEConfig(batch_size=8, encoder_kwargs=small_enc),
            run=RunConfig(**{**run, **run_overrides}))
    raise ValueError(f"preset={name!r}; allowed: {', '.join(PRESETS)}")


def override(cfg: TrainConfig, pairs: dict) -> TrainConfig:
    """Apply {"section.key": value} (sections agent, vice, reset, run; "env.key" adds an env
    override; "task") -> a new validated TrainConfig."""
    return _apply(cfg.to_dict(), pairs)


def _apply(d: dict, pairs: dict) -> TrainConfig:
    for dotted, value in pairs.items():
        section, _, key = dotted.partition(".")
        if section == "task" and not key:
            d["task"] = value
        elif section == "env" and key:
            d["env"] = [[k, v] for k, v in d.get("env", []) if k != key] + [[key, value]]
        elif section in _SECTIONS and key:
            node, (*path, leaf) = d[section], key.split(".")
            for part in path:  # nested sections, e.g. reset.bc.steps
                if not isinstance(node.get(part), dict):
                    raise ValueError(f"--set {dotted}: {part!r} is not a section of "
                                     f"{section}")
                node = node[part]
            node[leaf] = value
        else:
            raise ValueError(f"--set {dotted}: expected SECTION.KEY with SECTION one of "
                             f"{sorted(_SECTIONS) + ['env']} (or 'task')")
    return from_dict(d)
