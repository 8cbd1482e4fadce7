"""A fixed sample of `reboot bench bad-input`'s generated malformed inputs (command lines,
configs, damaged run and export files): each gives one line on stderr, a non-zero exit, no
traceback, and leaves every file of the damaged copy as it was. The whole population (about
a thousand cases) is measured by the benchmark; its record is under analysis/benchmarks."""

from __future__ import annotations

import random

import pytest

from harness import cli
from harness.bench import bad_input, bad_input_cases

PER_FAMILY = {"cli": 10, "range": 6, "config": 10, "run_dir": 10, "artifacts": 4}


def _sample(run_dir, art_dir) -> list:
    pools = {f: [] for f in bad_input_cases.FAMILIES}
    for case in (bad_input_cases.cli_cases(cli._parser()) + bad_input_cases.range_cases()
                 + bad_input_cases.config_cases() + bad_input_cases.run_dir_cases(run_dir)
                 + bad_input_cases.artifact_cases(art_dir)):
        pools[case.family].append(case)
    rng = random.Random(1234)
    # range cases that would compile an env before refusing are the benchmark's to run
    cheap = [c for c in pools["range"] if c.argv[0] not in ("bench", "simtwin", "logs")]
    pools["range"] = cheap
    return [c for f, n in PER_FAMILY.items() for c in rng.sample(pools[f], n)]


@pytest.fixture(scope="module")
def sample(exported):
    run_dir, art_dir = exported
    return _sample(run_dir, art_dir)


def test_generated_bad_inputs_each_get_one_line(sample, exported, tmp_path):
    run_dir, art_dir = exported
    fixtures = {"run": str(run_dir), "art": str(art_dir)}
    failed = []
    for i, case in enumerate(sample):
        r = bad_input.run_case(case, fixtures, tmp_path / f"case-{i}", i)
        if not r["ok"]:
            failed.append((case.family, case.note, case.argv, r))
    assert not failed, failed


def test_the_population_covers_every_family_and_reader(exported):
    run_dir, art_dir = exported
    cases = bad_input_cases.generate(run_dir, art_dir, n=1000, seed=0)
    assert len(cases) == 1000
    families = {c.family for c in cases}
    assert families == set(bad_input_cases.FAMILIES)
    commands = {c.argv[0] for c in cases}
    for cmd in ("train", "export", "value-check", "vice-check", "deploy", "plot", "bench"):
        assert cmd in commands, cmd
    damaged = {rel for c in cases for rel, _ in c.corrupt}
    assert {"config.yaml", "ckpt/LATEST", "buffer-seed0.npz", "manifest.json"} <= damaged


@pytest.mark.parametrize("mode", ["lines", "truncate"])
def test_a_finished_runs_short_or_torn_results_are_refused(exported, tmp_path, mode):
    """`reboot train` on a finished RUN_DIR hands its rows on (a sweep collects them): rows
    lost at a line end parse, so they are counted against the run's evaluations x lanes;
    a cut inside a line is a JSON error. Either way one line, and the files stay."""
    run_dir, art_dir = exported
    case = bad_input_cases.Case("run_dir", bad_input_cases._READER_ARGV["finished"],
                                (("results.jsonl", mode),), "run")
    r = bad_input.run_case(case, {"run": str(run_dir), "art": str(art_dir)}, tmp_path, 0)
    assert r["ok"], r
    assert "results.jsonl" in r["message"], r["message"]
    if mode == "lines":
        assert "of the finished run" in r["message"], r["message"]


def test_truncate_cuts_inside_a_line(tmp_path):
    """The damage `truncate` means a torn line: a cut that would fall on a line end (so the
    rest would still parse) moves into the line before."""
    rng = random.Random(0)
    for text in (b"ab\ncd\n", b"abc\nd\n", b"ab\ncd\nef\n", b'{"x": 1}\n{"y": 22}\n'):
        p = tmp_path / "f"
        p.write_bytes(text)
        bad_input._damage(p, "truncate", rng)
        cut = p.read_bytes()
        assert text.startswith(cut) and 0 < len(cut) < len(text)
        assert not cut.endswith(b"\n") and text[len(cut):len(cut) + 1] != b"\n", (text, cut)


def test_a_finished_runs_rows_are_counted_by_evaluation_and_lane():
    from harness.rundir import missing_rows
    rows = [{"chunk": c, "lane": i} for c in range(3) for i in range(2)]
    assert missing_rows(rows, 3, 2) is None
    assert "3 rows, not the 3 evaluations x 2 lanes = 6" in missing_rows(rows[:3], 3, 2)
    # as many rows as a finished run has, one of chunk 1 lost and one of chunk 2 twice
    assert "6 rows" in missing_rows(rows[:3] + rows[4:] + rows[5:], 3, 2)
    assert "short or over: [1, 2]" in missing_rows(rows[:3] + rows[4:] + rows[5:], 3, 2)
    assert "not of this run: ['7']" in missing_rows(rows + [{"chunk": 7}], 3, 2)
