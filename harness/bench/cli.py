"""`reboot bench NAME`: one subparser a benchmark, each with its own options and defaults
(`reboot bench NAME --help`); every benchmark writes one JSON file (harness/bench/record.py)."""

from __future__ import annotations

import argparse
import pathlib
import sys


def _int_tuple(text: str) -> tuple[int, ...]:
    """'2,1,1,1' -> (2, 1, 1, 1), for argparse (its error names the option)."""
    try:
        return tuple(int(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected comma-separated ints, "
                                         "e.g. 2,1,1,1") from None


def add_parser(sub, tasks, overrides, presets) -> None:
    b = sub.add_parser("bench", help="benchmarks; each writes JSON under analysis/benchmarks "
                                     "(`reboot bench NAME --help`)")
    bs = b.add_subparsers(dest="what", required=True, metavar="NAME")

    def bench(name, help, task=True, env_set=False):
        p = bs.add_parser(name, help=help)
        if task:
            p.add_argument("--task", default="valve_pose_a", choices=tasks,
                           help="task (default: valve_pose_a)")
        p.add_argument("--out", type=pathlib.Path, default=None,
                       help="folder for the JSON (default: analysis/benchmarks)")
        if env_set:
            p.add_argument("--set", nargs="*", metavar="KEY=VALUE", default=[],
                           help=f"env overrides (default: none): {', '.join(overrides)}")
        return p

    p = bench("physics", "control steps/s of random-action rollouts", env_set=True)
    p.add_argument("--sizes", type=int, nargs="+", default=[1024, 4096, 16384],
                   help="batch sizes (default: 1024 4096 16384)")
    p.add_argument("--steps", type=int, default=100, help="control steps (default: 100)")

    p = bench("render", "env steps/s with both cameras rendered every step", env_set=True)
    p.add_argument("--sizes", type=int, nargs="+", default=[1024, 4096],
                   help="batch sizes (default: 1024 4096)")
    p.add_argument("--image-sizes", type=int, nargs="+", default=[64, 128],
                   help="square image sizes (default: 64 128)")
    p.add_argument("--steps", type=int, default=50, help="control steps (default: 50)")
    p.add_argument("--renderer", choices=["jax", "warp"], default="jax",
                   help="the pure-JAX cameras or MJX's Warp renderer, which needs warp-lang "
                        "(default: jax)")

    p = bench("stability", "NaN resets over a long random-action rollout", env_set=True)
    p.add_argument("--tasks", nargs="+", choices=tasks, default=None,
                   help="tasks (default: --task)")
    p.add_argument("--envs", type=int, default=256,
                   help="envs; on the CPU they run in groups of 32 (default: 256)")
    p.add_argument("--steps", type=int, default=10_000, help="control steps (default: 10000)")

    p = bench("expert", "scripted pick-up success per object", task=False, env_set=True)
    p.add_argument("--starts", type=int, default=100, help="starts per object (default: 100)")

    p = bench("resets", "appendix F's reset success: BC pick-up (+ roll) vs the expert",
              task=False, env_set=True)
    p.add_argument("--starts", type=int, default=100, help="starts per object (default: 100)")
    p.add_argument("--pixels", action="store_true",
                   help="BC from both cameras + proprio (default: off, privileged state)")
    p.add_argument("--image-sizes", type=int, nargs="+", default=[64],
                   help="with --pixels: the first value is the image size (default: 64)")
    p.add_argument("--bc-steps", type=int, default=10_000,
                   help="BC gradient steps (default: 10000)")

    p = bench("update", "RLPD updates/s over vmapped seeds, time split, memory", task=False)
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 8, 32],
                   help="vmapped seeds per program (default: 1 8 32)")
    p.add_argument("--kinds", nargs="*", choices=["state", "pixels"],
                   default=["state", "pixels"],
                   help="agent kinds; none: memory only (default: state pixels)")
    p.add_argument("--steps", type=int, default=50, help="timed updates (default: 50)")
    p.add_argument("--memory-seeds", type=int, nargs="*", default=[1, 8],
                   help="pixel agents with 200K+60K buffers for the memory entry; none: "
                        "skip it (default: 1 8)")
    p.add_argument("--encoder", nargs="+", default=["conv"], metavar="NAME",
                   help="pixel encoders to time (conv, mobilenet); the --conv, "
                        "--encoder-dtype and --encoder-strides variants apply to conv "
                        "(default: conv)")
    p.add_argument("--ensemble-input", nargs="+", default=["shared"], metavar="MODE",
                   help="critic ensemble input modes (shared, broadcast; default: shared)")
    p.add_argument("--conv", nargs="+", default=["lax"], metavar="IMPL",
                   help="conv lowerings (lax, gemm; default: lax)")
    p.add_argument("--encoder-dtype", nargs="+", default=["float32"], metavar="DTYPE",
                   help="encoder compute dtypes (float32, bfloat16; default: float32)")
    p.add_argument("--encoder-strides", nargs="+", default=[], metavar="S,S,S,S",
                   type=_int_tuple, help="conv strides per layer, e.g. 2,1,1,1 2,2,1,1 "
                                         "(default: the config's own)")
    p.add_argument("--no-split", action="store_true",
                   help="skip the time split, five compiles per kind and variant (default: "
                        "split)")
    p.add_argument("--memory-plan", action="store_true",
                   help="memory entries compiled from shapes only, nothing allocated: what a "
                        "card would need, on any machine (default: off)")
    p.add_argument("--seed-batch", type=int, nargs="+", default=[], metavar="K",
                   help="also time groups of K vmapped seeds run in turn (default: none)")
    p.add_argument("--profile", action="store_true",
                   help="trace each full program once; device ms by code scope (default: off)")

    p = bench("sac", "our RLPD against Brax's SAC: env steps and seconds to a target return")
    p.add_argument("--steps", type=int, default=30_000, help="env steps a run (default: 30000)")
    p.add_argument("--eval-every", type=int, default=3000,
                   help="env steps per evaluation (default: 3000)")
    p.add_argument("--seeds", type=int, default=2, help="seeds (default: 2)")
    p.add_argument("--target-return", type=float, default=None,
                   help="return to reach (default: half-way from lowest to highest)")

    p = bench("peer", "our RLPD (UTD 1, 4) against Brax's SAC on MuJoCo Playground's "
                      "CartpoleSwingup; needs the optional extra: pip install -e "
                      "'.[playground]'", task=False)
    p.add_argument("--env", default="CartpoleSwingup",
                   help="a Playground DM Control Suite env (default: CartpoleSwingup)")
    p.add_argument("--steps", type=int, default=100_000,
                   help="env steps a run (default: 100000)")
    p.add_argument("--eval-every", type=int, default=10_000,
                   help="env steps per evaluation (default: 10000)")
    p.add_argument("--seeds", type=int, default=2, help="seeds (default: 2)")
    p.add_argument("--eval-episodes", type=int, default=32,
                   help="episodes an evaluation (default: 32)")
    p.add_argument("--episode-length", type=int, default=None,
                   help="env steps an episode (default: the env's, 1000 for CartpoleSwingup)")
    p.add_argument("--learners", nargs="+", default=["rlpd_utd1", "brax_sac", "rlpd_utd4"],
                   metavar="NAME", help="any of rlpd_utd1, brax_sac, rlpd_utd4, run in the "
                                        "order given (default: all three, in that order)")
    p.add_argument("--target-return", type=float, default=750.0,
                   help="return to reach within the budget (default: 750)")

    p = bench("loop", "env steps/s of the whole training iteration over vmapped seeds")
    p.add_argument("--seeds", type=int, nargs="+", default=[4],
                   help="vmapped seeds (default: 4)")
    p.add_argument("--seed-batch", type=int, nargs="+", default=[], metavar="K",
                   help="also time groups of K seeds run in turn (default: none)")
    p.add_argument("--pixels", action="store_true", help="pixel agent (default: state)")
    p.add_argument("--image-sizes", type=int, nargs="+", default=[64],
                   help="with --pixels: the first value is the image size (default: 64)")
    p.add_argument("--steps", type=int, default=3, help="timed iterations (default: 3)")
    p.add_argument("--preset", default="small", choices=presets,
                   help="the training preset whose iteration is timed (default: small)")
    p.add_argument("--envs-per-seed", type=int, nargs="+", default=[1], metavar="E",
                   help="envs each seed's agent acts in (default: 1)")
    p.add_argument("--auto-reset", nargs="+", default=["off"], choices=["off", "on"],
                   help="run.auto_reset values to time (default: off)")
    p.add_argument("--memory", action="store_true",
                   help="XLA's account of the iteration with 200K + 60K buffers at each "
                        "--seeds count, from shapes, instead of timing it (default: off)")
    p.add_argument("--set", nargs="*", metavar="SECTION.KEY=VALUE", default=[],
                   help="config overrides of every timed run, as `reboot train --set`, e.g. "
                        "env.action_mode=absolute (default: none)")

    p = bench("robot", "exported policy/classifier latency and 10 Hz loop jitter vs the sim "
                       "twin (CPU)")
    p.add_argument("--image-size", type=int, default=64, help="frame size (default: 64)")
    p.add_argument("--calls", type=int, default=500,
                   help="inference calls timed per network (default: 500)")
    p.add_argument("--seconds", type=float, default=60.0,
                   help="seconds of the loop against the sim twin (default: 60)")

    p = bench("kill-resume", "smoke training runs SIGKILLed at random points and resumed: "
                             "how many end identical to an uninterrupted run", task=False)
    p.add_argument("--trials", type=int, default=20,
                   help="kills, each in a fresh run (default: 20)")
    p.add_argument("--seed", type=int, default=0, help="draws the kill points (default: 0)")
    p.add_argument("--work", type=pathlib.Path, default=None, metavar="DIR",
                   help="where the runs go (default: a new temporary folder)")

    p = bench("bad-input", "generated malformed command lines, configs and damaged run and "
                           "export files: how many get one clear line, a non-zero exit and "
                           "leave the files as they were", task=False)
    p.add_argument("--cases", type=int, default=1000, help="cases drawn (default: 1000)")
    p.add_argument("--seed", type=int, default=0, help="draws the cases (default: 0)")
    p.add_argument("--timeout", type=float, default=120.0,
                   help="seconds a case may take before it counts as a hang (default: 120)")
    p.add_argument("--work", type=pathlib.Path, default=None, metavar="DIR",
                   help="where the fixture run, its export and the damaged copies go "
                        "(default: a new temporary folder; reusing one keeps the fixtures)")


def main(args, overrides) -> int:
    """Run the parsed `reboot bench NAME`; bad values are one line and exit 2."""
    from harness.bench import suite as bench

    w = args.what
    kw = {"out_dir": args.out or bench.DEFAULT_OUT}
    try:
        env = overrides(args.set) if hasattr(args, "set") else {}
    except ValueError as e:
        print(f"reboot bench {w}: {e}", file=sys.stderr)
        return 2
    if w not in ("robot", "kill-resume", "bad-input", "peer"):
        print(f"reboot bench {w}: measuring (each size compiles first: minutes on a CPU) ...",
              flush=True)
    try:
        if w == "physics":
            path = bench.physics(args.task, args.sizes, args.steps, **kw, **env)
        elif w == "render":
            bench.check_render_overrides(env)
            path = bench.render_bench(args.task, args.sizes, args.image_sizes, args.steps,
                                      args.renderer, **kw, **env)
        elif w == "stability":
            path = bench.stability(tuple(args.tasks or [args.task]), args.envs, args.steps,
                                   **kw, **env)
        elif w == "expert":
            path = bench.expert(starts=args.starts, **kw, **env)
        elif w == "resets":
            path = bench.resets(starts=args.starts, pixels=args.pixels,
                                image_size=args.image_sizes[0], bc_steps=args.bc_steps, **kw,
                                **env)
        elif w == "update":
            path = bench.update(args.seeds, args.kinds, args.steps, args.memory_seeds,
                                convs=tuple(args.conv), dtypes=tuple(args.encoder_dtype),
                                split=not args.no_split, profile=args.profile,
                                memory_execute=not args.memory_plan,
                                strides=tuple(args.encoder_strides),
                                seed_batches=tuple(args.seed_batch),
                                encoders=tuple(args.encoder),
                                ensemble_inputs=tuple(args.ensemble_input), **kw)
        elif w == "sac":
            path = bench.sac(args.task, args.steps, args.eval_every, args.seeds,
                             args.target_return, **kw)
        elif w == "peer":
            path = bench.peer(args.env, args.steps, args.eval_every, args.seeds,
                              args.eval_episodes, args.episode_length, tuple(args.learners),
                              args.target_return, **kw)
        elif w == "loop":
            path = bench.loop(args.task, args.seeds, (0,) + tuple(args.seed_batch),
                              args.pixels, args.image_sizes[0], args.steps, args.preset,
                              envs_per_seed=tuple(args.envs_per_seed), memory=args.memory,
                              auto_resets=tuple(a == "on" for a in args.auto_reset),
                              sets=env, **kw)
        elif w == "kill-resume":
            from harness.bench import kill_resume
            print(f"bench kill-resume: two uninterrupted smoke runs, then {args.trials} "
                  "killed and resumed (minutes each on a CPU) ...", flush=True)
            path = kill_resume.measure(args.trials, args.seed, work_dir=args.work, **kw)
        elif w == "bad-input":
            from harness.bench import bad_input
            print(f"bench bad-input: {args.cases} cases, each in a worker process (the "
                  "first ones compile: minutes on a CPU) ...", flush=True)
            path = bad_input.measure(args.cases, args.seed, work_dir=args.work,
                                     timeout_s=args.timeout, **kw)
        else:
            from harness.bench import robot
            print("bench robot: exporting the small preset's networks, then the loop "
                  f"against the sim twin for {args.seconds:g} s ...", flush=True)
            path = robot.robot(args.task, args.image_size, args.calls, args.seconds, **kw)
    except ValueError as e:  # bad values: one clear line, nothing written
        print(f"reboot bench {w}: {e}", file=sys.stderr)
        return 2
    print(f"wrote {path}")
    return 0
