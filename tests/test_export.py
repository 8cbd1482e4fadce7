"""`reboot export`: a finished run's policy and classifier as jax.export artifacts that give
the checkpoint's own outputs, and a loader that refuses a robot or a file that does not match
with one line naming the field."""

from __future__ import annotations

import json
import shutil

import jax
import numpy as np
import pytest

from harness import cli, export, rundir
from harness.robot import artifacts


def _observations(obs_spec, n, seed=0):
    rng = np.random.default_rng(seed)
    return {k: (rng.integers(0, 256, (n,) + tuple(v.shape), dtype=np.uint8)
                if v.dtype == np.uint8 else
                rng.normal(size=(n,) + tuple(v.shape)).astype(np.float32))
            for k, v in obs_spec.items()}


def test_exported_networks_give_the_checkpoints_outputs(exported):
    run_dir, art = exported
    run = rundir.restore(run_dir)
    programs = run.compiled.programs
    agent = jax.tree.map(lambda x: x[0], run.carry.agent)
    vice = jax.tree.map(lambda x: x[0], run.carry.vice)
    loaded = artifacts.load(art)
    for n in (1, 3):  # the batch dimension is symbolic: any size runs
        obs = _observations(programs.obs_spec, n, seed=n)
        want = np.asarray(jax.jit(lambda o: programs.agent.act(
            agent, o, jax.random.PRNGKey(0), deterministic=True))(obs))
        got = loaded.policy(obs)
        assert got.shape == (n, 16) and np.all(np.abs(got) <= 1.0)
        np.testing.assert_array_equal(got, want)  # bitwise: the same program, its constants
        cams = {k: v for k, v in obs.items() if k != "state"}
        out = loaded.classifier(cams)
        # within float rounding (log_sigmoid's fusion differs: 6e-8 seen, jaxlib 0.10.2 CPU)
        np.testing.assert_allclose(out["reward"],
                                   np.asarray(jax.jit(programs.vice.reward)(vice, cams)),
                                   rtol=0, atol=1e-6)
        assert np.all(out["reward"] <= 0.0) and out["logit"].shape == (n,)
    assert loaded.resets == {}  # the smoke run resets by oracle: no BC policies


def test_manifest_says_what_a_robot_must_match(exported):
    run_dir, art = exported
    m = json.loads((art / "manifest.json").read_text())
    cfg = rundir.load_config(run_dir)
    assert m["format"] == export.FORMAT and m["run"]["run_id"] == cfg.run_id
    assert m["run"]["seed"] == 0 and m["run"]["chunk"] == rundir.read_results(run_dir)[-1]["chunk"]
    robot = m["robot"]
    assert robot["control_hz"] == pytest.approx(10.0)
    assert len(robot["finger_joints"]) == 16 and robot["finger_joints"][0] == "index_abd"
    assert robot["cameras"] == ["overhead", "palm"] and robot["image_size"] == cfg.run.image_size
    assert sum(n for _, n in robot["state_layout"]) == robot["state_size"] == \
        m["artifacts"]["policy"]["inputs"]["state"]["shape"][0]
    assert m["artifacts"]["policy"]["platforms"] == ["cpu", "cuda"]
    assert m["artifacts"]["policy"]["outputs"] == {"shape": ["b", 16], "dtype": "float32"}


def test_loader_refuses_what_does_not_match(exported, tmp_path):
    _, art = exported
    m = json.loads((art / "manifest.json").read_text())
    good = {"finger_joints": m["robot"]["finger_joints"], "cameras": ["overhead", "palm"],
            "image_size": m["robot"]["image_size"], "control_hz": 10.0}
    artifacts.check_robot(m, good)  # the robot it was made for passes
    swapped = good["finger_joints"][1:2] + good["finger_joints"][:1] + good["finger_joints"][2:]
    for field, value in (("finger_joints", swapped), ("finger_joints", swapped[:15]),
                         ("cameras", ["overhead"]), ("image_size", 64), ("control_hz", 30.0)):
        with pytest.raises(artifacts.ArtifactError, match=f"^{field}: the artifacts expect"):
            artifacts.check_robot(m, {**good, field: value})
    bad = tmp_path / "bad"
    shutil.copytree(art, bad)
    blob = bytearray((bad / "policy.jaxexport").read_bytes())
    blob[len(blob) // 2] ^= 0xFF
    (bad / "policy.jaxexport").write_bytes(bytes(blob))
    with pytest.raises(artifacts.ArtifactError, match="sha256 differs"):
        artifacts.load(bad)
    m2 = json.loads((bad / "manifest.json").read_text())
    m2["artifacts"]["classifier"]["calling_convention_version"] = 1
    (bad / "manifest.json").write_text(json.dumps(m2))
    shutil.copy(art / "policy.jaxexport", bad / "policy.jaxexport")
    with pytest.raises(artifacts.ArtifactError, match="calling_convention_version 1; jax"):
        artifacts.load(bad)
    with pytest.raises(artifacts.ArtifactError, match="no manifest.json"):
        artifacts.load(tmp_path)


def test_export_refuses_bad_arguments_before_writing(first_run, tmp_path, capsys):
    run_dir, _ = first_run
    out = tmp_path / "x"
    assert cli.main(["export", str(run_dir), "--out", str(out), "--seed", "7"]) == 2
    assert "--seed 7: allowed seeds [0]" in capsys.readouterr().err
    assert cli.main(["export", str(run_dir), "--out", str(out), "--platforms", "tpu"]) == 2
    assert "--platforms tpu: allowed cpu, cuda" in capsys.readouterr().err
    assert cli.main(["export", str(tmp_path), "--out", str(out)]) == 2
    assert "no config.yaml (not a run directory)" in capsys.readouterr().err
    assert not out.exists()
