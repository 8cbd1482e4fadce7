"""`reboot bench peer`: without MuJoCo Playground it refuses in one line naming the extra (CI,
where the extra is absent); with it, each learner runs end to end at tiny sizes and the JSON
holds every seed's curve in the same units."""

from __future__ import annotations

import json
import sys

import pytest

from harness import cli
from harness.bench import peer

TINY = {"hidden": (16, 16), "batch_size": 16, "num_critics": 2}


def test_refuses_in_one_line_without_playground(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "mujoco_playground", None)  # import fails as if absent
    rc = cli.main(["bench", "peer", "--steps", "2000", "--eval-every", "1000",
                   "--out", str(tmp_path)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and err == [f"reboot bench peer: {peer.MISSING}"]
    assert "[playground]" in err[0] and not list(tmp_path.iterdir())


@pytest.mark.parametrize("argv,match", [
    (["--steps", "3000", "--eval-every", "2000"], "eval-every"),
    (["--eval-every", "500"], "eval-every"),
    (["--seeds", "0"], "--seeds 0"),
    (["--learners", "ppo"], "--learners ppo: allowed rlpd_utd1, brax_sac, rlpd_utd4"),
])
def test_bad_values_are_refused_before_playground_is_needed(argv, match, tmp_path,
                                                            monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "mujoco_playground", None)
    assert cli.main(["bench", "peer", *argv, "--out", str(tmp_path)]) == 2
    assert match in capsys.readouterr().err


def test_band_places_each_rlpd_entry_against_brax_seeds():
    entries = [{"method": "brax_sac", "final_returns": [700.0, 800.0]},
               {"method": "rlpd_utd1", "final_return": 750.0},
               {"method": "rlpd_utd4", "final_return": 650.0}]
    assert peer.band(entries) == {"brax_final_band": [700.0, 800.0], "rlpd_final_vs_band":
                                  {"rlpd_utd1": "within", "rlpd_utd4": "below"}}
    assert peer.band(entries[1:]) == {}


def _measure(tmp_path, learners, seeds):
    pytest.importorskip("mujoco_playground")
    path = peer.measure(total=2000, eval_every=1000, seeds=seeds, eval_episodes=2,
                        episode_length=100, learners=learners, out_dir=tmp_path, sizes=TINY,
                        log=lambda *_: None)
    rec = json.loads(path.read_text())
    assert rec["complete"] and rec["peer_env"] == "CartpoleSwingup" and rec["playground"]
    assert [e["method"] for e in rec["entries"]] == list(learners)
    floors = rec["floors"]["policies"]  # what learning nothing scores, beside the curves
    assert set(floors) == {"hold", "random"} and rec["floors"]["episode_length"] == 100
    assert all(0.0 <= f["return"] <= 100.0 for f in floors.values()), floors
    for e in rec["entries"]:
        assert e["seeds"] == seeds and len(e["runs"]) == seeds
        for run in e["runs"]:
            assert run[-1]["env_step"] == 2000
            # per-step rewards in [0, 1]: a return lies in [0, episode_length] for both
            assert all(0.0 <= r["return"] <= 100.0 for r in run), run
    return rec


def test_our_rlpd_runs_end_to_end_with_seeds_vmapped(tmp_path):
    """~50-65 s on 2 shared CPU cores, nearly all of it the two compiles."""
    rec = _measure(tmp_path, ("rlpd_utd1", "rlpd_utd4"), seeds=2)
    assert all(e["runs"][0] != e["runs"][1] for e in rec["entries"])  # seeds differ
    assert [r["env_step"] for r in rec["entries"][0]["runs"][0]] == [1000, 2000]
    assert "brax_final_band" not in rec


def test_brax_sac_runs_end_to_end_on_the_same_env(tmp_path):
    """~40 s on 2 CPU cores, one seed: each Brax seed compiles its own programs."""
    rec = _measure(tmp_path, ("brax_sac",), seeds=1)
    assert rec["brax_final_band"][0] == rec["entries"][0]["final_return"]
