"""The malformed inputs of `reboot bench bad-input` (harness/bench/bad_input.py runs them),
generated from the parser, the config's fields and a finished run's and an export's files.

Families (`generate`):
  cli       from the parser itself: every sub-command (bench NAME and the robot commands
            included) with an unknown option, each choice option given a bogus value, each
            int/float option a non-number, each required argument left out
  range     command-level values out of range (episodes 0, negative sizes, ...), by hand
  config    `train --set`: every config and env field given a value of another type (a
            string for a number, a number for a flag, a float for an int, inf/nan), unknown
            keys and sections, out-of-range values, and conflicting settings
  run_dir   a finished run's files (config, results, goal images, buffers, the newest
            checkpoint's files, its pointer) deleted, emptied, truncated or overwritten
            with garbage, then read by each command that reads that file
  artifacts an export's manifest and programs likewise, read by `reboot deploy`
"""


from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib
import random

FAMILIES = ("cli", "range", "config", "run_dir", "artifacts")
ROBOT_UNREACHED = "no hello reply"  # deploy's error once the artifacts have loaded
MODES = ("delete", "empty", "truncate", "garbage")


@dataclasses.dataclass(frozen=True)
class Case:
    family: str
    argv: tuple  # with {run} {art} {new} placeholders
    corrupt: tuple = ()  # ((relative path in the fixture copy, mode), ...)
    fixture: str = ""  # "run" | "art" | "" (none copied)
    note: str = ""

    def to_json(self) -> dict:
        return {"family": self.family, "argv": list(self.argv),
                "corrupt": [list(c) for c in self.corrupt], "fixture": self.fixture,
                "note": self.note}


# ---- cli: from the parser --------------------------------------------------------------

_PLACEHOLDER = {"run": "{run}", "runs": "{run}", "art": "{art}", "file": "{new}/x.mcap",
                "out": "{new}", "log": "{new}"}


def _sub_parsers(parser) -> dict:
    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            return dict(a.choices)
    return {}


def _commands(parser, prefix=()) -> list[tuple[tuple, argparse.ArgumentParser]]:
    out = []
    for name, sub in _sub_parsers(parser).items():
        nested = _sub_parsers(sub)
        out += _commands(sub, prefix + (name,)) if nested else [(prefix + (name,), sub)]
    return out


def _value(a: argparse.Action) -> str:
    if a.choices:
        return str(next(iter(a.choices)))
    return _PLACEHOLDER.get(a.dest, "1")


def _base(a_list) -> list[tuple[argparse.Action, list[str]]]:
    """The required arguments of a command, each with a valid-looking value."""
    out = []
    for a in a_list:
        if isinstance(a, (argparse._HelpAction, argparse._SubParsersAction)):
            continue
        if not a.option_strings:
            out.append((a, [_value(a)]))
        elif a.required:
            out.append((a, [a.option_strings[0], _value(a)]))
    return out


def cli_cases(parser) -> list[Case]:
    cases = []
    for cmd, sub in _commands(parser):
        base = _base(sub._actions)
        argv = lambda skip=None: [x for a, xs in base if a is not skip for x in xs]
        cases.append(Case("cli", cmd + tuple(argv()) + ("--no-such-option", "1"),
                          note="unknown option"))
        for a, _ in base:
            name = a.option_strings[0] if a.option_strings else a.dest
            cases.append(Case("cli", cmd + tuple(argv(skip=a)), note=f"missing {name}"))
        for a in sub._actions:
            if not a.option_strings or isinstance(a, argparse._HelpAction) or a.nargs == 0:
                continue
            flag = a.option_strings[0]
            rest = [x for b, xs in base if b is not a for x in xs]
            bad = []
            if a.choices:
                bad.append("bogus-choice")
            if a.type in (int, float):
                bad += ["not-a-number"] + (["1.5"] if a.type is int else [])
            for v in bad:
                cases.append(Case("cli", cmd + tuple(rest) + (flag, v), note=f"{flag} {v}"))
            if a.nargs in (None, 1) and not isinstance(a, argparse._StoreConstAction):
                cases.append(Case("cli", cmd + tuple(rest) + (flag,), note=f"{flag} no value"))
    return cases


# ---- range: command-level values, by hand ----------------------------------------------

_TRAIN = ("train", "--task", "valve_pose_a", "--preset", "smoke", "--out", "{new}")
RANGE = [
    ("quickstart", "--envs", "0"), ("quickstart", "--envs", "-3"), ("quickstart", "--steps", "0"),
    ("tasks", "extra"),
    ("render", "--task", "valve_pose_a", "--out", "{new}", "--states", "0"),
    ("goals", "--task", "valve_pose_a", "--out", "{new}", "--num", "0"),
    ("goals", "--task", "valve_pose_a", "--out", "{new}", "--size", "8"),
    ("goals", "--task", "valve_pose_a", "--out", "{new}", "--size", "4096"),
    _TRAIN + ("--seeds", "0"), _TRAIN + ("--seeds", "-2"),
    _TRAIN + ("--init-transitions", "-5", "--prior", "{run}"),
    _TRAIN + ("--init-transitions", "0", "--prior", "{run}"),
    _TRAIN + ("--prior", "{new}"), _TRAIN + ("--finetune-from", "{new}"),
    _TRAIN + ("--prior", "{run}", "--finetune-from", "{run}"),
    _TRAIN + ("--lanes", "agent.init_temperature=abc"),
    _TRAIN + ("--lanes", "agent.nope=1,2"), _TRAIN + ("--lanes", "agent.hidden=1,2"),
    _TRAIN + ("--set", "run.seeds"), _TRAIN + ("--set", "=3"),
    _TRAIN + ("--set", "agent.encoder_kwargs=[unclosed"),
    ("sweep", "nope", "--out", "{new}"),
    ("sweep", "buffer_size", "--out", "{new}", "--seeds", "0"),
    ("sweep", "buffer_size", "--out", "{new}", "--only", "no-such-run"),
    ("sweep", "buffer_size", "--out", "{new}", "--init-transitions", "-1"),
    ("plot", "{run}", "--out", "{new}/c.png", "--smooth", "1.5"),
    ("plot", "{run}", "--out", "{new}/c.png", "--smooth", "-0.1"),
    ("plot", "{run}", "--out", "{new}/c.png", "--y", "no_such_column"),
    ("plot", "{new}", "--out", "{new}/c.png"),
    ("plot", "{run}", "--out", "{new}/c.png", "--reference", "{new}/missing.json"),
    ("reference", "--task", "valve_pose_a", "--episodes", "0", "--out", "{new}/r.json"),
    ("reference", "--task", "valve_pose_a", "--set", "palm_height=9", "--out", "{new}/r.json"),
    ("reference", "--task", "valve_pose_a", "--set", "bogus=1", "--out", "{new}/r.json"),
    ("mppi", "--task", "valve_pose_a", "--episodes", "0", "--out", "{new}/m.json"),
    ("mppi", "--task", "valve_pose_a", "--samples", "0", "--out", "{new}/m.json"),
    ("mppi", "--task", "valve_pose_a", "--horizon", "0", "--out", "{new}/m.json"),
    ("mppi", "--task", "valve_pose_a", "--noise", "-1", "--out", "{new}/m.json"),
    ("mppi", "--task", "valve_pose_a", "--temperature", "0", "--out", "{new}/m.json"),
    ("mppi", "--task", "valve_pose_a", "--check-mjx", "-1", "--out", "{new}/m.json"),
    ("vice-check", "{run}", "--states", "1"), ("vice-check", "{run}", "--goals", "0"),
    ("vice-check", "{new}"),
    ("value-check", "{run}", "--episodes", "0"), ("value-check", "{run}", "--horizon", "-1"),
    ("value-check", "{new}"),
    ("export", "{run}", "--out", "{new}", "--seed", "99"),
    ("export", "{run}", "--out", "{new}", "--seed", "-1"),
    ("export", "{run}", "--out", "{new}", "--lane", "bogus=1"),
    ("export", "{run}", "--out", "{new}", "--platforms", "tpu9"),
    ("export", "{new}", "--out", "{new}/art"),
    ("export", "{run}", "--out", "{run}"),
    ("deploy", "{art}", "--log", "{new}", "--episodes", "0"),
    ("deploy", "{art}", "--log", "{new}", "--max-step", "-1"),
    ("deploy", "{art}", "--log", "{new}", "--max-step", "0"),
    ("deploy", "{art}", "--log", "{new}", "--steps", "0"),
    ("deploy", "{art}", "--log", "{new}", "--camera", "nocolon"),
    ("deploy", "{art}", "--log", "{new}", "--camera", "wrist=0"),
    ("deploy", "{art}", "--log", "{new}", "--robot", "not-an-address"),
    ("deploy", "{new}", "--log", "{new}/logs"),
    ("simtwin", "--image-size", "8"), ("simtwin", "--latency-ms", "-1"),
    ("simtwin", "--drop-frames", "2"), ("simtwin", "--joint-noise", "-1"),
    ("simtwin", "--task", "nope"), ("simtwin", "--port", "99999"),
    ("logs", "recover", "{new}/missing.mcap"), ("logs", "recover", "{run}/config.yaml"),
    ("perf-table", "--import", "{new}"), ("perf-table", "--write", "{new}/README.md"),
    ("bench", "physics", "--sizes", "0", "--out", "{new}"),
    ("bench", "physics", "--steps", "0", "--out", "{new}"),
    ("bench", "physics", "--set", "timestep=abc", "--out", "{new}"),
    ("bench", "render", "--image-sizes", "8", "--out", "{new}"),
    ("bench", "render", "--sizes", "-4", "--out", "{new}"),
    ("bench", "stability", "--envs", "0", "--out", "{new}"),
    ("bench", "update", "--seeds", "0", "--out", "{new}"),
    ("bench", "update", "--kinds", "state", "--steps", "0", "--out", "{new}"),
    ("bench", "update", "--encoder", "nope", "--out", "{new}"),
    ("bench", "loop", "--seeds", "0", "--out", "{new}"),
    ("bench", "loop", "--envs-per-seed", "0", "--out", "{new}"),
    ("bench", "sac", "--seeds", "0", "--out", "{new}"),
    ("bench", "robot", "--calls", "0", "--out", "{new}"),
    ("bench", "robot", "--seconds", "-1", "--out", "{new}"),
    ("bench", "kill-resume", "--trials", "0", "--out", "{new}"),
    ("bench", "bad-input", "--cases", "0", "--out", "{new}"),
]


def range_cases() -> list[Case]:
    def fixture(argv) -> str:
        text = " ".join(argv)
        return "run" if "{run}" in text else "art" if "{art}" in text else ""

    return [Case("range", tuple(a), fixture=fixture(a), note=" ".join(a[:3])) for a in RANGE]


# ---- config: train --set -----------------------------------------------------------------

# out of range, and settings that conflict (each alone is fine)
CONFIG_BAD = [
    "run.seeds=0", "run.total_env_steps=5", "run.eval_every=15", "run.eval_episodes=0",
    "run.episode_length=1", "run.start_steps=30", "run.online_capacity=10",
    "run.prior_capacity=2", "run.prior_fraction=1.5", "run.prior_fraction=-0.1",
    "run.reward=typo", "run.image_size=16", "run.image_size=512", "run.goal_images=0",
    "run.scratch_seeds=-1", "run.seed_batch=-1", "run.envs_per_seed=0", "run.envs_per_seed=3",
    "run.vice_terminal=none", "agent.actor_lr=0", "agent.critic_lr=1.5", "agent.temp_lr=-1",
    "agent.discount=1.0", "agent.tau=0", "agent.batch_size=0", "agent.utd=0",
    "agent.num_critics=0", "agent.num_min=5", "agent.hidden=[]", "agent.hidden=[0]",
    "agent.init_temperature=0", "agent.encoder=resnet", "agent.ensemble_input=nope",
    "agent.encoder_kwargs=[[nope,1]]", "vice.lr=0", "vice.batch_size=0",
    "vice.mixup_alpha=-1", "vice.label_smoothing=2", "vice.feature_dropout=1.5",
    "vice.encoder=nope", "vice.cameras=[wrist]", "reset.p_multi=2", "reset.pickup_steps=0",
    "reset.roll_steps=0", "reset.demos=[[cube,3]]", "reset.bc.steps=-1", "reset.bc.lr=0",
    "env.timestep=0.03", "env.ctrl_dt=0", "env.solver_iterations=0", "env.ls_iterations=500",
    "env.max_contacts=9999", "env.palm_height=1", "env.reset_offset=1",
    "env.finger_noise=3", "env.table_extent=1", "env.wrist_step=0", "env.action_mode=velocity",
    "env.delta_scale=0", "env.renderer=warp", "env.render_method=scan", "env.no_such=1",
    "task=pickup_valve", "task=nope", "nosection.key=1", "run.no_such_key=1",
    "agent.nope=3", "reset.bc.nope=1", "reset.oracle.deeper=1",
    "run.pixels=false", "run.lanes=[[vice.lr,[0.1]]] run.reward=ground_truth run.pixels=false",
    "run.auto_reset=true reset.oracle=false", "run.scratch_seeds=2",
    "task=reposition_valve", "run.lanes=[[agent.init_temperature,[]]]",
    "run.lanes=[[agent.init_temperature,[1.0]],[agent.init_temperature,[0.1]]]",
]


def _misfits(default):
    """Values of another kind than `default`'s."""
    if isinstance(default, bool):
        return [1, "maybe", [True]]
    if isinstance(default, int):
        return ["abc", 1.5, True, [1]]
    if isinstance(default, float) or default is None:
        return ["abc", True, float("inf"), float("nan")]
    if isinstance(default, str):
        return [3, True, [default]]
    if isinstance(default, tuple):
        return [3, "abc", True]
    return []


def _set_text(v) -> str:
    """A value as `--set` would have to be typed for the CLI to read it back as `v`."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float) and v != v:
        return "nan"
    if isinstance(v, list):
        return "[" + ",".join(_set_text(x) for x in v) + "]"
    return str(v)


def config_cases() -> list[Case]:
    import envs
    from algos.bc import BCConfig
    from harness import config

    sections = {"agent": config.RLPDConfig(), "vice": config.VICEConfig(),
                "reset": config.ResetConfig(), "run": config.RunConfig(),
                "reset.bc": BCConfig()}
    cases = []
    for name, obj in sections.items():
        for f in dataclasses.fields(obj):
            default = getattr(obj, f.name)
            if dataclasses.is_dataclass(default):
                continue
            for v in _misfits(default):
                cases.append(Case("config", _TRAIN + ("--set", f"{name}.{f.name}="
                                                      f"{_set_text(v)}"), note="type"))
    env_defaults = envs.make_config()
    for f in dataclasses.fields(env_defaults):
        if f.name == "reward_scales":
            continue
        for v in _misfits(getattr(env_defaults, f.name)):
            cases.append(Case("config", _TRAIN + ("--set", f"env.{f.name}={_set_text(v)}"),
                              note="type"))
    for text in CONFIG_BAD:
        cases.append(Case("config", _TRAIN + ("--set", *text.split()), note="range/conflict"))
    return cases


# ---- run_dir and artifacts: files damaged, then read ------------------------------------

# which commands read a RUN_DIR file (DONE removed where the command would otherwise
# take the run as finished and read nothing)
_RUN_READERS = {
    "config.yaml": ["resume", "export", "value", "vice", "prior", "finetune"],
    "results.jsonl": ["plot", "finished"],
    "goals.npz": ["resume"],  # deleted, it is collected again (same seed): not an error
    "buffer-seed0.npz": ["prior"],
    "DONE": ["prior", "finetune"],
    "ckpt/LATEST": ["export", "value", "vice", "finetune", "resume"],
}
_READER_ARGV = {
    "resume": _TRAIN[:-1] + ("{run}",), "finished": _TRAIN[:-1] + ("{run}",),
    "export": ("export", "{run}", "--out", "{new}"),
    "value": ("value-check", "{run}", "--episodes", "2"),
    "vice": ("vice-check", "{run}", "--states", "4", "--goals", "4"),
    "prior": _TRAIN + ("--prior", "{run}"), "finetune": _TRAIN + ("--finetune-from", "{run}"),
    "plot": ("plot", "{run}", "--out", "{new}/curve.png"),
}


def run_dir_cases(run_dir: pathlib.Path) -> list[Case]:
    from harness import checkpoint
    files = dict(_RUN_READERS)
    latest = pathlib.Path("ckpt") / f"{checkpoint.latest(run_dir):06d}"
    for p in sorted((run_dir / latest).rglob("*")):  # the newest checkpoint's own files
        if p.is_file() and p.stat().st_size > 0:
            files[str(p.relative_to(run_dir))] = ["export", "value", "resume"]
    cases = []
    for rel, readers in files.items():
        for mode in MODES:
            if (rel == "DONE" and mode != "delete") or (rel == "goals.npz" and
                                                        mode == "delete"):
                continue  # DONE's contents are not read; missing goals are collected again
            for reader in readers:
                if (rel, mode, reader) == ("ckpt/LATEST", "delete", "resume"):
                    continue  # no checkpoint yet: the run starts from the beginning
                corrupt = [(rel, mode)]
                if reader == "resume":
                    corrupt.append(("DONE", "delete"))
                cases.append(Case("run_dir", _READER_ARGV[reader], tuple(corrupt), "run",
                                  note=f"{rel} {mode} -> {reader}"))
    # rows lost at a line end: the file parses, the finished run's rows are short
    cases.append(Case("run_dir", _READER_ARGV["finished"], (("results.jsonl", "lines"),),
                      "run", note="results.jsonl whole lines lost -> finished"))
    for text in ("format: 2\nrun: [1, 2]", "format: 2\nconfig: {run: {seeds: abc}}",
                 "format: 2\nconfig: 5", "format: 2\nconfig: {task: valve_pose_a, nope: 1}",
                 "format: 2\nconfig: {task: nope}", "format: 2\nconfig: {run: 7}",
                 "just a string", "format: 1\nconfig: {}"):
        for reader in ("export", "resume", "prior"):
            corrupt = [("config.yaml", "yaml:" + text)]
            if reader == "resume":
                corrupt.append(("DONE", "delete"))
            cases.append(Case("run_dir", _READER_ARGV[reader], tuple(corrupt), "run",
                              note=f"config.yaml '{text}' -> {reader}"))
    return cases


def artifact_cases(art_dir: pathlib.Path) -> list[Case]:
    argv = ("deploy", "{art}", "--log", "{new}", "--robot", "tcp://127.0.0.1:9")
    cases = []
    for p in sorted(art_dir.iterdir()):
        for mode in MODES:
            cases.append(Case("artifacts", argv, ((p.name, mode),), "art",
                              note=f"{p.name} {mode}"))
    manifest = json.loads((art_dir / "manifest.json").read_text())
    for key in list(manifest):
        cases.append(Case("artifacts", argv, (("manifest.json", f"drop:{key}"),), "art",
                          note=f"manifest without {key}"))
    for edit in ("format=99", "format=abc"):
        cases.append(Case("artifacts", argv, (("manifest.json", f"set:{edit}"),), "art",
                          note=f"manifest {edit}"))
    return cases


def generate(run_dir, art_dir, n: int = 1000, seed: int = 0) -> list[Case]:
    """Every generated case, or `n` of them drawn without replacement (all of them, then
    more drawn again, when there are fewer than `n`), families interleaved."""
    from harness import cli
    pool = (cli_cases(cli._parser()) + range_cases() + config_cases()
            + run_dir_cases(pathlib.Path(run_dir)) + artifact_cases(pathlib.Path(art_dir)))
    rng = random.Random(seed)
    picked = rng.sample(pool, min(n, len(pool)))
    while len(picked) < n:
        picked.append(rng.choice(pool))
    return picked
