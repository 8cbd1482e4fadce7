"""The dependency rules of DESIGN.md's layout, read from every import statement (function-local
ones included), so a shortcut across rooms fails here rather than in review."""

from __future__ import annotations

import ast
import pathlib

ROOT = pathlib.Path(__file__).resolve().parent.parent
OURS = ("envs", "algos", "harness", "sweeps", "analysis")


def _imports(path: pathlib.Path, root: pathlib.Path = ROOT) -> set[str]:
    """Every module a file imports, as dotted names (relative imports resolved)."""
    package = ".".join(path.relative_to(root).with_suffix("").parts[:-1])
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(parts + ([base] if base else []))
            names.add(base)
            names.update(f"{base}.{a.name}" for a in node.names)
    return names


def _files(*dirs: str) -> list[pathlib.Path]:
    return sorted(p for d in dirs for p in (ROOT / d).rglob("*.py"))


def _offenders(files, banned, root: pathlib.Path = ROOT) -> list[str]:
    return [f"{p.relative_to(root)} imports {m}" for p in files
            for m in sorted(_imports(p, root))
            if any(m == b or m.startswith(b + ".") for b in banned)]


def test_training_path_never_imports_a_check_or_a_benchmark():
    # the entry points (the CLI, quickstart's tour) compose checks with training; nothing
    # they import may
    files = [p for p in _files("harness") if p.parent.name not in ("bench", "checks")
             and p.name not in ("cli.py", "quickstart.py")]
    assert len(files) >= 10
    assert _offenders(files, ("harness.bench", "harness.checks")) == []


def test_the_robot_side_needs_only_the_artifacts():
    """What runs beside hardware imports neither MJX, `envs`, the networks' libraries nor the
    training path; the sim twin, which plays the robot, may use the env."""
    files = [p for p in _files("harness/robot") if p.name != "simtwin.py"]
    assert len(files) >= 5
    banned = ("envs", "algos", "mujoco", "flax", "optax", "orbax", "brax", "harness.train",
              "harness.loop", "harness.lanes", "harness.rundir", "harness.config",
              "harness.export", "harness.bench", "harness.checks")
    assert _offenders(files, banned) == []


def test_lower_floors_never_import_upper_ones():
    assert _offenders(_files("algos"), ("envs", "harness", "analysis")) == []
    assert _offenders(_files("envs"), ("harness", "algos", "analysis")) == []
    assert _offenders(_files("sweeps"), OURS[:3] + ("analysis",)) == []
    assert _offenders(_files("analysis"), ("envs", "algos", "harness", "sweeps")) == []


def test_the_checker_sees_function_local_and_relative_imports(tmp_path):
    f = tmp_path / "harness" / "x" / "mod.py"
    f.parent.mkdir(parents=True)
    f.write_text("def g():\n    from harness.bench import suite\nfrom ..checks import mppi\n")
    assert {"harness.bench.suite", "harness.checks.mppi"} <= _imports(f, tmp_path)
    assert len(_offenders([f], ("harness.bench", "harness.checks"), tmp_path)) >= 2
