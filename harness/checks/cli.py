"""The run diagnostics' commands (`reboot reference`, `mppi`, `vice-check`, `vice-offline`,
`value-check`): their subparsers and handlers, kept beside the checks they run
(harness/checks/) so harness/cli.py holds the training path's commands. Imports happen
inside the functions, as in harness/cli.py: `reboot deploy` and friends never load this."""

from __future__ import annotations

import pathlib
import sys

from harness.cli_parser import notice, run_check

COMMANDS = ("reference", "mppi", "vice-check", "vice-offline", "value-check")
# where each command that writes a JSON file puts it by default: FOLDER/TASK<suffix>.json
OUT = {"reference": ("analysis/references", ""), "mppi": ("analysis/references", "-mppi"),
       "vice-offline": ("analysis/vice", "-offline")}


def _add_out(p, cmd: str) -> None:
    folder, suffix = OUT[cmd]
    p.add_argument("--out", type=pathlib.Path, default=None,
                   help=f"JSON file (default: {folder}/TASK{suffix}.json, never overwritten: "
                        "-2, -3, ... when it exists)")


def _save(args, record: dict) -> pathlib.Path:
    """`record` -> --out, or the command's default file (`OUT`), never overwriting one."""
    folder, suffix = OUT[args.cmd]
    return _write_new(args.out or pathlib.Path(folder) / f"{args.task}{suffix}.json", record)


def add_parsers(sub) -> None:
    """The five commands' subparsers on `reboot`'s `sub`, in `reboot --help`'s order."""
    import envs
    from harness import config as hconfig
    from harness.checks.mppi import MPPIConfig

    mppi_defaults = MPPIConfig()
    rf = sub.add_parser("reference", help="what policies that learn nothing (hold still, "
                                          "random) score: reference lines for curves")
    rf.add_argument("--task", required=True, choices=envs.TASKS, help="the task")
    rf.add_argument("--episodes", type=int, default=256,
                    help="rounded up to whole batches (16 a policy on the CPU)")
    rf.add_argument("--seed", type=int, default=0, help="random seed of the starts")
    _add_out(rf, "reference")
    rf.add_argument("--set", nargs="*", metavar="KEY=VALUE", default=[],
                    help=f"env overrides: {', '.join(envs.OVERRIDES)} (action_mode=delta "
                         "for the floors of a training run: training's default)")

    mp = sub.add_parser("mppi", help="a planner with the simulator as its model (MPPI, C "
                                     "MuJoCo, ground-truth reward): what the task allows")
    mp.add_argument("--task", required=True, choices=envs.TASKS, help="the task")
    mp.add_argument("--episodes", type=int, default=16, help="episodes planned")
    mp.add_argument("--samples", type=int, default=mppi_defaults.samples,
                    help="action sequences a control step")
    mp.add_argument("--horizon", type=int, default=mppi_defaults.horizon,
                    help="control steps a sequence")
    mp.add_argument("--noise", type=float, default=mppi_defaults.noise,
                    help="std around the plan, in action units")
    mp.add_argument("--temperature", type=float, default=mppi_defaults.temperature,
                    help="of the spread of the sampled returns")
    mp.add_argument("--unchecked", action="store_true",
                    help="apply the weighted average unscored, as before 2026-12-22 (default: "
                         "the best sample where it scores higher than the average)")
    mp.add_argument("--seed", type=int, default=0, help="random seed")
    mp.add_argument("--check-mjx", type=int, default=0, metavar="N",
                    help="step N of the episodes' states once in MJX too and report how far "
                         "the object lands from C MuJoCo's step")
    _add_out(mp, "mppi")
    mp.add_argument("--set", nargs="*", metavar="KEY=VALUE", default=[],
                    help=f"env overrides: {', '.join(envs.OVERRIDES)}")

    vc = sub.add_parser("vice-check", help="a VICE run's classifiers vs the ground truth "
                                           "(held-out goals, random states)")
    vc.add_argument("run", type=pathlib.Path, help="RUN_DIR of a run with run.reward=vice")
    vc.add_argument("--states", type=int, default=256, help="random in-hand states")
    vc.add_argument("--goals", type=int, default=100, help="held-out goal images")
    vc.add_argument("--seed", type=int, default=1, help="random seed of the states")

    vo = sub.add_parser("vice-offline", help="train a task's VICE classifier before RL (goal "
                                             "images vs a run's replay) and score it on "
                                             "held-out goals and states")
    vo.add_argument("--task", default="valve_pose_a",
                    choices=[t for t in envs.TASKS if envs.TASK_SPECS[t].kind == "inhand"],
                    help="an in-hand task with goal images")
    vo.add_argument("--run", type=pathlib.Path, default=None, metavar="RUN_DIR",
                    help="finished pixel run (e.g. run.reward=ground_truth) whose replay "
                         "gives the negatives (default: none: random-action states)")
    vo.add_argument("--preset", default="small", choices=hconfig.PRESETS,
                    help="the classifier's config (its vice section)")
    vo.add_argument("--set", nargs="*", metavar="KEY=VALUE", default=[],
                    help="config overrides, e.g. vice.batch_size=64 vice.augment=false")
    vo.add_argument("--size", type=int, default=None, help="image side, pixels (default: "
                    "the --run's, else the preset's run.image_size)")
    vo.add_argument("--steps", type=int, default=1000, help="classifier updates")
    vo.add_argument("--goals", type=int, default=None,
                    help="goal images to train on (default: the preset's run.goal_images)")
    vo.add_argument("--heldout-goals", type=int, default=100, help="held-out goal images")
    vo.add_argument("--states", type=int, default=1024,
                    help="without --run: random-action states to train on, and as many held "
                         "out")
    vo.add_argument("--heldout-fraction", type=float, default=0.25,
                    help="with --run: the share of replay blocks held out")
    vo.add_argument("--block", type=int, default=50,
                    help="with --run: consecutive replay slots held out together")
    vo.add_argument("--seed", type=int, default=0, help="random seed (goals, split, training)")
    _add_out(vo, "vice-offline")

    vq = sub.add_parser("value-check", help="a run's critics vs the soft returns its policy "
                                            "gets (REDQ's Q-bias diagnostic)")
    vq.add_argument("run", type=pathlib.Path, help="RUN_DIR with a checkpoint")
    vq.add_argument("--episodes", type=int, default=16,
                    help="oracle starts a seed (at most 32 on the CPU)")
    vq.add_argument("--horizon", type=int, default=300,
                    help="steps run past the episode length, so returns are cut off late")
    vq.add_argument("--seed", type=int, default=0, help="random seed of the starts")


def main(args, overrides) -> int:
    """Run check command `args.cmd` (one of COMMANDS); `overrides` parses --set pairs."""
    if args.cmd == "reference":
        return _reference(args, overrides)
    if args.cmd == "mppi":
        return _mppi(args, overrides)
    if args.cmd == "vice-offline":
        return _vice_offline(args, overrides)
    if args.cmd == "vice-check":
        from harness.checks import vice
        notice("vice-check", "scoring each seed's classifier")
        return run_check(args.cmd, vice.check_run, args.run, args.states, args.goals,
                         args.seed)
    from harness.checks import value
    notice("value-check", "rolling out each seed's policy")
    return run_check(args.cmd, value.check_run, args.run, args.episodes, args.horizon,
                     args.seed)


def _reference(args, overrides) -> int:
    from harness.checks import reference
    notice("reference", f"hold-still and random rollouts of {args.task}")
    try:
        levels = reference.reference_levels(args.task, args.episodes, args.seed,
                                            **overrides(args.set))
    except ValueError as e:
        print(f"reboot reference: {e}", file=sys.stderr)
        return 2
    out = _save(args, levels)
    print(reference.format_levels(levels))
    print(f"wrote {out}")
    return 0


def _write_new(out: pathlib.Path, record: dict) -> pathlib.Path:
    """Write `record` as JSON to `out`, or to out-2, out-3, ... when it exists (an earlier
    measurement stays)."""
    import json

    from harness import atomic
    stem, n = out, 1
    while out.exists():
        n += 1
        out = stem.with_name(f"{stem.stem}-{n}{stem.suffix}")
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic.write_text(out, json.dumps(record, indent=2, sort_keys=True) + "\n")
    return out


def _vice_offline(args, overrides) -> int:
    from harness import config as hconfig
    from harness.checks import vice_offline

    try:
        sets = overrides(args.set)
        size = args.size
        if args.run is not None and size is None:
            size = vice_offline.run_buffers(args.run)[1].run.image_size
        if size is not None:
            sets["run.image_size"] = size
        cfg = hconfig.build(args.preset, args.task, sets)
        notice("vice-offline", "collecting goal images and negatives")
        record = vice_offline.check(cfg, args.run, args.steps, args.goals, args.heldout_goals,
                                    args.states, args.heldout_fraction, args.block, args.seed)
    except (ValueError, FileNotFoundError) as e:
        print(f"reboot vice-offline: {e}", file=sys.stderr)
        return 2
    out = _save(args, record)
    print(f"wrote {out}")
    return 0


def _mppi(args, overrides) -> int:
    from harness.checks import mppi, reference
    print(f"reboot mppi: planning {args.episodes} episode(s) of {args.task} with C MuJoCo "
          "(minutes) ...", flush=True)
    try:
        cfg = mppi.MPPIConfig(args.samples, args.horizon, args.noise, args.temperature,
                              checked=not args.unchecked)
        levels = mppi.mppi_levels(args.task, args.episodes, args.seed, cfg,
                                  check_mjx=args.check_mjx, **overrides(args.set))
    except ValueError as e:
        print(f"reboot mppi: {e}", file=sys.stderr)
        return 2
    out = _save(args, levels)
    print(reference.format_levels(levels))
    if "mjx_gap" in levels:
        g = levels["mjx_gap"]
        print(f"  MJX vs C MuJoCo over one step ({g['steps']} states): object angle "
              f"{g['angle_gap_deg']['mean']:.2f} deg (it moved "
              f"{g['angle_change_deg']['mean']:.2f}), position {g['position_gap_mm']['mean']:.2f}"
              f" mm (moved {g['position_change_mm']['mean']:.2f})")
    print(f"wrote {out}")
    return 0
