"""`evaluate affordance --chains`: the demo affordance model from the start states of seeded expert chains, the
held-out wording beside the training wording, per task and family; bad input refused with one line."""

import json
import math
from pathlib import Path

import pytest

from hulc2_app.affordance.predict import AffordancePredictor
from hulc2_app.cli import main
from hulc2_app.cli.human import render
from hulc2_app.evaluate.affordance_chains import FAMILIES, measure_chains
from hulc2_app.evaluate.failures import AFFORDANCE_MISS
from hulc2_app.evaluate.paraphrases import EvaluationError
from hulc2_app.tasks.catalog import get_task
from hulc2_app.tasks.chains import sample_chains

DEMO = str(Path(__file__).parents[1] / "models" / "demo-affordance")
SEED = 0  # two chains: rotations, lifts, stacking, the sliding door, the drawer and a light


@pytest.fixture(scope="module")
def predictor():
    return AffordancePredictor(DEMO, device="cpu")


@pytest.fixture(scope="module")
def measured(predictor, render_env):
    return measure_chains(predictor, render_env, 2, SEED)


def test_every_attempted_subtask_is_measured_with_both_wordings(measured):
    chains = sample_chains(2, SEED)
    result = measured.to_dict()
    attempted = list(measured.subtasks)
    # the expert completes these chains, so every subtask is attempted once, in order
    assert [(s.chain, s.task) for s in attempted] == [(i, t) for i, c in enumerate(chains) for t in c.tasks]
    assert result["subtasks_attempted"] == len(attempted) == sum(r["attempted"] for r in result["per_family"].values())
    assert sum(r["attempted"] for r in result["per_task"].values()) == len(attempted) == result["overall"]["attempted"]
    assert result["subtasks_measured"] == result["overall"]["measured"] >= len(attempted) - 1
    assert set(result["per_family"]) <= set(FAMILIES) and list(result["per_family"]) == [
        f for f in FAMILIES if f in result["per_family"]]
    for s in attempted:
        task = get_task(s.task)
        assert s.instruction == task.eval[0] and s.training_instruction == task.train[0]
        if s.measured:
            for value in (s.held_out_m, s.held_out_px, s.training_m, s.training_px, s.hand_m):
                assert math.isfinite(value) and value >= 0
            if s.kind == "release":  # judged by where letting go lands, not by the distance
                assert isinstance(s.held_out_hit, bool) and isinstance(s.training_hit, bool)
            else:
                assert s.held_out_hit == (s.held_out_m <= AFFORDANCE_MISS)
                assert s.training_hit == (s.training_m <= AFFORDANCE_MISS)
    assert any(s.kind == "release" for s in attempted)  # the stacking
    for row in [result["overall"], *result["per_family"].values(), *result["per_task"].values()]:
        assert {"held_out_m", "held_out_4cm_share", "held_out_hit_share", "training_m", "training_4cm_share",
                "training_hit_share", "hand_m"} <= set(row)
        if row["measured"]:
            for share in ("held_out_4cm_share", "training_4cm_share", "held_out_hit_share", "training_hit_share"):
                assert 0 <= row[share] <= 1
            assert row["held_out_m"] >= 0 and row["training_m"] >= 0
    assert json.loads(json.dumps(result))["results"][0]["task"] == chains[0].tasks[0]


def test_the_demo_model_finds_the_blocks_to_lift_from_chain_states(measured):
    # lifting is what the demo model learnt best: from wherever a chain leaves the hand it is within 4 cm
    lifts = measured.to_dict()["per_family"]["lifts"]
    assert lifts["measured"] >= 2
    assert lifts["held_out_4cm_share"] >= 0.5 and lifts["training_4cm_share"] >= 0.5, lifts


def test_the_per_family_table_reads_for_people(measured):
    text = render(measured.to_dict(), "evaluate affordance")
    assert "held-out 4cm" in text and "training 4cm" in text and "held-out hit" in text
    family_rows = [line.split()[0] for line in text.splitlines() if line.startswith("  ")]
    assert "lifts" in family_rows and "all" in family_rows and "rotate_red_block_right" in family_rows


def test_a_paraphrase_file_words_its_tasks_and_a_bad_one_is_refused(predictor, render_env):
    chain = sample_chains(1, SEED)[0]
    wording = "turn the blue cube clockwise"
    one = measure_chains(predictor, render_env, 1, SEED, {chain.tasks[0]: [wording]})
    assert one.subtasks[0].instruction == wording and one.paraphrases == (chain.tasks[0],)
    assert one.subtasks[1].instruction == get_task(chain.tasks[1]).eval[0]
    with pytest.raises(EvaluationError, match="unknown task"):
        measure_chains(predictor, render_env, 1, SEED, {"fly": ["fly away"]})
    with pytest.raises(EvaluationError, match="number of chains"):
        measure_chains(predictor, render_env, 0, SEED)


@pytest.mark.parametrize("content, words", [
    ('{"fly_to_the_moon": ["fly away"]}', "unknown task"),
    ('{"open_drawer": ["   "]}', "empty"),
])
def test_a_bad_paraphrase_file_is_one_line_and_exit_2(tmp_path, capsys, content, words):
    path = tmp_path / "paraphrases.json"
    path.write_text(content)
    code = main(["evaluate", "affordance", "--checkpoint", DEMO, "--chains", "2", "--paraphrases", str(path)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and words in err[0], err


@pytest.mark.parametrize("args, words", [
    (["--chains", "2", "--unseen"], "one or the other"),
    (["--recordings", "somewhere", "--chains", "2"], "one or the other"),
    (["--paraphrases", "p.json"], "only apply with --chains"),
    (["--chains", "0"], "number of chains"),
    (["--chains", "2", "--encoder", "all-mpnet-base-v2"], "trained with the sentence encoder"),
])
def test_mixed_modes_and_another_encoder_are_refused(capsys, args, words):
    code = main(["evaluate", "affordance", "--checkpoint", DEMO, *args])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and words in err[0], err
