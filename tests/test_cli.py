"""The CLI: a tiny physics benchmark writes JSON; bad input is one line and writes nothing."""

import json

import pytest

from analysis import benchmarks
from harness import cli


def test_bench_physics_writes_json(tmp_path, capsys):
    assert cli.main(["bench", "physics", "--task", "valve_pose_a", "--sizes", "4",
                     "--steps", "3", "--out", str(tmp_path)]) == 0
    files = list(tmp_path.glob("physics-valve_pose_a-*.json"))
    assert len(files) == 1
    record = json.loads(files[0].read_text())
    assert record["entries"][0]["num_envs"] == 4
    assert record["entries"][0]["ctrl_steps_per_s"] > 0
    for key in ("card", "date", "jax", "mujoco", "mujoco_mjx"):
        assert record["env"][key]
    assert record["config"]["substeps"] == 10


def test_bench_bad_override_is_one_clear_line(tmp_path, capsys):
    assert cli.main(["bench", "physics", "--sizes", "4", "--steps", "2", "--out",
                     str(tmp_path), "--set", "solver_iterations=0"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "solver_iterations" in err and "allowed" in err
    assert not list(tmp_path.iterdir())


def test_bench_render_refuses_camera_overrides(tmp_path, capsys):
    """The render benchmark sizes the cameras (and a Warp context) itself."""
    assert cli.main(["bench", "render", "--sizes", "4", "--out", str(tmp_path), "--set",
                     "renderer=warp"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "--set renderer" in err and "allowed" in err
    assert not list(tmp_path.iterdir())


def test_unknown_task_is_rejected_by_argparse():
    with pytest.raises(SystemExit):
        cli.main(["bench", "physics", "--task", "nope"])


def test_readme_performance_table_is_generated_from_benchmark_files(tmp_path):
    from pathlib import Path
    readme = Path(__file__).resolve().parent.parent / "README.md"
    copy = tmp_path / "README.md"
    copy.write_text(readme.read_text())
    assert not benchmarks.update_readme(copy), "run `make bench-table` to refresh README"


def test_invalid_benchmark_files_stay_out_of_the_table(tmp_path):
    import json
    entry = {"num_envs": 8, "ctrl_steps_per_s": 1234.0}
    env = {"card": "X", "date": "d", "jax": "j", "mujoco": "m"}
    for name, extra in (("physics-a.json", {}), ("physics-b.json", {"invalid": "timed nothing"})):
        (tmp_path / name).write_text(json.dumps({"benchmark": "physics", "task": "t",
                                                 "env": env, "entries": [entry], **extra}))
    text = benchmarks.table(tmp_path)
    assert text.count("1,234 ctrl steps/s") == 1 and "| physics-a.json |" in text
    assert "not in the table: `physics-b.json`: timed nothing" in text


def test_bench_resets_refuses_bad_counts_before_collecting(tmp_path, capsys):
    for flag, value in (("--bc-steps", "0"), ("--starts", "-1")):
        assert cli.main(["bench", "resets", flag, value, "--out", str(tmp_path)]) == 2
        name = flag[2:].replace("-", "_")
        assert f"{name}={value}: allowed an int >= 1" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())  # nothing written


def test_resets_rows_in_the_table(tmp_path):
    import json
    rec = {"benchmark": "resets", "pixels": False, "image_size": None,
           "env": {"card": "cpu", "date": "d", "jax": "j", "mujoco": "m"},
           "entries": [{"object": "tpipe", "starts": 100, "bc": 0.8125, "bc_multi": 0.78,
                        "bc_single": 0.89, "expert": 0.875}]}
    (tmp_path / "resets-cpu.json").write_text(json.dumps(rec))
    assert ("| BC reset `tpipe` (state) | 100 starts | 81% (multi 78%, single 89%, expert 88%)"
            in benchmarks.table(tmp_path))


def test_set_values_parse_lists_and_refuse_bad_encoder_options(tmp_path, capsys):
    sets = cli._overrides(["agent.encoder_kwargs=[[conv,gemm],[dtype,bfloat16]]",
                           "agent.utd=1", "run.pixels=false"])
    assert sets == {"agent.encoder_kwargs": [["conv", "gemm"], ["dtype", "bfloat16"]],
                    "agent.utd": 1, "run.pixels": False}
    with pytest.raises(ValueError, match="not a list"):
        cli._overrides(["agent.encoder_kwargs=[[conv,"])
    assert cli.main(["bench", "update", "--conv", "fft", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "reboot bench update: --conv fft: allowed lax, gemm"
    assert cli.main(["bench", "update", "--encoder", "resnet", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "reboot bench update: --encoder resnet: allowed conv, mobilenet"
    assert cli.main(["bench", "update", "--encoder-strides", "2,2", "--out",
                     str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("reboot bench update: --encoder-strides: RLPDConfig.encoder_kwargs "
                          "features=(32, 32, 32, 32) and strides=(2, 2): must have one entry")
    with pytest.raises(SystemExit):  # argparse names the option
        cli.main(["bench", "update", "--encoder-strides", "2,x"])
    assert "--encoder-strides: '2,x': expected comma-separated ints" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())


def test_render_rows_name_the_search_and_renderer(tmp_path):
    import json
    env = {"card": "X", "date": "d", "jax": "j", "mujoco": "m"}
    entry = {"num_envs": 4096, "image_size": 64, "env_steps_per_s": 50_000.0}
    for name, extra in (("render-a.json", {}), ("render-b.json", {"overrides": {
            "render_method": "loop"}}), ("render-c.json", {"renderer": "warp"}),
            ("render-d.json", {"config": {"render_method": "loop"}})):
        (tmp_path / name).write_text(json.dumps({"benchmark": "render", "task": "t",
                                                 "env": env, "entries": [entry], **extra}))
    rows = [r for r in benchmarks.table(tmp_path).splitlines() if "cameras" in r]
    assert [r.split(" | ")[0] for r in rows] == [
        # a file without the field ran "reduce", the default before "loop"
        "| physics + 2 cameras `t` (reduce search)", "| physics + 2 cameras `t` (loop search)",
        "| physics + 2 cameras `t` (Warp renderer)", "| physics + 2 cameras `t` (loop search)"]


def test_update_rows_name_the_encoder_variant(tmp_path):
    import json
    env = {"card": "X", "date": "d", "jax": "j", "mujoco": "m"}
    base = {"kind": "pixels", "seeds": 8, "utd": 4, "batch_size": 256,
            "critic_updates_per_s": 1234.0}
    entries = [{**base, "encoder_kwargs": {"conv": "gemm", "dtype": "bfloat16"}},
               {**base, "encoder_kwargs": {"conv": "lax", "dtype": "float32",
                                           "strides": [2, 2, 1, 1]}},
               {**base, "kind": "state", "seeds": 1},
               {**base, "kind": "state", "seed_batch": 2, "achieved_tflops": 19.54}]
    (tmp_path / "update-a.json").write_text(json.dumps({"benchmark": "update", "env": env,
                                                        "entries": entries}))
    rows = [r.split(" | ")[:3] for r in benchmarks.table(tmp_path).splitlines()
            if "RLPD update" in r]
    assert rows == [
        ["| RLPD update, pixels (gemm conv, bfloat16)", "8 seeds, UTD 4, batch 256",
         "1,234 critic updates/s"],
        ["| RLPD update, pixels (lax conv, float32, strides 2,2,1,1)",
         "8 seeds, UTD 4, batch 256", "1,234 critic updates/s"],
        ["| RLPD update, state", "1 seed, UTD 4, batch 256", "1,234 critic updates/s"],
        ["| RLPD update, state", "8 seeds (vmapped 2 at a time), UTD 4, batch 256",
         "1,234 critic updates/s (19.5 TFLOP/s)"]]


def test_memory_rows_say_whose_account(tmp_path):
    import json
    env = {"card": "X", "date": "d", "jax": "j", "mujoco": "m"}
    gib = 2 ** 30
    for name, mem in (
            ("update-a.json", [{"seeds": 1, "executed": False},
                               {"program_bytes_per_agent": 6.5 * gib}]),
            ("update-b.json", [{"seeds": 1, "executed": True},
                               {"program_bytes_per_agent": 7 * gib,
                                "agents_that_fit_by_program": 8,
                                "peak_bytes_per_agent": 7.5 * gib,
                                "agents_that_fit_by_peak": 7}]),
            ("update-c.json", [{"peak_bytes_per_agent": 11 * gib, "agents_that_fit": 5}]),
            ("update-d.json", [{"seeds": 8, "executed": False, "out_of_memory": "OOM",
                                "bytes_limit": 60 * gib, "program_argument_bytes": 50 * gib,
                                "program_output_bytes": 40 * gib,
                                "program_alias_bytes": 40 * gib,
                                "program_temp_bytes": 5 * gib,
                                "program_bytes": 55 * gib}])):
        (tmp_path / name).write_text(json.dumps({"benchmark": "update", "env": env,
                                                 "entries": [], "memory": mem}))
    rows = [r.split(" | ")[2] for r in benchmarks.table(tmp_path).splitlines()
            if "agent memory" in r]
    assert rows == ["6.50 GiB/agent (XLA's account, from shapes)",
                    "7.00 GiB/agent (XLA's account; 8 fit); 7.50 GiB/agent (allocator peak; "
                    "7 fit)", "11.00 GiB/agent, 5 fit",
                    "out of memory when run (XLA's account 55.0 GiB, limit 60.0 GiB)"]


def test_perf_table_import_copies_under_free_names(tmp_path, capsys):
    import json
    src, dst = tmp_path / "out", tmp_path / "bench"
    src.mkdir()
    dst.mkdir()
    env = {"card": "X", "date": "d", "jax": "j", "mujoco": "m"}
    rec = lambda n: json.dumps({"benchmark": "update", "env": env, "entries": [], "n": n})
    (dst / "update-x-2026-12-17.json").write_text(rec(0))
    (dst / "update-x-2026-12-17-2.json").write_text(rec(1))
    (src / "update-x-2026-12-17.json").write_text(rec(2))  # a new measurement, name taken
    (src / "update-x-2026-12-17-2.json").write_text(rec(1))  # already on record
    done = benchmarks.import_files(src, dst)
    assert done == [("update-x-2026-12-17-2.json", "already on record"),
                    ("update-x-2026-12-17.json", "update-x-2026-12-17-3.json")]
    assert json.loads((dst / "update-x-2026-12-17.json").read_text())["n"] == 0  # not overwritten
    assert json.loads((dst / "update-x-2026-12-17-3.json").read_text())["n"] == 2
    (src / "update-y-d.json").write_text(rec(3))  # new, but a later file is bad
    (src / "zz.json").write_text("{not json")
    with pytest.raises(ValueError, match="zz.json: not JSON"):
        benchmarks.import_files(src, dst)
    assert not (dst / "update-y-d.json").exists()  # nothing copied when one file is bad
    assert cli.main(["perf-table", "--import", str(src)]) == 2
    assert capsys.readouterr().err.startswith("reboot perf-table: ")
