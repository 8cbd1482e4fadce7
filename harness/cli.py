"""`reboot` command line. Sub-commands grow with the issues (train, sweep, export, deploy)."""

from __future__ import annotations

import pathlib
import sys

from harness.cli_parser import notice, run_check


def _overrides(pairs: list[str]) -> dict:
    out = {}
    for pair in pairs or []:
        if "=" not in pair:
            raise ValueError(f"--set {pair!r}: expected KEY=VALUE")
        key, value = pair.split("=", 1)
        for cast in (int, float):
            try:
                value = cast(value)
                break
            except ValueError:
                continue
        else:
            if value in ("true", "false", "True", "False"):
                value = value.lower() == "true"
            elif value.startswith("["):  # a list, e.g. agent.encoder_kwargs=[[conv,gemm]]
                import yaml
                try:
                    value = yaml.safe_load(value)
                except yaml.YAMLError:
                    raise ValueError(f"--set {pair!r}: not a list (e.g. [[conv,gemm]])") \
                        from None
        out[key] = value
    return out


def _lanes(pairs: list[str]) -> dict:
    """['agent.init_temperature=1.0,0.1', ...] -> {'agent.init_temperature': [1.0, 0.1]}
    (names and values are checked by the config: run.lanes)."""
    out = {}
    for pair in pairs or []:
        key, _, values = pair.partition("=")
        try:
            out[key] = [float(v) for v in values.split(",")]
        except ValueError:
            raise ValueError(f"--lanes {pair!r}: expected SECTION.FIELD=NUMBER[,NUMBER...], "
                             "e.g. agent.init_temperature=1.0,0.1") from None
    return out


def _train(args) -> int:
    from harness import config as hconfig
    from harness import train

    try:
        sets = _overrides(args.set)
        if args.seeds is not None:
            sets["run.seeds"] = args.seeds
        if args.lanes:
            sets["run.lanes"] = _lanes(args.lanes)
        if args.finetune_from and args.prior:
            raise ValueError("--finetune-from and --prior are separate baselines; give one")
        cfg = hconfig.build(args.preset, args.task, sets)
        if args.robot is not None:
            return _train_robot(args, cfg)
        rows = train.train(cfg, args.out, priors=args.prior,
                           init_transitions=args.init_transitions,
                           finetune_from=args.finetune_from, demos=args.demos,
                           devices=None if args.devices == 1 else args.devices)
    except (ValueError, FileNotFoundError) as e:
        print(f"reboot train: {e}", file=sys.stderr)
        return 2
    last = [r for r in rows if r["chunk"] == rows[-1]["chunk"]] if rows else []
    for arm in dict.fromkeys(r.get("arm", "scratch") for r in last):  # one line per arm
        import numpy as np
        mine = [r for r in last if r.get("arm", "scratch") == arm]
        print(f"{args.out}: {arm}: {np.mean([r['env_step'] for r in mine]):,.0f} env steps, "
              f"success {np.mean([r['success'] for r in mine]):.2f} over {len(mine)} seed(s)")
    return 0


def _train_robot(args, cfg) -> int:
    from harness import robot_train as learner

    if args.finetune_from or args.lanes or args.devices != 1:
        raise ValueError("--robot: --finetune-from, --lanes and --devices are for simulated "
                         "runs; a robot run has one lane")
    rows = learner.train_robot(cfg, args.out, args.robot, args.learner, args.actor,
                               args.prior, args.init_transitions,
                               log=lambda s: print(s, flush=True))
    last = rows[-1] if rows else {}
    print(f"{args.out}: {last.get('env_step', 0):,} env steps of robot data, classifier "
          f"success {last.get('success')}, {last.get('robot_hours', 0.0):.3g} robot hours")
    return 0


def _parser():
    """-> the `reboot` parser (harness.cli_parser.Parser: bad arguments are one line)."""
    import envs
    import sweeps
    from harness import config as hconfig
    from harness.bench import cli as bench_cli
    from harness.checks import cli as checks_cli
    from harness.cli_parser import Parser
    from harness.robot import cli as robot_cli
    from harness.sweep import ENGINES

    p = Parser(prog="reboot", description=__doc__)
    sub = p.add_subparsers(dest="cmd", required=True)

    q = sub.add_parser("quickstart", help="a tiny sweep's curve and report on the CPU "
                                          "(minutes); --rollout: every task stepped first")
    q.add_argument("--out", type=pathlib.Path, default=pathlib.Path("quickstart"),
                   help="where the sweep, its curve and report go (default: quickstart)")
    q.add_argument("--rollout", action="store_true",
                   help="first step every task with random actions (a compile a task, "
                        "~40 s each on 2 cores; default: off)")
    q.add_argument("--no-curve", action="store_true",
                   help="no sweep, only the --rollout (default: the sweep runs)")
    q.add_argument("--envs", type=int, default=8, help="--rollout: envs a task (default: 8)")
    q.add_argument("--steps", type=int, default=20,
                   help="--rollout: control steps a task (default: 20)")

    sub.add_parser("tasks", help="list the tasks")

    bench_cli.add_parser(sub, envs.TASKS, envs.OVERRIDES, hconfig.PRESETS)

    r = sub.add_parser("render", help="save overhead | palm images of random states (PNG)")
    r.add_argument("--task", required=True, choices=envs.TASKS, help="the task's scene")
    r.add_argument("--out", type=pathlib.Path, required=True, help="folder for the PNGs")
    r.add_argument("--states", type=int, default=4, help="random states drawn")
    r.add_argument("--size", type=int, default=128, choices=range(32, 257),
                   metavar="32..256", help="image side, pixels")

    g = sub.add_parser("goals", help="goal images by appendix E's procedure (+ contact sheet)")
    g.add_argument("--task", required=True,
                   choices=[t for t in envs.ALL_TASKS if envs.TASK_SPECS[t].kind == "inhand"],
                   help="an in-hand task")
    g.add_argument("--out", type=pathlib.Path, required=True,
                   help="the goals .npz (a contact sheet PNG beside it)")
    g.add_argument("--num", type=int, default=400, help="goal images (the paper: 400)")
    g.add_argument("--size", type=int, default=64, help="image side, pixels")
    g.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    g.add_argument("--finger-scale", type=float, default=0.15,
                   help="half-width of the random finger actions about the closed cage, of "
                        "the [-1, 1] action range (default: 0.15; a run's "
                        "run.goal_finger_scale)")

    tr = sub.add_parser("train", help="REBOOT training run (resumable RUN_DIR)")
    tr.add_argument("--task", required=True,
                    choices=hconfig.trainable_tasks(),
                    help="the task learnt (in-hand or reposition)")
    tr.add_argument("--out", type=pathlib.Path, required=True, help="RUN_DIR")
    tr.add_argument("--preset", default="small", choices=hconfig.PRESETS,
                    help="config preset (default: small)")
    tr.add_argument("--seeds", type=int, default=None,
                    help="seeds vmapped in one program (default: the preset's)")
    tr.add_argument("--prior", type=pathlib.Path, nargs="*", default=[],
                    help="finished RUN_DIRs whose buffers initialise the prior buffer")
    tr.add_argument("--init-transitions", type=int, default=None,
                    help="prior transitions drawn uniformly (default: all)")
    tr.add_argument("--finetune-from", type=pathlib.Path, default=None,
                    help="finished RUN_DIR: start from its actor and critics, no prior data")
    tr.add_argument("--demos", type=pathlib.Path, default=None, metavar="DEMO_FILE",
                    help="BC reset demos in envs/demos.py's format (`reboot record`'s "
                         "DEMO_DIR/demos.npz, `reboot logs to-buffer`'s reset_demos.npz) "
                         "that train the pick-up policies instead of the scripted expert's; "
                         "copied into RUN_DIR/demos.npz; needs reset.oracle=false (default: "
                         "none: the scripted expert's)")
    tr.add_argument("--set", nargs="*", metavar="SECTION.KEY=VALUE", default=[],
                    help="config overrides, e.g. run.total_env_steps=24000 agent.utd=1")
    tr.add_argument("--lanes", nargs="*", metavar="SECTION.FIELD=V1,V2", default=[],
                    help="configs side by side in one program (run.lanes): every "
                    "combination of these agent/vice scalars gets its own --seeds lanes, "
                    "e.g. agent.init_temperature=1.0,0.1 vice.lr=3e-4,1e-4")
    tr.add_argument("--devices", type=int, default=1,
                    help="split the run's lanes over this many of this host's devices "
                         "(sharded; they must divide the lane count; default: 1)")
    tr.add_argument("--robot", default=None, metavar="tcp://HOST:PORT",
                    help="learn on this robot (or `reboot simtwin`): this process is the "
                         "learner, an actor runs the policy on the robot (default: none, "
                         "a simulated run)")
    tr.add_argument("--learner", default="tcp://127.0.0.1:5556",
                    help="with --robot: the address the learner listens on; tcp://*:PORT "
                         "for an actor on another machine (default: tcp://127.0.0.1:5556)")
    tr.add_argument("--actor", default="local", choices=["local", "remote"],
                    help="with --robot: local = start `reboot actor` on this machine (its "
                         "logs in RUN_DIR/robot_logs); remote = one started where the robot "
                         "is (default: local)")

    sw = sub.add_parser("sweep", help="one of the paper's experiments (sweeps.SPECS), resumable")
    sw.add_argument("name", choices=list(sweeps.SPECS), help="the experiment (sweeps/)")
    sw.add_argument("--out", type=pathlib.Path, required=True, help="SWEEP_DIR")
    sw.add_argument("--preset", default="small", choices=hconfig.PRESETS,
                    help="config preset (default: small)")
    sw.add_argument("--seeds", type=int, default=None,
                    help="every run's vmapped seeds (default: the spec's, else the preset's)")
    sw.add_argument("--init-transitions", type=int, default=None,
                    help="every prior-data run's (default: the spec's, the paper's 60000)")
    sw.add_argument("--only", nargs="+", default=None,
                    help="these runs and the runs they read (default: every run)")
    sw.add_argument("--no-fuse", action="store_true",
                    help="run every run as its own program (default: runs of one config "
                         "that differ only in their prior data, and a from-scratch twin, "
                         "share one vmapped program)")
    sw.add_argument("--set", nargs="*", metavar="SECTION.KEY=VALUE", default=[],
                    help="overrides for every run")
    sw.add_argument("--lanes", nargs="*", metavar="SECTION.FIELD=V1,V2", default=[],
                    help="every run as these configs' lanes (train --lanes)")
    sw.add_argument("--engine", default="local", choices=list(ENGINES),
                    help="local: the runs one after another on jax's default device; "
                         "devices: the same, each run's lanes split over every device of "
                         "this host; ray: one Ray task a run, a GPU each where there are "
                         "GPUs, after the runs it reads (default: local)")
    sw.add_argument("--ray-address", default=None,
                    help="with --engine ray: a running Ray cluster, e.g. auto (default: "
                         "start one on this machine)")

    pl = sub.add_parser("plot", help="learning curves of run directories -> PNG "
                                     "(+ time to a target)")
    pl.add_argument("runs", type=pathlib.Path, nargs="+", help="RUN_DIRs")
    pl.add_argument("--out", type=pathlib.Path, required=True, help="PNG file")
    pl.add_argument("--y", default="success", help="results column (success, return, ...)")
    pl.add_argument("--x", default="env_step", choices=["env_step", "robot_hours"],
                    help="the x axis")
    pl.add_argument("--smooth", type=float, default=0.0, help="EMA weight per seed, [0, 1)")
    pl.add_argument("--target", type=float, default=None,
                    help="print the first x where each curve's seed-mean reaches it")
    pl.add_argument("--reference", type=pathlib.Path, nargs="*", default=[],
                    metavar="JSON", help="`reboot reference` files: each policy's level of "
                    "--y as a dashed line")

    rp = sub.add_parser("report", help="a sweep's figures in the paper's form and each of "
                                       "the paper's claims read against its rows")
    rp.add_argument("sweep", type=pathlib.Path, nargs="+",
                    help="SWEEP_DIR written by `reboot sweep`; several: a report each in "
                         "REPORT_DIR/<spec>/ and figure 12's summary of the ablations")
    rp.add_argument("--out", type=pathlib.Path, required=True, metavar="REPORT_DIR",
                    help="where report.md, claims.json and the figures go (required)")
    rp.add_argument("--spec", default=None, choices=list(sweeps.SPECS),
                    help="the sweep spec (default: the one whose run names the rows hold)")
    rp.add_argument("--metric", default=None,
                    help="the figures' results column, e.g. return (default: the spec's)")
    rp.add_argument("--reference", type=pathlib.Path, nargs="*", default=[], metavar="JSON",
                    help="`reboot reference` / `reboot mppi` files: their levels as dashed "
                         "lines (default: none)")

    checks_cli.add_parsers(sub)

    ex = sub.add_parser("export", help="a run's policy, classifier and reset policies as "
                                       "jax.export artifacts + manifest.json, for a robot")
    ex.add_argument("run", type=pathlib.Path, help="RUN_DIR with a checkpoint")
    ex.add_argument("--out", type=pathlib.Path, required=True, metavar="ART_DIR",
                    help="where the artifacts go (required)")
    ex.add_argument("--seed", type=int, default=None,
                    help="which seed's networks (default: the run's first seed)")
    ex.add_argument("--lane", default=None, help="the run.lanes arm, e.g. "
                    "'init_temperature=0.1' (default: none; needed where arms share "
                    "the seed)")
    ex.add_argument("--platforms", nargs="+", default=["cpu", "cuda"],
                    help="platforms to lower for (default: cpu cuda)")

    robot_cli.add_parsers(sub)
    _record_parser(sub)

    t = sub.add_parser("perf-table", help="print or write the README performance table")
    t.add_argument("--write", type=pathlib.Path, default=None,
                   help="README to update between its table markers (default: print it)")
    t.add_argument("--import", dest="import_dir", type=pathlib.Path, default=None,
                   metavar="DIR", help="first copy DIR's benchmark JSON (a device call's "
                   "OUT/bench) into analysis/benchmarks under free names")
    return p


def _record_parser(sub) -> None:
    from envs import scene
    from harness.config import ResetConfig
    from harness.robot.teleop import INPUTS, KEYS_HELP

    rc = sub.add_parser("record", help="teleoperated BC reset demos from a robot (or `reboot "
                                       "simtwin`): the wrist and a grasp synergy from the "
                                       "keyboard or a 3-D mouse, into DEMO_DIR/demos.npz "
                                       "for `reboot train --demos`")
    rc.add_argument("--robot", default="tcp://127.0.0.1:5555",
                    help="robot address (default: tcp://127.0.0.1:5555)")
    rc.add_argument("--out", type=pathlib.Path, required=True, metavar="DEMO_DIR",
                    help="folder for demos.npz and demos.json (required; a new one)")
    rc.add_argument("--object", required=True, choices=list(scene.OBJECTS),
                    help="the object on the table (required)")
    rc.add_argument("--episodes", type=int, default=1, help="demos to record (default: 1)")
    rc.add_argument("--steps", type=int, default=ResetConfig().pickup_steps,
                    help="control steps a demo (default: %(default)s, reset.pickup_steps')")
    rc.add_argument("--image-size", type=int, default=64,
                    help="camera frames, pixels a side; must be the robot's and the run's "
                         "run.image_size (default: 64)")
    rc.add_argument("--input", default="keyboard", choices=list(INPUTS),
                    help=f"operator input: keyboard ({KEYS_HELP}), spacemouse (needs the "
                         "`spacemouse` extra), script (--script FILE replays keys) "
                         "(default: keyboard)")
    rc.add_argument("--script", type=pathlib.Path, default=None,
                    help="--input script: a text file, one line of keys a control step "
                         "(default: none)")
    rc.add_argument("--seed", type=int, default=0,
                    help="first demo's reset seed, +1 per demo (default: 0)")


def _record(args) -> int:
    from harness import teleop_demos
    from harness.robot import protocol, teleop

    source = None
    try:
        teleop_demos.check_args(args.out, args.episodes, args.steps, args.image_size)
        source = teleop.open_source(args.input, args.script)
        summary = teleop_demos.record(protocol.Client(args.robot), args.out, args.object,
                                      source, args.episodes, args.steps, args.image_size,
                                      seed=args.seed, input_name=args.input,
                                      log=lambda s: print(s, flush=True))
    except (ValueError, ConnectionError) as e:
        print(f"reboot record: {e}", file=sys.stderr)
        return 2
    finally:
        if source is not None:
            source.close()
    print(f"{args.out / teleop_demos.DEMOS}: {len(summary['episodes'])} demos of the "
          f"{args.object}, success {summary['success_rate']:.2f} (reboot train --demos "
          f"{args.out / teleop_demos.DEMOS})")
    return 0


def main(argv: list[str] | None = None) -> int:
    from harness.robot import cli as robot_cli

    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] in robot_cli.COMMANDS:  # the robot side: no MJX, no env imported
        return robot_cli.main(argv)
    args = _parser().parse_args(argv)
    if args.cmd == "tasks":
        import envs
        for name in envs.ALL_TASKS:
            print(f"{name:18s} {envs.TASK_SPECS[name].description}")
        return 0
    if args.cmd == "quickstart":
        from harness.quickstart import check_sizes, curve, quickstart
        try:
            check_sizes(args.envs, args.steps)  # before minutes of work
            if args.rollout or args.no_curve:
                quickstart(num_envs=args.envs, steps=args.steps)
            if not args.no_curve:
                curve(args.out)
        except (ValueError, FileNotFoundError) as e:
            print(f"reboot quickstart: {e}", file=sys.stderr)
            return 2
        return 0
    if args.cmd == "render":
        from harness.render_sheet import contact_sheet
        try:
            print(f"wrote {contact_sheet(args.task, args.out, args.states, args.size)}")
        except ValueError as e:
            print(f"reboot render: {e}", file=sys.stderr)
            return 2
        return 0
    if args.cmd == "goals":
        from envs import goals
        try:
            data = goals.collect(args.task, args.num, args.size, args.seed,
                                 finger_scale=args.finger_scale)
        except ValueError as e:
            print(f"reboot goals: {str(e).replace('finger_scale', '--finger-scale')}",
                  file=sys.stderr)
            return 2
        npz, sheet = goals.save(data, args.out, args.task)
        print(f"wrote {npz} and {sheet}: {len(data['success'])} images, "
              f"{data['success'].mean():.0%} satisfy the success criterion "
              f"(mean angle error {data['angle_error'].mean():.1f} deg)")
        return 0
    if args.cmd == "train":
        return _train(args)
    if args.cmd == "record":
        return _record(args)
    if args.cmd == "sweep":
        from harness import sweep
        try:
            sets = _overrides(args.set)
            if args.lanes:
                sets["run.lanes"] = _lanes(args.lanes)
            rows = sweep.run(args.name, args.out, args.preset, args.seeds, sets, args.only,
                             args.init_transitions, fuse=not args.no_fuse,
                             engine=args.engine, ray_address=args.ray_address)
        except (ValueError, FileNotFoundError) as e:
            print(f"reboot sweep: {e}", file=sys.stderr)
            return 2
        print(f"{args.out}: {len({r['run'] for r in rows})} runs, {len(rows)} result rows "
              f"in {args.out / 'results.jsonl'}")
        return 0
    if args.cmd == "plot":
        return _plot(args)
    if args.cmd == "report":
        import sweeps
        from analysis import report
        try:
            if len(args.sweep) == 1:
                paths = [report.report(args.sweep[0], args.out, sweeps.SPECS, args.spec,
                                       args.metric, args.reference)]
            else:
                if args.spec:
                    raise ValueError("--spec names one SWEEP_DIR's spec; with several, "
                                     "each is recognised by its runs")
                paths = [report.summary(args.sweep, args.out, sweeps.SPECS)]
                for d in args.sweep:
                    spec = report.spec_of(report._rows(d), sweeps.SPECS) or d.name
                    paths.append(report.report(d, args.out / spec, sweeps.SPECS, None,
                                               args.metric, args.reference))
        except (ValueError, FileNotFoundError) as e:
            print(f"reboot report: {e}", file=sys.stderr)
            return 2
        for path in paths:
            print(f"wrote {path}")
        return 0
    from harness.checks import cli as checks_cli
    if args.cmd in checks_cli.COMMANDS:
        return checks_cli.main(args, _overrides)
    if args.cmd == "export":
        from harness import export
        notice("export", "restoring the run and lowering its networks")
        return run_check(args.cmd, export.export_run, args.run, args.out, args.seed,
                          args.lane, tuple(args.platforms))
    if args.cmd == "perf-table":
        from analysis import benchmarks
        if args.import_dir:
            try:
                for src, dst in benchmarks.import_files(args.import_dir):
                    print(f"{src} -> {dst}")
            except ValueError as e:
                print(f"reboot perf-table: {e}", file=sys.stderr)
                return 2
        if args.write:
            try:
                changed = benchmarks.update_readme(args.write)
            except ValueError as e:
                print(f"reboot perf-table: {e}", file=sys.stderr)
                return 2
            print(f"{args.write}: {'updated' if changed else 'already current'}")
        else:
            print(benchmarks.table())
        return 0
    if args.cmd == "bench":
        from harness.bench import cli as bench_cli
        return bench_cli.main(args, _overrides)
    return 1


def _plot(args) -> int:
    from analysis import curves
    try:
        agg = curves.aggregate(curves.load(*args.runs), args.y, args.x, args.smooth)
        refs = curves.reference_lines(args.reference, args.y)
    except (ValueError, FileNotFoundError) as e:
        print(f"reboot plot: {e}", file=sys.stderr)
        return 2
    for (run, arm), g in agg.groupby(["run", "arm"], sort=False):
        last = g.iloc[-1]
        print(f"{run} [{arm}] {curves.seeds_label(last['seeds'])}: final {args.y} "
              f"{last['mean']:.3f} (CI {last['ci_lo']:.3f}..{last['ci_hi']:.3f}) at {args.x} "
              f"{last[args.x]:,.0f}")
    if args.target is not None:
        for (run, arm), x in curves.time_to(agg, args.target, args.x).items():
            print(f"{run} [{arm}]: {args.y} >= {args.target} "
                  + (f"at {args.x} {x:,.0f}" if x is not None else "not reached"))
    for label, level in refs.items():
        print(f"reference {label}: {args.y} {level:.3f}")
    print(f"wrote {curves.plot(agg, args.out, args.y, args.x, references=refs)}")
    return 0
