"""The paper's experiments as data (one declarative spec per figure); imports nothing of ours.

`SPECS` maps a spec name to its dict; `load(name)` returns a copy. A spec lists *runs*; each
run is the arguments of one `reboot train` call: `task`, `preset`, `seeds`, `prior` (names
of earlier runs in the same spec, whose RUN_DIRs become `--prior`), `init_transitions`,
`finetune_from` (a run name) and `set` (config overrides, `SECTION.KEY: value`). A runner
executes runs in dependency order, one RUN_DIR per run under the sweep's directory.
"""

from __future__ import annotations

import copy

_SCRATCH_UTD1 = {"agent.utd": 1}
_GOALS = 8  # generated valve-goal tasks valve_goal_0 .. valve_goal_7 (envs.VALVE_GOAL_TASKS)
_STATE_GT = {"run.pixels": False, "run.reward": "ground_truth", "env.privileged": True}

SPECS: dict[str, dict] = {
    # Figure 5a: pose B learned from scratch vs bootstrapped from pose A's buffer.
    "fig5_pose_b": {
        "figure": "5a", "metric": "success", "x": ["env_step", "robot_hours"],
        "runs": {
            "pose_a": {"task": "valve_pose_a"},
            "pose_b_scratch": {"task": "valve_pose_b"},
            "pose_b_scratch_utd1": {"task": "valve_pose_b", "set": _SCRATCH_UTD1},
            "pose_b_reboot": {"task": "valve_pose_b", "prior": ["pose_a"],
                              "init_transitions": 60_000},
        },
    },
    # Figure 5b/c: new objects bootstrapped from earlier data (section 5, "Task transfer"):
    # the T-pipe from the first 3-prong experiment (pose A), the football from the 3-prong
    # (pose A) and T-pipe experiments.
    "fig5_new_objects": {
        "figure": "5b-c", "metric": "success", "x": ["env_step", "robot_hours"],
        "runs": {
            "pose_a": {"task": "valve_pose_a"},
            "pose_b": {"task": "valve_pose_b", "prior": ["pose_a"], "init_transitions": 60_000},
            "tpipe_scratch": {"task": "tpipe"},
            "tpipe_reboot": {"task": "tpipe", "prior": ["pose_a"], "init_transitions": 60_000},
            "football_scratch": {"task": "football"},
            "football_reboot": {"task": "football", "prior": ["pose_a", "tpipe_reboot"],
                                "init_transitions": 60_000},
        },
        # figure 6: robot hours to each object's target, scratch vs prior data (the paper's
        # targets: "more than 50%" for the valve and T-pipe, 30% for the football)
        "bars": {"x": "robot_hours", "pairs": [
            ["3-prong valve", "pose_a", "pose_b", 0.5],
            ["T-pipe", "tpipe_scratch", "tpipe_reboot", 0.5],
            ["football", "football_scratch", "football_reboot", 0.3]]},
    },
    # Appendix C: initial buffer size (30K vs 60K prior transitions).
    "ablation_buffer_size": {
        "figure": "10", "metric": "success", "x": ["env_step"],
        "runs": {
            "pose_a": {"task": "valve_pose_a"},
            "pose_b_30k": {"task": "valve_pose_b", "prior": ["pose_a"], "init_transitions": 30_000},
            "pose_b_60k": {"task": "valve_pose_b", "prior": ["pose_a"], "init_transitions": 60_000},
        },
    },
    # Appendix C: which object's data initialises pose B.
    "ablation_task_order": {
        "figure": "9", "metric": "success", "x": ["env_step"],
        "runs": {
            "pose_a": {"task": "valve_pose_a"},
            "tpipe": {"task": "tpipe"},
            "football": {"task": "football"},
            "pose_b_none": {"task": "valve_pose_b"},
            "pose_b_from_pose_a": {"task": "valve_pose_b", "prior": ["pose_a"],
                                   "init_transitions": 60_000},
            "pose_b_from_tpipe": {"task": "valve_pose_b", "prior": ["tpipe"],
                                  "init_transitions": 60_000},
            "pose_b_from_football": {"task": "valve_pose_b", "prior": ["football"],
                                     "init_transitions": 60_000},
        },
    },
    # Appendix C, figure 11: fine-tuning a longer-trained pose A agent (UTD 1, no prior
    # data) vs initialising the buffer with pose A's data.
    "ablation_finetune": {
        "figure": "11", "metric": "success", "x": ["env_step"],
        "runs": {
            "pose_a": {"task": "valve_pose_a"},
            "pose_a_utd1_long": {"task": "valve_pose_a",
                                 "set": {"agent.utd": 1, "run.total_env_steps": 240_000}},
            "pose_b_finetune": {"task": "valve_pose_b", "finetune_from": "pose_a_utd1_long"},
            "pose_b_reboot": {"task": "valve_pose_b", "prior": ["pose_a"],
                              "init_transitions": 60_000},
        },
    },
    # Appendix D, figure 13: long training in simulation (reposition_valve, ground-truth
    # reward, 4 seeds, 500K steps): UTD 4 with 60K prior transitions vs UTD 1 from scratch.
    "appendix_d_long": {
        "figure": "13", "metric": "return", "x": ["env_step"],
        "runs": {
            "source": {"task": "reposition_valve", "seeds": 4, "set": _STATE_GT},
            "baseline_utd1": {"task": "reposition_valve", "seeds": 4,
                              "set": {**_STATE_GT, "agent.utd": 1,
                                      "run.total_env_steps": 500_000}},
            "reboot": {"task": "reposition_valve", "seeds": 4, "prior": ["source"],
                       "init_transitions": 60_000,
                       "set": {**_STATE_GT, "run.total_env_steps": 500_000}},
        },
    },
    # Beyond the paper (its section 6 limitation: "reusing data from one or two prior tasks
    # improves learning efficiency", but tens or hundreds is open): pose B with prior data
    # from 1, 2, 4 and 8 earlier tasks, generated valve goals (envs.VALVE_GOAL_TASKS, whose
    # prefixes spread evenly over the valve's 120-deg period), the same 60K transitions in
    # each, beside pose B from scratch.
    "prior_scaling": {
        "figure": None, "metric": "success", "x": ["env_step"],
        "runs": {
            **{f"goal_{i}": {"task": f"valve_goal_{i}"} for i in range(_GOALS)},
            "pose_b_scratch": {"task": "valve_pose_b"},
            **{f"pose_b_prior{n}": {"task": "valve_pose_b",
                                    "prior": [f"goal_{i}" for i in range(n)],
                                    "init_transitions": 60_000} for n in (1, 2, 4, 8)},
        },
        # the summary figure: each pose-B run's mean success over the run (per seed, 95%
        # bootstrap band) against how many earlier tasks its 60K prior transitions came from
        "scaling": {"x_label": "earlier tasks in the prior data",
                    "points": [[0, "pose_b_scratch"], [1, "pose_b_prior1"],
                               [2, "pose_b_prior2"], [4, "pose_b_prior4"],
                               [8, "pose_b_prior8"]]},
    },
}


def load(name: str) -> dict:
    if name not in SPECS:
        raise ValueError(f"sweep={name!r} is unknown; allowed: {', '.join(SPECS)}")
    return copy.deepcopy(SPECS[name])
