"""Learning curves from run directories: load rows, aggregate seeds, time-to-target, plot.

A run directory holds `results.jsonl` (and `results.parquet`, same rows): one row per
evaluation per vmapped seed, with the lane's `arm` ("scratch", "prior", "finetune"). A
curve is one (run, arm) pair. Seeds are aggregated evaluation by evaluation (every lane of
a run shares the schedule): the mean, the interquartile mean once there are 4 or more
seeds, and a percentile-bootstrap confidence interval of the mean. Reads files only; imports
nothing of ours, so notebooks can use it without jax.
"""

from __future__ import annotations

import json
import pathlib
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # pandas is imported where it is used, so importing this module is cheap
    import pandas

X_AXES = ("env_step", "robot_hours")


def load(*run_dirs) -> "pandas.DataFrame":
    """Rows of every run directory (or sweep directory, whose rows name their `run`), with
    `run` (the directory name unless the rows have one) and `task` added."""
    import pandas as pd
    import yaml

    frames = []
    for d in map(pathlib.Path, run_dirs):
        path = d / "results.jsonl"
        if not path.exists():
            raise FileNotFoundError(f"run_dirs: {d} has no results.jsonl (not a run directory, "
                                    "or no evaluation finished yet)")
        rows = []
        for i, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
            if not line.strip():
                continue
            try:
                rows.append(json.loads(line))
            except ValueError as e:
                raise ValueError(f"{path}: line {i} is not a JSON row ({e})") from None
        if not all(isinstance(r, dict) for r in rows) or not rows:
            raise ValueError(f"{path}: no result rows (JSON objects, one a line)")
        df = pd.DataFrame(rows)
        if "run" not in df:
            df["run"] = d.name
        cfg = d / "config.yaml"
        if "task" not in df:
            df["task"] = (yaml.safe_load(cfg.read_text())["config"]["task"] if cfg.exists()
                          else None)
        if "arm" not in df:
            df["arm"] = "scratch"
        frames.append(df)
    return pd.concat(frames, ignore_index=True)


def bench_runs(path) -> "pandas.DataFrame":
    """A `reboot bench sac` or `bench peer` file's per-seed evaluation rows in `load`'s
    layout (run: the file's env or task, arm: the learner), so `aggregate` and `plot` draw
    the learners side by side with their bands."""
    import pandas as pd

    record = json.loads(pathlib.Path(path).read_text())
    if record.get("benchmark") not in ("sac", "peer"):
        raise ValueError(f"path: {path} is a {record.get('benchmark')!r} file; allowed: a "
                         "'sac' or 'peer' benchmark file")
    task = record.get("peer_env") or record.get("task")
    rows = [{**row, "seed": seed, "arm": e["method"], "run": task, "task": task}
            for e in record["entries"] for seed, run in enumerate(e["runs"]) for row in run]
    return pd.DataFrame(rows)


def ema(values, weight: float) -> np.ndarray:
    """TensorBoard-style smoothing: s_t = weight * s_{t-1} + (1 - weight) * v_t, debiased so
    the first point is v_0 (weight 0 = no smoothing; the paper's long runs use 0.9)."""
    if not 0.0 <= weight < 1.0:
        raise ValueError(f"ema weight={weight!r}: allowed 0 <= weight < 1")
    v = np.asarray(values, np.float64)
    out, s = np.empty_like(v), 0.0
    for t, x in enumerate(v):
        s = weight * s + (1.0 - weight) * x
        out[t] = s / (1.0 - weight ** (t + 1))
    return out


def iqm(values) -> float:
    """Interquartile mean: the mean of the middle half (fractional weights at the edges,
    so it is defined for any count and equals the mean for 1-2 values)."""
    v = np.sort(np.asarray(values, np.float64))
    n = len(v)
    lo, hi = 0.25 * n, 0.75 * n
    w = np.clip(np.minimum(np.arange(1, n + 1), hi) - np.maximum(np.arange(n), lo), 0, None)
    return float((w * v).sum() / w.sum())


def bootstrap_ci(values, level: float = 0.95, n_boot: int = 2000, seed: int = 0):
    """Percentile bootstrap interval of the mean over seeds (a point for one seed)."""
    v = np.asarray(values, np.float64)
    if len(v) < 2:
        return float(v.mean()), float(v.mean())
    rng = np.random.default_rng(seed)
    means = v[rng.integers(0, len(v), size=(n_boot, len(v)))].mean(axis=1)
    a = (1.0 - level) / 2.0
    return float(np.quantile(means, a)), float(np.quantile(means, 1.0 - a))


def aggregate(df, y: str = "success", x: str = "env_step", smooth: float = 0.0,
              level: float = 0.95) -> "pandas.DataFrame":
    """One row per (run, arm, evaluation): x (mean over seeds), seeds, mean, iqm, ci_lo,
    ci_hi of `y`; each seed's curve is EMA-smoothed first when `smooth` > 0."""
    import pandas as pd

    if x not in X_AXES:
        raise ValueError(f"x={x!r}: allowed {X_AXES}")
    if y not in df:
        numeric = sorted(c for c in df.columns if df[c].dtype.kind in "fi")
        raise ValueError(f"y={y!r}: allowed {numeric}")
    out = []
    for (run, arm), g in df.groupby(["run", "arm"], sort=False):
        g = g.copy()
        g["eval"] = g.groupby("seed").cumcount()
        if smooth:
            g[y] = g.groupby("seed")[y].transform(lambda s: ema(s.to_numpy(), smooth))
        for i, e in g.groupby("eval"):
            vals = e[y].to_numpy(np.float64)
            lo, hi = bootstrap_ci(vals, level)
            out.append({"run": run, "arm": arm, "task": e["task"].iloc[0], "eval": int(i),
                        x: float(e[x].mean()), "seeds": len(vals), "mean": float(vals.mean()),
                        "iqm": iqm(vals) if len(vals) >= 4 else None,
                        "ci_lo": lo, "ci_hi": hi})
    return pd.DataFrame(out)


def time_to(agg, target: float, x: str = "env_step") -> dict:
    """(run, arm) -> the first x at which the seed-mean reaches `target` (None: never), the
    paper's "reaches a given success about twice as fast" measure."""
    res = {}
    for (run, arm), g in agg.groupby(["run", "arm"], sort=False):
        hit = g[g["mean"] >= target]
        res[(run, arm)] = float(hit[x].iloc[0]) if len(hit) else None
    return res


def reference_lines(paths, y: str = "success") -> dict:
    """`reboot reference` JSON files -> {"hold (valve_pose_a)": level of `y`, ...}: what a
    policy that learns nothing scores, to draw beside the curves."""
    out = {}
    for path in map(pathlib.Path, paths or []):
        if not path.exists():
            raise FileNotFoundError(f"reference: {path} does not exist")
        data = json.loads(path.read_text())
        if "policies" not in data:
            raise ValueError(f"reference: {path} is not a `reboot reference` file "
                             "(no 'policies')")
        for name, levels in data["policies"].items():
            allowed = [k for k in levels if not k.endswith("_stderr")]
            if y not in allowed:
                allowed = ", ".join(allowed)
                raise ValueError(f"y={y!r} has no reference level in {path}; allowed: {allowed}")
            # floors differ by action mode (delta: hold keeps the start targets, random
            # is a random walk), so a delta file's lines say so
            mode = (data.get("env_config") or {}).get("action_mode", "absolute")
            where = data.get("task", path.stem) + ("" if mode == "absolute" else f", {mode}")
            out[f"{name} ({where})"] = float(levels[y])
    return out


def seeds_label(n) -> str:
    """'1 seed', '4 seeds': how many seeds a curve averages, for legends and summaries."""
    n = int(n)
    return f"{n} seed" + ("" if n == 1 else "s")


def draw(ax, agg, y_label: str = "success", x: str = "env_step", title: str | None = None,
         references: dict | None = None) -> None:
    """`plot`'s curves, bands and reference lines onto one matplotlib axes."""
    for (run, arm), g in agg.groupby(["run", "arm"], sort=False):
        label = f"{run} ({arm}, {seeds_label(g['seeds'].max())})"
        line, = ax.plot(g[x], g["mean"], marker="o", ms=3, label=label)
        ax.fill_between(g[x], g["ci_lo"], g["ci_hi"], color=line.get_color(), alpha=0.2)
    for i, (label, level) in enumerate((references or {}).items()):
        # three colours the curves rarely take, then a new dash for the next three
        ax.axhline(level, ls=("--", ":", "-.")[(i // 3) % 3], lw=1, color=f"C{7 + i % 3}",
                   label=f"reference: {label}")
    ax.set_xlabel("env steps" if x == "env_step" else "robot hours")
    ax.set_ylabel(y_label)
    if title:
        ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)


def plot(agg, out, y_label: str = "success", x: str = "env_step", title: str | None = None,
         references: dict | None = None):
    """Mean with its confidence band per (run, arm), and each of `references` ({label:
    level}, from `reference_lines`) as a dashed line -> PNG at `out` (headless)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4), dpi=120)
    draw(ax, agg, y_label, x, title, references)
    fig.tight_layout()
    out = pathlib.Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)
    return out
