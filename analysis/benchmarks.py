"""Benchmark JSON files -> the README performance table (one row per measured entry)."""

from __future__ import annotations

import json
import pathlib
import re

BENCH_DIR = pathlib.Path(__file__).resolve().parent / "benchmarks"
BEGIN, END = "<!-- perf-table:begin -->", "<!-- perf-table:end -->"


def load(bench_dir=BENCH_DIR) -> list[dict]:
    out = []
    for path in sorted(pathlib.Path(bench_dir).glob("*.json")):
        record = json.loads(path.read_text())
        # a run cut short by a time limit keeps its measured entries, marked as such
        record["_file"] = path.name + ("" if record.get("complete", True) else " (partial)")
        out.append(record)
    return out


def _settings(record: dict) -> str:
    cfg = record.get("config")
    if not cfg or "substeps" not in cfg:  # update files record the agent's config
        return "not recorded"
    text = (f"{cfg['substeps']}x{cfg['timestep']} s, {cfg['solver_iterations']}/"
            f"{cfg['ls_iterations']} iters")
    return text + (f", scene {cfg['scene_sha256'][:8]}" if "scene_sha256" in cfg else "")


def _seeds(e: dict, grouped: str) -> str:
    """'8 seeds', or '8 seeds (<grouped> 1 at a time)' for an entry run in seed groups."""
    text = f"{e['seeds']} seed{'s' if e['seeds'] != 1 else ''}"
    if e.get("seed_batch", e["seeds"]) != e["seeds"]:
        text += f" ({grouped} {e['seed_batch']} at a time)"
    return text


def _rows(record: dict) -> list[list[str]]:
    env, kind = record["env"], record["benchmark"]
    where = f"{env['card']} ({env['date']}, jax {env['jax']}, mujoco {env['mujoco']}"
    where += f", XLA_FLAGS {env['xla_flags']})" if env.get("xla_flags") else ")"
    settings = _settings(record)
    if kind == "reliability":  # one row for the whole record, not one per trial or case
        return [_reliability_row(record, where)]
    if kind == "peer":  # the learners side by side, as the comparison is read
        return [_peer_row(record, where)]
    rows = []
    for e in record["entries"]:
        if kind == "physics":
            rows.append([f"physics `{record['task']}`", f"{e['num_envs']:,} envs",
                         f"{e['ctrl_steps_per_s']:,.0f} ctrl steps/s", settings, where,
                         record["_file"]])
        elif kind == "render":
            # files before the env config named it ran "reduce", the default until then
            method = ((record.get("overrides") or {}).get("render_method")
                      or (record.get("config") or {}).get("render_method", "reduce"))
            how = (" (Warp renderer)" if record.get("renderer") == "warp"
                   else f" ({method} search)")
            rows.append([f"physics + 2 cameras `{record['task']}`{how}",
                         f"{e['num_envs']:,} envs, {e['image_size']}x{e['image_size']}",
                         f"{e['env_steps_per_s']:,.0f} env steps/s", settings, where,
                         record["_file"]])
        elif kind == "stability":
            rows.append([f"stability `{e['task']}`",
                         f"{e['num_envs']:,} envs x {e['ctrl_steps']:,} steps",
                         f"{e['nan_resets']} NaN resets", settings, where, record["_file"]])
        elif kind == "expert":
            rows.append([f"scripted expert `{e['task']}`", f"{e['starts']} starts",
                         f"{e['success_rate']:.0%} success", settings, where,
                         record["_file"]])
        elif kind == "resets":
            obs = (f"pixels {record['image_size']}x{record['image_size']}" if record["pixels"]
                   else "state")
            rows.append([f"BC reset `{e['object']}` ({obs})", f"{e['starts']} starts",
                         f"{e['bc']:.0%} (multi {e['bc_multi']:.0%}, single "
                         f"{e['bc_single']:.0%}, expert {e['expert']:.0%})", settings, where,
                         record["_file"]])
        elif kind == "update":
            enc = e.get("encoder_kwargs") or {}
            strides = ("" if "strides" not in enc else
                       ", strides " + ",".join(str(x) for x in enc["strides"]))
            enc = (f" ({enc.get('conv', 'lax')} conv, {enc.get('dtype', 'float32')}{strides})"
                   if enc else "")
            if e.get("encoder", "conv") != "conv":  # files before session 16: conv only
                enc = f" ({e['encoder']})"
            if e.get("ensemble_input", "shared") != "shared":
                enc += f" ({e['ensemble_input']} ensemble input)"
            seeds = _seeds(e, "vmapped")
            work = (f" ({e['achieved_tflops']:.1f} TFLOP/s)" if "achieved_tflops" in e
                    else "")
            rows.append([f"RLPD update, {e['kind']}{enc}",
                         f"{seeds}, UTD {e['utd']}, batch {e['batch_size']}",
                         f"{e['critic_updates_per_s']:,.0f} critic updates/s{work}", "-",
                         where, record["_file"]])
        elif kind == "loop" and e.get("kind") in ("memory", "memory_fit"):
            rows += _loop_memory_row(record, e, where)
        elif kind == "loop":
            what = (f"pixels {e['image_size']}x{e['image_size']}, {e['reward']} reward"
                    if e["pixels"] else "state, ground-truth reward")
            seeds = _seeds(e, "updates")
            if e.get("envs_per_seed", 1) > 1:
                seeds += f", {e['envs_per_seed']} envs a seed"
            if e.get("auto_reset"):
                seeds += ", auto-reset"
            sets = " ".join(f"{k}={v}" for k, v in sorted(e.get("set", {}).items())) or "-"
            rows.append([f"training loop `{record['task']}` ({what}, `{e['preset']}`)",
                         f"{seeds}, UTD {e['utd']}, batch {e['batch_size']}",
                         f"{e['env_steps_per_s']:,.0f} env steps/s "
                         f"({e['env_steps_per_s_per_seed']:,.1f} a seed)", sets, where,
                         record["_file"]])
        elif kind == "sac":
            reached = (f"{e['steps_to_target']:,} env steps / {e['wall_to_target_s']:.0f} s"
                       if e["steps_to_target"] is not None else "not reached")
            rows.append([f"{e['method']} `{record['task']}` (state, GT reward)",
                         f"{e['seeds']} seeds x {e['total_env_steps']:,} env steps",
                         f"return {record['target_return']:.1f} after {reached}; final "
                         f"{e['final_return']:.1f}", settings, where, record["_file"]])
        elif kind == "robot" and e["what"].endswith("_inference"):
            rows.append([f"robot {e['what'].split('_')[0]} inference (jax.export, batch 1)",
                         f"{record['image_size']}x{record['image_size']}, "
                         f"{record['backend']}", f"p50 {e['p50_ms']:.2f} ms, p99 "
                         f"{e['p99_ms']:.2f} ms (target p99 <= 5)", "-", where,
                         record["_file"]])
        elif kind == "robot":
            rows.append(["robot loop jitter vs the sim twin", f"{e['steps']} steps at "
                         f"{e['control_hz']:g} Hz", f"p50 {e['jitter_p50_ms']:.2f} ms, p99 "
                         f"{e['jitter_p99_ms']:.2f} ms (target <= 2), {e['overruns']} "
                         "overruns", "-", where, record["_file"]])
    if kind == "update":
        mem = record.get("memory", [])
        planned = any(m.get("executed") is False and "out_of_memory" not in m for m in mem)
        accounts = (("program", "XLA's account" + (", from shapes" if planned else "")),
                    ("peak", "allocator peak"))
        for m in mem:
            if "agents_that_fit" in m:  # files before session 14: the peak difference only
                parts = [f"{m['peak_bytes_per_agent'] / 2**30:.2f} GiB/agent, "
                         f"{m['agents_that_fit']} fit"]
            else:
                parts = [f"{m[f'{name}_bytes_per_agent'] / 2**30:.2f} GiB/agent ({what}"
                         + (f"; {fit} fit)" if (fit := m.get(f"agents_that_fit_by_{name}"))
                            is not None else ")")
                         for name, what in accounts if f"{name}_bytes_per_agent" in m]
            if "out_of_memory" in m:  # the account was compiled; running it failed
                need = m["program_bytes"]  # written with every out-of-memory entry
                parts = [f"out of memory when run (XLA's account {need / 2**30:.1f} GiB, "
                         f"limit {m['bytes_limit'] / 2**30:.1f} GiB)"]
            if parts:
                size = f"{m['seeds']} seeds" if "out_of_memory" in m else "-"
                rows.append(["pixel agent memory (200K + 60K buffers, 2x64x64)", size,
                             "; ".join(parts), "-", where, record["_file"]])
    return rows


def _loop_memory_row(record: dict, e: dict, where: str) -> list[list[str]]:
    gib = 2**30
    name = f"training loop memory `{record['task']}` (XLA's account, from shapes)"
    if e["kind"] == "memory_fit":
        return [[name, "per seed", f"{e['bytes_per_seed'] / gib:.2f} GiB a seed; "
                 f"{e['seeds_that_fit']} fit in {e['pool_bytes'] / gib:.1f} GiB", "-", where,
                 record["_file"]]]
    obs = (f"pixels {e['image_size']}x{e['image_size']}" if e["pixels"] else "state")
    size = (f"{_seeds(e, 'updates')}, {e['online_capacity'] // 1000}K + "
            f"{e['prior_capacity'] // 1000}K buffers, {obs}")
    if "program_bytes" not in e:
        return []
    return [[name, size, f"{e['program_bytes'] / gib:.2f} GiB (scratch "
             f"{e['program_temp_bytes'] / gib:.2f} GiB)", "-", where, record["_file"]]]


def _peer_row(record: dict, where: str) -> list[str]:
    def one(e):
        reached = (f"{record['target_return']:.0f} at {e['steps_to_target'] / 1000:g}K"
                   if e["steps_to_target"] is not None else
                   f"{record['target_return']:.0f} not reached")
        return (f"{e['method']} {e['final_return']:.0f} (seeds {min(e['final_returns']):.0f}"
                f"-{max(e['final_returns']):.0f}; {reached})")
    seeds = sorted({e["seeds"] for e in record["entries"]})
    return [f"peer: our RLPD vs Brax SAC, Playground `{record['peer_env']}` (state)",
            f"{'/'.join(map(str, seeds))} seeds x {record['total_env_steps']:,} env steps",
            "final return " + "; ".join(one(e) for e in record["entries"]), "-", where,
            record["_file"]]


def _reliability_row(record: dict, where: str) -> list[str]:
    done = len(record["entries"])
    if record["what"] == "kill_resume":
        kinds = sorted({e["event"] for e in record["entries"]})
        return [f"kill -9 + resume, `{record['preset']}` run", f"{done} kills ({', '.join(kinds)})",
                f"{record.get('identical', 0)} of {done} end identical (rows, carry, buffers)",
                "-", where, record["_file"]]
    tally = record.get("tally", {})
    per = ", ".join(f"{f} {t['ok']}/{t['cases']}" for f, t in tally.items() if t["cases"])
    return ["bad input (CLI, config, damaged RUN_DIR / export files)", f"{done} cases",
            f"{record.get('ok', 0)} of {done} one line, exit != 0, files kept ({per})", "-",
            where, record["_file"]]


def table(bench_dir=BENCH_DIR, newest_only: bool = False) -> str:
    """Every measured entry, except files marked `"invalid": "why"` (kept for provenance;
    listed under the table with the reason). `newest_only` (the README's table): of rows
    alike in benchmark, size, settings and card, the newest date's (the last file of it);
    the others are counted under the table."""
    lines = ["| benchmark | size | result | physics settings | card, date, versions | file |",
             "|---|---|---|---|---|---|"]
    records = load(bench_dir)
    rows = [row for record in records if not record.get("invalid") for row in _rows(record)]
    older = 0
    if newest_only:
        def key(row):
            return (row[0], row[1], row[3], row[4].split(" (")[0])

        def when(row):
            return (row[4].split(" (")[-1].split(",")[0], row[5])

        newest = {}
        for row in rows:
            if key(row) not in newest or when(row) >= when(newest[key(row)]):
                newest[key(row)] = row
        kept = [row for row in rows if newest[key(row)] is row]
        older, rows = len(rows) - len(kept), kept
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    if len(lines) == 2:
        lines.append("| (no benchmark files yet) | | | | | |")
    notes = [f"- not in the table: `{r['_file']}`: {r['invalid']}" for r in records
             if r.get("invalid")]
    if older:
        notes.append(f"- {older} older measurements of the same benchmark, size, settings and "
                     "card: `reboot perf-table` prints every row")
    return "\n".join(lines + ([""] + notes if notes else []))


def update_readme(readme: pathlib.Path, bench_dir=BENCH_DIR) -> bool:
    """Rewrites the table between the markers; -> True when the file changed."""
    if not pathlib.Path(readme).is_file():
        raise ValueError(f"--write {readme}: no such file (a README with the table markers)")
    text = readme.read_text()
    if BEGIN not in text or END not in text:
        raise ValueError(f"{readme} lacks the markers {BEGIN} ... {END}")
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    new = f"{head}{BEGIN}\n{table(bench_dir, newest_only=True)}\n{END}{tail}"
    changed = new != text
    if changed:
        readme.write_text(new)
    return changed


def import_files(src, bench_dir=BENCH_DIR) -> list[tuple[str, str]]:
    """Benchmark JSON from a device call's output folder -> `bench_dir`, each under its own
    name or, when that is taken, the next free `-N` suffix of the same stem (a file on record
    is never overwritten); a file whose content is already on record is skipped.
    -> [(source name, name written or "already on record")]."""
    bench_dir = pathlib.Path(bench_dir)
    if not pathlib.Path(src).is_dir():
        raise ValueError(f"--import {src}: no such folder")
    files = []
    for path in sorted(pathlib.Path(src).glob("*.json")):  # all checked before any is copied
        data = path.read_bytes()
        try:
            record = json.loads(data)
        except ValueError as e:
            raise ValueError(f"{path}: not JSON ({e})") from None
        if not isinstance(record, dict) or "benchmark" not in record or "env" not in record:
            raise ValueError(f"{path}: not a benchmark file (needs 'benchmark' and 'env')")
        files.append((path, data))
    have = {p.read_bytes() for p in bench_dir.glob("*.json")}
    done = []
    for path, data in files:
        if data in have:
            done.append((path.name, "already on record"))
            continue
        # a `-N` counter after the date is dropped (the day of the date itself is not)
        stem = re.sub(r"(-\d{4}-\d{2}-\d{2})-\d+$", r"\1", path.stem)
        name, n = f"{stem}.json", 1
        while (bench_dir / name).exists():
            n += 1
            name = f"{stem}-{n}.json"
        (bench_dir / name).write_bytes(data)
        have.add(data)
        done.append((path.name, name))
    return done
