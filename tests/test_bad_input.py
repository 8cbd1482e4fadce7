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
