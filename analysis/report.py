"""`reboot report SWEEP_DIR`: each sweep's figure in the paper's form and each of the
paper's claims read against what the sweep measured.

A claim compares runs of one spec (sweeps.SPECS, handed in by the CLI) on a per-seed statistic:
  auc      the mean of the metric over the evaluations both runs have (area under the
           curve, normalised: sample efficiency over the whole run)
  final    the mean over the last quarter of those evaluations (where the run ends up)
  time     env steps until the seed's EMA-0.9 curve first reaches the target (a seed that
           never does counts as the last step measured: a lower bound, said in the report)
The difference of the two runs' seed means gets a 95% bootstrap interval (seeds resampled
within each run). Verdict: `agrees` when the interval lies on the claimed side of zero,
`disagrees` when it lies on the other side, `inconclusive` otherwise, with a rough count of
seeds a run that would make an effect of the measured size clear (a normal approximation
at 80% power, two-sided 5%), or "no effect measured" when the difference is ~0.
"""

from __future__ import annotations

import json
import math
import pathlib

import numpy as np

from analysis import curves

# (spec, claim id): the paper's claim, runs compared (better first), statistic, metric and
# for `time` the target; `factor`: the paper's ratio (b's time / a's), reported beside ours
CLAIMS = [
    {"spec": "fig5_pose_b", "id": "prior_2x_faster",
     "text": "pose B with pose A's data reaches the target about 2x faster than pose A "
             "from scratch (fig. 5a)",
     "a": "pose_b_reboot", "b": "pose_a", "stat": "time", "target": 0.5, "factor": 2.0},
    {"spec": "fig5_pose_b", "id": "prior_beats_scratch",
     "text": "pose B with prior data is more sample-efficient than pose B from scratch",
     "a": "pose_b_reboot", "b": "pose_b_scratch", "stat": "auc"},
    {"spec": "ablation_buffer_size", "id": "60k_beats_30k",
     "text": "60K initial transitions beat 30K (fig. 10)",
     "a": "pose_b_60k", "b": "pose_b_30k", "stat": "auc"},
    {"spec": "ablation_task_order", "id": "same_object_best",
     "text": "prior data of the same object (pose A) beats the football's (fig. 9)",
     "a": "pose_b_from_pose_a", "b": "pose_b_from_football", "stat": "auc"},
    {"spec": "ablation_task_order", "id": "football_over_tpipe",
     "text": "the football's data beats the T-pipe's (fig. 9)",
     "a": "pose_b_from_football", "b": "pose_b_from_tpipe", "stat": "auc"},
    {"spec": "ablation_task_order", "id": "tpipe_over_none",
     "text": "the T-pipe's data beats none (fig. 9)",
     "a": "pose_b_from_tpipe", "b": "pose_b_none", "stat": "auc"},
    {"spec": "ablation_finetune", "id": "buffer_init_over_finetune",
     "text": "initialising the buffer beats fine-tuning a longer-trained agent (fig. 11)",
     "a": "pose_b_reboot", "b": "pose_b_finetune", "stat": "auc"},
    {"spec": "appendix_d_long", "id": "utd4_prior_more_efficient",
     "text": "UTD 4 with 60K prior transitions is more sample-efficient than UTD 1 from "
             "scratch over 500K steps (fig. 13)",
     "a": "reboot", "b": "baseline_utd1", "stat": "auc", "metric": "return"},
    {"spec": "appendix_d_long", "id": "utd4_prior_ends_higher",
     "text": "... and ends higher (more stable late in training, fig. 13)",
     "a": "reboot", "b": "baseline_utd1", "stat": "final", "metric": "return"},
    # prior_scaling asks what the paper leaves open (section 6): hypotheses, not its claims
    {"spec": "prior_scaling", "id": "one_task_over_scratch",
     "text": "(hypothesis) prior data from one earlier valve task beats none",
     "a": "pose_b_prior1", "b": "pose_b_scratch", "stat": "auc"},
    {"spec": "prior_scaling", "id": "eight_tasks_over_one",
     "text": "(hypothesis) the same 60K prior transitions from 8 earlier tasks beat those "
             "from 1",
     "a": "pose_b_prior8", "b": "pose_b_prior1", "stat": "auc"},
]
STATS = ("auc", "final", "time")


def per_seed(df, run: str, metric: str, stat: str, upto: float, target=None,
             x: str = "env_step") -> np.ndarray:
    """One value a seed of `run` (its own arm 'scratch' or 'prior' rows, whichever it has)
    over evaluations at env steps <= `upto`; `time` is measured in column `x`."""
    g = df[(df["run"] == run) & (df["env_step"] <= upto)]
    out = []
    for _, s in g.groupby("seed"):
        s = s.sort_values("env_step")
        y = s[metric].to_numpy(np.float64)
        if stat == "auc":
            out.append(y.mean())
        elif stat == "final":
            out.append(y[-max(1, len(y) // 4):].mean())
        else:
            smooth = curves.ema(y, 0.9)
            hit = np.flatnonzero(smooth >= target)
            out.append(float(s[x].iloc[hit[0]]) if len(hit) else float(s[x].iloc[-1]))
    return np.asarray(out, np.float64)


def reached(df, run: str, metric: str, target: float,
            upto: float = float("inf")) -> tuple[int, int]:
    """(seeds whose EMA-0.9 curve reaches `target` by env step `upto`, seeds) of `run`."""
    g = df[(df["run"] == run) & (df["env_step"] <= upto)]
    hits = [bool(np.any(curves.ema(s.sort_values("env_step")[metric].to_numpy(np.float64),
                                   0.9) >= target))
            for _, s in g.groupby("seed")]
    return sum(hits), len(hits)


def time_bars(df, bars: dict, metric: str, out_dir: pathlib.Path, spec: str) -> tuple:
    """Figure 6's form: per object, the time (`bars["x"]`) each seed's EMA-0.9 curve takes
    to reach the object's target, from scratch and with prior data, seed mean and 95%
    bootstrap interval; a seed that never reaches it counts as the last time measured (the
    bar is then a lower bound, hatched). -> (figure file names, table lines)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x = bars["x"]
    fig, ax = plt.subplots(figsize=(6, 4), dpi=120)
    lines = [f"| object | target | from scratch ({x}) | with prior data ({x}) | speed-up |",
             "|---|---|---|---|---|"]
    runs = set(df["run"])
    for i, (label, scratch, boot, target) in enumerate(bars["pairs"]):
        if scratch not in runs or boot not in runs:
            lines.append(f"| {label} | {target:g} | not run | not run | - |")
            continue
        cells, means, whole = [], [], []
        for j, run in enumerate((scratch, boot)):
            t = per_seed(df, run, metric, "time", float("inf"), target, x)
            lo, hi = curves.bootstrap_ci(t)
            k, n = reached(df, run, metric, target)
            m = float(t.mean())
            means.append(m)
            whole.append(k == n)
            ax.bar(i + (j - 0.5) * 0.38, m, 0.36, yerr=[[m - lo], [hi - m]], capsize=3,
                   color=f"C{j}", hatch=None if k == n else "//",
                   label=("from scratch", "with prior data")[j] if i == 0 else None)
            cells.append(f"{m:.3g} (95% CI {lo:.3g} .. {hi:.3g}; {k}/{n} seeds reached"
                         + ("" if k == n else ", a lower bound") + ")")
        # a bar of seeds that never got there is a lower bound, and so is its side of the
        # ratio: scratch's makes the speed-up a lower bound, prior data's an upper one
        bound = {(True, True): "", (False, True): ">= ", (True, False): "<= "}.get(
            tuple(whole))
        speed = (f"{bound}{means[0] / means[1]:.2f}x" if means[1] > 0 and bound is not None
                 else "unknown (neither reached it in every seed)")
        lines.append(f"| {label} | {target:g} | {cells[0]} | {cells[1]} | {speed} |")
    ax.set_xticks(range(len(bars["pairs"])), [p[0] for p in bars["pairs"]])
    ax.set_ylabel(f"{'robot hours' if x == 'robot_hours' else 'env steps'} to the target")
    ax.set_title(f"{spec}: time to target (fig. 6), EMA 0.9, 95% bands; hatched: not "
                 "every seed got there", fontsize=8)
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=7)
    fig.tight_layout()
    names = []
    for ext in ("png", "pdf"):
        path = out_dir / f"{spec}-time-to-target.{ext}"
        fig.savefig(path)
        names.append(path.name)
    plt.close(fig)
    return names, lines


def diff_ci(a: np.ndarray, b: np.ndarray, level: float = 0.95, n_boot: int = 4000,
            seed: int = 0) -> tuple[float, float, float]:
    """mean(a) - mean(b) and its percentile bootstrap interval (seeds resampled within each
    run; with one seed a run, the interval is the point)."""
    d = float(a.mean() - b.mean())
    if len(a) < 2 or len(b) < 2:
        return d, d, d
    rng = np.random.default_rng(seed)
    ma = a[rng.integers(0, len(a), (n_boot, len(a)))].mean(1)
    mb = b[rng.integers(0, len(b), (n_boot, len(b)))].mean(1)
    q = (1.0 - level) / 2.0
    return d, float(np.quantile(ma - mb, q)), float(np.quantile(ma - mb, 1.0 - q))


def seeds_to_decide(a: np.ndarray, b: np.ndarray, d: float) -> int | None:
    """Seeds a run at which a difference of size `d` with these spreads would be clear
    (normal approximation, 80% power, two-sided 5%); None when nothing can be said."""
    sd = math.sqrt((np.var(a, ddof=1) if len(a) > 1 else 0.0)
                   + (np.var(b, ddof=1) if len(b) > 1 else 0.0))
    if abs(d) < 1e-12 or sd == 0.0 or len(a) < 2 or len(b) < 2:
        return None
    return int(math.ceil(((1.96 + 0.84) * sd / abs(d)) ** 2))


def judge(claim: dict, df) -> dict:
    """One claim against the rows of its spec's runs."""
    metric = claim.get("metric", "success")
    runs = set(df["run"])
    missing = [r for r in (claim["a"], claim["b"]) if r not in runs]
    base = {k: claim[k] for k in ("spec", "id", "text", "a", "b", "stat")}
    if missing:
        return {**base, "verdict": "not run", "why": f"no rows of {', '.join(missing)}"}
    upto = min(df[df["run"] == r]["env_step"].max() for r in (claim["a"], claim["b"]))
    a = per_seed(df, claim["a"], metric, claim["stat"], upto, claim.get("target"))
    b = per_seed(df, claim["b"], metric, claim["stat"], upto, claim.get("target"))
    seeds = [len(a), len(b)]
    if claim["stat"] == "time":  # fewer steps is better: b - a, claimed > 0
        a, b = b, a
    d, lo, hi = diff_ci(a, b)
    if lo > 0:
        verdict = "agrees"
    elif hi < 0:
        verdict = "disagrees"
    else:
        verdict = "inconclusive"
    out = {**base, "metric": metric, "upto_env_step": float(upto), "seeds": seeds,
           "difference": d, "ci": [lo, hi], "verdict": verdict}
    if claim["stat"] == "time":
        ta, tb = b.mean(), a.mean()  # (swapped above) a's and b's mean steps to target
        out["steps_to_target"] = [float(ta), float(tb)]
        out["ratio"] = float(tb / ta) if ta > 0 else None
        out["paper_ratio"] = claim.get("factor")
        # a seed that never got there counts as the last step measured, a lower bound: it
        # cannot show its run faster than the other, only slower than one that got there
        ka, na = reached(df, claim["a"], metric, claim["target"], upto)
        kb, nb = reached(df, claim["b"], metric, claim["target"], upto)
        out["reached"] = [[ka, na], [kb, nb]]
        if (verdict == "agrees" and ka < na) or (verdict == "disagrees" and kb < nb):
            verdict = out["verdict"] = "inconclusive"
        short = [f"{r} {k} of {n} seeds" for r, k, n in ((claim["a"], ka, na),
                                                          (claim["b"], kb, nb)) if k < n]
        if verdict == "inconclusive" and short:
            out["why"] = (f"not every seed reached {claim['target']:g} by env step "
                          f"{upto:,.0f} ({', '.join(short)}); a time that never came is a "
                          "lower bound (train longer)")
            return out
    if verdict == "inconclusive":
        n = seeds_to_decide(a, b, d)
        out["why"] = (f"about {n} seeds a run would make a difference this size clear"
                      if n is not None else "no effect measured at this size")
    return out


def _rows(sweep_dir: pathlib.Path):
    import pandas as pd

    path = sweep_dir / "results.jsonl"
    if not path.exists():
        raise FileNotFoundError(f"{sweep_dir}: no results.jsonl (not a sweep directory, or "
                                "no run has evaluated yet)")
    rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    df = pd.DataFrame(rows)
    for col in ("run", "seed", "env_step"):
        if col not in df:
            raise ValueError(f"{path}: rows lack {col!r} (not a sweep's rows)")
    if "arm" not in df:
        df["arm"] = "scratch"
    if "task" not in df:
        df["task"] = None
    return df


def spec_of(df, specs: dict) -> str | None:
    """The spec whose runs these rows hold (the one with the most of its run names)."""
    names = set(df["run"])
    best = max(specs, key=lambda s: len(names & set(specs[s]["runs"])))
    return best if names & set(specs[best]["runs"]) else None


def scaling_plot(df, scaling: dict, metric: str, out_dir: pathlib.Path, spec: str) -> tuple:
    """Each run's seed-mean `metric` over the whole run (the claims' `auc`, up to the env
    steps every listed run has) against the x value the spec gives it (e.g. how many
    earlier tasks its prior data came from), with 95% bootstrap bands. -> (figure file
    names, table lines)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    have = [(x, run) for x, run in scaling["points"] if run in set(df["run"])]
    lines = [f"| {scaling['x_label']} | run | mean {metric} over the run (95% CI) | seeds |",
             "|---|---|---|---|"]
    if not have:
        return [], lines + ["| - | none of the runs has rows yet | - | - |"]
    upto = min(df[df["run"] == run]["env_step"].max() for _, run in have)
    xs, means, los, his = [], [], [], []
    for x, run in have:
        v = per_seed(df, run, metric, "auc", upto)
        lo, hi = curves.bootstrap_ci(v)
        xs.append(x), means.append(float(v.mean())), los.append(lo), his.append(hi)
        lines.append(f"| {x} | {run} | {v.mean():.3g} ({lo:.3g} .. {hi:.3g}) | {len(v)} |")
    fig, ax = plt.subplots(figsize=(5, 3.6), dpi=120)
    ax.plot(xs, means, "o-", color="C0")
    ax.fill_between(xs, los, his, color="C0", alpha=0.2)
    ax.set_xscale("symlog", linthresh=1)
    ax.set_xticks(xs, [str(x) for x in xs])
    ax.set_xlabel(scaling["x_label"])
    ax.set_ylabel(f"mean {metric} over {upto:,.0f} env steps")
    ax.set_title(f"{spec}: seed means, 95% bootstrap bands", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    names = []
    for ext in ("png", "pdf"):
        path = out_dir / f"{spec}-scaling.{ext}"
        fig.savefig(path)
        names.append(path.name)
    plt.close(fig)
    return names, lines


def _figure_label(s: dict) -> str:
    return f"paper fig. {s['figure']}" if s.get("figure") else "beyond the paper"


def report(sweep_dir, out_dir, specs: dict, spec: str | None = None,
           metric: str | None = None, references=()) -> pathlib.Path:
    """Figures (PNG and PDF, each x axis the spec names, EMA 0.9 as the paper) and
    report.md with each claim's verdict -> the report's path. `specs`: `sweeps.SPECS`
    (handed in: analysis reads rows, it does not import the experiments); `metric`: the
    figures' column (default the spec's); `references`: `reboot reference` files whose
    levels are drawn as dashed lines (the floors and ceiling a curve is read against)."""
    sweep_dir, out_dir = pathlib.Path(sweep_dir), pathlib.Path(out_dir)
    df = _rows(sweep_dir)
    spec = spec or spec_of(df, specs)
    if spec not in specs:
        raise ValueError(f"spec={spec!r}: the rows match no sweep spec; allowed "
                         f"{', '.join(specs)}")
    s = specs[spec]
    metric = metric or s["metric"]
    if metric not in df:
        have = [c for c in ("success", "return", "success_steps", "drop_rate", "final_error")
                if c in df]
        raise ValueError(f"metric={metric!r}: not in the rows; allowed {', '.join(have)}")
    levels = curves.reference_lines(references, y=metric)  # checked before writing
    out_dir.mkdir(parents=True, exist_ok=True)
    figures = []
    for x in s["x"]:
        agg = curves.aggregate(df, metric, x, smooth=0.9)
        for ext in ("png", "pdf"):
            path = curves.plot(agg, out_dir / f"{spec}-{metric}-{x}.{ext}", metric, x,
                               title=f"{spec} ({_figure_label(s)}), EMA 0.9, 95% bands",
                               references=levels if x == "env_step" else None)
            figures.append(path.name)
    table = []
    if s.get("bars"):
        names, table = time_bars(df, s["bars"], metric, out_dir, spec)
        figures += names
    scaling = []
    if s.get("scaling"):
        names, scaling = scaling_plot(df, s["scaling"], metric, out_dir, spec)
        figures += names
    judged = [judge(c, df) for c in CLAIMS if c["spec"] == spec]
    lines = [f"# {spec} ({_figure_label(s)})", "",
             f"Rows: {sweep_dir / 'results.jsonl'}; seeds per run: "
             + ", ".join(f"{r} {df[df['run'] == r]['seed'].nunique()}"
                         for r in dict.fromkeys(df["run"])), ""]
    if levels:
        lines += ["Dashed lines (env-step figure): " + "; ".join(
            f"{k} {v:.3g}" for k, v in levels.items()), ""]
    lines += [f"![{f}]({f})" for f in figures if f.endswith(".png")] + [""]
    if table:
        lines += ["## Time to target (fig. 6)", ""] + table + [""]
    if scaling:
        lines += ["## Against the number of earlier tasks", ""] + scaling + [""]
    lines += ["## Claims", ""]
    for j in judged:
        lines.append(f"- **{j['verdict']}**: {j['text']}.")
        if "difference" in j:
            what = {"auc": f"mean {j['metric']} over the run",
                    "final": f"{j['metric']} over the last quarter",
                    "time": "env steps to the target (fewer is better)"}[j["stat"]]
            pair = (f"{j['b']} - {j['a']}" if j["stat"] == "time"  # > 0: a got there first
                    else f"{j['a']} - {j['b']}")
            lines.append(f"  {pair}, {what}, up to {j['upto_env_step']:,.0f} "
                         f"env steps: {j['difference']:+.3g} (95% CI {j['ci'][0]:+.3g} .. "
                         f"{j['ci'][1]:+.3g}), seeds {j['seeds'][0]} / {j['seeds'][1]}.")
            if j.get("ratio") is not None:
                lines.append(f"  Ratio of steps to target {j['ratio']:.2f} (paper "
                             f"~{j['paper_ratio']:g}); a seed that never reached it counts "
                             "as the last step measured.")
        if j.get("why"):
            lines.append(f"  {j['why'][0].upper()}{j['why'][1:]}.")
    if not judged:
        lines.append("- (the paper states no comparison for this spec)")
    (out_dir / "claims.json").write_text(json.dumps(judged, indent=2) + "\n")
    path = out_dir / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path


# figure 12: every pose-B ablation beside the method (60K transitions of the same object's
# data) in one figure, a panel an ablation spec; the method's run first in each panel
SUMMARY_PANELS = (
    ("initial buffer size", "ablation_buffer_size", ("pose_b_60k", "pose_b_30k")),
    ("data that initialises the buffer", "ablation_task_order",
     ("pose_b_from_pose_a", "pose_b_from_football", "pose_b_from_tpipe", "pose_b_none")),
    ("policy initialisation", "ablation_finetune", ("pose_b_reboot", "pose_b_finetune")),
)


def summary(sweep_dirs, out_dir, specs: dict) -> pathlib.Path:
    """Figure 12's form from the ablation sweeps among `sweep_dirs` (each recognised by
    its runs): one panel an ablation, success against env steps (EMA 0.9, 95% bands), and
    summary.md with each run's final success (last quarter of its evaluations) and 95%
    interval. -> summary.md's path."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = pathlib.Path(out_dir)
    by_spec = {}
    for d in map(pathlib.Path, sweep_dirs):
        df = _rows(d)
        by_spec.setdefault(spec_of(df, specs), (d, df))
    found = [p for p in SUMMARY_PANELS if p[1] in by_spec]
    if not found:
        raise ValueError("no ablation sweep among the SWEEP_DIRs; figure 12 reads "
                         + ", ".join(p[1] for p in SUMMARY_PANELS))
    out_dir.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(1, len(found), figsize=(5 * len(found), 4), dpi=120,
                             squeeze=False)
    lines = ["# Pose B ablations (paper fig. 12)", "",
             "| ablation | run | seeds | final success (95% CI) |", "|---|---|---|---|"]
    for ax, (title, spec, runs) in zip(axes[0], found):
        d, df = by_spec[spec]
        df = df[df["run"].isin(runs)]
        curves.draw(ax, curves.aggregate(df, "success", "env_step", smooth=0.9), "success",
                    "env_step", title)
        upto = df.groupby("run")["env_step"].max().min() if len(df) else 0
        for run in runs:
            if run not in set(df["run"]):
                lines.append(f"| {title} | {run} | 0 | not run |")
                continue
            v = per_seed(df, run, "success", "final", upto)
            lo, hi = curves.bootstrap_ci(v)
            lines.append(f"| {title} | {run} | {len(v)} | {v.mean():.3f} ({lo:.3f} .. "
                         f"{hi:.3f}) |")
    missing = [p[1] for p in SUMMARY_PANELS if p[1] not in by_spec]
    fig.suptitle("pose B ablations (fig. 12), EMA 0.9, 95% bands", fontsize=9)
    fig.tight_layout()
    for ext in ("png", "pdf"):
        fig.savefig(out_dir / f"fig12-summary.{ext}")
    plt.close(fig)
    lines += ["", "Final success: the mean of each seed's last quarter of evaluations, up to "
              "the env step every run of its panel reached.", "",
              "![fig12-summary.png](fig12-summary.png)"]
    if missing:
        lines += ["", f"Not among the SWEEP_DIRs: {', '.join(missing)}."]
    path = out_dir / "summary.md"
    path.write_text("\n".join(lines) + "\n")
    return path
