"""`reboot quickstart`: a tiny figure-5a sweep on the CPU whose curve and report show the
whole path (train, prior data, rows, figure, claims) working end to end, and with
`--rollout` first every task stepped with random actions. At the smoke preset's sizes
nothing is learnt; the picture is of the plumbing, with the floors it would have to clear."""

from __future__ import annotations

import json
import pathlib
import time

import jax

import envs
from envs.rollout import make_random_rollout

# pose A from scratch, then pose B with pose A's buffer (REBOOT) and its from-scratch twin
# (fused into the same program as extra lanes): figure 5a's comparison, state ground truth
CURVE_SWEEP = "fig5_pose_b"
CURVE_RUNS = ("pose_b_reboot", "pose_b_scratch")
CURVE_SETS = {"run.pixels": False, "run.reward": "ground_truth", "env.privileged": True,
              "run.total_env_steps": 200, "run.eval_every": 40, "run.eval_episodes": 8,
              "run.prior_capacity": 0}  # 0: the prior ring sized to the data drawn
CURVE_SEEDS, CURVE_PRIOR = 2, 300  # prior transitions: pose A's 2 seeds store 2 x 199


def check_sizes(num_envs, steps) -> None:
    for name, v in (("envs", num_envs), ("steps", steps)):
        if not (isinstance(v, int) and v >= 1):
            raise ValueError(f"--{name} {v!r}: allowed an int >= 1")


def quickstart(num_envs: int = 8, steps: int = 20, tasks=envs.TASKS, log=print) -> dict:
    check_sizes(num_envs, steps)
    log(f"jax {jax.__version__} on {jax.default_backend()}; {num_envs} envs x {steps} "
        f"control steps (0.1 s each) per task, random actions")
    results = {}
    for name in tasks:
        env = envs.make(name)
        fn = make_random_rollout(env, num_envs, steps)
        t0 = time.perf_counter()
        jax.block_until_ready(fn(jax.random.PRNGKey(0)))
        compile_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn(jax.random.PRNGKey(1)))
        secs = time.perf_counter() - t0
        rate = num_envs * steps / secs
        results[name] = {"ctrl_steps_per_s": rate, "success": float(out["success"]),
                         "episodes_ended": int(out["episodes_ended"]),
                         "nan_resets": int(out["nan_resets"])}
        log(f"{name:18s} {rate:8.0f} ctrl steps/s  success {float(out['success']):.2f}  "
            f"episodes ended {int(out['episodes_ended']):3d}  NaN resets "
            f"{int(out['nan_resets'])}  (compile {compile_s:.0f} s)")
    return results


def curve(out="quickstart", log=print) -> dict:
    """The tiny sweep into `out`/sweep (resumable: run again to finish or to redraw), the
    hold / random floors of pose B at the same episode length, and `out`/report (figure
    with the floors, report.md with the paper's claims judged on these rows) -> paths."""
    import sweeps
    from analysis import report
    from harness import atomic, config, sweep
    from harness.checks.reference import reference_levels

    out = pathlib.Path(out)
    t0 = time.perf_counter()
    log(f"quickstart: a tiny figure-5a sweep in {out / 'sweep'}: pose A from scratch, then "
        f"pose B with pose A's buffer and from scratch, {CURVE_SEEDS} seeds, "
        f"{CURVE_SETS['run.total_env_steps']} env steps each (smoke preset, state ground "
        "truth; compiling takes most of its few minutes) ...")
    sweep.run(CURVE_SWEEP, out / "sweep", "smoke", seeds=CURVE_SEEDS, sets=CURVE_SETS,
              only=CURVE_RUNS, init_transitions=CURVE_PRIOR, log=log)
    ref = out / "valve_pose_b-reference.json"
    if not ref.exists():
        log("quickstart: the hold still and random floors of pose B (32 episodes) ...")
        cfg = config.build("smoke", "valve_pose_b", CURVE_SETS)
        levels = reference_levels("valve_pose_b", episodes=32, **cfg.env_overrides)
        atomic.write_text(ref, json.dumps(levels, indent=2) + "\n")
    path = report.report(out / "sweep", out / "report", sweeps.SPECS, CURVE_SWEEP,
                         metric="return", references=[ref])
    figure = path.parent / f"{CURVE_SWEEP}-return-env_step.png"
    log(f"quickstart: curve {figure}\nquickstart: report {path} "
        f"({time.perf_counter() - t0:.0f} s)")
    return {"figure": figure, "report": path, "references": ref}
