import json

import numpy as np
import pytest

from hulc2_app.evaluate.paraphrases import EvaluationError, check_paraphrases, read_paraphrases
from hulc2_app.evaluate.tasks import evaluate_policy
from hulc2_app.tasks.catalog import get_task
from hulc2_app.tasks.expert import ExpertAgent

TASKS = (get_task("lift_red_block_table"), get_task("open_drawer"), get_task("turn_on_green_light"))


class HoldStill:
    """A real agent that never moves: it keeps the gripper as the observation says it is commanded."""

    phase = "policy"

    def reset(self, instruction, obs, task=None):
        self.instruction = instruction

    def act(self, obs):
        return np.r_[np.zeros(6), obs["robot_obs"][14]]

    def info(self):
        return {"phase": self.phase}


def expert(env, seed):
    return ExpertAgent(env, rng=np.random.default_rng(seed))


@pytest.mark.parametrize("start", ["handover", "home"])
def test_the_scripted_expert_succeeds_from_either_start_and_its_steps_are_counted(physics_env, start):
    seen = []
    out = evaluate_policy(expert, TASKS, trials=1, seed=3, start=start, progress=seen.append, env=physics_env)
    assert out["overall_rate"] == 1.0 and out["successes"] == out["runs"] == 3, out["trials"]
    assert [r["task"] for r in seen] == [t.name for t in TASKS]
    assert all(r["instruction"] == get_task(r["task"]).eval[0] for r in out["trials"])  # the held-out paraphrase
    assert all(0 < r["steps"] < 180 for r in out["trials"])
    assert all(("approach_steps" in r) == (start == "handover") for r in out["trials"])
    assert out["tasks"]["open_drawer"]["median_steps"] == out["trials"][1]["steps"]
    assert out["wall_s"] > 0 and out["failures"] == {}


def test_an_agent_that_holds_still_fails_on_the_budget_and_trials_repeat_with_the_seed(physics_env):
    tasks = TASKS[:2]
    wordings = {"open_drawer": ["pull the drawer out", "drawer open please"]}
    runs = [evaluate_policy(lambda env, seed: HoldStill(), tasks, trials=2, seed=9, start="handover",
                            paraphrases=wordings, max_steps=40, env=physics_env) for _ in range(2)]
    out = runs[0]
    assert out["successes"] == 0 and out["failures"] == {"budget": 4}
    assert all(r["steps"] == 40 and r["reason"] == "budget" for r in out["trials"])
    assert [r["instruction"] for r in out["trials"] if r["task"] == "open_drawer"] == wordings["open_drawer"]
    assert out["tasks"]["open_drawer"]["median_steps"] is None
    # the same seed gives the same start states and approaches
    assert [r["approach_steps"] for r in runs[0]["trials"]] == [r["approach_steps"] for r in runs[1]["trials"]]
    other = evaluate_policy(lambda env, seed: HoldStill(), tasks[:1], trials=2, seed=9, start="handover",
                            max_steps=40, env=physics_env)
    assert [r["approach_steps"] for r in other["trials"]] == [r["approach_steps"] for r in out["trials"][:2]]


def test_bad_settings_are_refused_with_one_message_each(physics_env):
    for kwargs, message in (({"trials": 0}, "at least 1"), ({"trials": 1.5}, "whole number"),
                            ({"start": "sideways"}, "unknown start"), ({"max_steps": 0}, "step budget"),
                            ({"tasks": ()}, "no tasks"),
                            ({"paraphrases": {"fly_away": ["go"]}}, "unknown task names 'fly_away'")):
        with pytest.raises(EvaluationError, match=message):
            evaluate_policy(expert, **{"tasks": TASKS[:1], "env": physics_env, **kwargs})


def test_a_paraphrase_file_is_read_and_cleaned(tmp_path):
    path = tmp_path / "words.json"
    path.write_text(json.dumps({"open_drawer": ["  pull   the drawer  open "], "lift_red_block_table": ["lift red", "up"]}))
    assert read_paraphrases(path) == {"open_drawer": ["pull the drawer open"], "lift_red_block_table": ["lift red", "up"]}


@pytest.mark.parametrize("content, message", [
    (b"[1, 2]", "JSON object of task names"),
    (b"{}", "name no task"),
    (b'{"open_drawer": ["a"], "warp_drive": ["b"]}', "unknown task names 'warp_drive'"),
    (b'{"open_drawer": []}', "non-empty list of instructions, not an empty list"),
    (b'{"open_drawer": "pull it"}', "non-empty list of instructions, not a str"),
    (b'{"open_drawer": ["ok", 7]}', "instruction 2: an instruction is a string, not a int"),
    (b'{"open_drawer": ["   "]}', "instruction 1: the instruction is empty"),
    (b'{"open_drawer": ["' + b"x" * 600 + b'"]}', "600 characters; at most 500"),
    (b'{"open_drawer": ["' + b'a", "' * 150 + b'b"]}', "151 instructions; at most 100"),
    (b'{"open_drawer": ["a"], "open_drawer": ["b"]}', "'open_drawer' appear more than once"),
    (b'{"open_drawer": ["a"]', "not valid JSON"),
    (b'{"open_drawer": ["\xff\xfe"]}', "not UTF-8"),
    (b" " * 1_000_001, "at most 1000000"),
])
def test_a_damaged_or_wrong_paraphrase_file_is_refused_saying_why(tmp_path, content, message):
    path = tmp_path / "words.json"
    path.write_bytes(content)
    with pytest.raises(EvaluationError, match=message):
        read_paraphrases(path)


def test_a_missing_paraphrase_file_and_a_mapping_of_tuples(tmp_path):
    with pytest.raises(EvaluationError, match="no paraphrase file"):
        read_paraphrases(tmp_path / "none.json")
    assert check_paraphrases({"open_drawer": ("a", "b")}) == {"open_drawer": ["a", "b"]}
